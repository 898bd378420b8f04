//! The SITL flight: the bridge with the shipped model flies the SITL vehicle
//! over real loopback UDP and follows the target as the simulator does.

use end_to_end::{bridge_link, settings, shipped_model, test_options};
use mavlink::dialects::common::MavModeFlag;
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::link::endpoint::Endpoint;
use mavlink_bridge::link::Link;
use mavlink_bridge::protocol::autopilot::{
    self, px4_custom_mode, Flavour, Target, ARDUPILOT_MODE_GUIDED, LOCAL_POSITION_NED_ID,
    PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER,
};
use mavlink_bridge::protocol::setpoint::position_target;
use mavlink_bridge::MavMessage;
use sim_host::sitl::fly::{fly, BridgeOptions, Vehicle};
use sim_host::sitl::vehicle::{Sitl, SitlOptions};
use sim_host::world::env::Env;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[test]
fn a_flight_over_udp_follows_the_target_like_the_simulator() {
    let _one = end_to_end::one_flight_at_a_time();
    let report = end_to_end::fly_sitl(200, test_options());
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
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
    // No frame lost either way, and the bridge's first view of the UAV is
    // the SITL's truth. (Later positions match step for step only while
    // every decision lands before its boundary, which a loaded machine does
    // not promise; the metrics above bound what a late step may change.)
    let sitl = report.sitl.unwrap();
    assert_eq!(sitl.wire[0].wire.dropped(), 0);
    assert_eq!(report.log.link.wire.dropped(), 0);
    assert_eq!(report.log.steps[0].uav, sitl.truth[0].uav);
    // A normal end: handed over to AUTO.LOITER before the stream stopped,
    // so the vehicle raised no failsafe and is still flying.
    assert_eq!(report.log.hand_over, Some(Ok("hold")));
    assert!(sitl.failsafes.is_empty(), "{:?}", sitl.failsafes);
    assert!(sitl.armed_at_end);
    assert_eq!(
        sitl.mode_at_end,
        px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER)
    );
}

#[test]
fn an_ardupilot_flavoured_flight_takes_off_by_command_and_completes() {
    let _one = end_to_end::one_flight_at_a_time();
    let options = SitlOptions {
        flavour: Flavour::ArduPilot,
        ..test_options()
    };
    let vehicle = Vehicle::sitl_over_udp(options).unwrap();
    let report = fly(
        &settings(100),
        shipped_model(),
        7,
        0,
        vehicle,
        &BridgeOptions::default(),
    )
    .unwrap();
    assert_eq!(report.log.end, FlightEnd::Completed { handed_over: true });
    let sitl = report.sitl.unwrap();
    // No early position target cancelled the take-off, nothing disarmed.
    assert!(sitl.events.is_empty(), "{:?}", sitl.events);
    assert!(sitl.armed_at_end);
    assert_eq!(sitl.mode_at_end, ARDUPILOT_MODE_GUIDED);
    let direct = report.direct.unwrap();
    assert!((report.metrics.time_pct - direct.time_pct).abs() <= 5.0);
    assert!(
        report.log.setpoint_rate_hz() >= 18.0,
        "{}",
        report.log.setpoint_rate_hz()
    );
}

/// The strict ArduPilot SITL catches what a lenient one forgave: a
/// companion that streams position targets right after `NAV_TAKEOFF`
/// cancels the take-off, and the copter disarms on the ground.
#[test]
fn the_ardupilot_sitl_cancels_a_take_off_interrupted_on_the_ground() {
    let _one = end_to_end::one_flight_at_a_time();
    let (link, port) = bridge_link();
    let sitl_link = Link::open(&format!("udpout:127.0.0.1:{port}")).unwrap();
    let options = SitlOptions {
        flavour: Flavour::ArduPilot,
        speedup: 20.0,
        ..SitlOptions::default()
    };
    let env = Env::new(&settings(30), 7, 0).unwrap();
    let sitl = Sitl::new(env, vec![Endpoint::new(sitl_link, 1, 1)], options);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let vehicle = std::thread::spawn(move || sitl.run(&flag));
    let mut me = Endpoint::new(link, 1, 191);
    let t = Target {
        system: 1,
        component: 1,
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut armed_seen = false;
    let mut disarmed_after = false;
    let mut step = 0;
    while Instant::now() < deadline && !disarmed_after {
        // Only the vehicle's frames pace the script (the target speaks too).
        let Some(f) = me
            .recv(Duration::from_millis(20))
            .unwrap()
            .filter(|f| f.header.system_id == 1)
        else {
            continue;
        };
        if let MavMessage::HEARTBEAT(h) = &f.message {
            let armed = h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            armed_seen |= armed;
            disarmed_after = armed_seen && !armed;
        }
        let send = |me: &mut Endpoint, m: &MavMessage| me.send_to(1, 1, m).unwrap();
        match step {
            0 => send(
                &mut me,
                &autopilot::message_interval(t, LOCAL_POSITION_NED_ID, 50_000),
            ),
            1 if matches!(f.message, MavMessage::LOCAL_POSITION_NED(_)) => {
                send(&mut me, &Flavour::ArduPilot.set_guided_mode(t))
            }
            2 => send(&mut me, &autopilot::arm(t, true)),
            3 => send(&mut me, &autopilot::takeoff(t, 10.0)),
            // The mistake: a position target while still on the ground.
            _ => send(&mut me, &position_target(t, 0, [0.0, 0.0, 10.0])),
        };
        if step != 1 || matches!(f.message, MavMessage::LOCAL_POSITION_NED(_)) {
            step += 1;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let report = vehicle.join().unwrap().unwrap();
    let events: Vec<&str> = report.events.iter().map(|e| e.1).collect();
    assert!(
        events
            .first()
            .is_some_and(|e| e.starts_with("take-off cancelled")),
        "{events:?}"
    );
    assert!(
        events.iter().any(|e| e.starts_with("auto-disarmed")),
        "{events:?}"
    );
    assert!(disarmed_after && !report.armed_at_end);
    assert_eq!(report.episode_start_ms, None);
}
