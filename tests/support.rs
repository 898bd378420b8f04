//! What the end-to-end tests share: the shipped model and short episodes of
//! the default world.

use mavlink_bridge::link::Link;
use sim_host::sitl::fly::{fly, BridgeOptions, FlightReport, Vehicle};
use sim_host::sitl::vehicle::SitlOptions;
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};

/// One real-time SITL flight at a time in a test binary: three flights at
/// 10x on two cores starved each other's setpoint streams past PX4's 1 s
/// offboard-loss limit (a flight yielded to the failsafe in a clean-clone
/// CI run). Hold the guard for the test's length.
pub fn one_flight_at_a_time() -> MutexGuard<'static, ()> {
    static FLIGHTS: Mutex<()> = Mutex::new(());
    // A test that failed while flying poisons the lock, not the others.
    FLIGHTS.lock().unwrap_or_else(|e| e.into_inner())
}

/// The repository's root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default()
}

/// The shipped int8 model, for the process's life (the controller borrows it).
pub fn shipped_model() -> &'static [u8] {
    let path = root().join("models/tfddqn.tfdq");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    sim_host::policy::model_bytes::ModelBytes::new(&bytes).leak()
}

/// The default world (n = 3, wind 2) with episodes of `steps` steps.
pub fn settings(steps: u32) -> ValidSettings {
    let mut c = SimConfig::default();
    c.episode.max_steps = steps;
    c.validate().unwrap_or_else(|e| panic!("{e}"))
}

/// Vehicle time per wall time in the tests: slower than the main command's
/// 20x, so that tests running side by side on two loaded cores still stream
/// setpoints within PX4's 1 s offboard-loss limit.
/// (10× tripped the SITL's 1 s offboard-loss failsafe once in a cold
/// clean-clone run — 100 ms of wall time; 5× gives it 200 ms.)
pub const TEST_SPEEDUP: f64 = 5.0;

/// The SITL options of the tests.
pub fn test_options() -> SitlOptions {
    SitlOptions {
        speedup: TEST_SPEEDUP,
        ..SitlOptions::default()
    }
}

/// Flies episode 0 of seed 7 for `steps` steps on the SITL vehicle over
/// loopback UDP.
pub fn fly_sitl(steps: u32, options: SitlOptions) -> FlightReport {
    fly_sitl_with(steps, options, &BridgeOptions::default())
}

/// As [`fly_sitl`], with the bridge configured by `bridge`.
pub fn fly_sitl_with(steps: u32, options: SitlOptions, bridge: &BridgeOptions) -> FlightReport {
    fly_settings_with(&settings(steps), options, bridge)
}

/// Flies episode 0 of seed 7 of `settings` on the SITL vehicle over
/// loopback UDP, the bridge configured by `bridge`.
pub fn fly_settings_with(
    settings: &ValidSettings,
    options: SitlOptions,
    bridge: &BridgeOptions,
) -> FlightReport {
    let vehicle = Vehicle::sitl_over_udp(options).unwrap_or_else(|e| panic!("{e}"));
    fly(settings, shipped_model(), 7, 0, vehicle, bridge).unwrap_or_else(|e| panic!("{e:#}"))
}

