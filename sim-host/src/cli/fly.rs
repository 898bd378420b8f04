//! `fly` and `link-faults`: the SITL flight through mavlink-bridge.

use super::*;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use mavlink_bridge::behaviour::companion::CompanionConfig;
use mavlink_bridge::behaviour::schedule::FlightConfig;
use mavlink_bridge::link::signing::SigningKey;
use mavlink_bridge::link::Link;
use mavlink_bridge::protocol::autopilot::Target;
use mavlink_bridge::protocol::autopilot::{EndAction, Flavour};
use mavlink_bridge::protocol::setpoint::Shaping;
use mavlink_bridge::protocol::target::TargetSource;
use sim_host::eval::trajectory::Trajectory;
use sim_host::output::{write_atomic, write_text};
use sim_host::report::render::render_episode;
use sim_host::sitl::fly::{fly, BridgeOptions, FlightReport, Vehicle};
use sim_host::sitl::vehicle::SitlOptions;
use sim_host::world::dynamics::VehicleModel;
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::{Path, PathBuf};

/// The autopilot flavour of the built-in SITL vehicle.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum FlavourArg {
    /// PX4: OFFBOARD, setpoints before the mode, offboard-loss failsafe.
    Px4,
    /// ArduPilot copter: EKF wait, GUIDED, NAV_TAKEOFF, no early targets.
    Ardupilot,
}

/// Which messages carry the target's position.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum TargetFrameArg {
    /// GLOBAL_POSITION_INT or FOLLOW_TARGET, placed by the vehicle's origin.
    Global,
    /// LOCAL_POSITION_NED in the vehicle's own frame (simulators).
    LocalNed,
}

/// What the vehicle is handed over to when the flight completes.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum OnEndArg {
    /// PX4 AUTO.LOITER; ArduPilot GUIDED at the last reported position.
    Hold,
    /// AUTO.LAND / LAND.
    Land,
    /// AUTO.RTL / RTL.
    Rtl,
}

/// Who flies the setpoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum DynamicsArg {
    /// The flavour's position controller (`px4` or `ardupilot`), unless the
    /// configuration's `[dynamics] model` names one.
    Flavour,
    /// The paper's ideal vehicle: exactly one step per decision.
    Ideal,
    /// PX4's position controller (identified against PX4 SITL).
    Px4,
    /// ArduCopter GUIDED's position controller (its documented defaults).
    Ardupilot,
}

/// How each decision is streamed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ShapingArg {
    /// The step's end as a position target.
    PositionOnly,
    /// A reference moving along the step, with its velocity.
    FeedForward,
}

