//! Supervision over real sockets: stale telemetry, noise on the link, a GCS
//! taking the vehicle, and a vehicle that goes silent.

use end_to_end::{
    fly_sitl, fly_sitl_with, settings, shipped_model, sitl_with_gcs_port, test_options,
};
use firmware_core::controller::HoldReason;
use firmware_core::safety::Command;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use mavlink_bridge::behaviour::flight_log::{FlightEnd, Hold, StepLog};
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::Link;
use mavlink_bridge::protocol::autopilot::{command, Target, PX4_MAIN_MODE_OFFBOARD};
use mavlink_bridge::MavMessage;
use sim_host::sitl::fly::{fly, BridgeOptions};
use sim_host::sitl::vehicle::SitlOptions;
use std::time::{Duration, Instant};

const PX4_MAIN_MODE_POSCTL: u32 = 3;

#[test]
fn stale_telemetry_makes_the_bridge_hold() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        telemetry_gap_ms: Some((10_000, 13_000)),
        ..test_options()
    };
    let report = fly_sitl(30, options);
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let stale: Vec<u32> = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == Some(Hold::StaleTelemetry))
        .map(|s| s.step)
        .collect();
    // Boundaries 10, 11 and 12 fall in the 3 s gap (give or take the phase).
    assert!((2..=4).contains(&stale.len()), "{stale:?}");
    assert!(stale.iter().all(|s| (10..=13).contains(s)), "{stale:?}");
    // Elsewhere the controller decided.
    assert!(report.log.steps.iter().filter(|s| s.hold.is_none()).count() >= 26);
    // The holds went to where the vehicle last reported itself before the
    // gap — where it stood when the gap began (it had reached its last
    // setpoint) — not to where the last decision was taken.
    let truth = report.sitl.unwrap().truth;
    let holds: Vec<_> = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == Some(Hold::StaleTelemetry))
        .collect();
    let first = holds[0];
    let decided = &report.log.steps[first.step as usize - 1];
    assert_eq!(first.uav, truth[first.step as usize].uav);
    assert_ne!(first.uav, decided.uav);
    assert!(holds.iter().all(|h| h.uav == first.uav), "{holds:?}");
}

#[test]
fn a_target_that_falls_silent_ends_in_hold_after_the_timeout() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        target_silent_after_ms: Some(5_000),
        ..test_options()
    };
    let mut bridge = BridgeOptions::default();
    bridge.config.flight.target_lost_ms = 4_000;
    let report = fly_sitl_with(20, options, &bridge);
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let lost: Vec<u32> = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == Some(Hold::TargetLost))
        .map(|s| s.step)
        .collect();
    // Silent from about step 5, lost 4 s later: steps 9 or 10 to 19 hold.
    assert!(
        lost.first().is_some_and(|&s| (8..=10).contains(&s)),
        "{lost:?}"
    );
    assert_eq!(lost.last(), Some(&19), "{lost:?}");
    assert_eq!(lost.len(), (lost[lost.len() - 1] - lost[0] + 1) as usize);
    // One hold point for the whole loss: after the step the wind pushed it
    // through, the vehicle stops moving.
    let at: Vec<[f32; 3]> = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == Some(Hold::TargetLost))
        .map(|s| s.uav)
        .collect();
    assert!(at[1..].windows(2).all(|w| w[0] == w[1]), "{at:?}");
}