/// Flies episode 0 of seed 7 for `steps` steps against `vehicle`, the
/// bridge as it ships.
pub fn fly_vehicle(steps: u32, vehicle: Vehicle) -> FlightReport {
    fly(
        &settings(steps),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap_or_else(|e| panic!("{e:#}"))
}

/// The SITL vehicle with a second link for a ground station: the vehicle,
/// and the UDP port the ground station sends to.
pub fn sitl_with_gcs_port() -> (Vehicle, u16) {
    let open = |s: &str| Link::open(s).unwrap_or_else(|e| panic!("{e}"));
    let port = |l: &Link| l.local_udp_address().map_or(0, |a| a.port());
    let bridge_link = open("udpin:127.0.0.1:0");
    let gcs_side = open("udpin:127.0.0.1:0");
    let (bridge_port, gcs_port) = (port(&bridge_link), port(&gcs_side));
    let vehicle = Vehicle::Sitl {
        bridge_link,
        sitl_links: vec![open(&format!("udpout:127.0.0.1:{bridge_port}")), gcs_side],
        options: test_options(),
        relay: None,
    };
    (vehicle, gcs_port)
}

/// A bridge link (`udpin` on loopback) and the port it listens on.
pub fn bridge_link() -> (Link, u16) {
    let link = Link::open("udpin:127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    let port = link.local_udp_address().map_or(0, |a| a.port());
    (link, port)
}

/// The SITL vehicle sending to the bridge's `port`.
pub fn sitl_to(port: u16, options: SitlOptions) -> Vehicle {
    let (link, _) = bridge_link();
    sitl_to_link(link, port, options)
}

/// The SITL vehicle sending to `port`, the bridge on `bridge_link`.
pub fn sitl_to_link(bridge_link: Link, port: u16, options: SitlOptions) -> Vehicle {
    let sitl = Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap_or_else(|e| panic!("{e}"));
    Vehicle::Sitl {
        bridge_link,
        sitl_links: vec![sitl],
        options,
        relay: None,
    }
}

/// What a hostile peer received back from the bridge.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PeerReport {
    /// Frames decoded.
    pub frames: u64,
    /// Setpoints among them.
    pub setpoints: u64,
    /// Commands among them.
    pub commands: u64,
    /// Frames sent.
    pub sent: u64,
}

/// A peer on its own UDP socket that, after `delay`, sends `make(i)` as
/// `system`/`component` to `port` every `every` (wall) until `stop`,
/// counting what comes back.
pub fn hostile_peer(
    delay: std::time::Duration,
    port: u16,
    system: u8,
    component: u8,
    every: std::time::Duration,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    make: impl Fn(u64) -> mavlink_bridge::MavMessage + Send + 'static,
) -> std::thread::JoinHandle<PeerReport> {
    use mavlink_bridge::link::endpoint::Endpoint;
    use mavlink_bridge::MavMessage;
    use std::sync::atomic::Ordering;
    std::thread::spawn(move || {
        std::thread::sleep(delay);
        let link =
            Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap_or_else(|e| panic!("{e}"));
        let mut peer = Endpoint::new(link, system, component);
        let mut report = PeerReport::default();
        let mut i = 0;
        while !stop.load(Ordering::Relaxed) {
            if peer.send(&make(i)).unwrap_or(false) {
                report.sent += 1;
            }
            i += 1;
            let until = std::time::Instant::now() + every;
            while let Ok(Some(f)) =
                peer.recv(until.saturating_duration_since(std::time::Instant::now()))
            {
                report.frames += 1;
                match f.message {
                    MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => report.setpoints += 1,
                    MavMessage::COMMAND_LONG(_) => report.commands += 1,
                    _ => {}
                }
            }
        }
        report
    })
}

/// The venv's Python, or `None` when pymavlink is not installed and not
/// required (`tests/run` requires it).
pub fn pymavlink_python() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PYMAVLINK_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root().join("target/pymavlink-venv/bin/python"));
    if path.exists() {
        return Some(path);
    }
    assert!(
        std::env::var_os("TF_REQUIRE_PYMAVLINK").is_none(),
        "pymavlink is required but {} does not exist",
        path.display()
    );
    eprintln!(
        "skipped: no pymavlink venv at {} (bash tests/run installs it)",
        path.display()
    );
    None
}

/// Runs a pymavlink script, returning its JSON output.
pub fn pymavlink_script(
    python: &std::path::Path,
    name: &str,
    args: &[String],
) -> serde_json::Value {
    let out = std::process::Command::new(python)
        .arg(root().join("tests/pymavlink").join(name))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{name} failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{name}: {e}: {stdout}"))
}