/// How `fly` connects and supervises.
#[derive(clap::Args)]
pub(crate) struct FlyArgs {
    /// Fly a real autopilot instead of the SITL vehicle, e.g.
    /// `udpin:0.0.0.0:14540` (PX4 SITL), `tcpout:127.0.0.1:5760`
    /// (ArduPilot SITL), `serial:/dev/ttyACM0:921600`.
    #[arg(long)]
    pub(crate) connect: Option<String>,
    /// The built-in SITL vehicle's autopilot.
    #[arg(long, value_enum, default_value = "px4")]
    pub(crate) flavour: FlavourArg,
    /// Who flies the setpoints, in the SITL vehicle and in the simulator it
    /// is compared with.
    #[arg(long, value_enum, default_value = "flavour")]
    pub(crate) dynamics: DynamicsArg,
    /// How each decision is streamed (default: the configuration's
    /// `[dynamics] shaping`).
    #[arg(long, value_enum, hide_short_help = true)]
    pub(crate) shaping: Option<ShapingArg>,
    /// With `--connect`: fly with no map of the area.
    ///
    /// No obstacles are known to the controller or the score. Without it,
    /// `--connect` needs a `--config` whose `[[obstacles]]` are the area's,
    /// in the autopilot's local frame.
    #[arg(long, requires = "connect", hide_short_help = true)]
    pub(crate) no_map: bool,
    /// SITL vehicle time per wall time.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) speedup: f64,
    /// The vehicle flown, SYSID[:COMPID] (component default 1, the autopilot).
    #[arg(long, default_value = "1", hide_short_help = true)]
    pub(crate) vehicle: String,
    /// The target's system id.
    #[arg(long, default_value_t = 2, hide_short_help = true)]
    pub(crate) target_sysid: u8,
    /// Which of the target's messages are its position.
    #[arg(long, value_enum, default_value = "global", hide_short_help = true)]
    pub(crate) target_frame: TargetFrameArg,
    /// MAVLink 2 signing key (32 raw bytes or 64 hex digits): sign
    /// everything, accept only frames signed with it.
    #[arg(long)]
    pub(crate) signing_key: Option<PathBuf>,
    /// Telemetry log of every frame sent and received (default:
    /// OUT/flight.tlog).
    #[arg(long)]
    pub(crate) tlog: Option<PathBuf>,
    /// Write no telemetry log.
    #[arg(long, conflicts_with = "tlog", hide_short_help = true)]
    pub(crate) no_tlog: bool,
    /// Hand-over when every step is flown.
    #[arg(long, value_enum, default_value = "hold")]
    pub(crate) on_end: OnEndArg,
    /// No target report for this long → Hold, seconds of vehicle time.
    #[arg(long, default_value_t = 10.0, hide_short_help = true)]
    pub(crate) target_timeout_s: f64,
    /// Nothing heard from the vehicle for this long → stop, seconds.
    #[arg(long, default_value_t = 3.0, hide_short_help = true)]
    pub(crate) heartbeat_loss_s: f64,
    /// Longest wait for the vehicle's position, origin and arming, seconds.
    #[arg(long, default_value_t = 180.0, hide_short_help = true)]
    pub(crate) position_wait_s: f64,
    /// Processor in the loop: the Cortex-M4 companion image under QEMU
    /// flies the SITL vehicle.
    ///
    /// The image flies over its USART, in real time (1×), next to a host
    /// bridge flight of the same seed; writes pil.json and pil.md too. With
    /// --signing-key the image is built with the key and the whole flight
    /// is signed.
    #[arg(long, conflicts_with_all = ["connect", "speedup"])]
    pub(crate) pil: bool,
}

/// `name` in `range`, or an error naming the flag.
pub(crate) fn checked_seconds(
    name: &str,
    value: f64,
    range: std::ops::RangeInclusive<f64>,
) -> Result<f64> {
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
pub(crate) fn parse_vehicle(text: &str) -> Result<(u8, u8)> {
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

pub(crate) fn bridge_options(link: &FlyArgs) -> Result<BridgeOptions> {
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
        config: CompanionConfig {
            vehicle: Target {
                system: vehicle_system,
                component: vehicle_component,
            },
            target_system: link.target_sysid,
            target_source: match link.target_frame {
                TargetFrameArg::Global => TargetSource::Global,
                TargetFrameArg::LocalNed => TargetSource::LocalNed,
            },
            heartbeat_loss_ms: (heartbeat_loss * 1000.0) as u64,
            position_wait_ms: (position_wait * 1000.0) as u64,
            flight: FlightConfig {
                on_end: match link.on_end {
                    OnEndArg::Hold => EndAction::Hold,
                    OnEndArg::Land => EndAction::Land,
                    OnEndArg::Rtl => EndAction::Rtl,
                },
                target_lost_ms: (target_lost * 1000.0) as u64,
                ..FlightConfig::default()
            },
            ..CompanionConfig::default()
        },
        signing_key,
        tlog: None,
        progress: true,
    })
}

