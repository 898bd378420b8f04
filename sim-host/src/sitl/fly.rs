//! One episode flown over MAVLink: the SITL vehicle (or a real autopilot)
//! on one side of a link, mavlink-bridge with firmware-core's int8
//! controller on the other, and the paper's metrics of the flight next to
//! those of the same seed run directly in the simulator.

use crate::eval::evaluate::run_episode;
use crate::eval::metrics::{episode_metrics, EpisodeMetrics};
use crate::eval::trajectory::{ObservedStep, Trajectory};
use crate::policy::quantized::{exploration_seed, QuantizedPolicy, STEP_MS};
use crate::sitl::relay::{Impairment, Relay, RelayStats};
use crate::sitl::vehicle::{Sitl, SitlOptions, SitlReport};
use crate::world::env::Env;
use crate::world::settings::ValidSettings;
use anyhow::{anyhow, Context, Result};
use firmware_core::controller::Controller;
use firmware_core::geometry::ObstacleMap;
use firmware_core::safety::Command;
use mavlink_bridge::behaviour::companion::CompanionConfig;
use mavlink_bridge::behaviour::driver::{Driver, Progress};
use mavlink_bridge::behaviour::flight_log::{FlightLog, StepLog};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::signing::{Signer, SigningKey};
use mavlink_bridge::link::tlog::Tlog;
use mavlink_bridge::link::Link;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Duration;

/// Vehicle ms the SITL vehicle runs on after the flight ends.
pub const AFTERMATH_MS: u64 = 2000;

/// How the bridge flies: identity, target input, supervision limits,
/// signing and logging.
#[derive(Clone, Debug, Default)]
pub struct BridgeOptions {
    /// Identity, target input, waits and limits of the flight machine (its
    /// steps, period and shaping come from the simulator's settings).
    pub config: CompanionConfig,
    /// Sign everything and accept only frames signed with this key (the
    /// SITL vehicle gets the same key).
    pub signing_key: Option<SigningKey>,
    /// Write every frame sent and received here.
    pub tlog: Option<PathBuf>,
    /// Print progress lines for long waits on stderr.
    pub progress: bool,
}

/// The other end of the bridge's link (built once per flight: the size of
/// the SITL variant does not matter).
#[allow(clippy::large_enum_variant)]
pub enum Vehicle {
    /// The SITL vehicle on `sitl_links` (the bridge's peer first, then any
    /// GCS), the bridge on `bridge_link`.
    Sitl {
        /// The bridge's link.
        bridge_link: Link,
        /// The SITL vehicle's links.
        sitl_links: Vec<Link>,
        /// How the SITL runs.
        options: SitlOptions,
        /// An impairment relay between the two, stopped after the flight.
        relay: Option<Relay>,
    },
    /// A real autopilot (PX4 SITL, ArduPilot SITL, a flight controller).
    Autopilot(Link),
}

impl Vehicle {
    /// The SITL vehicle and the bridge over loopback UDP, as PX4 SITL pairs
    /// with a companion: the bridge listens, the vehicle sends to it.
    pub fn sitl_over_udp(options: SitlOptions) -> Result<Self> {
        let bridge_link = Link::open("udpin:127.0.0.1:0")?;
        let port = bridge_link
            .local_udp_address()
            .ok_or_else(|| anyhow!("the bridge's UDP socket has no address"))?
            .port();
        let sitl = Link::open(&format!("udpout:127.0.0.1:{port}"))?;
        Ok(Self::Sitl {
            bridge_link,
            sitl_links: vec![sitl],
            options,
            relay: None,
        })
    }

    /// As [`Vehicle::sitl_over_udp`], through an impairment relay seeded
    /// with `seed`.
    pub fn sitl_through_relay(
        options: SitlOptions,
        impairment: Impairment,
        seed: u64,
    ) -> Result<Self> {
        let bridge_link = Link::open("udpin:127.0.0.1:0")?;
        let bridge = bridge_link
            .local_udp_address()
            .ok_or_else(|| anyhow!("the bridge's UDP socket has no address"))?;
        let relay = Relay::start(bridge, impairment, options.speedup, seed)?;
        let sitl = Link::open(&format!("udpout:{}", relay.address()))?;
        Ok(Self::Sitl {
            bridge_link,
            sitl_links: vec![sitl],
            options,
            relay: Some(relay),
        })
    }
}

/// What a flight gave.
#[derive(Debug)]
pub struct FlightReport {
    /// The bridge's record.
    pub log: FlightLog,
    /// The flight as a trajectory, judged as the simulator judges.
    pub trajectory: Trajectory,
    /// Its metrics.
    pub metrics: EpisodeMetrics,
    /// The SITL vehicle's record (SITL flights only).
    pub sitl: Option<SitlReport>,
    /// The same seed and episode flown directly in the simulator by the
    /// same int8 controller (SITL flights only).
    pub direct: Option<EpisodeMetrics>,
    /// Frames written to the telemetry log.
    pub tlog_frames: Option<u64>,
    /// What the impairment relay passed (relayed flights only).
    pub relay: Option<RelayStats>,
}

