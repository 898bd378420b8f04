//! The vehicle's dynamics: `identify` flies a real autopilot through a
//! seeded setpoint walk (or reads such a recording) and compares the model
//! with it; `dynamics-report` measures what the dynamics and the setpoint
//! shaping do to tracking, in the simulator and over MAVLink.

use anyhow::{anyhow, bail, Context, Result};
use mavlink_bridge::behaviour::companion::CompanionConfig;
use mavlink_bridge::behaviour::driver::{Driver, Progress};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::Link;
use mavlink_bridge::protocol::autopilot::Flavour;
use mavlink_bridge::protocol::setpoint::Shaping;
use sim_host::eval::evaluate::run_episode;
use sim_host::eval::metrics::episode_metrics;
use sim_host::output::write_text;
use sim_host::policy::quantized::QuantizedPolicy;
use sim_host::policy::{by_name, Policy};
use sim_host::report::figures::{render_lines, Series};
use sim_host::sitl::fly::{fly, BridgeOptions, Vehicle};
use sim_host::sitl::identify::{
    self, best_response, excursions, ks_distance, record, replay, Covered, Recording, Spread,
};
use sim_host::sitl::vehicle::SitlOptions;
use sim_host::world::dynamics::PositionController;
use sim_host::world::dynamics::VehicleModel;
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::Path;

/// What `identify` was asked to do.
pub(crate) struct IdentifyArgs<'a> {
    pub(crate) connect: Option<&'a str>,
    pub(crate) recordings: &'a [std::path::PathBuf],
    pub(crate) autopilot: &'a str,
    pub(crate) steps: u32,
    pub(crate) seed: u64,
    pub(crate) out: &'a Path,
}

