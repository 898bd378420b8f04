//! mavlink-bridge's no_std flight machine (`Companion`) — the session a
//! companion MCU runs — flown against the SITL vehicle from the host
//! (through the host driver) or from the Cortex-M4 image under QEMU, and
//! the check that a companion's reported decisions are the host
//! controller's, bit for bit: [`replay`] feeds its reported observations to
//! a host controller built from the same mission and compares every word.

use crate::eval::evaluate::run_episode;
use crate::eval::metrics::{episode_metrics, EpisodeMetrics};
use crate::eval::trajectory::Trajectory;
use crate::policy::quantized::{exploration_seed, QuantizedPolicy, STEP_MS};
use crate::sitl::fly::{judge, AFTERMATH_MS};
use crate::sitl::pil::PilOptions;
use crate::sitl::vehicle::{Sitl, SitlOptions, SitlReport};
use crate::world::env::Env;
use crate::world::settings::ValidSettings;
use anyhow::{anyhow, bail, Result};
use firmware_core::controller::Controller;
use firmware_core::mission::{CheckedMission, Mission, MAX_MISSION_BYTES};
use mavlink_bridge::behaviour::companion::{CompanionConfig, FlightEnd};
use mavlink_bridge::behaviour::decision_record::{
    command_code, BoundaryKind, DecisionRecord, RECORD_WORDS,
};
use mavlink_bridge::behaviour::driver::Driver;
use mavlink_bridge::behaviour::flight_log::{Hold, StepLog};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::signing::Signer;
use mavlink_bridge::link::Link;
use mavlink_bridge::protocol::setpoint::Shaping;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

/// The mission of episode `episode` of `seed`: what the companion needs
/// besides the model.
pub fn mission(settings: &ValidSettings, seed: u64, episode: u64) -> Result<Mission> {
    let env = Env::new(settings, seed, episode)?;
    // The episode's own world (drawn, when `settings` randomize).
    let settings = env.settings();
    let core = settings.core();
    let raw = settings.raw();
    Ok(Mission::new(
        *core.config(),
        env.obstacles(),
        exploration_seed(seed, episode),
        raw.episode.max_steps,
        core.levels().height(raw.run.start_level),
        settings.recovery_roads().as_ref(),
    ))
}

/// The mission's bytes.
pub fn mission_bytes(mission: &Mission) -> Result<Vec<u8>> {
    let mut buf = [0u8; MAX_MISSION_BYTES];
    let bytes = mission
        .encode(&mut buf)
        .map_err(|e| anyhow!("the mission does not encode: {e:?}"))?;
    Ok(bytes.to_vec())
}

/// The controller a mission describes, reset for its episode.
pub fn controller_for<'m>(model: &'m [u8], mission: &CheckedMission) -> Result<Controller<'m>> {
    let mut c = Controller::new(model, &mission.config, mission.obstacles.clone())
        .map_err(|e| anyhow!("invalid model: {e:?}"))?;
    c.set_roads(mission.roads);
    c.reset(mission.exploration_seed);
    Ok(c)
}

/// A companion's flight.
#[derive(Debug)]
pub struct CompanionRun {
    /// One record per step boundary.
    pub records: Vec<DecisionRecord>,
    /// How it ended.
    pub end: FlightEnd,
    /// Setpoints it sent.
    pub setpoints: u32,
    /// Of those, between the first boundary and the last (the decision
    /// loop's stream, without the take-off's and the hand-over's).
    pub flight_setpoints: u32,
}

/// Flies `mission` with the companion state machine on `endpoint`, through
/// the host's driver (the machine the image runs, on a host link).
pub fn run(endpoint: Endpoint, model: &[u8], mission: &CheckedMission) -> Result<CompanionRun> {
    let mut controller = controller_for(model, mission)?;
    let config = CompanionConfig::default();
    let altitude = mission.start_altitude_m;
    let mut driver = Driver::new(endpoint, config, mission.steps, altitude, None);
    let log = driver.fly(&mut controller)?;
    Ok(CompanionRun {
        records: driver.recorder().records().to_vec(),
        end: log.end,
        setpoints: driver.companion().setpoints_sent(),
        flight_setpoints: u32::try_from(log.setpoints_sent).unwrap_or(u32::MAX),
    })
}

