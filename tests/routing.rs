//! Hostile peers on the bridge's own UDP port, over real sockets: a peer
//! spoofing the vehicle's and the target's positions from another address,
//! a peer that speaks first as another autopilot. Neither may change what
//! the bridge flies, nor draw a setpoint or command to itself.

use end_to_end::{bridge_link, fly_vehicle, hostile_peer, sitl_to_link, test_options};
use mavlink::dialects::common::{
    MavAutopilot, MavModeFlag, MavState, MavType, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA,
};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::MavMessage;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The vehicle has spoken by then: a spoofer that speaks first as the
/// vehicle owns its route (only signing stops that).
const AFTER_THE_VEHICLE: Duration = Duration::from_millis(500);

#[test]
fn a_peer_spoofing_the_vehicle_and_the_target_from_another_port_changes_nothing() {
    let _one = end_to_end::one_flight_at_a_time();
    let (link, port) = bridge_link();
    let stop = Arc::new(AtomicBool::new(false));
    // As the vehicle (1:1): a position 40 m away, stamps racing ahead.
    let vehicle_spoof = hostile_peer(
        AFTER_THE_VEHICLE,
        port,
        1,
        1,
        Duration::from_millis(5),
        stop.clone(),
        |i| {
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: (i * 50 + 30) as u32,
                x: 40.0,
                y: 40.0,
                z: -10.0,
                ..LOCAL_POSITION_NED_DATA::default()
            })
        },
    );
    // As the target (2:1): a target somewhere else.
    let target_spoof = hostile_peer(
        AFTER_THE_VEHICLE,
        port,
        2,
        1,
        Duration::from_millis(5),
        stop.clone(),
        |_| {
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                lat: 473_990_000,
                lon: 85_470_000,
                ..GLOBAL_POSITION_INT_DATA::default()
            })
        },
    );
    let vehicle = sitl_to_link(link, port, test_options());
    let report = fly_vehicle(60, vehicle);
    stop.store(true, Ordering::Relaxed);
    let (v, t) = (vehicle_spoof.join().unwrap(), target_spoof.join().unwrap());
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let direct = report.direct.unwrap();
    assert!(
        (report.metrics.time_pct - direct.time_pct).abs() <= 5.0,
        "{:?} vs {direct:?}",
        report.metrics
    );
    assert!((report.metrics.dis - direct.dis).abs() <= 2.0);
    assert!(v.sent > 100 && t.sent > 100, "{v:?} {t:?}");
    assert!(
        report.log.link.routing.spoofed >= 100,
        "{:?}",
        report.log.link
    );
    for peer in [v, t] {
        assert_eq!((peer.setpoints, peer.commands), (0, 0), "{peer:?}");
    }
}

#[test]
fn a_peer_that_speaks_first_as_another_autopilot_is_never_flown() {
    let _one = end_to_end::one_flight_at_a_time();
    let (link, port) = bridge_link();
    let stop = Arc::new(AtomicBool::new(false));
    let heartbeat = |_| {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    };
    let thief = hostile_peer(
        Duration::ZERO,
        port,
        99,
        1,
        Duration::from_millis(20),
        stop.clone(),
        heartbeat,
    );
    // It has the port to itself for a while before the vehicle speaks.
    std::thread::sleep(Duration::from_millis(300));
    let vehicle = sitl_to_link(link, port, test_options());
    let report = fly_vehicle(30, vehicle);
    stop.store(true, Ordering::Relaxed);
    let thief = thief.join().unwrap();
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    assert!(thief.sent > 20, "{thief:?}");
    // Not a setpoint, not a command, not even our heartbeat went to it.
    assert_eq!(thief.frames, 0, "{thief:?}");
    assert!(
        report.log.setpoint_rate_hz() >= 18.0,
        "{}",
        report.log.setpoint_rate_hz()
    );
}