#[test]
fn a_target_that_leaves_the_world_holds_the_uav_at_the_edge_with_a_line() {
    let _one = end_to_end::one_flight_at_a_time();
    // From 6 s to 13 s the target reports itself 300 m east: beyond the
    // geofence ([-10, 110]² m), where the UAV may not follow.
    let options = SitlOptions {
        target_away_ms: Some((6_000, 13_000, [300.0, 0.0])),
        ..test_options()
    };
    let report = fly_sitl(20, options);
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let outside = Some(Hold::Controller(HoldReason::TargetOutsideWorld));
    let held: Vec<&StepLog> = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == outside)
        .collect();
    let steps: Vec<u32> = held.iter().map(|s| s.step).collect();
    // Boundaries 6 to 12 see the moved reports (give or take the phase).
    assert!((6..=8).contains(&steps.len()), "{steps:?}");
    assert!(steps.iter().all(|s| (5..=13).contains(s)), "{steps:?}");
    assert_eq!(
        steps.len(),
        (steps[steps.len() - 1] - steps[0] + 1) as usize
    );
    assert!(held.iter().all(|s| s.command == Some(Command::Hold)));
    // It held where it was, inside the fence: after the step it was flying
    // when the target left, the wind alone moves it.
    for pair in held.windows(2) {
        let moved = ((pair[1].uav[0] - pair[0].uav[0]).powi(2)
            + (pair[1].uav[1] - pair[0].uav[1]).powi(2))
        .sqrt();
        assert!(moved < 2.5, "{pair:?}");
    }
    // Then it follows again.
    let after = steps[steps.len() - 1] + 1;
    assert!(report.log.steps[after as usize..19]
        .iter()
        .all(|s| s.hold.is_none()));
    // One line when it began, one when it ended.
    let notices = &report.log.notices;
    assert_eq!(notices.len(), 2, "{notices:?}");
    assert!(
        notices[0].starts_with(&format!("step {}: the target (", steps[0]))
            && notices[0]
                .contains("is outside the world's extent [-10, 110] × [-10, 110] m; holding at"),
        "{notices:?}"
    );
    assert_eq!(
        notices[1],
        format!("step {after}: the target is back; following it")
    );
}

#[test]
fn garbage_and_bad_crc_datagrams_are_dropped_and_counted() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        noise_every_ms: Some(500),
        ..test_options()
    };
    let report = fly_sitl(30, options);
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let w = report.log.link.wire;
    assert!(w.bad_crc >= 30, "{w:?}");
    assert!(w.malformed >= 30, "{w:?}");
    assert!(w.skipped_bytes >= 90, "{w:?}");
    let direct = report.direct.unwrap();
    assert!((report.metrics.time_pct - direct.time_pct).abs() <= 5.0);
}

/// A GCS on its own link: waits for OFFBOARD, lets the flight run, then
/// switches the vehicle to POSCTL.
fn gcs(mut link: Endpoint, after: Duration) -> anyhow::Result<()> {
    let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut offboard_since = None;
    while Instant::now() < deadline {
        link.send(&heartbeat)?;
        if let Some(f) = link.recv(Duration::from_millis(20))? {
            if let MavMessage::HEARTBEAT(h) = f.message {
                let offboard = (h.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD;
                if offboard && offboard_since.is_none() {
                    offboard_since = Some(Instant::now());
                }
            }
        }
        if offboard_since.is_some_and(|t| t.elapsed() >= after) {
            let set_mode = command(
                Target {
                    system: 1,
                    component: 1,
                },
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, PX4_MAIN_MODE_POSCTL as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            link.send(&set_mode)?;
            return Ok(());
        }
    }
    anyhow::bail!("the vehicle never entered OFFBOARD")
}

#[test]
fn a_mode_change_by_a_gcs_makes_the_bridge_yield() {
    let _one = end_to_end::one_flight_at_a_time();
    let (vehicle, gcs_port) = sitl_with_gcs_port();
    let gcs_link = Endpoint::new(
        Link::open(&format!("udpout:127.0.0.1:{gcs_port}")).unwrap(),
        255,
        190,
    );
    let gcs = std::thread::spawn(move || gcs(gcs_link, Duration::from_secs(2)));
    let report = fly(
        &settings(400),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    gcs.join().unwrap().unwrap();
    let posctl = PX4_MAIN_MODE_POSCTL << 16;
    assert_eq!(
        report.log.end,
        FlightEnd::Yielded {
            custom_mode: posctl
        }
    );
    assert!(
        report.log.steps.len() < 400,
        "{} steps",
        report.log.steps.len()
    );
    // The bridge did not take the vehicle back.
    let modes = &report.sitl.unwrap().mode_changes;
    assert_eq!(modes.last().map(|m| m.1), Some(posctl), "{modes:?}");
}

#[test]
fn a_silent_vehicle_is_given_up_on() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        silent_after_ms: Some(5_000),
        ..test_options()
    };
    let report = fly_sitl(200, options);
    assert_eq!(report.log.end, FlightEnd::HeartbeatLost);
    // The bridge stopped streaming: the vehicle's own failsafe took over.
    let failsafes = report.sitl.unwrap().failsafes;
    assert_eq!(failsafes.len(), 1, "{failsafes:?}");
    // Decisions stopped within the 3 s (and the stale holds before it).
    assert!(
        report.log.steps.len() <= 10,
        "{} steps",
        report.log.steps.len()
    );
}