/// What [`replay`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    /// Decisions compared.
    pub compared: usize,
    /// Decisions whose every word matched.
    pub identical: usize,
    /// The first that did not: step, the companion's words, the host's.
    pub first_difference: Option<(u32, [u32; RECORD_WORDS], [u32; RECORD_WORDS])>,
}

/// Feeds each decided record's observation to a host controller built
/// from `mission` and compares the answers word for word (the cost word
/// aside: the host does not measure it).
pub fn replay(
    model: &[u8],
    mission: &CheckedMission,
    records: &[DecisionRecord],
) -> Result<Replay> {
    let mut controller = controller_for(model, mission)?;
    let mut out = Replay {
        compared: 0,
        identical: 0,
        first_difference: None,
    };
    for r in records.iter().filter(|r| r.kind == BoundaryKind::Decided) {
        let d = controller.step(u64::from(r.time_ms), &r.observation);
        let host =
            DecisionRecord::decided(r.step, u64::from(r.time_ms), &r.observation, &d, r.cost);
        out.compared += 1;
        if host.words() == r.words() {
            out.identical += 1;
        } else if out.first_difference.is_none() {
            out.first_difference = Some((r.step, r.words(), host.words()));
        }
    }
    Ok(out)
}

/// The records as the host bridge's step log (to judge the flight the
/// same way).
pub fn step_logs(records: &[DecisionRecord]) -> Vec<StepLog> {
    records.iter().map(|r| StepLog::of(r, None)).collect()
}

/// Where the companion runs.
#[derive(Clone, Debug)]
pub enum Side {
    /// The state machine on the host, over loopback UDP.
    Host,
    /// The Cortex-M4 image under QEMU, over its USART (see [`crate::sitl::pil`]).
    Pil(crate::sitl::pil::PilOptions),
}

/// A companion's flight of one episode, judged.
#[derive(Debug)]
pub struct CompanionReport {
    /// What the companion did.
    pub run: CompanionRun,
    /// Its decisions against the host controller's.
    pub replay: Replay,
    /// The flight as the simulator judges it.
    pub metrics: EpisodeMetrics,
    /// The trajectory.
    pub trajectory: Trajectory,
    /// The same episode flown directly in the simulator.
    pub direct: EpisodeMetrics,
    /// The SITL vehicle's record.
    pub sitl: SitlReport,
    /// What the device measured (PIL only).
    pub device: Option<crate::sitl::pil::DeviceFigures>,
}

