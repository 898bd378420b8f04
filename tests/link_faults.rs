//! The link a real aircraft has, through the seeded impairment relay:
//! random loss both ways, a one-way cut. Small scale here; the full table
//! (20 seeds at 30 % loss, jitter, duplicates, garbage, cuts, spoofing) is
//! `sim-host link-faults`.

use end_to_end::{settings, shipped_model, test_options};
use sim_host::sitl::vehicle::SitlOptions;

/// A relay thread per flight shares two cores with the SITL and the bridge:
/// at 5× a stall of up to 200 ms of wall time stays inside PX4's 1 s
/// offboard-loss limit (the 30 %-loss flights ran at 10× until one yielded
/// to that failsafe, `custom_mode` 0x3040000, on a warm CI run).
fn relayed_options() -> SitlOptions {
    SitlOptions {
        speedup: 5.0,
        ..test_options()
    }
}
use mavlink_bridge::behaviour::flight_log::{FlightEnd, Hold};
use sim_host::sitl::fly::{fly, BridgeOptions, Vehicle};
use sim_host::sitl::relay::{Cut, Direction, Impairment};

#[test]
fn flights_through_30_percent_loss_both_ways_complete() {
    let _one = end_to_end::one_flight_at_a_time();
    for seed in 0..3 {
        let impairment = Impairment {
            loss: 0.3,
            ..Impairment::default()
        };
        let vehicle = Vehicle::sitl_through_relay(relayed_options(), impairment, seed).unwrap();
        let report = fly(
            &settings(40),
            shipped_model(),
            7,
            0,
            vehicle,
            &BridgeOptions::default(),
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e:#}"));
        assert_eq!(
            report.log.end,
            FlightEnd::Completed { handed_over: true },
            "seed {seed}"
        );
        let relay = report.relay.unwrap();
        assert!(relay.lost[0] > 100 && relay.lost[1] > 100, "{relay:?}");
        assert_eq!(report.metrics.collisions, 0);
    }
}

#[test]
fn a_cut_of_the_vehicle_to_bridge_link_for_1_8_s_is_held_through_and_recovered() {
    let _one = end_to_end::one_flight_at_a_time();
    let impairment = Impairment {
        // Take-off ends some 2–4 s of vehicle time after start: the cut
        // falls inside the flight.
        cuts: vec![Cut {
            at_ms: 15_000,
            for_ms: 1_800,
            direction: Direction::ToBridge,
        }],
        ..Impairment::default()
    };
    let vehicle = Vehicle::sitl_through_relay(relayed_options(), impairment, 1).unwrap();
    let report = fly(
        &settings(40),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    assert!(report.relay.unwrap().cut[0] > 10);
    let stale = report
        .log
        .steps
        .iter()
        .filter(|s| s.hold == Some(Hold::StaleTelemetry))
        .count();
    assert!((1..=2).contains(&stale), "{stale} stale holds");
    assert!(report.log.steps.iter().filter(|s| s.hold.is_none()).count() >= 35);
}
