//! The SITL flight: the bridge with the shipped model flies the SITL vehicle
//! over real loopback UDP and follows the target as the simulator does.

use end_to_end::{settings, shipped_model, test_options};
use mavlink_bridge::flight::FlightEnd;
use sim_host::fly::{fly, BridgeOptions, Vehicle};

#[test]
fn a_flight_over_udp_follows_the_target_like_the_simulator() {
    let settings = settings(200);
    let vehicle = Vehicle::sitl_over_udp(test_options()).unwrap();
    let report = fly(
        &settings,
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    assert_eq!(report.log.end, FlightEnd::Completed);
    assert_eq!(report.log.steps.len(), 201);
    let m = &report.metrics;
    let direct = report.direct.unwrap();
    assert!(m.time_pct > 60.0, "TIME {:.1} %", m.time_pct);
    assert_eq!(m.collisions, 0);
    // Same world, same wind, same controller: the flight matches the
    // simulator; the tolerance covers a step decided late on a loaded machine.
    assert!(
        (m.time_pct - direct.time_pct).abs() <= 5.0,
        "{m:?} vs {direct:?}"
    );
    assert!((m.dis - direct.dis).abs() <= 2.0, "{m:?} vs {direct:?}");
    // Setpoints streamed at 20 Hz of vehicle time, at least the 10 Hz PX4 needs.
    assert!(
        report.log.setpoint_rate_hz() >= 10.0,
        "{}",
        report.log.setpoint_rate_hz()
    );
    // No frame lost either way; the bridge's first view of the UAV is the
    // SITL's truth (later steps match too unless a decision came late).
    let sitl = report.sitl.unwrap();
    assert_eq!(sitl.wire[0].wire.dropped(), 0);
    assert_eq!(report.log.link.wire.dropped(), 0);
    assert_eq!(report.log.steps[0].uav, sitl.truth[0].uav);
    let same = report
        .log
        .steps
        .iter()
        .zip(&sitl.truth)
        .take_while(|(l, t)| l.uav == t.uav)
        .count();
    eprintln!("bridge and SITL agree on the UAV's position for the first {same} steps");
}
