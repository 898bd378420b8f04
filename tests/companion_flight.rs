//! The companion MCU's session (mavlink-bridge's no_std `Companion`) flies
//! the SITL vehicle: on the host over loopback UDP, and as the Cortex-M4
//! image under QEMU over its USART (processor in the loop), signed both
//! ways. Every decision it reports is the host controller's, bit for bit,
//! and pymavlink verifies every signature in the flight's log.

use end_to_end::{pymavlink_python, pymavlink_script, root, settings, shipped_model, test_options};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::behaviour::decision_record::BoundaryKind;
use mavlink_bridge::link::signing::SigningKey;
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
    let key: [u8; 32] = std::array::from_fn(|i| (i as u8).wrapping_mul(53).wrapping_add(5));
    let tlog = root().join("target/companion-flight-signed.tlog");
    let pil = Side::Pil(PilOptions {
        root: root(),
        build: true,
        tlog: Some(tlog.clone()),
        signing_key: Some(SigningKey::new(key)),
        model: None,
        model_key: None,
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
    // The image was built with the key and refused nothing the vehicle sent.
    let printed = |k: &str| device.printed.get(k).cloned().unwrap_or_default();
    assert_eq!(printed("signed"), "1");
    for refused in ["frames_unsigned", "frames_bad_signature", "frames_replayed"] {
        assert_eq!(printed(refused), "0", "{refused}: {:?}", device.printed);
    }
    let Some(python) = pymavlink_python() else {
        return;
    };
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let seen = pymavlink_script(
        &python,
        "tlog_count.py",
        &[tlog.display().to_string(), "--signing-key".into(), hex],
    );
    std::fs::remove_file(&tlog).unwrap();
    eprintln!("pymavlink on the signed PIL flight's log: {seen}");
    let count = |k: &str| seen[k].as_u64().unwrap_or(0);
    assert_eq!(count("bad_signatures"), 0, "{seen}");
    assert_eq!(count("unsigned"), 0, "{seen}");
    assert_eq!(count("BAD_DATA"), 0, "{seen}");
    // The image's frames (1:191) and the vehicle's (1:1), all verified.
    assert!(count("signed_by_1_191") > 100, "{seen}");
    assert!(count("signed_by_1_1") > 100, "{seen}");
    assert_eq!(
        count("good_signatures"),
        count("signed_by_1_191") + count("signed_by_1_1") + count("signed_by_2_1"),
        "{seen}"
    );
}
