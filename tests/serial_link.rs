//! The serial path: the same exchange over a pseudo-terminal pair, the
//! bridge opening the slave side by its `serial:PATH:BAUD` string.

use end_to_end::{settings, shipped_model};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::link::Link;
use serialport::{SerialPort, TTYPort};
use sim_host::sitl::fly::{fly, BridgeOptions, Vehicle};
use sim_host::sitl::vehicle::SitlOptions;

#[test]
fn a_flight_over_a_serial_line_matches_the_simulator() {
    let _one = end_to_end::one_flight_at_a_time();
    let (master, slave) = TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let bridge_link = Link::open(&format!("serial:{path}:921600")).unwrap();
    // The bridge holds the slave open now; the pair's own handle can go.
    drop(slave);
    let vehicle = Vehicle::Sitl {
        bridge_link,
        sitl_links: vec![Link::from_serial(Box::new(master), "pty master")],
        // A pseudo-terminal moves bytes more slowly than loopback UDP, and a
        // loaded CI machine may starve a thread for tens of milliseconds:
        // 5x leaves the bridge 100 ms of wall time before PX4's offboard loss.
        options: SitlOptions {
            speedup: 5.0,
            ..SitlOptions::default()
        },
        relay: None,
    };
    let report = fly(
        &settings(60),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    assert_eq!(
        report.log.link.wire.dropped(),
        0,
        "{:?}",
        report.log.link.wire
    );
    let direct = report.direct.unwrap();
    assert!((report.metrics.time_pct - direct.time_pct).abs() <= 5.0);
    assert!((report.metrics.dis - direct.dis).abs() <= 2.0);
}