/// The flight's table and summary, as the README shows them.
pub(crate) fn flight_markdown(
    report: &sim_host::sitl::fly::FlightReport,
    seed: u64,
    episode: u64,
    s: &Setting,
    speedup: f64,
    connect: Option<&str>,
) -> String {
    let log = &report.log;
    let raw = s.settings.raw();
    let shaping = match raw.dynamics.shaping {
        Shaping::PositionOnly => "position-only",
        Shaping::FeedForward => "feed-forward",
    };
    let vehicle = match (connect, raw.dynamics.model) {
        (Some(a), _) => format!("the autopilot on `{a}`, {shaping} setpoints"),
        (None, VehicleModel::Ideal) => {
            format!("the SITL vehicle at {speedup}× over loopback UDP, the paper's ideal vehicle")
        }
        (None, model) => format!(
            "the SITL vehicle at {speedup}× over loopback UDP, flying {}'s position controller, \
             {shaping} setpoints",
            match model {
                VehicleModel::Ardupilot => "ArduPilot",
                _ => "PX4",
            }
        ),
    };
    let world = match connect {
        Some(_) => format!(
            "The configuration's map ({} obstacles)",
            raw.obstacles.len()
        ),
        None => format!(
            "Seed {seed}, episode {episode}, n = {}, wind {}",
            s.obstacles, s.wind
        ),
    };
    let mut md = format!(
        "{world}, {} steps, the shipped int8 model in the bridge, {vehicle}.\n\n\
         | run | TIME % | DIS m | REW | collisions | RMSE m | tracking success % |\n\
         |---|---|---|---|---|---|---|\n",
        raw.episode.max_steps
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
        l.routing.refused(),
    ));
    md
}

/// A directory inside `out` where a flight's files are written before
/// they are moved into place together.
pub(crate) struct Staging {
    pub(crate) dir: PathBuf,
    pub(crate) out: PathBuf,
    /// `out` did not exist before: an abandoned flight removes it.
    created_out: bool,
}

impl Staging {
    /// Creates `out` and the staging directory, proving `out` writable.
    pub(crate) fn new(out: &Path) -> Result<Self> {
        let created_out = !out.exists();
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let dir = out.join(format!(".flight-{}.partial", std::process::id()));
        let staging = Self {
            dir,
            out: out.to_path_buf(),
            created_out,
        };
        if let Err(e) = std::fs::create_dir_all(&staging.dir) {
            staging.abandon(None);
            return Err(
                anyhow::Error::from(e).context(format!("{} is not writable", out.display()))
            );
        }
        Ok(staging)
    }

    pub(crate) fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Moves every staged file into `out`.
    pub(crate) fn commit(self) -> Result<()> {
        for entry in std::fs::read_dir(&self.dir)? {
            let entry = entry?;
            let to = self.out.join(entry.file_name());
            std::fs::rename(entry.path(), &to)
                .with_context(|| format!("cannot move {} into place", to.display()))?;
        }
        std::fs::remove_dir(&self.dir)?;
        Ok(())
    }

    /// Writes the flight's trajectory (`flight.csv`) and its drawing
    /// (`flight.png`, titled `title`) beside the staged files, then moves
    /// them all into `out`; when the drawing fails, nothing is moved.
    pub(crate) fn finish_flight(
        self,
        trajectory: &Trajectory,
        settings: &ValidSettings,
        title: String,
    ) -> Result<()> {
        write_atomic(&self.path("flight.csv"), |w| Ok(trajectory.write_csv(w)?))?;
        if let Err(e) = render_episode(trajectory, settings, title, &self.path("flight.png")) {
            self.abandon(None);
            return Err(e);
        }
        let out = self.out.clone();
        self.commit()?;
        println!("wrote {}", out.display());
        Ok(())
    }

    /// Keeps only `keep` (the telemetry log of a failed flight) and drops the rest.
    pub(crate) fn abandon(self, keep: Option<&str>) -> Option<PathBuf> {
        let kept = keep.and_then(|name| {
            let (from, to) = (self.dir.join(name), self.out.join(name));
            std::fs::rename(&from, &to).ok().map(|()| to)
        });
        let _ = std::fs::remove_dir_all(&self.dir);
        if kept.is_none() && self.created_out {
            // Only if empty: nothing but what this flight made goes.
            let _ = std::fs::remove_dir(&self.out);
        }
        kept
    }
}