/// Flies episode `episode` of `seed` with the model in `model`.
pub fn fly(
    settings: &ValidSettings,
    model: &'static [u8],
    seed: u64,
    episode: u64,
    vehicle: Vehicle,
    bridge: &BridgeOptions,
) -> Result<FlightReport> {
    let env = Env::new(settings, seed, episode)?;
    // The episode's own world (drawn, when `settings` randomize).
    let settings = &env.settings().clone();
    let obstacles = env.obstacles().clone();
    let raw = settings.raw();
    let core = settings.core();
    let mut controller = Controller::new(model, core, obstacles.clone())
        .map_err(|e| anyhow!("invalid model: {e}"))?;
    controller.set_roads(settings.recovery_roads());
    controller.reset(exploration_seed(seed, episode));
    let altitude = core.levels().height(raw.run.start_level);
    let mut config = bridge.config;
    config.flight.steps = raw.episode.max_steps;
    config.flight.period_ms = STEP_MS;
    config.flight.shaping = raw.dynamics.shaping;
    let signer = |link_id| bridge.signing_key.clone().map(|k| Signer::new(k, link_id));

    let mut options_speedup = 1.0;
    let (bridge_link, sitl) = match vehicle {
        Vehicle::Sitl {
            bridge_link,
            sitl_links,
            options,
            relay,
        } => {
            options_speedup = options.speedup;
            let stop = Arc::new(AtomicBool::new(false));
            let links = sitl_links
                .into_iter()
                .map(|l| {
                    let e = Endpoint::new(l, options.vehicle_system, 1);
                    match signer(1) {
                        Some(s) => e.with_signing(s),
                        None => e,
                    }
                })
                .collect();
            let sitl = Sitl::new(
                env,
                links,
                SitlOptions {
                    period_ms: STEP_MS,
                    target_frame: config.target_source,
                    vehicle_system: config.vehicle.system,
                    target_system: config.target_system,
                    dynamics: raw.dynamics.model,
                    ..options
                },
            );
            let flag = Arc::clone(&stop);
            let handle = thread::Builder::new()
                .name("sitl-vehicle".into())
                .spawn(move || sitl.run(&flag))?;
            (bridge_link, Some((stop, handle, relay)))
        }
        Vehicle::Autopilot(link) => (link, None),
    };

    // The driver (and its link) lives until the SITL vehicle has stopped.
    let mut live_driver = None;
    let flown = (|| -> Result<FlightLog> {
        let mut endpoint = Endpoint::new(bridge_link, config.system_id, config.component_id);
        if let Some(s) = signer(0) {
            endpoint = endpoint.with_signing(s);
        }
        if let Some(path) = &bridge.tlog {
            let log =
                Tlog::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            endpoint = endpoint.with_tlog(log);
        }
        let progress = bridge
            .progress
            .then(|| Progress::new(|line| eprintln!("{line}")));
        let steps = config.flight.steps;
        let driver = live_driver.insert(Driver::new(endpoint, config, steps, altitude, progress));
        Ok(driver.fly(&mut controller)?)
    })();
    let (sitl_report, relay_stats) = match sitl {
        Some((stop, handle, relay)) => {
            // Let the vehicle live past the end for longer than its
            // offboard-loss timeout, so a failsafe the end caused shows.
            thread::sleep(Duration::from_secs_f64(
                AFTERMATH_MS as f64 / 1000.0 / options_speedup,
            ));
            stop.store(true, Ordering::Relaxed);
            let report = handle
                .join()
                .map_err(|_| anyhow!("the SITL vehicle's thread panicked"))?
                .context("SITL vehicle")?;
            let relayed = relay.map(Relay::stop).transpose().context("relay")?;
            (Some(report), relayed)
        }
        None => (None, None),
    };
    let tlog = live_driver
        .as_mut()
        .and_then(|d| d.endpoint_mut().finish_tlog());
    drop(live_driver);
    let log = flown?;
    let tlog_frames = match tlog {
        Some(Ok(n)) => Some(n),
        Some(Err(e)) => return Err(anyhow!("telemetry log: {e}")),
        None => None,
    };

    let (mut trajectory, _) = judge(
        settings,
        &obstacles,
        seed,
        episode,
        &log.steps,
        sitl_report.as_ref(),
    );
    trajectory.wall_seconds = log.wall.as_secs_f64();
    let metrics = episode_metrics(&trajectory, &raw.evaluation);

    let direct = if sitl_report.is_some() {
        let mut policy = QuantizedPolicy::new("TF-DDQN int8", model.to_vec(), core, None)
            .map_err(|e| anyhow!("invalid model: {e:?}"))?;
        let t = run_episode(settings, &mut policy, seed, episode)?;
        Some(episode_metrics(&t, &raw.evaluation))
    } else {
        None
    };
    Ok(FlightReport {
        log,
        trajectory,
        metrics,
        sitl: sitl_report,
        direct,
        tlog_frames,
        relay: relay_stats,
    })
}

/// A flight's step log judged as the simulator judges an episode: the
/// trajectory (junctions from the SITL's truth when there is one) and its
/// metrics.
pub fn judge(
    settings: &ValidSettings,
    obstacles: &ObstacleMap,
    seed: u64,
    episode: u64,
    steps: &[StepLog],
    sitl: Option<&SitlReport>,
) -> (Trajectory, EpisodeMetrics) {
    // The truth where the SITL vehicle knows it; a real flight knows the
    // target only from its reports.
    let truth = sitl.map(|r| &r.truth);
    let samples: Vec<ObservedStep> = steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let known = truth.and_then(|t| t.get(i));
            let action = i
                .checked_sub(1)
                .and_then(|j| steps.get(j))
                .and_then(|p| p.command)
                .map_or(-1, |c| match c {
                    Command::Move(a) => a.index() as i8,
                    Command::Hold => -1,
                });
            ObservedStep {
                uav: s.uav,
                target: match truth {
                    Some(_) => known.map(|t| t.target),
                    None => s.target,
                },
                action,
                junction: known.map_or("", |t| t.junction),
                passed_through: known.is_some_and(|t| t.passed_through),
            }
        })
        .collect();
    let trajectory = Trajectory::from_samples(settings, obstacles, seed, episode, &samples);
    let metrics = episode_metrics(&trajectory, &settings.raw().evaluation);
    (trajectory, metrics)
}
