//! The companion MCU's session (mavlink-bridge's no_std `Companion`) flies
//! the SITL vehicle: on the host over loopback UDP, and as the Cortex-M4
//! image under QEMU over its USART (processor in the loop). Every decision
//! it reports is the host controller's, bit for bit.

use end_to_end::{root, settings, shipped_model, test_options};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::behaviour::decision_record::BoundaryKind;
use sim_host::sitl::companion::{fly_companion, CompanionReport, Side};
use sim_host::sitl::pil::PilOptions;
use sim_host::sitl::vehicle::SitlOptions;

/// Steps of the short flights.
const STEPS: u32 = 30;

fn check(report: &CompanionReport) {
    assert_eq!(report.run.end, FlightEnd::Completed { handed_over: true });
    // One record per boundary, the last one included.
    assert_eq!(report.run.records.len(), STEPS as usize + 1);
    for (i, r) in report.run.records.iter().enumerate() {
        assert_eq!(r.step as usize, i);
    }
    let decided = report
        .run
        .records
        .iter()
        .filter(|r| r.kind == BoundaryKind::Decided)
        .count();
    assert_eq!(decided, STEPS as usize, "{:?}", report.run.records);
    assert_eq!(report.replay.compared, decided);
    assert_eq!(
        report.replay.identical, decided,
        "{:?}",
        report.replay.first_difference
    );
    assert_eq!(report.metrics.collisions, 0);
}

#[test]
fn the_companion_state_machine_flies_the_sitl_vehicle_from_the_host() {
    let _one = end_to_end::one_flight_at_a_time();
    let report = fly_companion(
        &settings(STEPS),
        shipped_model(),
        7,
        0,
        test_options(),
        &Side::Host,
        &mut |_| {},
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    check(&report);
    assert!(report.device.is_none());
}

#[test]
fn the_cortex_m4_image_flies_the_sitl_vehicle_over_its_usart() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        speedup: 1.0,
        ..test_options()
    };
    let pil = Side::Pil(PilOptions {
        root: root(),
        build: true,
        tlog: None,
    });
    let report = fly_companion(
        &settings(STEPS),
        shipped_model(),
        7,
        0,
        options,
        &pil,
        &mut |_| {},
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    check(&report);
    let device = report.device.unwrap();
    assert_eq!(device.decisions, u64::from(STEPS));
    assert_eq!(device.frames_dropped + device.rx_dropped, 0, "{device:?}");
    // Every decision cost something on the device, and reported it.
    assert!(report
        .run
        .records
        .iter()
        .take(STEPS as usize)
        .all(|r| r.cost > 0));
}
