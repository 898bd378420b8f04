//! The command line: its arguments, and the helpers every subcommand shares.

pub(crate) mod dynamics;
pub(crate) mod eval;
pub(crate) mod export;
pub(crate) mod fly;
pub(crate) mod pil;
pub(crate) mod probe;
pub(crate) mod reports;
pub(crate) mod sweep;
pub(crate) mod train;

use anyhow::{bail, Context, Result};
use clap::{CommandFactory, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sim_host::learn::train::TrainArgs;
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::{Path, PathBuf};

use self::fly::FlyArgs;

/// The command line.
#[derive(Parser)]
#[command(
    version,
    about = "Urban target-tracking simulator and the TF-DDQN evaluation scheme"
)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

/// The `--config` of every command that builds a world: one flag, one
/// meaning (the base world; a command's list flags and grids vary it).
#[derive(clap::Args)]
pub(crate) struct ConfigArg {
    /// TOML configuration (defaults: the paper's Table 1; see `sim-host config`).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
}

impl ConfigArg {
    /// The file, if one was given.
    pub(crate) fn path(&self) -> Option<&Path> {
        self.config.as_deref()
    }
}

/// Options shared by the commands that fly episodes.
#[derive(clap::Args)]
pub(crate) struct WorldArgs {
    #[command(flatten)]
    pub(crate) base: ConfigArg,
    /// Override `world.obstacle_count`.
    ///
    /// eval: a list runs each.
    #[arg(long, value_delimiter = ',')]
    pub(crate) obstacles: Vec<u8>,
    /// Override `wind.strength`.
    ///
    /// eval: a list runs each.
    #[arg(long, value_delimiter = ',')]
    pub(crate) wind: Vec<f32>,
    /// Override `vehicle.fov_half_angle_deg`.
    ///
    /// eval: a list runs each, as the paper's vision-baseline variants by
    /// FOV.
    #[arg(long, value_delimiter = ',', hide_short_help = true)]
    pub(crate) fov_deg: Vec<f32>,
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Evaluate policies with the paper's full metric set.
    Eval {
        #[command(flatten)]
        world: WorldArgs,
        /// Policies: random, vision, pursuit, belief, a trained model's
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
        /// Policy: random, vision, pursuit, belief, a trained model's `.safetensors`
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
        /// Sign the file with this Ed25519 secret key (`sim-host keygen`).
        #[arg(long)]
        sign: Option<PathBuf>,
    },
    /// Make an Ed25519 key pair for signing models: the secret key in OUT
    /// (readable by its owner only), the public key in OUT.pub.
    ///
    /// A controller built with the public key (`TFDQ_MODEL_KEY=OUT.pub` for
    /// the Cortex-M4 images, `fly --model-key OUT.pub` on the host) loads
    /// only models signed with the secret key.
    Keygen {
        /// The secret key file to create (never over an existing file).
        #[arg(long)]
        out: PathBuf,
    },
    /// Sign a `.tfdq` with an Ed25519 secret key (a signature it carries is
    /// replaced).
    SignModel {
        /// The model to sign.
        #[arg(long)]
        model: PathBuf,
        /// The secret key (`sim-host keygen`).
        #[arg(long)]
        key: PathBuf,
        /// Where to write the signed model (never the input).
        #[arg(long)]
        out: PathBuf,
    },
    /// Rewrite a format 2 to 5 `.tfdq` in the current format: the same
    /// network, bit for bit (its self-tests must give the digests they gave;
    /// a re-export would record new calibration states and round
    /// differently). Its `.json` metadata, if beside it, is carried over
    /// with the new size and hash.
    UpgradeModel {
        /// The format 2 to 5 file.
        #[arg(long)]
        model: PathBuf,
        /// Where to write the upgraded file (never the input).
        #[arg(long)]
        out: PathBuf,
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
        /// Load only a model signed with this Ed25519 public key (32 raw
        /// bytes, `sim-host keygen`'s NAME.pub); with --pil the image is
        /// built with it.
        #[arg(long)]
        model_key: Option<PathBuf>,
        /// Seed of the world (obstacles, target path, wind).
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Episode index.
        #[arg(long, default_value_t = 0, hide_short_help = true)]
        episode: u64,
        /// Output directory: flight.png, flight.csv, flight.json, flight.tlog.
        ///
        /// The committed report is `--out reports/flight`.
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
        #[arg(long, default_value = "runs/link-faults")]
        out: PathBuf,
    },
    /// Fly a real autopilot (PX4 SITL) through a seeded walk of decisions,
    /// position-only then with velocity feed-forward, and compare the
    /// vehicle model with it (or compare a recording made before).
    Identify {
        /// The autopilot's onboard link, e.g. `udpin:0.0.0.0:14540`.
        #[arg(long, conflicts_with = "recording")]
        connect: Option<String>,
        /// Recordings written by earlier `identify --connect` runs.
        #[arg(long, value_delimiter = ',')]
        recording: Vec<PathBuf>,
        /// What is flown, in words, for the report.
        #[arg(long, default_value = "PX4 SITL (SIH)")]
        autopilot: String,
        /// Decisions to fly.
        #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(8..=3600))]
        steps: u32,
        /// Seed of the action walk.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory: recording.json, identify.md, identify.png (the
        /// committed report is `--out reports/dynamics`).
        #[arg(long, default_value = "runs/identify")]
        out: PathBuf,
    },
    /// Measure what the vehicle's dynamics and the setpoint shaping do to
    /// tracking: the simulator with each vehicle model and shaping, and the
    /// SITL vehicle with each flavour's position controller over MAVLink.
    DynamicsReport {
        /// The int8 model.
        #[arg(long, default_value = "models/tfddqn.tfdq")]
        model: PathBuf,
        /// The f32 network the int8 model was exported from (the re-training
        /// table's specialist).
        #[arg(
            long,
            default_value = "reports/training/randomized_dr/best.safetensors"
        )]
        specialist: PathBuf,
        /// The same recipe re-trained on PX4's dynamics (f32).
        #[arg(
            long,
            default_value = "reports/training/randomized_px4/best.safetensors"
        )]
        retrained: PathBuf,
        /// Simulator episodes per cell.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10000))]
        episodes: u64,
        /// Output directory: dynamics.md (the committed report is
        /// `--out reports/dynamics`).
        #[arg(long, default_value = "runs/dynamics")]
        out: PathBuf,
    },
    /// Paste every committed report README.md and the pages in docs/ name
    /// (each `<!-- report: PATH -->` section) into them; `cargo test`
    /// checks that they match. The commands that write reports write into
    /// `runs/<command>` by default; a committed report is regenerated with
    /// the `--out reports/...` its section's heading shows. Run from the
    /// repository's root.
    Readme,
    /// Build the Cortex-M4 decision-loop image, run it under QEMU with
    /// `-icount shift=0`, and write the flash/RAM and latency reports
    /// (markdown and JSON). Run from the repository's root.
    DeviceReport {
        /// Output directory: size.md, size.json, latency.md, latency.json,
        /// device.md (the committed report is `--out reports`).
        #[arg(long, default_value = "runs/device")]
        out: PathBuf,
    },
    /// Write training-speed.md: the `train_step` bench's figures against
    /// the candle reference and, with `--run`, a training run's wall time.
    TrainingSpeed {
        /// criterion's output directory.
        #[arg(long, default_value = "target/criterion")]
        criterion: PathBuf,
        /// A training run's directory (its checkpoint.json).
        #[arg(long)]
        run: Option<PathBuf>,
        /// The same command's run on another trainer: its TIME beside the
        /// run's, and training-curves.png with both curves.
        #[arg(long, requires = "run")]
        baseline_run: Option<PathBuf>,
        /// Output directory (the committed report is `--out reports`).
        #[arg(long, default_value = "runs/training-speed")]
        out: PathBuf,
    },
    /// Reproduce the paper's evaluation at this machine's scale: its tables
    /// (n = 3, 5, 7 at wind 2; curriculum), metrics against wind, 2-D and
    /// 3-D trajectories in settings I and II, the exploration probability.
    /// Uses the trained models in reports/training/; run from the
    /// repository's root.
    Paper {
        #[command(flatten)]
        config: ConfigArg,
        /// Unseen episodes per table cell and per point of the wind sweep.
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Seed of the evaluation worlds.
        #[arg(long, default_value_t = 1001)]
        seed: u64,
        /// Output directory: paper.md and the PNGs.
        #[arg(long, default_value = "runs/paper")]
        out: PathBuf,
    },
    /// The safety filter at scale: the random policy in crowded, windy
    /// worlds, counting collision steps and steps with no action allowed.
    FilterCheck {
        #[command(flatten)]
        config: ConfigArg,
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
        #[arg(long, default_value = "runs/filter-check")]
        out: PathBuf,
    },
    /// The clairvoyant bound over the probe grid: the most TIME any policy
    /// could earn in each cell, knowing the target's path and the drift;
    /// writes bound.md and bound.json.
    Bound {
        #[command(flatten)]
        config: ConfigArg,
        /// Episodes per cell (1 to 100000; about 1.4 s each per thread).
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Seed of the worlds (the probe's, so the bound is over its worlds).
        #[arg(long, default_value_t = 90_001)]
        seed: u64,
        /// Threads (default: every core).
        #[arg(long)]
        threads: Option<usize>,
        /// Output directory.
        #[arg(long, default_value = "runs/bound")]
        out: PathBuf,
    },
    /// Policies over the probe grid: the trained world and one change at a
    /// time (obstacles, wind, camera, target speed, roads), then a real
    /// target and camera (speed by road, report noise, false reports);
    /// writes probe.md (the README's table), probe.json, probe.png.
    ///
    /// The cells change `--config`'s world, without its `[randomize]`
    /// ranges. One policy a thread, the machine's cores at a time (the
    /// results do not depend on it).
    Probe {
        #[command(flatten)]
        config: ConfigArg,
        /// Policies as `label=spec` (spec: random, vision, pursuit, belief, a
        /// `.safetensors` or a `.tfdq` file); the first is judged against
        /// the goals, a `pursuit` one is the reference.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "shipped=models/tfddqn.tfdq,specialist=models/specialist-n3.tfdq,pursuit,belief"
        )]
        policy: Vec<String>,
        /// Episodes per cell and policy (1 to 1000000).
        #[arg(long, default_value_t = 400)]
        episodes: u64,
        /// Seed of the worlds (used by no other evaluation or training).
        #[arg(long, default_value_t = 90_001)]
        seed: u64,
        /// Output directory.
        #[arg(long, default_value = "runs/probe")]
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
pub(crate) enum SweepAction {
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
        #[command(flatten)]
        config: ConfigArg,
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
        /// Another sweep's manifest whose finished cells join the same
        /// groups (e.g. further seeds of the same cells); repeatable.
        #[arg(long)]
        also: Vec<PathBuf>,
        /// Where report.md, report.json and comparison.md go (default:
        /// beside the manifest).
        #[arg(long)]
        out: Option<PathBuf>,
        /// An earlier `report.json` of the same sweep: also write
        /// comparison.md, TIME and CPU hours before and now.
        #[arg(long)]
        baseline: Option<PathBuf>,
        /// What the baseline was, in the comparison's first line.
        #[arg(long, default_value = "the baseline")]
        baseline_label: String,
    },
    /// Write the sweep as Slurm job arrays into slurm/ beside the manifest
    /// (one per level of dependency, each afterok the one before) and print
    /// how to submit them; `--submit` submits them with sbatch.
    Submit {
        /// The manifest.
        #[arg(long, default_value = "sweeps/paper/manifest.json")]
        manifest: PathBuf,
        /// Partition (default: the cluster's).
        #[arg(long)]
        partition: Option<String>,
        /// Time limit of one cell, in Slurm's format.
        #[arg(long, default_value = "04:00:00")]
        time: String,
        /// Cores of one cell; training takes as many threads.
        #[arg(long, default_value_t = 2)]
        cpus_per_task: u32,
        /// Print the scripts and the commands; write and submit nothing.
        #[arg(long, conflicts_with = "submit")]
        dry_run: bool,
        /// Submit the arrays with sbatch.
        #[arg(long)]
        submit: bool,
    },
}

