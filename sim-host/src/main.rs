//! `sim-host`: the simulator's command line.
//!
//! ```text
//! sim-host eval   --policy vision,pursuit --obstacles 3,5,7 --wind 2 --episodes 100 --seed 7 --out results/
//! sim-host render --policy pursuit --obstacles 5 --seed 7 --episode 0 --out docs/trajectory.png
//! sim-host config > my.toml
//! ```

use anyhow::{bail, Context, Result};
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mavlink_bridge::autopilot::{EndAction, Flavour};
use mavlink_bridge::link::Link;
use mavlink_bridge::session::SessionConfig;
use mavlink_bridge::signing::SigningKey;
use mavlink_bridge::telemetry::TargetSource;
use sim_host::eval::evaluate::{evaluate, run_episode, Evaluation};
use sim_host::eval::table::{markdown, Row};
use sim_host::learn::train::{train, TrainArgs};
use sim_host::output::{write_atomic, write_text};
use sim_host::policy::LearnedPolicy;
use sim_host::policy::{by_name, Policy, QuantizedPolicy};
use sim_host::report::render::render_episode;
use sim_host::sitl::fly::{fly, BridgeOptions, Vehicle};
use sim_host::sitl::vehicle::SitlOptions;
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    version,
    about = "Urban target-tracking simulator and the TF-DDQN evaluation scheme"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options shared by the commands that fly episodes.
#[derive(clap::Args)]
struct WorldArgs {
    /// TOML configuration (defaults: the paper's Table 1; see `sim-host config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override `world.obstacle_count` (eval: a list runs each).
    #[arg(long, value_delimiter = ',')]
    obstacles: Vec<u8>,
    /// Override `wind.strength` (eval: a list runs each).
    #[arg(long, value_delimiter = ',')]
    wind: Vec<f32>,
    /// Override `vehicle.fov_half_angle_deg` (eval: a list runs each, as the
    /// paper's vision-baseline variants by FOV).
    #[arg(long, value_delimiter = ',')]
    fov_deg: Vec<f32>,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate policies with the paper's full metric set.
    Eval {
        #[command(flatten)]
        world: WorldArgs,
        /// Policies: random, vision, pursuit, a trained model's
        /// `.safetensors` file or an int8 `.tfdq` model.
        #[arg(long, value_delimiter = ',', default_value = "vision,pursuit")]
        policy: Vec<String>,
        /// Episodes per seed (1 to 1000000).
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Seeds; episodes of all seeds are pooled.
        #[arg(long, value_delimiter = ',', default_value = "7")]
        seed: Vec<u64>,
        /// Output directory.
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// Do not write per-episode trajectory CSVs.
        #[arg(long)]
        no_trajectories: bool,
    },
    /// Fly one episode and draw it.
    Render {
        #[command(flatten)]
        world: WorldArgs,
        /// Policy: random, vision, pursuit, a trained model's `.safetensors`
        /// file or an int8 `.tfdq` model.
        #[arg(long, default_value = "pursuit")]
        policy: String,
        /// Seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Episode index.
        #[arg(long, default_value_t = 0)]
        episode: u64,
        /// PNG to write.
        #[arg(long, default_value = "trajectory.png")]
        out: PathBuf,
    },
    /// Train TF-DQN or TF-DDQN, then evaluate it with the full metric set.
    Train {
        #[command(flatten)]
        world: WorldArgs,
        #[command(flatten)]
        args: TrainArgs,
        /// Run directory: model.safetensors, checkpoint.json, curve.csv/png, eval/.
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out from its last checkpoint.
        #[arg(long)]
        resume: bool,
        /// Start from these weights (lifelong learning, curriculum).
        #[arg(long)]
        init_from: Option<PathBuf>,
    },
    /// Quantize a trained run to the int8 `.tfdq` file firmware-core runs,
    /// with its metadata (agreement with f32, metrics of both).
    Export {
        /// Training run directory (model.safetensors, config.toml, checkpoint.json).
        #[arg(long)]
        run: PathBuf,
        /// The `.tfdq` to write; the metadata goes beside it as `.json`.
        #[arg(long)]
        out: PathBuf,
        /// Episodes recorded to calibrate activation ranges and fc2's
        /// adaptive rounding (500 states each).
        #[arg(long, default_value_t = 80)]
        calibration_episodes: u64,
        /// Episodes of recorded states for the int8/f32 argmax agreement
        /// (500 states each).
        #[arg(long, default_value_t = 20)]
        agreement_episodes: u64,
        /// Episodes evaluating each of the f32 and int8 policies.
        #[arg(long, default_value_t = 100)]
        eval_episodes: u64,
    },
    /// Fly one episode over MAVLink: the SITL vehicle and mavlink-bridge with
    /// the int8 model over loopback UDP (or `--connect` to a real
    /// autopilot); print the paper's metrics next to the same seed run in the
    /// simulator and draw the flight.
    Fly {
        #[command(flatten)]
        world: WorldArgs,
        #[command(flatten)]
        link: FlyArgs,
        /// The int8 model.
        #[arg(long, default_value = "models/tfddqn.tfdq")]
        model: PathBuf,
        /// Seed of the world (obstacles, target path, wind).
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Episode index.
        #[arg(long, default_value_t = 0)]
        episode: u64,
        /// Output directory: flight.png, flight.csv, flight.json, flight.tlog
        /// (the committed report is `--out reports/flight`).
        #[arg(long, default_value = "runs/flight")]
        out: PathBuf,
    },
    /// Fly the SITL through each link fault (loss, jitter, duplicates,
    /// garbage, cuts, spoofing, a stolen port, forged signatures) and the
    /// 30 %-loss flight over many relay seeds; write the table
    /// (`sim-host readme` puts it into the README).
    LinkFaults {
        /// Steps per flight.
        #[arg(long, default_value_t = 100)]
        steps: u32,
        /// Relay seeds of the 30 %-loss sweep.
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        /// SITL vehicle time per wall time (at 10× a 100 ms stall of the
        /// bridge's thread on a loaded machine is PX4's 1 s offboard-loss
        /// timeout).
        #[arg(long, default_value_t = 5.0)]
        speedup: f64,
        /// The int8 model.
        #[arg(long, default_value = "models/tfddqn.tfdq")]
        model: PathBuf,
        /// Output directory: link-faults.md, link-faults.json.
        #[arg(long, default_value = "reports/link-faults")]
        out: PathBuf,
    },
    /// Put the committed reports' tables (reports/flight/flight.md,
    /// reports/link-faults/link-faults.md) into README.md's report
    /// sections; `cargo test` checks that they match. Run from the
    /// repository's root.
    Readme,
    /// Build the Cortex-M4 decision-loop image, run it under QEMU with
    /// `-icount shift=0`, and write the flash/RAM and latency reports
    /// (markdown and JSON). Run from the repository's root.
    DeviceReport {
        /// Output directory: size.md, size.json, latency.md, latency.json, device.md (the README section).
        #[arg(long, default_value = "reports")]
        out: PathBuf,
    },
    /// Reproduce the paper's evaluation at this machine's scale: its tables
    /// (n = 3, 5, 7 at wind 2; curriculum), metrics against wind, 2-D and
    /// 3-D trajectories in settings I and II, the exploration probability.
    /// Uses the trained models in reports/training/; run from the
    /// repository's root.
    Paper {
        /// TOML configuration (defaults: the paper's Table 1).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Unseen episodes per table cell and per point of the wind sweep.
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Seed of the evaluation worlds.
        #[arg(long, default_value_t = 1001)]
        seed: u64,
        /// Output directory: paper.md and the PNGs.
        #[arg(long, default_value = "reports/paper")]
        out: PathBuf,
    },
    /// The safety filter at scale: the random policy in crowded, windy
    /// worlds, counting collision steps and steps with no action allowed.
    FilterCheck {
        /// TOML configuration (defaults: the paper's Table 1).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Obstacle counts, one table row each per wind.
        #[arg(long, value_delimiter = ',', default_value = "7,16")]
        obstacles: Vec<u8>,
        /// Wind strengths.
        #[arg(long, value_delimiter = ',', default_value = "2,3,4")]
        wind: Vec<f32>,
        /// Episodes per cell (1 to 10^7).
        #[arg(long, default_value_t = 10_000)]
        episodes: u64,
        /// Seed of the worlds and of the policy.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Output directory: filter-check.md and .json.
        #[arg(long, default_value = "reports/filter-check")]
        out: PathBuf,
    },
    /// Sweeps of training cells that any batch engine can run (plan, run
    /// here or one cell at a time, report).
    Sweep {
        #[command(subcommand)]
        action: SweepAction,
    },
    /// Print the default configuration as TOML.
    Config,
}

