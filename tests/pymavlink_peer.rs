//! Wire compatibility with an independent MAVLink implementation: pymavlink
//! (installed into a venv by `tests/run`) as a ground station on the SITL
//! vehicle's second link, decoding our frames and commanding a mode change
//! the bridge must yield to.

use end_to_end::{root, settings, shipped_model, sitl_with_gcs_port};
use mavlink_bridge::flight::FlightEnd;
use sim_host::fly::{fly, BridgeOptions};
use std::path::PathBuf;
use std::process::Command;

/// The venv's Python, or `None` when pymavlink is not installed and not
/// required (`tests/run` requires it).
fn python() -> Option<PathBuf> {
    let path = std::env::var_os("PYMAVLINK_PYTHON")
        .map(PathBuf::from)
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

#[test]
fn pymavlink_decodes_our_frames_and_its_mode_change_makes_the_bridge_yield() {
    let Some(python) = python() else { return };
    let (vehicle, gcs_port) = sitl_with_gcs_port();
    let script = root().join("tests/pymavlink/gcs.py");
    let gcs = std::thread::spawn(move || {
        Command::new(python)
            .arg(script)
            .args([
                "--connect",
                &format!("udpout:127.0.0.1:{gcs_port}"),
                "--after",
                "2",
            ])
            .output()
            .unwrap()
    });
    let report = fly(
        &settings(400),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    let out = gcs.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "gcs.py failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let count = |k: &str| seen[k].as_u64().unwrap_or(0);
    assert!(count("px4_heartbeats") >= 2, "{stdout}");
    assert!(count("uav_positions") >= 20, "{stdout}");
    assert!(count("target_positions") >= 20, "{stdout}");
    assert_eq!(seen["bad_data"], 0, "{stdout}");
    assert_eq!(
        seen["ack_result"], 0,
        "MAV_RESULT_ACCEPTED expected: {stdout}"
    );
    assert_eq!(
        report.log.end,
        FlightEnd::Yielded {
            custom_mode: 3 << 16
        }
    );
}
