//! The companion's session against a scripted autopilot on an exact clock:
//! the clean flight per flavour, and a link that lies — spoofed ids,
//! stamps from the far future, a reboot, a GCS taking over, silence,
//! commands never acked or refused, a flood of other systems' frames.

#![allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]

use firmware_core::controller::{Decision, Observation};
use firmware_core::safety::ActionMask;
use firmware_core::safety::Command;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA,
    HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use mavlink_bridge::behaviour::companion::{
    Companion, CompanionConfig, CompanionError, FlightEnd, Output,
};
use mavlink_bridge::behaviour::decision_record::{BoundaryKind, DecisionRecord};
use mavlink_bridge::link::wire::Frame;
use mavlink_bridge::protocol::autopilot::{px4_custom_mode, Flavour, ARDUPILOT_MODE_GUIDED};
use mavlink_bridge::protocol::autopilot::{
    PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD, PX4_SUB_MODE_LOITER,
};
use mavlink_bridge::protocol::target::TargetSource;
use mavlink_bridge::MavMessage;

const STEPS: u32 = 8;
const TICK_MS: u64 = 10;
const ALTITUDE: f32 = 20.0;

/// What the scripted autopilot does besides answering.
#[derive(Clone, Copy, Default)]
struct Script {
    ardupilot: bool,
    /// Never answer commands.
    mute: bool,
    /// Refuse arming.
    refuse_arm: bool,
    /// Send nothing from this time on.
    silent_from: Option<u64>,
    /// No position reports in this window.
    gap: Option<(u64, u64)>,
    /// No target reports in this window (positions go on).
    target_gap: Option<(u64, u64)>,
    /// A GCS switches the mode at this time.
    gcs_takes_over_at: Option<u64>,
    /// The vehicle reboots (clock back to 0) at this time.
    reboot_at: Option<u64>,
}

/// A scripted autopilot and target on one exact clock with the companion.
struct Bench {
    now: u64,
    companion: Companion,
    script: Script,
    armed: bool,
    mode: u32,
    altitude: f32,
    sent: Vec<(u64, MavMessage)>,
    records: Vec<DecisionRecord>,
    decided_at: Vec<u64>,
}

fn config() -> CompanionConfig {
    CompanionConfig {
        target_source: TargetSource::LocalNed,
        ..CompanionConfig::default()
    }
}

fn frame(system: u8, component: u8, message: MavMessage) -> Frame {
    Frame {
        header: MavHeader {
            system_id: u32::from(system),
            component_id: component,
            sequence: 0,
        },
        message,
    }
}

fn position(time_boot_ms: u32, [e, n, u]: [f32; 3]) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: n,
        y: e,
        z: -u,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
    })
}

fn heartbeat(autopilot: MavAutopilot, custom_mode: u32, armed: bool) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: if armed {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        } else {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        },
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

impl Bench {
    fn new(script: Script) -> Self {
        Self {
            now: 0,
            companion: Companion::new(config(), STEPS, ALTITUDE, 0),
            script,
            armed: false,
            mode: 0,
            altitude: 0.0,
            sent: Vec::new(),
            records: Vec::new(),
            decided_at: Vec::new(),
        }
    }

    fn autopilot(&self) -> MavAutopilot {
        if self.script.ardupilot {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
        } else {
            MavAutopilot::MAV_AUTOPILOT_PX4
        }
    }

    fn deliver(&mut self, system: u8, component: u8, message: MavMessage) {
        let f = frame(system, component, message);
        self.companion.on_frame(&f, self.now);
    }