#[derive(Subcommand)]
enum SweepAction {
    /// Write the paper's sweep manifest: TF-DQN and TF-DDQN at n = 3, 5, 7,
    /// the curriculum, and scratch runs at the curriculum's budget, per seed.
    Plan {
        /// Directory of the sweep: manifest.json, then one folder per cell.
        #[arg(long, default_value = "sweeps/paper")]
        out: PathBuf,
        /// Training seeds.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        seeds: Vec<u64>,
        /// Training episodes of every from-scratch cell.
        #[arg(long, default_value_t = 250)]
        episodes: u64,
        /// Further episodes of a curriculum cell.
        #[arg(long, default_value_t = 150)]
        curriculum_episodes: u64,
        /// Evaluation episodes after training (seed + 1000).
        #[arg(long, default_value_t = 100)]
        eval_episodes: u64,
        /// TOML configuration every cell trains in (default: the paper's
        /// Table 1).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Run the unfinished cells (skipping finished ones, continuing stopped
    /// ones exactly), or one cell.
    Run {
        /// The manifest.
        #[arg(long, default_value = "sweeps/paper/manifest.json")]
        manifest: PathBuf,
        /// Cells at a time.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Run only this cell (e.g. `--cell $SLURM_ARRAY_TASK_ID`).
        #[arg(long)]
        cell: Option<usize>,
    },
    /// Aggregate the finished cells: across-seed means and CIs per group.
    Report {
        /// The manifest.
        #[arg(long, default_value = "sweeps/paper/manifest.json")]
        manifest: PathBuf,
    },
}

/// The autopilot flavour of the built-in SITL vehicle.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum FlavourArg {
    /// PX4: OFFBOARD, setpoints before the mode, offboard-loss failsafe.
    Px4,
    /// ArduPilot copter: EKF wait, GUIDED, NAV_TAKEOFF, no early targets.
    Ardupilot,
}

/// Which messages carry the target's position.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum TargetFrameArg {
    /// GLOBAL_POSITION_INT or FOLLOW_TARGET, placed by the vehicle's origin.
    Global,
    /// LOCAL_POSITION_NED in the vehicle's own frame (simulators).
    LocalNed,
}

/// What the vehicle is handed over to when the flight completes.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum OnEndArg {
    /// PX4 AUTO.LOITER; ArduPilot GUIDED at the last reported position.
    Hold,
    /// AUTO.LAND / LAND.
    Land,
    /// AUTO.RTL / RTL.
    Rtl,
}

/// How `fly` connects and supervises.
#[derive(clap::Args)]
struct FlyArgs {
    /// Fly a real autopilot instead of the SITL vehicle, e.g.
    /// `udpin:0.0.0.0:14540` (PX4 SITL), `tcpout:127.0.0.1:5760`
    /// (ArduPilot SITL), `serial:/dev/ttyACM0:921600`.
    #[arg(long)]
    connect: Option<String>,
    /// The built-in SITL vehicle's autopilot.
    #[arg(long, value_enum, default_value = "px4")]
    flavour: FlavourArg,
    /// SITL vehicle time per wall time.
    #[arg(long, default_value_t = 20.0)]
    speedup: f64,
    /// The vehicle flown, SYSID[:COMPID] (component default 1, the autopilot).
    #[arg(long, default_value = "1")]
    vehicle: String,
    /// The target's system id.
    #[arg(long, default_value_t = 2)]
    target_sysid: u8,
    /// Which of the target's messages are its position.
    #[arg(long, value_enum, default_value = "global")]
    target_frame: TargetFrameArg,
    /// MAVLink 2 signing key (32 raw bytes or 64 hex digits): sign
    /// everything, accept only frames signed with it.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Telemetry log of every frame sent and received (default:
    /// OUT/flight.tlog).
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Write no telemetry log.
    #[arg(long, conflicts_with = "tlog")]
    no_tlog: bool,
    /// Hand-over when every step is flown.
    #[arg(long, value_enum, default_value = "hold")]
    on_end: OnEndArg,
    /// No target report for this long → Hold, seconds of vehicle time.
    #[arg(long, default_value_t = 10.0)]
    target_timeout_s: f64,
    /// Nothing heard from the vehicle for this long → stop, seconds.
    #[arg(long, default_value_t = 3.0)]
    heartbeat_loss_s: f64,
    /// Longest wait for the vehicle's position, origin and arming, seconds.
    #[arg(long, default_value_t = 180.0)]
    position_wait_s: f64,
}

/// `name` in `range`, or an error naming the flag.
fn checked_seconds(name: &str, value: f64, range: std::ops::RangeInclusive<f64>) -> Result<f64> {
    if value.is_finite() && range.contains(&value) {
        Ok(value)
    } else {
        bail!(
            "--{name} {value}: expected seconds in {}..={}",
            range.start(),
            range.end()
        )
    }
}

/// `SYSID[:COMPID]`.
fn parse_vehicle(text: &str) -> Result<(u8, u8)> {
    let (system, component) = text.split_once(':').unwrap_or((text, "1"));
    let id = |s: &str, what: &str| {
        s.parse::<u8>()
            .ok()
            .filter(|&v| v > 0)
            .ok_or_else(|| anyhow::anyhow!("--vehicle {text:?}: {what} must be 1..=255"))
    };
    Ok((
        id(system, "the system id")?,
        id(component, "the component id")?,
    ))
}

/// One setting of the sweep: the settings and the values that made them.
struct Setting {
    settings: ValidSettings,
    obstacles: u8,
    wind: f32,
    fov_deg: f32,
}

/// The configuration in `path`, or the defaults (the paper's Table 1).
fn config_or_default(path: Option<&Path>) -> Result<SimConfig> {
    match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            Ok(SimConfig::from_toml(&text, &path.display().to_string())?)
        }
        None => Ok(SimConfig::default()),
    }
}