pub(crate) fn identify(args: &IdentifyArgs<'_>) -> Result<()> {
    let recordings: Vec<(String, Recording)> = match (args.connect, args.recordings) {
        (Some(address), []) => {
            let r = fly_recording(address, args)?;
            let json = serde_json::to_string(&r)?;
            write_text(&args.out.join("recording.json"), &json)?;
            vec![("recording.json".to_string(), r)]
        }
        (None, paths) if !paths.is_empty() => paths
            .iter()
            .map(|path| {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                let r: Recording = serde_json::from_str(&text)
                    .with_context(|| format!("{}: not an identify recording", path.display()))?;
                let name = path.file_name().map_or_else(
                    || path.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                Ok((name, r))
            })
            .collect::<Result<_>>()?,
        _ => bail!("identify: give --connect ADDRESS (fly and record) or --recording FILE[,FILE]"),
    };
    let preset = PositionController::px4();
    let mut md = String::new();
    for (i, (name, recording)) in recordings.iter().enumerate() {
        if recording.decisions.len() < 4 {
            bail!(
                "{name}: {} decisions: too few to compare",
                recording.decisions.len()
            );
        }
        let covered = replay(recording, preset);
        let (best_s, best_rms) = best_response(recording, preset);
        md.push_str(&format!("### `{name}`\n\n"));
        md.push_str(&markdown(
            recording,
            &covered,
            preset.response_s,
            best_s,
            best_rms,
        ));
        md.push('\n');
        let png = if i == 0 {
            "identify.png".to_string()
        } else {
            format!("identify-{}.png", i + 1)
        };
        plot(&args.out.join(png), &covered)?;
    }
    write_text(&args.out.join("identify.md"), &md)?;
    print!("{md}");
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

fn fly_recording(address: &str, args: &IdentifyArgs<'_>) -> Result<Recording> {
    let settings = SimConfig::default().validate()?;
    let core = settings.core();
    let link = Link::open(address).with_context(|| format!("cannot open {address}"))?;
    let mut config = CompanionConfig::default();
    config.flight.steps = args.steps;
    // No target: the walk flies on without one, from 2 s after the climb.
    config.flight.target_lost_ms = identify::NO_TARGET_MS;
    config.flight.settle_ms = identify::SETTLE_MS;
    let endpoint = Endpoint::new(link, config.system_id, config.component_id);
    let progress = Progress::new(|line| eprintln!("{line}"));
    let altitude = core.levels().height(settings.raw().run.start_level);
    let mut driver = Driver::new(endpoint, config, args.steps, altitude, Some(progress));
    eprintln!("flying {} decisions after the take-off", args.steps);
    let mut r = record(
        &mut driver,
        core.levels(),
        core.motion().step_m(),
        args.steps,
        args.seed,
        |k| {
            if k % 20 == 0 {
                eprintln!("{k} decisions");
            }
        },
    )
    .map_err(|e| anyhow!("identification flight: {e:#}"))?;
    r.autopilot = args.autopilot.to_string();
    Ok(r)
}

fn of(covered: &[Covered], shaping: Shaping, vertical: bool, real: bool) -> Vec<f32> {
    covered
        .iter()
        .filter(|c| c.shaping == shaping && c.vertical == vertical)
        .map(|c| if real { c.real_m } else { c.model_m })
        .collect()
}

/// The identification's verdict per cell: the worst relative error of the
/// model's median, mean, p10, p90, and the two distributions' KS distance.
fn markdown(
    recording: &Recording,
    covered: &[Covered],
    preset_s: f32,
    best_s: f32,
    best_rms: f32,
) -> String {
    let mut md = format!(
        "{}: {} decisions of {} ms (seed {}), the first half position-only, the second with \
         velocity feed-forward; the PX4 model (`world::dynamics`, response {preset_s} s) replays \
         the same setpoints at the same times. Distance covered per decision period along the \
         commanded axis, metres:\n\n\
         | setpoints | moves | decisions | | median | mean | p10 | p90 | worst error | KS distance |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        recording.autopilot,
        recording.decisions.len(),
        recording.step_ms,
        recording.seed,
    );
    for (shaping, name) in [
        (Shaping::PositionOnly, "position only"),
        (Shaping::FeedForward, "feed-forward"),
    ] {
        for (vertical, moves) in [(false, "horizontal"), (true, "up/down")] {
            let (real, model) = (
                of(covered, shaping, vertical, true),
                of(covered, shaping, vertical, false),
            );
            let (r, m) = (Spread::of(&real), Spread::of(&model));
            let row = |who: &str, s: &Spread, tail: String| {
                format!(
                    "| {name} | {moves} | {} | {who} | {:.2} | {:.2} | {:.2} | {:.2} | {tail} |\n",
                    real.len(),
                    s.median,
                    s.mean,
                    s.p10,
                    s.p90
                )
            };
            md.push_str(&row("autopilot", &r, " |".to_string()));
            md.push_str(&row(
                "model",
                &m,
                format!(
                    "{:.1} % | {:.3}",
                    r.worst_error_pct(&m),
                    ks_distance(&real, &model)
                ),
            ));
        }
    }
    md.push_str(&format!(
        "\nWorst error: the largest relative difference of the model's median, mean, p10 or p90 \
         from the autopilot's; KS distance: the largest gap between the two cumulative \
         distributions. The response-time scan's best fit is {best_s} s (RMS error per decision \
         {best_rms:.2} m).\n"
    ));
    md
}

fn cdf(values: &[f32]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().map(|&x| f64::from(x)).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1) as f64;
    v.iter()
        .enumerate()
        .map(|(i, &x)| (x, (i + 1) as f64 / n))
        .collect()
}

fn plot(path: &Path, covered: &[Covered]) -> Result<()> {
    let panel = |shaping: Shaping, title: &str| -> (String, Vec<Series>) {
        (
            format!("{title}: fraction of decisions"),
            vec![
                (
                    "autopilot".to_string(),
                    cdf(&of(covered, shaping, false, true)),
                ),
                (
                    "model".to_string(),
                    cdf(&of(covered, shaping, false, false)),
                ),
            ],
        )
    };
    render_lines(
        path,
        "Distance per 1 s decision (north/south/east/west): real PX4 SITL against the model",
        "metres covered in the decision period",
        &[
            panel(Shaping::PositionOnly, "position only"),
            panel(Shaping::FeedForward, "feed-forward"),
        ],
    )
}

/// What `dynamics-report` compares.
pub(crate) struct DynamicsReportArgs<'a> {
    /// The shipped int8 model.
    pub(crate) model: &'a Path,
    /// The f32 policy the re-trained columns compare: the specialist the
    /// int8 model was exported from.
    pub(crate) specialist: &'a Path,
    /// The same recipe re-trained on a vehicle model (f32).
    pub(crate) retrained: &'a Path,
    pub(crate) episodes: u64,
    pub(crate) out: &'a Path,
}

