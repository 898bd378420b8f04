//! Flights with the autopilots' position controllers in the SITL vehicle:
//! the distance a real autopilot covers in a decision step, and tracking
//! as the simulator with the same dynamics does. (A binary of its own, so
//! that it flies beside the other SITL flights rather than after them.)

use end_to_end::{fly_settings_with, test_options};
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::protocol::autopilot::Flavour;
use sim_host::sitl::fly::BridgeOptions;
use sim_host::sitl::vehicle::SitlOptions;

/// With the autopilots' position controllers in the SITL vehicle and in the
/// simulator, the vehicle covers what a real autopilot covers in a step, not
/// the ideal vehicle's 5 m; on PX4's the flight tracks as the simulator with
/// the same dynamics does, and so does ArduPilot's when flown as
/// `configs/ardupilot.toml` says (feed-forward setpoints, a 5 m margin).
/// (With position-only setpoints ArduPilot falls behind a 2.5 m/s target:
/// the dynamics report measures it.)
#[test]
fn flights_with_autopilot_dynamics_cover_a_real_step_and_track_like_the_simulator() {
    use mavlink_bridge::protocol::setpoint::Shaping;
    use sim_host::world::dynamics::VehicleModel;
    use sim_host::world::settings::SimConfig;
    let _one = end_to_end::one_flight_at_a_time();
    let path = end_to_end::root().join("configs/ardupilot.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let ardupilot = SimConfig::from_toml(&text, "configs/ardupilot.toml").unwrap();
    assert_eq!(ardupilot.dynamics.shaping, Shaping::FeedForward);
    // Per flavour: the range of the median distance per decision (the
    // real PX4 flew 2.5-2.6 m with position-only setpoints, a real
    // ArduPilot 2.4 m), and whether it must track as the simulator does.
    for (flavour, config, median_range, tracks) in [
        (Flavour::Px4, SimConfig::default(), 2.0..3.5, true),
        (Flavour::ArduPilot, SimConfig::default(), 1.5..3.2, false),
        (Flavour::ArduPilot, ardupilot, 2.5..4.0, true),
    ] {
        let mut c = config;
        c.episode.max_steps = 100;
        c.roads.target_speed_m = 2.5;
        c.dynamics.model = match flavour {
            Flavour::Px4 => VehicleModel::Px4,
            Flavour::ArduPilot => VehicleModel::Ardupilot,
        };
        let shaping = c.dynamics.shaping;
        let settings = c.validate().unwrap();
        let options = SitlOptions {
            flavour,
            ..test_options()
        };
        let report = fly_settings_with(&settings, options, &BridgeOptions::default());
        assert_eq!(
            report.log.end,
            FlightEnd::Completed { handed_over: true },
            "{flavour:?}"
        );
        let mut moved: Vec<f32> = report
            .log
            .steps
            .windows(2)
            .map(|w| (w[1].uav[0] - w[0].uav[0]).hypot(w[1].uav[1] - w[0].uav[1]))
            .collect();
        moved.sort_by(f32::total_cmp);
        let median = moved[moved.len() / 2];
        assert!(
            median_range.contains(&median),
            "{flavour:?}, {shaping:?}: median {median} m per step"
        );
        if tracks {
            let (m, direct) = (&report.metrics, report.direct.unwrap());
            assert!(m.time_pct >= 80.0, "{flavour:?}: TIME {:.1} %", m.time_pct);
            assert_eq!(m.collisions, 0, "{flavour:?}");
            assert!(
                (m.time_pct - direct.time_pct).abs() <= 10.0,
                "{m:?} vs {direct:?}"
            );
        }
    }
}