impl WorldArgs {
    /// Every combination of the overrides, validated before anything runs.
    fn settings(&self) -> Result<Vec<Setting>> {
        let base = config_or_default(self.config.as_deref())?;
        base.clone().validate()?;
        let or_base = |list: &[f32], value: f32| {
            if list.is_empty() {
                vec![value]
            } else {
                list.to_vec()
            }
        };
        let counts: Vec<u8> = if self.obstacles.is_empty() {
            vec![base.world.obstacle_count]
        } else {
            self.obstacles.clone()
        };
        let mut out = Vec::new();
        for &n in &counts {
            for &w in &or_base(&self.wind, base.wind.strength) {
                for &fov in &or_base(&self.fov_deg, base.vehicle.fov_half_angle_deg) {
                    let mut c = base.clone();
                    c.world.obstacle_count = n;
                    c.wind.strength = w;
                    c.vehicle.fov_half_angle_deg = fov;
                    let settings = c.validate()?;
                    // A setting that validates must also build a world.
                    sim_host::world::env::Env::new(&settings, 0, 0)
                        .with_context(|| format!("{n} obstacles, wind {w}, FOV {fov}°"))?;
                    out.push(Setting {
                        settings,
                        obstacles: n,
                        wind: w,
                        fov_deg: fov,
                    });
                }
            }
        }
        Ok(out)
    }
}

/// Most evaluation episodes per seed one command runs.
const MAX_EVAL_EPISODES: u64 = 1_000_000;

fn filter_check(
    config: Option<&Path>,
    obstacles: &[u8],
    wind: &[f32],
    episodes: u64,
    seed: u64,
    threads: usize,
    out: &Path,
) -> Result<()> {
    use sim_host::eval::filter_check::{cell_settings, markdown, run_cell, Cell};
    if !(1..=10_000_000).contains(&episodes) {
        bail!("--episodes must lie in 1..=10000000");
    }
    let base = config_or_default(config)?;
    // Every cell is validated before the first runs.
    let mut cells = Vec::new();
    for &n in obstacles {
        for &w in wind {
            let settings =
                cell_settings(&base, n, w).with_context(|| format!("{n} obstacles, wind {w}"))?;
            sim_host::world::env::Env::new(&settings, seed, 0)
                .with_context(|| format!("{n} obstacles, wind {w}"))?;
            cells.push((n, w, settings));
        }
    }
    let mut rows = Vec::new();
    for (n, w, settings) in &cells {
        let bar = progress(episodes);
        bar.set_message(format!("{n} obstacles, wind {w}"));
        let counts = run_cell(settings, seed, episodes, threads, &|| bar.inc(1))?;
        bar.finish_and_clear();
        println!(
            "{n} obstacles, wind {w}: {} collision steps, {} steps with no action allowed",
            counts.collision_steps, counts.no_action_steps
        );
        rows.push(Cell {
            obstacles: *n,
            wind: *w,
            drift_bound_m: settings.core().safety().drift_m(),
            counts,
        });
    }
    let md = markdown(&rows, seed);
    write_text(&out.join("filter-check.md"), &md)?;
    write_text(
        &out.join("filter-check.json"),
        &serde_json::to_string_pretty(&rows)?,
    )?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}

fn sweep(action: SweepAction) -> Result<()> {
    use sim_host::learn::sweep;
    match action {
        SweepAction::Plan {
            out,
            seeds,
            episodes,
            curriculum_episodes,
            eval_episodes,
            config,
        } => {
            if let Some(path) = &config {
                config_or_default(Some(path))?.validate()?;
            }
            if seeds.is_empty() || episodes == 0 || curriculum_episodes == 0 {
                bail!("a sweep needs at least one seed and at least one episode per cell");
            }
            let manifest = sweep::paper_plan(
                &out,
                &seeds,
                episodes,
                curriculum_episodes,
                eval_episodes,
                config.as_deref(),
            );
            let path = out.join("manifest.json");
            let text = serde_json::to_string_pretty(&manifest)?;
            if path.exists() && std::fs::read_to_string(&path)? != text {
                bail!(
                    "{} holds another sweep: remove it or choose another --out",
                    path.display()
                );
            }
            write_text(&path, &text)?;
            println!(
                "{}: {} cells ({})",
                path.display(),
                manifest.cells.len(),
                manifest.description
            );
            Ok(())
        }
        SweepAction::Run {
            manifest,
            jobs,
            cell,
        } => {
            let plan = sweep::load(&manifest)?;
            match cell {
                Some(id) => sweep_one(&manifest, &plan, id),
                None => sweep_all(&manifest, &plan, jobs.max(1)),
            }
        }
        SweepAction::Report { manifest } => {
            let plan = sweep::load(&manifest)?;
            let groups = sweep::report(&manifest)?;
            let md = sweep::markdown(&plan, &groups);
            let dir = manifest.parent().unwrap_or(Path::new("."));
            write_text(&dir.join("report.md"), &md)?;
            write_text(
                &dir.join("report.json"),
                &serde_json::to_string_pretty(&groups)?,
            )?;
            println!("{md}");
            Ok(())
        }
    }
}

/// Runs one cell in the foreground.
fn sweep_one(manifest: &Path, plan: &sim_host::learn::sweep::Manifest, id: usize) -> Result<()> {
    use sim_host::learn::sweep;
    let Some(cell) = plan.cells.get(id) else {
        bail!("{} has cells 0..{}", manifest.display(), plan.cells.len());
    };
    if sweep::is_done(manifest, cell) {
        println!("cell {id} ({}) is finished", cell.name);
        return Ok(());
    }
    if let Some(why) = sweep::blocked_by(manifest, plan, cell) {
        bail!("cell {id} ({}) {why}", cell.name);
    }
    let status = std::process::Command::new(std::env::current_exe()?)
        .args(sweep::command(manifest, cell))
        .status()
        .context("cannot start sim-host train")?;
    if !status.success() {
        bail!("cell {id} ({}) failed: {status}", cell.name);
    }
    Ok(())
}

/// Runs every unfinished cell, `jobs` at a time, each with its log in its
/// folder; a failed cell stops its dependents, not the others.
fn sweep_all(manifest: &Path, plan: &sim_host::learn::sweep::Manifest, jobs: usize) -> Result<()> {
    use sim_host::learn::sweep;
    let exe = std::env::current_exe()?;
    let mut pending: Vec<&sweep::Cell> = plan
        .cells
        .iter()
        .filter(|c| !sweep::is_done(manifest, c))
        .collect();
    let total = pending.len();
    println!(
        "{}: {} of {} cells to run, {jobs} at a time",
        manifest.display(),
        total,
        plan.cells.len()
    );
    let mut running: Vec<(&sweep::Cell, std::process::Child, std::time::Instant)> = Vec::new();
    let mut failed: Vec<usize> = Vec::new();
    let mut finished = 0;
    while !pending.is_empty() || !running.is_empty() {
        // Cells whose sources failed can never run.
        pending.retain(|c| {
            let doomed = c.after.iter().any(|a| failed.contains(a));
            if doomed {
                println!(
                    "cell {} ({}) skipped: a cell it starts from failed",
                    c.id, c.name
                );
                failed.push(c.id);
            }
            !doomed
        });
        while running.len() < jobs {
            let Some(at) = pending
                .iter()
                .position(|c| sweep::blocked_by(manifest, plan, c).is_none())
            else {
                break;
            };
            let cell = pending.remove(at);
            let dir = sweep::cell_dir(manifest, cell);
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join("log.txt"))?;
            let child = std::process::Command::new(&exe)
                .args(sweep::command(manifest, cell))
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .context("cannot start sim-host train")?;
            println!("started cell {} ({})", cell.id, cell.name);
            running.push((cell, child, std::time::Instant::now()));
        }
        if running.is_empty() {
            break; // what is left waits for a cell that never finishes
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
        let mut still = Vec::new();
        for (cell, mut child, started) in running {
            match child.try_wait()? {
                None => still.push((cell, child, started)),
                Some(status) => {
                    finished += 1;
                    let minutes = started.elapsed().as_secs_f64() / 60.0;
                    if status.success() {
                        println!(
                            "finished cell {} ({}) in {minutes:.1} min [{finished}/{total}]",
                            cell.id, cell.name
                        );
                    } else {
                        println!(
                            "cell {} ({}) failed ({status}); its log: {}",
                            cell.id,
                            cell.name,
                            sweep::cell_dir(manifest, cell).join("log.txt").display()
                        );
                        failed.push(cell.id);
                    }
                }
            }
        }
        running = still;
    }
    if !failed.is_empty() {
        bail!("{} cells did not finish: {failed:?}", failed.len());
    }
    Ok(())
}