/// The model file `model`, read with its size bound, at a 4-byte boundary
/// for the life of the process, and checked as the controller will check
/// it: signed with `model_key` (if given), its self-tests passed.
pub(crate) fn checked_model(
    model: &Path,
    model_key: Option<&Path>,
    s: &Setting,
) -> Result<&'static [u8]> {
    use sim_host::policy::{model_bytes, model_keys};
    let key = model_key.map(model_keys::read_public_key).transpose()?;
    let bytes = model_bytes::read_model(model, "--model")?;
    let bytes = model_bytes::ModelBytes::new(&bytes).leak();
    if let Some(key) = &key {
        model_keys::verify(bytes, key, model)?;
    }
    firmware_core::controller::Controller::new(bytes, s.settings.core(), Default::default())
        .map_err(|e| anyhow::anyhow!("{}: invalid model: {e}", model.display()))?;
    Ok(bytes)
}

pub(crate) fn fly_one(
    world: &WorldArgs,
    link: &FlyArgs,
    model: &Path,
    model_key: Option<&Path>,
    seed: u64,
    episode: u64,
    out: &Path,
) -> Result<()> {
    let settings = world.settings()?;
    let [s] = settings.as_slice() else {
        bail!("fly flies one setting: give one value each to --obstacles, --wind and --fov-deg");
    };
    if !s.settings.raw().randomize.is_none() {
        bail!(
            "fly flies one world: drop the [randomize] section (it is for training and \
             evaluation) and set the values to fly"
        );
    }
    let flown = flown_setting(s, link)?;
    let s = &flown;
    if link.pil {
        return super::pil::fly_pil(s, link, model, model_key, seed, episode, out);
    }
    let speedup = link.speedup;
    if !(speedup.is_finite() && (0.1..=1000.0).contains(&speedup)) {
        bail!("--speedup {speedup}: expected a number in 0.1..=1000");
    }
    let mut bridge = bridge_options(link)?;
    // The model is loaded and checked before anything connects or flies.
    let bytes = checked_model(model, model_key, s)?;
    let staging = Staging::new(out)?;
    let tlog_name = "flight.tlog";
    bridge.tlog = match (&link.tlog, link.no_tlog) {
        (_, true) => None,
        (Some(path), false) => Some(path.clone()),
        (None, false) => Some(staging.path(tlog_name)),
    };
    let vehicle = match &link.connect {
        Some(address) => Link::open(address)
            .map(Vehicle::Autopilot)
            .map_err(anyhow::Error::from),
        None => Vehicle::sitl_over_udp(SitlOptions {
            speedup,
            flavour: match link.flavour {
                FlavourArg::Px4 => Flavour::Px4,
                FlavourArg::Ardupilot => Flavour::ArduPilot,
            },
            ..SitlOptions::default()
        }),
    };
    let vehicle = match vehicle {
        Ok(v) => v,
        Err(e) => {
            // Nothing flew: leave nothing behind.
            staging.abandon(None);
            return Err(e);
        }
    };
    let raw = s.settings.raw();
    match &link.connect {
        // The map is the configuration's and the wind is the weather's.
        Some(a) => eprintln!(
            "flying {} steps on {a}, with the configuration's map ({} obstacles)",
            raw.episode.max_steps,
            raw.obstacles.len()
        ),
        None => eprintln!(
            "flying {} steps (seed {seed}, episode {episode}, n = {}, wind {}) on the SITL \
             vehicle ({:?}) over loopback UDP at {speedup}x",
            raw.episode.max_steps, s.obstacles, s.wind, link.flavour
        ),
    }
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
    print_flight(&report);
    write_text(
        &staging.path("flight.md"),
        &flight_markdown(&report, seed, episode, s, speedup, link.connect.as_deref()),
    )?;
    let json = flight_json(&report, seed, episode, link);
    write_text(
        &staging.path("flight.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    let m = &report.metrics;
    let title = format!(
        "MAVLink flight, int8 TF-DDQN: n = {}, wind {}, seed {seed} (TIME {:.0}%, DIS {:.1} m, collisions {})",
        s.obstacles, s.wind, m.time_pct, m.dis, m.collisions
    );
    staging.finish_flight(&report.trajectory, &s.settings, title)
}

/// The setting `fly` flies: the vehicle model and shaping of the flags,
/// and with `--connect` the configuration's own map (or none, said so).
fn flown_setting(s: &Setting, link: &FlyArgs) -> Result<Setting> {
    let mut config = s.settings.raw().clone();
    config.dynamics.model = match (link.dynamics, link.connect.is_some()) {
        // A real autopilot flies itself: the model is only the simulator's
        // comparison, which a real flight does not have.
        (_, true) => VehicleModel::Ideal,
        (DynamicsArg::Flavour, false) if config.dynamics.model != VehicleModel::Ideal => {
            config.dynamics.model
        }
        (DynamicsArg::Flavour, false) => match link.flavour {
            FlavourArg::Px4 => VehicleModel::Px4,
            FlavourArg::Ardupilot => VehicleModel::Ardupilot,
        },
        (DynamicsArg::Ideal, false) => VehicleModel::Ideal,
        (DynamicsArg::Px4, false) => VehicleModel::Px4,
        (DynamicsArg::Ardupilot, false) => VehicleModel::Ardupilot,
    };
    if let Some(shaping) = link.shaping {
        config.dynamics.shaping = match shaping {
            ShapingArg::PositionOnly => Shaping::PositionOnly,
            ShapingArg::FeedForward => Shaping::FeedForward,
        };
    }
    let mut obstacles = s.obstacles;
    if link.connect.is_some() && config.obstacles.is_empty() {
        if !link.no_map {
            bail!(
                "fly --connect: no map of the area: give --config with the area's [[obstacles]] \
                 (x, y, radius, height in the autopilot's local frame, east/north metres from its \
                 origin; the world is [0, world.side_m]² from that origin), or --no-map to fly \
                 knowing no obstacles"
            );
        }
        config.world.obstacle_count = 0;
        obstacles = 0;
        eprintln!(
            "flying without a map: no obstacles known; the safety filter keeps only the altitude \
             band and the world [0, {}]² m east/north of the autopilot's origin",
            config.world.side_m
        );
    }
    Ok(Setting {
        settings: config.validate()?,
        obstacles,
        wind: s.wind,
        fov_deg: s.fov_deg,
    })
}

/// The flight's end, link counters and metrics on the terminal.
fn print_flight(report: &FlightReport) {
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
        l.routing.refused(),
        l.routing.spoofed,
        l.routing.unsigned,
        l.routing.bad_signature,
        l.routing.replayed,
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
}

/// The flight's record for `flight.json`.
fn flight_json(
    report: &FlightReport,
    seed: u64,
    episode: u64,
    link: &FlyArgs,
) -> serde_json::Value {
    let (log, m, l) = (&report.log, &report.metrics, &report.log.link);
    serde_json::json!({
        "seed": seed,
        "episode": episode,
        "connect": link.connect,
        // Ours only when the vehicle is: a real autopilot is what it says.
        "flavour": link.connect.is_none().then(|| format!("{:?}", link.flavour)),
        "speedup": link.connect.is_none().then_some(link.speedup),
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
            "spoofed": l.routing.spoofed,
            "unsigned": l.routing.unsigned,
            "bad_signature": l.routing.bad_signature,
            "replayed": l.routing.replayed,
        },
        "tlog_frames": report.tlog_frames,
        "flight": m,
        "direct": report.direct,
    })
}

pub(crate) fn link_faults(
    steps: u32,
    seeds: u64,
    speedup: f64,
    model: &Path,
    out: &Path,
) -> Result<()> {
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
    let bytes = sim_host::policy::model_bytes::read_model(model, "--model")?;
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