/// One setting of the sweep: the settings and the values that made them.
pub(crate) struct Setting {
    pub(crate) settings: ValidSettings,
    pub(crate) obstacles: u8,
    pub(crate) wind: f32,
    pub(crate) fov_deg: f32,
}

/// The configuration in `path`, or the defaults (the paper's Table 1).
pub(crate) fn config_or_default(path: Option<&Path>) -> Result<SimConfig> {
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
        let base = config_or_default(self.base.path())?;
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

pub(crate) fn progress(total: u64) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} episodes (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// A file named by `--out` may get its own directory created, and nothing
/// above it: a mistyped path must not grow a tree of directories.
pub(crate) fn check_out_file(path: &Path) -> Result<()> {
    let non_empty = |p: &Path| !p.as_os_str().is_empty();
    let Some(dir) = path.parent().filter(|d| non_empty(d)) else {
        return Ok(());
    };
    match dir.parent().filter(|d| non_empty(d)) {
        Some(above) if !dir.exists() && !above.is_dir() => bail!(
            "--out {}: {} does not exist (only the file's own directory is created)",
            path.display(),
            above.display()
        ),
        _ => Ok(()),
    }
}

/// The flags of subcommand `name` given on the command line, but `except`,
/// as `--long`.
pub(crate) fn flags_given(matches: &clap::ArgMatches, name: &str, except: &[&str]) -> Vec<String> {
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