fn progress(total: u64) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// A policy's short name for folders: a model file by its run's folder
/// (`reports/training/ddqn_n3/model.safetensors` → `ddqn_n3`) or its stem
/// (`models/tfddqn.tfdq` → `tfddqn`).
fn short_name(policy: &str) -> String {
    let path = Path::new(policy);
    let named = |p: Option<&std::ffi::OsStr>| p.map(|n| n.to_string_lossy().into_owned());
    if policy.ends_with(".safetensors") {
        named(path.parent().and_then(Path::file_name)).unwrap_or_else(|| policy.into())
    } else if policy.ends_with(".tfdq") {
        named(path.file_stem()).unwrap_or_else(|| policy.into())
    } else {
        policy.into()
    }
}

fn label(policy: &str, s: &Setting, several_fov: bool) -> String {
    let model = short_name(policy);
    if several_fov {
        format!("{model}_fov{}_n{}_w{}", s.fov_deg, s.obstacles, s.wind)
    } else {
        format!("{model}_n{}_w{}", s.obstacles, s.wind)
    }
}

fn write_run(dir: &Path, evaluation: &Evaluation, trajectories: bool) -> Result<()> {
    write_atomic(&dir.join("episodes.csv"), |w| {
        let mut csv = csv::Writer::from_writer(w);
        for e in &evaluation.episodes {
            csv.serialize(e.metrics)?;
        }
        csv.flush()?;
        Ok(())
    })?;
    if trajectories {
        for e in &evaluation.episodes {
            let path = dir
                .join("trajectories")
                .join(format!("seed{}_ep{}.csv", e.seed, e.episode));
            write_atomic(&path, |w| Ok(e.trajectory.write_csv(w)?))?;
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn eval(
    world: &WorldArgs,
    policies: &[String],
    episodes: u64,
    seeds: &[u64],
    out: &Path,
    trajectories: bool,
) -> Result<()> {
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        bail!("--episodes must lie in 1..={MAX_EVAL_EPISODES}");
    }
    if seeds.is_empty() {
        bail!("--seed needs at least one seed");
    }
    // Every cell and policy is checked before anything is written.
    let settings = world.settings()?;
    for s in &settings {
        for p in policies {
            by_name(p, &s.settings)?;
        }
    }
    let several_fov = world.fov_deg.len() > 1;
    let mut folders: Vec<String> = Vec::new();
    for s in &settings {
        for p in policies {
            let name = label(p, s, several_fov);
            if folders.contains(&name) {
                bail!("two policies would write {name}: give their models distinct folder names");
            }
            folders.push(name);
        }
    }
    let total = (settings.len() * policies.len()) as u64 * episodes * seeds.len() as u64;
    let bar = progress(total);
    let mut rows = Vec::new();
    let mut json = Vec::new();
    for s in &settings {
        for p in policies {
            let mut policy = by_name(p, &s.settings)?;
            let name = label(p, s, several_fov);
            bar.set_message(name.clone());
            let evaluation = evaluate(&s.settings, policy.as_mut(), seeds, episodes, |_| {
                bar.inc(1)
            })?;
            write_run(&out.join(&name), &evaluation, trajectories)?;
            let model = if several_fov {
                format!("{p} (FOV {}°)", s.fov_deg)
            } else {
                p.clone()
            };
            json.push(serde_json::json!({
                "name": name,
                "model": model,
                "obstacles": s.obstacles,
                "wind": s.wind,
                "fov_half_angle_deg": s.fov_deg,
                "episodes_per_seed": episodes,
                "seeds": seeds,
                "summary": evaluation.summary,
                "computation": evaluation.computation,
            }));
            rows.push(Row {
                obstacles: s.obstacles,
                wind: s.wind,
                model,
                summary: evaluation.summary,
                computation: evaluation.computation,
            });
        }
    }
    bar.finish_and_clear();
    let caption = format!(
        "{} episodes per seed, seeds {:?}, `sim-host eval --policy {} --episodes {episodes}`.",
        episodes,
        seeds,
        policies.join(",")
    );
    let table = markdown(&rows, &caption);
    write_text(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    write_text(&out.join("table.md"), &table)?;
    if let Some(first) = settings.first() {
        write_text(
            &out.join("config.toml"),
            &toml::to_string(first.settings.raw())?,
        )?;
    }
    println!("{table}");
    println!("wrote {}", out.display());
    Ok(())
}

fn render_one(world: &WorldArgs, policy: &str, seed: u64, episode: u64, out: &Path) -> Result<()> {
    let settings = world.settings()?;
    let Some(s) = settings.first() else {
        bail!("no setting to render");
    };
    if settings.len() > 1 {
        bail!("render draws one setting: give one value each to --obstacles, --wind and --fov-deg");
    }
    let mut p = by_name(policy, &s.settings)?;
    let trajectory = run_episode(&s.settings, p.as_mut(), seed, episode)?;
    let metrics =
        sim_host::eval::metrics::episode_metrics(&trajectory, &s.settings.raw().evaluation);
    let title = format!(
        "{policy}: n = {}, wind {}, seed {seed}, episode {episode} (TIME {:.0}%, DIS {:.1} m, collisions {})",
        s.obstacles, s.wind, metrics.time_pct, metrics.dis, metrics.collisions
    );
    render_episode(&trajectory, &s.settings, title, out)?;
    println!("wrote {}", out.display());
    Ok(())
}

fn bridge_options(link: &FlyArgs) -> Result<BridgeOptions> {
    let (vehicle_system, vehicle_component) = parse_vehicle(&link.vehicle)?;
    if link.target_sysid == 0 || link.target_sysid == vehicle_system {
        bail!(
            "--target-sysid {}: the target must be a system other than the vehicle ({vehicle_system})",
            link.target_sysid
        );
    }
    let target_lost = checked_seconds("target-timeout-s", link.target_timeout_s, 0.5..=600.0)?;
    let heartbeat_loss = checked_seconds("heartbeat-loss-s", link.heartbeat_loss_s, 0.5..=60.0)?;
    let position_wait = checked_seconds("position-wait-s", link.position_wait_s, 1.0..=3600.0)?;
    let signing_key = match &link.signing_key {
        Some(path) => Some(SigningKey::from_file(path)?),
        None => None,
    };
    Ok(BridgeOptions {
        session: SessionConfig {
            vehicle_system,
            vehicle_component,
            target_system: link.target_sysid,
            target_source: match link.target_frame {
                TargetFrameArg::Global => TargetSource::Global,
                TargetFrameArg::LocalNed => TargetSource::LocalNed,
            },
            heartbeat_loss_ms: (heartbeat_loss * 1000.0) as u64,
            position_wait: std::time::Duration::from_secs_f64(position_wait),
            ..SessionConfig::default()
        },
        on_end: match link.on_end {
            OnEndArg::Hold => EndAction::Hold,
            OnEndArg::Land => EndAction::Land,
            OnEndArg::Rtl => EndAction::Rtl,
        },
        target_lost_ms: (target_lost * 1000.0) as u64,
        signing_key,
        tlog: None,
        progress: true,
    })
}

/// The flight's table and summary, as the README shows them.
fn flight_markdown(
    report: &sim_host::sitl::fly::FlightReport,
    seed: u64,
    episode: u64,
    s: &Setting,
    speedup: f64,
    connect: Option<&str>,
) -> String {
    let log = &report.log;
    let raw = s.settings.raw();
    let vehicle = match connect {
        Some(a) => format!("the autopilot on `{a}`"),
        None => format!("the SITL vehicle at {speedup}× over loopback UDP"),
    };
    let mut md = format!(
        "Seed {seed}, episode {episode}, n = {}, wind {}, {} steps, the shipped int8 model in the \
         bridge, {vehicle}.\n\n\
         | run | TIME % | DIS m | REW | collisions | RMSE m | tracking success % |\n\
         |---|---|---|---|---|---|---|\n",
        s.obstacles, s.wind, raw.episode.max_steps
    );
    let mut row = |name: &str, m: &sim_host::eval::metrics::EpisodeMetrics| {
        md.push_str(&format!(
            "| {name} | {:.1} | {:.2} | {:.2} | {} | {:.2} | {:.1} |\n",
            m.time_pct, m.dis, m.rew, m.collisions, m.rmse, m.tracking_success_pct
        ));
    };
    row("MAVLink flight", &report.metrics);
    if let Some(d) = &report.direct {
        row("simulator, same seed", d);
    }
    let l = &log.link;
    md.push_str(&format!(
        "\nEnd: {}{}. {} setpoints in {:.0} s of vehicle time ({:.1} Hz); {} frames decoded, {} dropped, {} refused.\n",
        log.end,
        match &log.hand_over {
            Some(Ok(mode)) => format!("; handed over: {mode}"),
            Some(Err(e)) => format!("; hand-over not confirmed: {e}"),
            None => String::new(),
        },
        log.setpoints_sent,
        log.vehicle_ms as f64 / 1000.0,
        log.setpoint_rate_hz(),
        l.wire.frames,
        l.wire.dropped(),
        l.refused(),
    ));
    md
}

/// A directory inside `out` where a flight's files are written before
/// they are moved into place together.
struct Staging {
    dir: PathBuf,
    out: PathBuf,
}

impl Staging {
    /// Creates `out` and the staging directory, proving `out` writable.
    fn new(out: &Path) -> Result<Self> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let dir = out.join(format!(".flight-{}.partial", std::process::id()));
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{} is not writable", out.display()))?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
        })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Moves every staged file into `out`.
    fn commit(self) -> Result<()> {
        for entry in std::fs::read_dir(&self.dir)? {
            let entry = entry?;
            let to = self.out.join(entry.file_name());
            std::fs::rename(entry.path(), &to)
                .with_context(|| format!("cannot move {} into place", to.display()))?;
        }
        std::fs::remove_dir(&self.dir)?;
        Ok(())
    }

    /// Keeps only `keep` (the telemetry log of a failed flight) and drops the rest.
    fn abandon(self, keep: Option<&str>) -> Option<PathBuf> {
        let kept = keep.and_then(|name| {
            let (from, to) = (self.dir.join(name), self.out.join(name));
            std::fs::rename(&from, &to).ok().map(|()| to)
        });
        let _ = std::fs::remove_dir_all(&self.dir);
        kept
    }
}

fn fly_one(
    world: &WorldArgs,
    link: &FlyArgs,
    model: &Path,
    seed: u64,
    episode: u64,
    out: &Path,
) -> Result<()> {
    let settings = world.settings()?;
    let [s] = settings.as_slice() else {
        bail!("fly flies one setting: give one value each to --obstacles, --wind and --fov-deg");
    };
    let speedup = link.speedup;
    if !(speedup.is_finite() && (0.1..=1000.0).contains(&speedup)) {
        bail!("--speedup {speedup}: expected a number in 0.1..=1000");
    }
    let mut bridge = bridge_options(link)?;
    // The model is loaded and checked before anything connects or flies.
    let bytes = std::fs::read(model).with_context(|| format!("cannot read {}", model.display()))?;
    let bytes = sim_host::policy::model_bytes::ModelBytes::new(&bytes).leak();
    firmware_core::controller::Controller::new(bytes, s.settings.core(), Default::default())
        .map_err(|e| anyhow::anyhow!("{}: invalid model: {e}", model.display()))?;
    let staging = Staging::new(out)?;
    let tlog_name = "flight.tlog";
    bridge.tlog = match (&link.tlog, link.no_tlog) {
        (_, true) => None,
        (Some(path), false) => Some(path.clone()),
        (None, false) => Some(staging.path(tlog_name)),
    };
    let vehicle = match &link.connect {
        Some(address) => Vehicle::Autopilot(Link::open(address)?),
        None => Vehicle::sitl_over_udp(SitlOptions {
            speedup,
            flavour: match link.flavour {
                FlavourArg::Px4 => Flavour::Px4,
                FlavourArg::Ardupilot => Flavour::ArduPilot,
            },
            ..SitlOptions::default()
        })?,
    };
    let raw = s.settings.raw();
    eprintln!(
        "flying {} steps (seed {seed}, episode {episode}, n = {}, wind {}) {}",
        raw.episode.max_steps,
        s.obstacles,
        s.wind,
        match &link.connect {
            Some(a) => format!("on {a}"),
            None => format!(
                "on the SITL vehicle ({:?}) over loopback UDP at {speedup}x",
                link.flavour
            ),
        }
    );
    let report = match fly(&s.settings, bytes, seed, episode, vehicle, &bridge) {
        Ok(r) => r,
        Err(e) => {
            let staged_tlog = link.tlog.is_none() && !link.no_tlog;
            if let Some(kept) = staging.abandon(staged_tlog.then_some(tlog_name)) {
                eprintln!("telemetry log of the failed flight: {}", kept.display());
            }
            return Err(e);
        }
    };
    let log = &report.log;
    let m = &report.metrics;
    println!("end: {}", log.end);
    if let Some(h) = &log.hand_over {
        match h {
            Ok(mode) => println!("handed over: {mode} (confirmed by the vehicle)"),
            Err(e) => println!("hand-over not confirmed: {e}"),
        }
    }
    let l = &log.link;
    println!(
        "steps {} | setpoints {} ({:.1} Hz of vehicle time) | wall {:.1} s | frames {} decoded, {} dropped (bad CRC {}, malformed {}, unparsable {}), {} refused (spoofed {}, unsigned {}, bad signature {}, replayed {})",
        log.steps.len().saturating_sub(1),
        log.setpoints_sent,
        log.setpoint_rate_hz(),
        log.wall.as_secs_f64(),
        l.wire.frames,
        l.wire.dropped(),
        l.wire.bad_crc,
        l.wire.malformed,
        l.wire.unparsable,
        l.refused(),
        l.spoofed,
        l.unsigned,
        l.bad_signature,
        l.replayed,
    );
    println!("\n| run | TIME % | DIS m | REW | collisions | RMSE m | tracking success % |");
    println!("|---|---|---|---|---|---|---|");
    let row = |name: &str, m: &sim_host::eval::metrics::EpisodeMetrics| {
        println!(
            "| {name} | {:.1} | {:.2} | {:.2} | {} | {:.2} | {:.1} |",
            m.time_pct, m.dis, m.rew, m.collisions, m.rmse, m.tracking_success_pct
        );
    };
    row("MAVLink flight", m);
    if let Some(d) = &report.direct {
        row("simulator, same seed", d);
    }
    write_text(
        &staging.path("flight.md"),
        &flight_markdown(&report, seed, episode, s, speedup, link.connect.as_deref()),
    )?;
    write_atomic(&staging.path("flight.csv"), |w| {
        Ok(report.trajectory.write_csv(w)?)
    })?;
    let json = serde_json::json!({
        "seed": seed,
        "episode": episode,
        "connect": link.connect,
        "flavour": format!("{:?}", link.flavour),
        "speedup": speedup,
        "end": format!("{:?}", log.end),
        "hand_over": log.hand_over.as_ref().map(|h| match h {
            Ok(mode) => (*mode).to_string(),
            Err(e) => format!("not confirmed: {e}"),
        }),
        "steps": log.steps.len().saturating_sub(1),
        "setpoints_sent": log.setpoints_sent,
        "setpoint_rate_hz": log.setpoint_rate_hz(),
        "wall_seconds": log.wall.as_secs_f64(),
        "wire": {
            "frames": l.wire.frames,
            "bad_crc": l.wire.bad_crc,
            "malformed": l.wire.malformed,
            "unparsable": l.wire.unparsable,
            "spoofed": l.spoofed,
            "unsigned": l.unsigned,
            "bad_signature": l.bad_signature,
            "replayed": l.replayed,
        },
        "tlog_frames": report.tlog_frames,
        "flight": m,
        "direct": report.direct,
    });
    write_text(
        &staging.path("flight.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    let title = format!(
        "MAVLink flight, int8 TF-DDQN: n = {}, wind {}, seed {seed} (TIME {:.0}%, DIS {:.1} m, collisions {})",
        s.obstacles, s.wind, m.time_pct, m.dis, m.collisions
    );
    if let Err(e) = render_episode(
        &report.trajectory,
        &s.settings,
        title,
        &staging.path("flight.png"),
    ) {
        staging.abandon(None);
        return Err(e);
    }
    staging.commit()?;
    println!("wrote {}", out.display());
    Ok(())
}

fn link_faults(steps: u32, seeds: u64, speedup: f64, model: &Path, out: &Path) -> Result<()> {
    if !(1..=100_000).contains(&steps) {
        bail!("--steps {steps}: expected 1..=100000");
    }
    if seeds > 1000 {
        bail!("--seeds {seeds}: expected at most 1000");
    }
    if !(speedup.is_finite() && (0.1..=100.0).contains(&speedup)) {
        bail!("--speedup {speedup}: expected a number in 0.1..=100");
    }
    let mut config = SimConfig::default();
    config.episode.max_steps = steps;
    let settings = config.validate()?;
    let bytes = std::fs::read(model).with_context(|| format!("cannot read {}", model.display()))?;
    let bytes = sim_host::policy::model_bytes::ModelBytes::new(&bytes).leak();
    firmware_core::controller::Controller::new(bytes, settings.core(), Default::default())
        .map_err(|e| anyhow::anyhow!("{}: invalid model: {e}", model.display()))?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let total = sim_host::sitl::link_faults::scenario_count() + seeds;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} flights, {elapsed} ({eta} left) {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (table, sweep) = sim_host::sitl::link_faults::run(&settings, bytes, speedup, seeds, |o| {
        bar.set_message(format!("{} (seed {}): {}", o.scenario, o.seed, o.end));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let md = sim_host::sitl::link_faults::markdown(&table, &sweep, steps, speedup);
    write_text(&out.join("link-faults.md"), &md)?;
    let json =
        serde_json::json!({ "steps": steps, "speedup": speedup, "table": table, "sweep": sweep });
    write_text(
        &out.join("link-faults.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}

fn device_report(out: &Path) -> Result<()> {
    use sim_host::report::device_report::{
        build_and_run, host_step_us, latency_report, markdown, parse_output, size_report, summary,
    };
    let root = std::env::current_dir()?;
    if !root.join("firmware-core/cortex-m4/Cargo.toml").exists() {
        bail!("run device-report from the repository's root");
    }
    let (elf, output) = build_and_run(&root)?;
    let kv = parse_output(&output);
    let model = std::fs::read(root.join("models/tfddqn.tfdq")).context("models/tfddqn.tfdq")?;
    let size = size_report(&elf, &kv, model.len() as u64)?;
    let latency = latency_report(&kv, host_step_us(&model)?)?;
    let (size_md, latency_md) = markdown(&size, &latency);
    write_text(&out.join("size.md"), &size_md)?;
    write_text(
        &out.join("size.json"),
        &serde_json::to_string_pretty(&size)?,
    )?;
    write_text(&out.join("latency.md"), &latency_md)?;
    write_text(&out.join("device.md"), &summary(&size, &latency))?;
    write_text(
        &out.join("latency.json"),
        &serde_json::to_string_pretty(&latency)?,
    )?;
    println!("{size_md}\n{latency_md}");
    println!("wrote {}", out.display());
    Ok(())
}

fn train_run(
    world: &WorldArgs,
    args: &TrainArgs,
    out: &Path,
    resume: Option<&[String]>,
    init_from: Option<&Path>,
) -> Result<()> {
    let bar = progress(args.episodes);
    let report = |r: &sim_host::learn::train::EpisodeReport| {
        let p = &r.point;
        bar.set_message(format!(
            "eps {:.2} REW {:.0} TIME {:.0}% loss {:.3} {:.0} env steps/s {:.0} grad steps/s",
            p.epsilon, p.rew, p.time_pct, p.loss, r.env_steps_per_s, r.gradient_steps_per_s
        ));
        bar.inc(1);
    };
    let (checkpoint, _) = match resume {
        Some(explicit) => {
            if !explicit.is_empty() {
                bail!(
                    "--resume continues {} with the arguments and world it saved; drop {}",
                    out.display(),
                    explicit.join(", ")
                );
            }
            sim_host::learn::train::resume(out, args.episodes, report)?
        }
        None => {
            let settings = world.settings()?;
            let [s] = settings.as_slice() else {
                bail!("train runs one setting: give one value each to --obstacles, --wind and --fov-deg");
            };
            train(&s.settings, args, out, init_from, report)?
        }
    };
    bar.finish_and_clear();
    let settings = SimConfig::load(&out.join("config.toml"))?;
    let eval_episodes = args.eval_episodes;
    let args = &checkpoint.args;
    let all = sim_host::learn::train::read_curve(&out.join("curve.csv"))?;
    let (obstacles, wind) = (
        settings.raw().world.obstacle_count,
        settings.raw().wind.strength,
    );
    let name = args.algo.paper_name();
    sim_host::report::render::render_curve(
        &all,
        &format!(
            "{name}: n = {}, wind {}, seed {}",
            obstacles, wind, args.seed
        ),
        &out.join("curve.png"),
    )?;
    let cpu = checkpoint
        .cpu_seconds
        .map_or(String::new(), |s| format!(", {:.1} min of CPU", s / 60.0));
    println!(
        "trained {} episodes ({} env steps, {} gradient steps) in {:.1} min{cpu}",
        checkpoint.episodes_done,
        checkpoint.env_steps,
        checkpoint.gradient_steps,
        checkpoint.training_seconds / 60.0
    );
    let mut policy = LearnedPolicy::load(&out.join("model.safetensors"), &settings)?;
    let eval_seed = args.seed + 1000;
    let bar = progress(eval_episodes);
    let evaluation = evaluate(&settings, &mut policy, &[eval_seed], eval_episodes, |_| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();
    let eval_dir = out.join("eval");
    write_run(&eval_dir, &evaluation, false)?;
    let rows = [Row {
        obstacles,
        wind,
        model: name.to_string(),
        summary: evaluation.summary,
        computation: evaluation.computation,
    }];
    let table = markdown(
        &rows,
        &format!(
            "{} evaluation episodes, seed {eval_seed} (unseen in training).",
            eval_episodes
        ),
    );
    write_text(&eval_dir.join("table.md"), &table)?;
    write_text(
        &eval_dir.join("summary.json"),
        &serde_json::to_string_pretty(&serde_json::json!({
            "model": name,
            "obstacles": obstacles,
            "wind": wind,
            "seed": eval_seed,
            "episodes": eval_episodes,
            "summary": evaluation.summary,
            "computation": evaluation.computation,
            "training": checkpoint,
        }))?,
    )?;
    println!("{table}");
    Ok(())
}

/// Observations the f32 policy meets in `episodes` episodes of `seed`.
fn record_states(
    settings: &ValidSettings,
    policy: &mut sim_host::policy::LearnedPolicy,
    seed: u64,
    episodes: u64,
) -> Result<
    Vec<(
        firmware_core::observe::NetworkInput,
        firmware_core::safety::ActionMask,
    )>,
> {
    let mut states = Vec::new();
    for episode in 0..episodes {
        let mut env = sim_host::world::env::Env::new(settings, seed, episode)?;
        policy.begin_episode(seed, episode);
        while !env.is_done() {
            let situation = policy.observe(&env.percept());
            states.push((situation.input, situation.mask));
            env.step(policy.choose(&situation));
        }
    }
    Ok(states)
}

fn export(
    run: &Path,
    out: &Path,
    calibration: u64,
    agreement: u64,
    eval_episodes: u64,
) -> Result<()> {
    use sha2::Digest;
    let settings = SimConfig::load(&run.join("config.toml"))?;
    let weights = run.join("model.safetensors");
    let checkpoint: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.join("checkpoint.json"))
            .with_context(|| format!("{} is not a training run", run.display()))?,
    )?;
    let folded = sim_host::learn::export::FoldedNet::load(&weights)?;
    let mut f32_policy = LearnedPolicy::load(&weights, &settings)?;
    if f32_policy.ablation != sim_host::policy::ablation::Ablation::None {
        bail!(
            "{} was trained with --ablate {}: the device computes the full observation, so it cannot be exported",
            run.display(),
            f32_policy.ablation.label()
        );
    }
    println!("recording {calibration} calibration episodes");
    let calibration_states = record_states(&settings, &mut f32_policy, 5000, calibration)?;
    let (bytes, (rounding_before, rounding_after)) =
        sim_host::learn::export::quantize(&folded, &calibration_states)?;
    println!("adaptive rounding of fc1 and fc2: agreement on the calibration states {rounding_before:.2}% → {rounding_after:.2}%");
    let aligned = sim_host::policy::model_bytes::ModelBytes::new(&bytes);
    let model = firmware_core::model::Model::parse(aligned.as_bytes())
        .map_err(|e| anyhow::anyhow!("exported model does not parse: {e}"))?;
    let qnet = firmware_core::qnet::QNet::new(model);
    let mut arena = firmware_core::qnet::Arena::new();

    println!("comparing int8 and f32 on {agreement} episodes of recorded states");
    let states = record_states(&settings, &mut f32_policy, 6000, agreement)?;
    let device = candle_core::Device::Cpu;
    let (mut same, mut folded_same) = (0usize, 0usize);
    for (obs, mask) in &states {
        let q32 = f32_policy.net().q_values(obs, &device)?;
        let q8 = qnet.forward(obs, &mut arena);
        let qf = folded.q_values(obs);
        let pick = |q: &dyn Fn(usize) -> f32| mask.best_by(|a| q(a.index()));
        let reference = pick(&|i| q32[i]);
        same += usize::from(pick(&|i| q8[i]) == reference);
        folded_same += usize::from(pick(&|i| qf[i]) == reference);
    }
    let agreement_pct = 100.0 * same as f64 / states.len().max(1) as f64;
    let folded_pct = 100.0 * folded_same as f64 / states.len().max(1) as f64;
    println!("argmax agreement int8/f32: {agreement_pct:.2}% of {} states (folded f32: {folded_pct:.2}%)", states.len());

    let mut int8_policy =
        QuantizedPolicy::new("TF-DDQN int8", bytes.clone(), settings.core(), None)
            .map_err(|e| anyhow::anyhow!("exported model fails its self-test: {e}"))?;
    let bar = progress(2 * eval_episodes);
    let f32_eval = evaluate(&settings, &mut f32_policy, &[7000], eval_episodes, |_| {
        bar.inc(1)
    })?;
    let int8_eval = evaluate(&settings, &mut int8_policy, &[7000], eval_episodes, |_| {
        bar.inc(1)
    })?;
    bar.finish_and_clear();

    let git = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".into(), |o| {
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        });
    let sha256 = format!("{:x}", sha2::Sha256::digest(&bytes));
    let metadata = serde_json::json!({
        "file": out.file_name().map(|f| f.to_string_lossy().to_string()),
        "format_version": firmware_core::model::FORMAT_VERSION,
        "bytes": bytes.len(),
        "sha256": sha256,
        "git_revision": git,
        "run": run.display().to_string(),
        "training": checkpoint,
        "config": settings.raw(),
        "network": {
            "parameters": sim_host::policy::qnet::parameter_count(),
            "macs_per_forward": sim_host::policy::qnet::macs_per_forward(),
            "weight_bytes": qnet.model().weight_bytes(),
            "arena_bytes": firmware_core::qnet::ARENA_BYTES,
            "controller_bytes": std::mem::size_of::<firmware_core::controller::Controller<'static>>(),
        },
        "agreement": {
            "adaptive_rounding_calibration_pct": [rounding_before, rounding_after],
            "states": states.len(),
            "int8_vs_f32_argmax_pct": agreement_pct,
            "folded_f32_vs_f32_argmax_pct": folded_pct,
        },
        "evaluation": {
            "seed": 7000,
            "episodes": eval_episodes,
            "f32": f32_eval.summary,
            "int8": int8_eval.summary,
            "delta_time_pct": int8_eval.summary.time_pct.mean - f32_eval.summary.time_pct.mean,
            "delta_dis": int8_eval.summary.dis.mean - f32_eval.summary.dis.mean,
        },
    });
    let (f, q) = (&f32_eval.summary, &int8_eval.summary);
    let summary = format!(
        "`sim-host export --run {run} --out {out}` ({calibration} calibration episodes), \
         metadata in [{json}]({json}).\n\n\
         | what | value | goal |\n|---|---|---|\n\
         | file | {bytes} bytes, format {format}, sha256 `{sha_head}…{sha_tail}` | |\n\
         | parameters / MACs per forward | {params} / {macs} | |\n\
         | int8 weight bytes / activation arena | {weights} / {arena} | |\n\
         | int8 vs f32 argmax agreement | {agreement_pct:.2}% of {states} recorded states (seed 6000) | ≥ 99.5%: {met} |\n\
         | adaptive rounding of fc1 and fc2 (on the calibration states) | {rounding_before:.2}% → {rounding_after:.2}% | |\n\
         | TIME %, f32 → int8 ({eval_episodes} episodes, seed 7000) | {ft:.1} ± {ftc:.1} → {qt:.1} ± {qtc:.1} | int8 within f32's CI: {time_met} |\n\
         | DIS m, f32 → int8 | {fd:.1} ± {fdc:.1} → {qd:.1} ± {qdc:.1} | |\n",
        run = run.display(),
        out = out.display(),
        json = out.with_extension("json").display(),
        bytes = bytes.len(),
        format = firmware_core::model::FORMAT_VERSION,
        sha_head = &sha256[..8],
        sha_tail = &sha256[sha256.len() - 7..],
        params = sim_host::policy::qnet::parameter_count(),
        macs = sim_host::policy::qnet::macs_per_forward(),
        weights = qnet.model().weight_bytes(),
        arena = firmware_core::qnet::ARENA_BYTES,
        states = states.len(),
        met = if agreement_pct >= 99.5 { "met" } else { "not met" },
        ft = f.time_pct.mean,
        ftc = f.time_pct.ci95,
        qt = q.time_pct.mean,
        qtc = q.time_pct.ci95,
        time_met = if (q.time_pct.mean - f.time_pct.mean).abs() <= f.time_pct.ci95 { "met" } else { "not met" },
        fd = f.dis.mean,
        fdc = f.dis.ci95,
        qd = q.dis.mean,
        qdc = q.dis.ci95,
    );
    write_atomic(out, |w| Ok(w.write_all(&bytes)?))?;
    write_text(
        &out.with_extension("json"),
        &serde_json::to_string_pretty(&metadata)?,
    )?;
    write_text(&out.with_extension("md"), &summary)?;
    println!(
        "f32: TIME {:.1}% DIS {:.1}; int8: TIME {:.1}% DIS {:.1}",
        f32_eval.summary.time_pct.mean,
        f32_eval.summary.dis.mean,
        int8_eval.summary.time_pct.mean,
        int8_eval.summary.dis.mean
    );
    println!(
        "wrote {} ({} bytes, sha256 {sha256})",
        out.display(),
        bytes.len()
    );
    Ok(())
}

/// Threads of candle's CPU kernels when `RAYON_NUM_THREADS` is not set: on
/// this network's small tensors one thread is faster than two (a TF-DDQN
/// forward and backward at batch 64: 11.2 ms against 15.3 ms), and it leaves
/// the other core for a second run.
const DEFAULT_KERNEL_THREADS: &str = "1";

/// Errors print as one line, `error: what: why: …`, and exit with 1.
fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The flags of subcommand `name` given on the command line, but `except`,
/// as `--long`.
fn flags_given(matches: &clap::ArgMatches, name: &str, except: &[&str]) -> Vec<String> {
    let command = Cli::command();
    let (Some(sub), Some(given)) = (
        command.find_subcommand(name),
        matches.subcommand_matches(name),
    ) else {
        return Vec::new();
    };
    sub.get_arguments()
        .filter(|arg| !except.contains(&arg.get_id().as_str()))
        .filter(|arg| {
            given.value_source(arg.get_id().as_str())
                == Some(clap::parser::ValueSource::CommandLine)
        })
        .filter_map(|arg| arg.get_long().map(|long| format!("--{long}")))
        .collect()
}

fn run() -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Before any thread exists, so no other thread reads the environment.
        std::env::set_var("RAYON_NUM_THREADS", DEFAULT_KERNEL_THREADS);
    }
    let matches = Cli::command().get_matches();
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    match cli.command {
        Command::Eval {
            world,
            policy,
            episodes,
            seed,
            out,
            no_trajectories,
        } => eval(&world, &policy, episodes, &seed, &out, !no_trajectories),
        Command::Render {
            world,
            policy,
            seed,
            episode,
            out,
        } => render_one(&world, &policy, seed, episode, &out),
        Command::Train {
            world,
            args,
            out,
            resume,
            init_from,
        } => {
            let explicit = flags_given(
                &matches,
                "train",
                &["out", "resume", "episodes", "eval_episodes"],
            );
            let resume = resume.then_some(explicit.as_slice());
            train_run(&world, &args, &out, resume, init_from.as_deref())
        }
        Command::Export {
            run,
            out,
            calibration_episodes,
            agreement_episodes,
            eval_episodes,
        } => export(
            &run,
            &out,
            calibration_episodes,
            agreement_episodes,
            eval_episodes,
        ),
        Command::Fly {
            world,
            link,
            model,
            seed,
            episode,
            out,
        } => fly_one(&world, &link, &model, seed, episode, &out),
        Command::DeviceReport { out } => device_report(&out),
        Command::LinkFaults {
            steps,
            seeds,
            speedup,
            model,
            out,
        } => link_faults(steps, seeds, speedup, &model, &out),
        Command::Readme => {
            let tables = sim_host::report::readme_tables::write_all(Path::new("."))?;
            println!(
                "{}: {tables} tables from the evaluations",
                sim_host::report::readme_tables::TABLE_DIR
            );
            let n = sim_host::report::readme::sync(Path::new("README.md"), Path::new("."))?;
            println!("README.md: {n} sections from reports/");
            Ok(())
        }
        Command::FilterCheck {
            config,
            obstacles,
            wind,
            episodes,
            seed,
            threads,
            out,
        } => filter_check(
            config.as_deref(),
            &obstacles,
            &wind,
            episodes,
            seed,
            threads,
            &out,
        ),
        Command::Paper {
            config,
            episodes,
            seed,
            out,
        } => {
            let base = config_or_default(config.as_deref())?;
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            let md = sim_host::report::paper::run(
                &std::env::current_dir()?,
                &base,
                episodes,
                seed,
                &out,
            )?;
            println!("{md}");
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Sweep { action } => sweep(action),
        Command::Config => {
            print!("{}", toml::to_string(&SimConfig::default())?);
            Ok(())
        }
    }
}