    /// One tick: the vehicle's reports, then the companion's poll and the
    /// vehicle's answers to what it sent.
    fn tick(&mut self) {
        let t = self.now;
        let silent = self.script.silent_from.is_some_and(|s| t >= s);
        if let Some(at) = self.script.gcs_takes_over_at {
            if t >= at {
                self.mode = px4_custom_mode(1, 0); // MANUAL
            }
        }
        let clock = match self.script.reboot_at {
            Some(r) if t >= r => t - r,
            _ => t,
        };
        if !silent {
            if t.is_multiple_of(1000) {
                let hb = heartbeat(self.autopilot(), self.mode, self.armed);
                self.deliver(1, 1, hb);
            }
            let in_gap = self.script.gap.is_some_and(|(a, b)| t >= a && t < b);
            if t.is_multiple_of(50) && !in_gap {
                let p = position(clock as u32, [10.0, 20.0, self.altitude]);
                self.deliver(1, 1, p);
                if !self.script.target_gap.is_some_and(|(a, b)| t >= a && t < b) {
                    let target = position(clock as u32, [30.0, 25.0, 0.0]);
                    self.deliver(2, 1, target);
                }
            }
        }
        let mut out = Vec::new();
        let mut pilot = |time: u64, o: &Observation| {
            self.decided_at.push(time);
            let d = Decision {
                command: Command::Hold,
                hold_reason: None,
                setpoint: None,
                q: [o.uav[0]; 6],
                target_visible: o.target.is_some(),
                exploring: false,
                escaping: false,
                recovering: false,
                mask: ActionMask::NONE,
                step: 0,
            };
            (d, 1234)
        };
        let records = &mut self.records;
        self.companion.poll(t, &mut pilot, &mut |o| match o {
            Output::Send(m) => out.push(m.clone()),
            Output::Record(r) => records.push(*r),
        });
        for m in out {
            if !silent {
                self.answer(&m);
            }
            self.sent.push((t, m));
        }
        // The climb: a metre per tick once armed in the guided mode.
        let guided = if self.script.ardupilot {
            Flavour::ArduPilot.is_guided(self.mode)
        } else {
            Flavour::Px4.is_guided(self.mode)
        };
        if self.armed && guided && self.altitude < ALTITUDE {
            self.altitude = (self.altitude + 1.0).min(ALTITUDE);
        }
        self.now += TICK_MS;
    }

    fn answer(&mut self, m: &MavMessage) {
        let MavMessage::COMMAND_LONG(c) = m else {
            return;
        };
        if self.script.mute {
            return;
        }
        let mut result = MavResult::MAV_RESULT_ACCEPTED;
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if self.script.refuse_arm => {
                result = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.armed = c.param1 == 1.0,
            MavCmd::MAV_CMD_DO_SET_MODE => {
                self.mode = if self.script.ardupilot {
                    c.param2 as u32
                } else {
                    px4_custom_mode(c.param2 as u32, c.param3 as u32)
                }
            }
            _ => {}
        }
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            ..COMMAND_ACK_DATA::default()
        });
        self.deliver(1, 1, ack);
    }

    /// Ticks until the companion ends or `limit_ms` passes.
    fn run(&mut self, limit_ms: u64) -> Option<FlightEnd> {
        while self.now < limit_ms {
            self.tick();
            if let Some(end) = self.companion.end() {
                return Some(end);
            }
        }
        None
    }

    fn commands(&self) -> Vec<MavCmd> {
        self.sent
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_LONG(c) => Some(c.command),
                _ => None,
            })
            .collect()
    }

    fn setpoints_after(&self, t: u64) -> usize {
        self.sent
            .iter()
            .filter(|(at, m)| *at > t && matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
            .count()
    }
}