/// One simulator cell: mean TIME %, mean collision steps per episode and
/// the distance covered per decision, over `episodes` episodes.
fn sim_cell(
    settings: &ValidSettings,
    policy: &mut dyn Policy,
    episodes: u64,
    bar: &indicatif::ProgressBar,
) -> Result<(f64, f64, Vec<f32>)> {
    let (mut time, mut collisions, mut moved) = (0.0, 0.0, Vec::new());
    for episode in 0..episodes {
        let t = run_episode(settings, policy, SEED, episode)?;
        let m = episode_metrics(&t, &settings.raw().evaluation);
        time += m.time_pct;
        collisions += f64::from(m.collisions);
        moved.extend(
            t.steps
                .windows(2)
                .map(|w| (w[1].uav_x - w[0].uav_x).hypot(w[1].uav_y - w[0].uav_y)),
        );
        bar.inc(1);
    }
    let e = episodes.max(1) as f64;
    Ok((time / e, collisions / e, moved))
}

/// A world of the report.
#[derive(Clone, Copy)]
struct World {
    speed: f32,
    n: u8,
    steps: u32,
    model: VehicleModel,
    shaping: Shaping,
    margin_m: f32,
}

impl World {
    fn at(n: u8, steps: u32, model: VehicleModel, shaping: Shaping) -> Self {
        Self {
            speed: TARGET_SPEED_M,
            n,
            steps,
            model,
            shaping,
            margin_m: SimConfig::default().vehicle.safety_margin_m,
        }
    }

    fn settings(self) -> Result<ValidSettings> {
        let mut c = SimConfig::default();
        c.world.obstacle_count = self.n;
        c.episode.max_steps = self.steps;
        c.roads.target_speed_m = self.speed;
        c.dynamics.model = self.model;
        c.dynamics.shaping = self.shaping;
        c.vehicle.safety_margin_m = self.margin_m;
        Ok(c.validate()?)
    }
}