/// Flies episode `episode` of `seed` with a companion on `side` against the
/// SITL vehicle.
pub fn fly_companion(
    settings: &ValidSettings,
    model: &'static [u8],
    seed: u64,
    episode: u64,
    options: SitlOptions,
    side: &Side,
    progress: &mut dyn FnMut(usize),
) -> Result<CompanionReport> {
    let plan = mission(settings, seed, episode)?;
    let checked = plan
        .check()
        .map_err(|e| anyhow!("the episode's mission does not check: {e:?}"))?;
    let env = Env::new(settings, seed, episode)?;
    let settings = &env.settings().clone();
    let obstacles = env.obstacles().clone();
    if settings.raw().dynamics.shaping != Shaping::PositionOnly {
        bail!(
            "the companion image streams position-only setpoints: set [dynamics] shaping = \
             \"position_only\" (or --shaping position-only) to fly it"
        );
    }
    let sitl_options = SitlOptions {
        period_ms: STEP_MS,
        dynamics: settings.raw().dynamics.model,
        ..options
    };
    // Wall time: the take-off, the steps and a margin, at the SITL's rate.
    let vehicle_s = 60.0 + f64::from(checked.steps) * STEP_MS as f64 / 1000.0;
    let limit = Duration::from_secs_f64(vehicle_s / sitl_options.speedup + 60.0);
    let (companion_link, sitl_link, pil) = match side {
        Side::Host => {
            let link = Link::open("udpin:127.0.0.1:0")?;
            let port = udp_port(&link)?;
            (
                Some(link),
                Link::open(&format!("udpout:127.0.0.1:{port}"))?,
                None,
            )
        }
        Side::Pil(o) => {
            let pil = crate::sitl::pil::Pil::start(o, &mission_bytes(&plan)?)?;
            let link = Link::open(&format!("udpout:{}", pil.udp_address()))?;
            (None, link, Some(pil))
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let mut sitl_endpoint = Endpoint::new(sitl_link, sitl_options.vehicle_system, 1);
    if let Side::Pil(PilOptions {
        signing_key: Some(key),
        ..
    }) = side
    {
        sitl_endpoint = sitl_endpoint.with_signing(Signer::new(key.clone(), 1));
    }
    let sitl = Sitl::new(env, vec![sitl_endpoint], sitl_options);
    let flag = Arc::clone(&stop);
    let handle = thread::Builder::new()
        .name("sitl-vehicle".into())
        .spawn(move || sitl.run(&flag))?;
    let wall0 = Instant::now();
    let (flown, device) = match (companion_link, pil) {
        (Some(link), _) => {
            let endpoint = Endpoint::new(link, 1, 191);
            (run(endpoint, model, &checked), None)
        }
        (None, Some(pil)) => match pil.wait(limit, progress) {
            Ok((run, device)) => (Ok(run), Some(device)),
            Err(e) => (Err(e), None),
        },
        (None, None) => (Err(anyhow!("no companion")), None),
    };
    thread::sleep(Duration::from_secs_f64(
        AFTERMATH_MS as f64 / 1000.0 / sitl_options.speedup,
    ));
    stop.store(true, Ordering::Relaxed);
    let sitl = handle
        .join()
        .map_err(|_| anyhow!("the SITL vehicle's thread panicked"))??;
    let run = flown?;
    let replay = replay(model, &checked, &run.records)?;
    let wall = wall0.elapsed();
    let (mut trajectory, metrics) = judge(
        settings,
        &obstacles,
        seed,
        episode,
        &step_logs(&run.records),
        Some(&sitl),
    );
    trajectory.wall_seconds = wall.as_secs_f64();
    let mut policy = QuantizedPolicy::new("TF-DDQN int8", model.to_vec(), settings.core(), None)
        .map_err(|e| anyhow!("invalid model: {e:?}"))?;
    let direct = episode_metrics(
        &run_episode(settings, &mut policy, seed, episode)?,
        &settings.raw().evaluation,
    );
    Ok(CompanionReport {
        run,
        replay,
        metrics,
        trajectory,
        direct,
        sitl,
        device,
    })
}

fn udp_port(link: &Link) -> Result<u16> {
    link.local_udp_address()
        .map(|a| a.port())
        .ok_or_else(|| anyhow!("the companion's UDP socket has no address"))
}

/// A companion's decisions against a host bridge flight of the same seed.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FlightComparison {
    /// Boundaries both flights decided at.
    pub compared: usize,
    /// Of those, the same command.
    pub same_command: usize,
    /// Of those, the same Q-value bits (and so the same command).
    pub same_q_bits: usize,
    /// Boundaries where the host bridge held for stale telemetry or a lost
    /// target (not compared).
    pub host_held: usize,
    /// The first boundary where they differ, and what each saw there (the
    /// UAV's reported position): timing shows as a different observation.
    pub first_difference: Option<FirstDifference>,
}

/// Where two flights first part.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FirstDifference {
    /// Step index.
    pub step: u32,
    /// The companion's observed UAV position.
    pub companion_uav: [f32; 3],
    /// The host bridge's.
    pub host_uav: [f32; 3],
    /// Whether the two observations were identical (a difference with
    /// identical inputs would be a defect; with different inputs, timing).
    pub same_observation: bool,
}

/// Compares step by step the decided boundaries of a companion and of a
/// host flight.
pub fn compare_with_flight(records: &[DecisionRecord], host: &[StepLog]) -> FlightComparison {
    let mut out = FlightComparison::default();
    for (r, h) in records.iter().zip(host) {
        let host_held = matches!(h.hold, Some(Hold::StaleTelemetry | Hold::TargetLost));
        out.host_held += usize::from(host_held);
        if r.kind != BoundaryKind::Decided || host_held || h.command.is_none() {
            continue;
        }
        out.compared += 1;
        let same_q = r.q.map(f32::to_bits) == h.q.map(f32::to_bits);
        let command = h.command.map(|c| command_code(c) as u8);
        let same_command = r.command == command;
        out.same_command += usize::from(same_command);
        out.same_q_bits += usize::from(same_q && same_command);
        if !(same_q && same_command) && out.first_difference.is_none() {
            out.first_difference = Some(FirstDifference {
                step: r.step,
                companion_uav: r.observation.uav,
                host_uav: h.uav,
                same_observation: r.observation.uav == h.uav && r.observation.target == h.target,
            });
        }
    }
    out
}