#[test]
fn a_px4_flight_streams_arms_enters_offboard_decides_each_second_and_hands_over() {
    let mut b = Bench::new(Script::default());
    let end = b.run(60_000);
    assert_eq!(end, Some(FlightEnd::Completed { handed_over: true }));
    let commands = b.commands();
    let first = |c| commands.iter().position(|x| *x == c).unwrap();
    assert!(
        first(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL) < first(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
    );
    assert!(first(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) < first(MavCmd::MAV_CMD_DO_SET_MODE));
    // Setpoints stream before arming (PX4 will not enter OFFBOARD otherwise).
    let arm_at = b
        .sent
        .iter()
        .find(|(_, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
        .map(|(t, _)| *t)
        .unwrap();
    let before_arm = b
        .sent
        .iter()
        .filter(|(t, m)| *t < arm_at && matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        .count();
    assert!(before_arm >= 15, "{before_arm} setpoints before arming");
    // One record per boundary, decisions a period apart, the last one not decided.
    assert_eq!(b.records.len(), STEPS as usize + 1);
    assert!(b.records[..STEPS as usize]
        .iter()
        .all(|r| r.kind == BoundaryKind::Decided && r.cost == 1234));
    assert_eq!(b.records[STEPS as usize].kind, BoundaryKind::Last);
    assert!(
        b.decided_at.windows(2).all(|w| w[1] - w[0] == 1000),
        "{:?}",
        b.decided_at
    );
    // The target came from the target's system, in the same report period.
    assert!(b
        .records
        .iter()
        .all(|r| r.observation.target == Some([30.0, 25.0])));
    // Handed over to AUTO.LOITER, then silence.
    assert_eq!(
        b.mode,
        px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER)
    );
    let done = b.now;
    b.run(done + 3000);
    assert_eq!(b.setpoints_after(done), 0);
}

#[test]
fn an_ardupilot_flight_enters_guided_arms_takes_off_and_sets_no_target_on_the_ground() {
    let mut b = Bench::new(Script {
        ardupilot: true,
        ..Script::default()
    });
    let end = b.run(60_000);
    assert_eq!(end, Some(FlightEnd::Completed { handed_over: true }));
    let commands = b.commands();
    let guided = commands
        .iter()
        .position(|c| *c == MavCmd::MAV_CMD_DO_SET_MODE)
        .unwrap();
    let arm = commands
        .iter()
        .position(|c| *c == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
        .unwrap();
    let takeoff = commands
        .iter()
        .position(|c| *c == MavCmd::MAV_CMD_NAV_TAKEOFF)
        .unwrap();
    assert!(guided < arm && arm < takeoff);
    assert_eq!(b.mode, ARDUPILOT_MODE_GUIDED);
    let takeoff_at = b
        .sent
        .iter()
        .find(|(_, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_NAV_TAKEOFF))
        .map(|(t, _)| *t)
        .unwrap();
    let early = b
        .sent
        .iter()
        .filter(|(t, m)| {
            *t <= takeoff_at && matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
        })
        .count();
    assert_eq!(early, 0);
    assert_eq!(b.records.len(), STEPS as usize + 1);
}

#[test]
fn spoofed_ids_and_a_flood_of_other_systems_change_nothing() {
    let mut clean = Bench::new(Script::default());
    clean.run(60_000);
    let mut b = Bench::new(Script::default());
    while b.companion.end().is_none() && b.now < 60_000 {
        // Another component of the vehicle's system claims a mode and a
        // position; the target's system claims to be an autopilot; a
        // stranger floods everything.
        let t = b.now as u32;
        b.deliver(1, 2, heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, false));
        b.deliver(1, 2, position(t + 500_000, [0.0, 0.0, 0.0]));
        b.deliver(2, 1, heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, false));
        for _ in 0..20 {
            b.deliver(77, 1, position(t, [99.0, 99.0, 99.0]));
            b.deliver(77, 1, heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, 0, true));
        }
        b.tick();
    }
    assert_eq!(b.companion.end(), clean.companion.end());
    let words = |x: &Bench| {
        x.records
            .iter()
            .map(DecisionRecord::words)
            .collect::<Vec<_>>()
    };
    assert_eq!(words(&b), words(&clean));
}

#[test]
fn a_stamp_from_the_far_future_is_dropped_and_a_reboot_stops_the_flight() {
    let mut clean = Bench::new(Script::default());
    clean.run(60_000);
    let mut b = Bench::new(Script::default());
    let mut injected = false;
    while b.companion.end().is_none() && b.now < 60_000 {
        if b.companion.flying() && !injected {
            injected = true;
            b.deliver(1, 1, position(3_600_000, [50.0, 50.0, 20.0]));
        }
        b.tick();
    }
    assert!(injected);
    assert_eq!(b.decided_at, clean.decided_at);

    let mut b = Bench::new(Script {
        reboot_at: Some(30_000),
        ..Script::default()
    });
    let flying_from = {
        let mut c = Bench::new(Script::default());
        while !c.companion.flying() {
            c.tick();
        }
        c.now
    };
    b.script.reboot_at = Some(flying_from + 3000);
    let end = b.run(60_000);
    assert_eq!(end, Some(FlightEnd::VehicleRebooted));
    assert!(b.now <= flying_from + 3000 + 200, "stopped at {}", b.now);
}

#[test]
fn a_gcs_taking_over_makes_the_companion_yield_and_stop_streaming() {
    let mut probe = Bench::new(Script::default());
    while !probe.companion.flying() {
        probe.tick();
    }
    let at = probe.now + 2500;
    let mut b = Bench::new(Script {
        gcs_takes_over_at: Some(at),
        ..Script::default()
    });
    let end = b.run(60_000);
    assert_eq!(
        end,
        Some(FlightEnd::Yielded {
            custom_mode: px4_custom_mode(1, 0)
        })
    );
    // The heartbeat shows the mode within a second; nothing after the yield.
    assert!(b.now <= at + 1000 + TICK_MS);
    let yielded = b.now;
    b.run(yielded + 3000);
    assert_eq!(b.setpoints_after(yielded), 0);
    assert_ne!(b.mode, px4_custom_mode(PX4_MAIN_MODE_OFFBOARD, 0));
}

#[test]
fn silence_ends_the_flight_within_the_loss_time_and_a_gap_holds_at_the_last_report() {
    let mut probe = Bench::new(Script::default());
    while !probe.companion.flying() {
        probe.tick();
    }
    let flying = probe.now;
    let mut b = Bench::new(Script {
        silent_from: Some(flying + 2000),
        ..Script::default()
    });
    let end = b.run(60_000);
    assert_eq!(end, Some(FlightEnd::HeartbeatLost));
    let lost = b.now;
    assert!(lost <= flying + 2000 + 3000 + 2 * TICK_MS, "lost at {lost}");
    b.run(lost + 2000);
    assert_eq!(b.setpoints_after(lost), 0);

    // A 2.5 s position gap (heartbeats go on): the boundaries inside it hold.
    let mut b = Bench::new(Script {
        gap: Some((flying + 1200, flying + 3700)),
        ..Script::default()
    });
    assert_eq!(
        b.run(60_000),
        Some(FlightEnd::Completed { handed_over: true })
    );
    let stale: Vec<_> = b
        .records
        .iter()
        .filter(|r| r.kind == BoundaryKind::StaleTelemetry)
        .collect();
    assert_eq!(stale.len(), 2, "{:?}", b.records);
    assert!(stale
        .iter()
        .all(|r| r.command == Some(6) && r.observation.uav == [10.0, 20.0, ALTITUDE]));
}

#[test]
fn a_target_report_from_an_earlier_period_is_no_report() {
    let mut probe = Bench::new(Script::default());
    probe.run(60_000);
    // The target's reports stop for 0.6 s around the second decision: it
    // waits for a newer report than the 0.3 s old one, then decides
    // without a target; the others have it.
    let second = probe.decided_at[1];
    let gap = (second - 300, second + 300);
    let mut b = Bench::new(Script {
        target_gap: Some(gap),
        ..Script::default()
    });
    assert_eq!(
        b.run(60_000),
        Some(FlightEnd::Completed { handed_over: true })
    );
    let in_gap = |r: &DecisionRecord| (gap.0 + 50..gap.1).contains(&u64::from(r.time_ms));
    let (inside, outside): (Vec<&DecisionRecord>, Vec<&DecisionRecord>) = b
        .records
        .iter()
        .filter(|r| r.kind == BoundaryKind::Decided)
        .partition(|r| in_gap(r));
    assert!(!inside.is_empty(), "{:?}", b.records);
    assert!(inside.iter().all(|r| r.observation.target.is_none()));
    assert!(outside
        .iter()
        .all(|r| r.observation.target == Some([30.0, 25.0])));
}

#[test]
fn commands_never_acked_or_refused_end_the_set_up_with_a_reason() {
    let mut b = Bench::new(Script {
        mute: true,
        ..Script::default()
    });
    assert_eq!(
        b.run(60_000),
        Some(FlightEnd::Failed(CompanionError::NoAck(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
        )))
    );
    // Twenty tries, half a second apart.
    assert_eq!(b.commands().len(), 20);
    assert!(b.now <= 20 * 500 + 1000 + TICK_MS);

    let mut b = Bench::new(Script {
        refuse_arm: true,
        ..Script::default()
    });
    assert_eq!(
        b.run(60_000),
        Some(FlightEnd::Failed(CompanionError::Refused(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        )))
    );
    // Retried once a second for ten seconds.
    let arms = b
        .commands()
        .iter()
        .filter(|c| **c == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
        .count();
    assert!((10..=12).contains(&arms), "{arms} arm commands");
    assert!(!b.armed);
}
