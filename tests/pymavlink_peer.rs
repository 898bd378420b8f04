//! Wire compatibility with an independent MAVLink implementation: pymavlink
//! (installed into a venv by `tests/run`) as a ground station on the SITL
//! vehicle's second link, decoding our frames and commanding a mode change
//! the bridge must yield to.

use end_to_end::{pymavlink_python as python, pymavlink_script as script};
use end_to_end::{settings, shipped_model, sitl_with_gcs_port};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::link::signing::SigningKey;
use sim_host::sitl::fly::{fly, BridgeOptions};
use std::path::PathBuf;

/// Flies the SITL with pymavlink's `gcs.py` on its second link; returns
/// the flight and what the GCS saw.
fn fly_with_gcs(
    python: PathBuf,
    bridge: &BridgeOptions,
    gcs_args: Vec<String>,
) -> (sim_host::sitl::fly::FlightReport, serde_json::Value) {
    let (vehicle, gcs_port) = sitl_with_gcs_port();
    let gcs = std::thread::spawn(move || {
        let mut args = vec![
            "--connect".to_string(),
            format!("udpout:127.0.0.1:{gcs_port}"),
            "--after".to_string(),
            "2".to_string(),
        ];
        args.extend(gcs_args);
        script(&python, "gcs.py", &args)
    });
    let report = fly(&settings(400), shipped_model(), 7, 0, vehicle, bridge).unwrap();
    (report, gcs.join().unwrap())
}

#[test]
fn pymavlink_decodes_our_frames_and_its_mode_change_makes_the_bridge_yield() {
    let _one = end_to_end::one_flight_at_a_time();
    let Some(python) = python() else { return };
    let tlog = std::env::temp_dir().join(format!("e2e-{}.tlog", std::process::id()));
    let bridge = BridgeOptions {
        tlog: Some(tlog.clone()),
        ..BridgeOptions::default()
    };
    let (report, seen) = fly_with_gcs(python.clone(), &bridge, Vec::new());
    let count = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
    assert!(count(&seen, "px4_heartbeats") >= 2, "{seen}");
    assert!(count(&seen, "uav_positions") >= 20, "{seen}");
    assert!(count(&seen, "target_positions") >= 20, "{seen}");
    assert_eq!(seen["bad_data"], 0, "{seen}");
    assert_eq!(
        seen["ack_result"], 0,
        "MAV_RESULT_ACCEPTED expected: {seen}"
    );
    assert_eq!(
        report.log.end,
        FlightEnd::Yielded {
            custom_mode: 3 << 16
        }
    );
    // The bridge's telemetry log, read back by pymavlink.
    let logged = script(&python, "tlog_count.py", &[tlog.display().to_string()]);
    std::fs::remove_file(&tlog).unwrap();
    for kind in [
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "COMMAND_LONG",
        "COMMAND_ACK",
    ] {
        assert!(count(&logged, kind) > 0, "no {kind}: {logged}");
    }
    assert_eq!(count(&logged, "BAD_DATA"), 0, "{logged}");
    assert_eq!(count(&logged, "timestamps_backwards"), 0, "{logged}");
    let total: u64 = logged
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.chars().all(|c| c.is_ascii_uppercase() || c == '_'))
        .map(|(_, v)| v.as_u64().unwrap_or(0))
        .sum();
    assert_eq!(Some(total), report.tlog_frames, "{logged}");
}

#[test]
fn a_signed_flight_interoperates_with_pymavlink_signing_both_ways() {
    let _one = end_to_end::one_flight_at_a_time();
    let Some(python) = python() else { return };
    let key: [u8; 32] = std::array::from_fn(|i| (i as u8).wrapping_mul(37).wrapping_add(11));
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let bridge = BridgeOptions {
        signing_key: Some(SigningKey::new(key)),
        ..BridgeOptions::default()
    };
    let (report, seen) = fly_with_gcs(python, &bridge, vec!["--signing-key".into(), hex]);
    let count = |k: &str| seen[k].as_u64().unwrap_or(0);
    // pymavlink verified our signatures (the SITL signs with our code) ...
    assert!(count("good_signatures") >= 20, "{seen}");
    assert_eq!(count("bad_signatures"), 0, "{seen}");
    assert_eq!(count("unsigned"), 0, "{seen}");
    assert_eq!(seen["bad_data"], 0, "{seen}");
    // ... and our code verified its signed DO_SET_MODE: the mode changed.
    assert_eq!(seen["ack_result"], 0, "{seen}");
    assert_eq!(
        report.log.end,
        FlightEnd::Yielded {
            custom_mode: 3 << 16
        }
    );
    // The bridge's own link was signed end to end: nothing refused.
    let l = report.log.link;
    assert_eq!(
        (
            l.routing.unsigned,
            l.routing.bad_signature,
            l.routing.replayed
        ),
        (0, 0, 0),
        "{l:?}"
    );
    assert!(l.wire.frames > 100);
}