/// `dynamics-report`'s tables of levers and its SITL flights.
pub(crate) fn dynamics_report(args: &DynamicsReportArgs<'_>) -> Result<()> {
    let (episodes, out) = (args.episodes, args.out);
    let bytes = sim_host::policy::model_bytes::read_model(args.model, "--model")?;
    let bytes = sim_host::policy::model_bytes::ModelBytes::new(&bytes).leak();
    for p in [args.specialist, args.retrained] {
        if !p.is_file() {
            bail!("cannot read {}", p.display());
        }
    }
    let int8 = |settings: &ValidSettings| {
        QuantizedPolicy::new("TF-DDQN int8", bytes.to_vec(), settings.core(), None)
            .map_err(|e| anyhow!("invalid model: {e:?}"))
    };
    let models = [
        (VehicleModel::Ideal, "ideal (the paper's)"),
        (VehicleModel::Px4, "PX4"),
        (VehicleModel::Ardupilot, "ArduPilot"),
    ];
    let shapings = [
        (Shaping::PositionOnly, "position only"),
        (Shaping::FeedForward, "feed-forward"),
    ];
    // The ArduPilot flights fly the shipped configuration, as a user would.
    let ardupilot = SimConfig::from_toml(
        &std::fs::read_to_string(ARDUPILOT_CONFIG).with_context(|| {
            format!("cannot read {ARDUPILOT_CONFIG} (run from the repository's root)")
        })?,
        ARDUPILOT_CONFIG,
    )?;
    let default_margin_m = SimConfig::default().vehicle.safety_margin_m;
    let margins = [default_margin_m, 3.0, 5.0];
    let cells = models.len() * shapings.len() * 3
        + models.len() * shapings.len()
        + 2 * margins.len() * 2
        + models.len() * shapings.len() * 2 * 2;
    let bar = super::progress(cells as u64 * episodes);
    let mut md = format!(
        "The shipped int8 model (with recovery), target {TARGET_SPEED_M} m/s on the roads, wind 2, \
         seed {SEED}. `sim-host dynamics-report` ({episodes} simulator episodes a cell, 500 steps). \
         A collision is judged along the path the vehicle flew, tick by tick, not only at the step's \
         end.\n\n\
         **In the simulator**: TIME % (collision steps per episode), and the median distance the \
         UAV covers per decision.\n\n\
         | vehicle | setpoints | TIME n = 0 | TIME n = 3 | collision steps n = 3 | median m per step |\n\
         |---|---|---|---|---|---|\n"
    );
    for (model, model_name) in models {
        for (shaping, shaping_name) in shapings {
            let mut row = Vec::new();
            for n in [0u8, 3] {
                let settings = World::at(n, 500, model, shaping).settings()?;
                row.push(sim_cell(&settings, &mut int8(&settings)?, episodes, &bar)?);
            }
            md.push_str(&format!(
                "| {model_name} | {shaping_name} | {:.1} | {:.1} | {:.1} | {:.2} |\n",
                row[0].0,
                row[1].0,
                row[1].1,
                Spread::of(&row[1].2).median
            ));
        }
    }
    md.push_str(&format!(
        "\nAt the paper's target speed ({PAPER_SPEED_M} m per step, the default of `fly`), n = 3: \
         TIME % (collision steps per episode).\n\n\
         | vehicle | position only | feed-forward |\n|---|---|---|\n"
    ));
    for (model, model_name) in models {
        let mut row = format!("| {model_name} |");
        for (shaping, _) in shapings {
            let world = World {
                speed: PAPER_SPEED_M,
                ..World::at(3, 500, model, shaping)
            };
            let settings = world.settings()?;
            let (time, collisions, _) = sim_cell(&settings, &mut int8(&settings)?, episodes, &bar)?;
            row.push_str(&format!(" {time:.1} ({collisions:.1}) |"));
        }
        md.push_str(&row);
        md.push('\n');
    }

    // How far each model strays from the segment the filter checks.
    let levels = *SimConfig::default().validate()?.core().levels();
    md.push_str(&format!(
        "\n**How far the flown path strays from the step the safety filter checked** (the straight \
         segment from where the vehicle was to the step's end; the filter keeps that segment \
         `vehicle.safety_margin_m` from every obstacle, {default_margin_m} m by default), over \
         {EXCURSION_DECISIONS} decisions of the identification's walk, no wind: metres.\n\n\
         | vehicle | setpoints | median | p99 | largest |\n|---|---|---|---|---|\n"
    ));
    for (model, model_name) in &models[1..] {
        for (shaping, shaping_name) in shapings {
            let controller = model
                .controller()
                .ok_or_else(|| anyhow!("{model_name} has a controller"))?;
            let e = excursions(controller, shaping, &levels, 5.0, EXCURSION_DECISIONS, SEED)?;
            let s = Spread::of(&e);
            let largest = e.iter().copied().fold(0.0f32, f32::max);
            md.push_str(&format!(
                "| {model_name} | {shaping_name} | {:.2} | {:.2} | {largest:.2} |\n",
                s.median,
                percentile(&e, 0.99)
            ));
        }
    }
    md.push_str(
        "\nSo the margin is a lever: feed-forward, n = 3, TIME % (collision steps per episode) by \
         `vehicle.safety_margin_m`.\n\n\
         | vehicle | target | margin 1 m | margin 3 m | margin 5 m |\n|---|---|---|---|---|\n",
    );
    for (model, model_name) in &models[1..] {
        for speed in [TARGET_SPEED_M, PAPER_SPEED_M] {
            let mut row = format!("| {model_name} | {speed} m/s |");
            for margin_m in margins {
                let world = World {
                    speed,
                    margin_m,
                    ..World::at(3, 500, *model, Shaping::FeedForward)
                };
                let settings = world.settings()?;
                let (time, collisions, _) =
                    sim_cell(&settings, &mut int8(&settings)?, episodes, &bar)?;
                row.push_str(&format!(" {time:.1} ({collisions:.2}) |"));
            }
            md.push_str(&row);
            md.push('\n');
        }
    }

    md.push_str(&format!(
        "\n**Re-training as a lever**: the shipped recipe (`{}`) against the same recipe trained \
         on PX4's dynamics with position-only setpoints (`{}`); f32 networks without the \
         recovery plan, n = 3: TIME % (collision steps per episode).\n\n\
         | vehicle | setpoints | specialist, target {TARGET_SPEED_M} m/s | re-trained, {TARGET_SPEED_M} m/s \
         | specialist, {PAPER_SPEED_M} m/s | re-trained, {PAPER_SPEED_M} m/s |\n|---|---|---|---|---|---|\n",
        args.specialist.display(),
        args.retrained.display(),
    ));
    for (model, model_name) in models {
        for (shaping, shaping_name) in shapings {
            let mut row = format!("| {model_name} | {shaping_name} |");
            for speed in [TARGET_SPEED_M, PAPER_SPEED_M] {
                for path in [args.specialist, args.retrained] {
                    let world = World {
                        speed,
                        ..World::at(3, 500, model, shaping)
                    };
                    let settings = world.settings()?;
                    let mut policy = by_name(&path.to_string_lossy(), &settings)?;
                    let (time, collisions, _) =
                        sim_cell(&settings, policy.as_mut(), episodes, &bar)?;
                    row.push_str(&format!(" {time:.1} ({collisions:.1}) |"));
                }
            }
            md.push_str(&row);
            md.push('\n');
        }
    }
    bar.finish_and_clear();

    md.push_str(
        "\n**Over MAVLink**: the built-in SITL vehicle with the flavour's position controller, at \
         20×; the simulator with the same dynamics, and with the ideal vehicle, on the same seed \
         and episode 0.\n\n\
         | flavour | setpoints, margin | n | steps | TIME flight | TIME simulator, same dynamics | TIME simulator, ideal |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let flights = [
        (
            Flavour::Px4,
            VehicleModel::Px4,
            Shaping::PositionOnly,
            default_margin_m,
        ),
        (
            Flavour::ArduPilot,
            VehicleModel::Ardupilot,
            Shaping::PositionOnly,
            default_margin_m,
        ),
        (
            Flavour::ArduPilot,
            VehicleModel::Ardupilot,
            ardupilot.dynamics.shaping,
            ardupilot.vehicle.safety_margin_m,
        ),
    ];
    for (flavour, model, shaping, margin_m) in flights {
        let name = match flavour {
            Flavour::Px4 => "PX4",
            Flavour::ArduPilot => "ArduPilot",
        };
        let shaping_name = match shaping {
            Shaping::PositionOnly => "position only",
            Shaping::FeedForward => "feed-forward",
        };
        for n in [0u8, 3] {
            for steps in [150u32, 500] {
                eprintln!(
                    "flying {name}, {shaping_name}, margin {margin_m} m, n = {n}, {steps} steps"
                );
                let world = World {
                    margin_m,
                    ..World::at(n, steps, model, shaping)
                };
                let settings = world.settings()?;
                let vehicle = Vehicle::sitl_over_udp(SitlOptions {
                    speedup: 20.0,
                    flavour,
                    ..SitlOptions::default()
                })?;
                let report = fly(
                    &settings,
                    bytes,
                    SEED,
                    0,
                    vehicle,
                    &BridgeOptions::default(),
                )?;
                let direct = report
                    .direct
                    .ok_or_else(|| anyhow!("a SITL flight has its simulator run"))?;
                let ideal = World {
                    model: VehicleModel::Ideal,
                    ..world
                }
                .settings()?;
                let t = run_episode(&ideal, &mut int8(&ideal)?, SEED, 0)?;
                let i = episode_metrics(&t, &ideal.raw().evaluation);
                md.push_str(&format!(
                    "| {name} | {shaping_name}, {margin_m} m | {n} | {steps} | {:.1} | {:.1} | {:.1} |\n",
                    report.metrics.time_pct, direct.time_pct, i.time_pct
                ));
            }
        }
    }
    write_text(&out.join("dynamics.md"), &md)?;
    print!("{md}");
    eprintln!("wrote {}", out.join("dynamics.md").display());
    Ok(())
}

/// The `q` quantile of `values` (nearest rank; NaN when empty).
fn percentile(values: &[f32], q: f64) -> f32 {
    let mut v = values.to_vec();
    v.sort_by(f32::total_cmp);
    let rank = ((v.len() as f64 * q).ceil() as usize).saturating_sub(1);
    v.get(rank).copied().unwrap_or(f32::NAN)
}

/// Decisions of the excursion walk.
const EXCURSION_DECISIONS: usize = 2000;
/// The configuration the ArduPilot flights fly (its shaping and margin).
const ARDUPILOT_CONFIG: &str = "configs/ardupilot.toml";

/// The target's speed of the report, m/s (metres per 1 s step).
const TARGET_SPEED_M: f32 = 2.5;
/// The paper's target speed (the configuration's default), m per step.
const PAPER_SPEED_M: f32 = 4.0;
/// The report's seed.
const SEED: u64 = 7;
