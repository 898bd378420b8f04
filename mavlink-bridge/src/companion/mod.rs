//! The companion: a whole flight of a companion MCU — heartbeat, stream
//! request, arming, take-off, guided-mode confirmation, the setpoint
//! stream, the decision loop with its supervision, the hand-over — as a
//! sans-IO state machine in fixed memory (after smoltcp: the caller owns
//! the clock and the wire; this owns no buffer beyond its fields).
//!
//! Feed it every decoded frame ([`Companion::on_frame`]) and call
//! [`Companion::poll`] often (every millisecond on the device); it calls
//! back with what to send and, at each step boundary, for a decision.
//!
//! ## What it promises (the host bridge's rules, [`crate::flight`])
//!
//! - Decisions on the first position report at or after each step
//!   boundary, with a target report as recent as it (waiting up to
//!   `target_wait_ms`; an older report is none); no fix within `stale_ms` → Hold at the last
//!   *reported* position; no target for `target_lost_ms` → one Hold point
//!   for the whole loss. Every boundary is reported as a
//!   [`DecisionRecord`].
//! - Only the vehicle's `(system, component)` describes the vehicle, only
//!   the target's system the target. A position stamp behind the last one
//!   is dropped (two a second or more behind in a row: the vehicle
//!   rebooted, stop); one far ahead of the clock is dropped unless the next
//!   confirms it.
//! - Heartbeat loss → stop commanding; the mode leaves OFFBOARD/GUIDED or
//!   the vehicle disarms → yield at once, never switch back.
//! - Without `std` the `mavlink` crate has no MAVLink 2 extension fields,
//!   so a `COMMAND_ACK`'s addressee cannot be read: on the point-to-point
//!   wire a companion sits on, every ack is ours.
//!
//! The set-up phases are in `setup`, the decision loop in
//! `fly` (private); this file holds the state, the clocks and `poll`.
//!
//! Time: `now` is the companion's own clock in ms. The vehicle's clock is
//! its last position stamp plus the companion time since, i.e. taken to run
//! at the companion's rate (a real autopilot does; the host bridge measures
//! the rate because its SITL may run faster).

mod fly;
mod setup;

use crate::autopilot::{self, Flavour, Target, LOCAL_POSITION_NED_ID};
use crate::autopilot::{GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID};
use crate::decision_record::{command_code, BoundaryKind, DecisionRecord};
use crate::frame::enu_from_ned;
use crate::geodesy::LocalTangentPlane;
use crate::schedule::FlightConfig;
use crate::setpoint::{setpoint_message, SendSchedule, Stream};
use crate::target::{read_report, update_origin, TargetReport, TargetSource};
use crate::wire::Frame;
use crate::MavMessage;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Decision, Observation};
use firmware_core::safety::Command;
use mavlink::dialects::common::{MavCmd, MavResult};

/// Below this height (m above the start) the vehicle is on the ground.
const ON_GROUND_M: f32 = 0.5;
/// The take-off is done within this of the start altitude, m.
const TAKEOFF_TOLERANCE_M: f32 = 0.5;
/// A stamp this far (ms) behind the last is a reboot, not reordering.
const REBOOT_BACKSTEP_MS: u64 = 1000;
/// A stamp this far (ms) ahead of the clock is a jump to be confirmed.
const JUMP_MS: u64 = 1000;
/// Between two tries of a refused arm or take-off, ms.
const REFUSED_RETRY_MS: u64 = 1000;
/// How long a refused arm or take-off is retried, ms.
const REFUSED_RETRY_FOR_MS: u64 = 10_000;
/// Between two origin requests, ms.
const ORIGIN_REQUEST_MS: u64 = 2000;
/// PX4 wants a setpoint stream before OFFBOARD: this long, vehicle ms.
const PRESTREAM_MS: u64 = 1000;
/// Heartbeat period, ms.
const HEARTBEAT_MS: u64 = 1000;

/// Identity, timing and limits (the host session's defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompanionConfig {
    /// Our system id (a companion shares its vehicle's).
    pub system_id: u8,
    /// Our component id (191: `MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The vehicle flown.
    pub vehicle: Target,
    /// The target's system id.
    pub target_system: u8,
    /// Which of the target's messages are its position.
    pub target_source: TargetSource,
    /// The decision loop's timing.
    pub flight: FlightConfig,
    /// Setpoint re-send period, vehicle ms.
    pub setpoint_period_ms: u64,
    /// Requested `LOCAL_POSITION_NED` rate, Hz.
    pub position_rate_hz: u32,
    /// Nothing valid from the vehicle for this long → lost, ms.
    pub heartbeat_loss_ms: u64,
    /// Wait for each `COMMAND_ACK`, ms.
    pub ack_timeout_ms: u64,
    /// Tries per command.
    pub command_tries: u32,
    /// Wait for a mode or arming change to show in the heartbeat, ms.
    pub confirm_ms: u64,
    /// Wait for the first heartbeat, ms.
    pub heartbeat_wait_ms: u64,
    /// Wait for a position (and the origin), ms.
    pub position_wait_ms: u64,
    /// Wait for the climb to the start altitude, ms.
    pub takeoff_wait_ms: u64,
}

impl Default for CompanionConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            vehicle: Target {
                system: 1,
                component: 1,
            },
            target_system: 2,
            target_source: TargetSource::Global,
            flight: FlightConfig::default(),
            setpoint_period_ms: 50,
            position_rate_hz: 20,
            heartbeat_loss_ms: 3000,
            ack_timeout_ms: 500,
            command_tries: 10,
            confirm_ms: 5000,
            heartbeat_wait_ms: 10_000,
            position_wait_ms: 180_000,
            takeoff_wait_ms: 60_000,
        }
    }
}

/// Why the companion gave up before flying.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CompanionError {
    /// No autopilot heartbeat in time.
    NoHeartbeat,
    /// The vehicle went silent during the set-up.
    HeartbeatLost,
    /// A command was never acknowledged.
    NoAck(MavCmd),
    /// A command was refused.
    Refused(MavCmd, MavResult),
    /// No position report in time.
    NoPosition,
    /// No origin (`GPS_GLOBAL_ORIGIN` / `HOME_POSITION`) in time.
    NoOrigin,
    /// The heartbeat never showed the vehicle armed.
    ArmNotConfirmed,
    /// The heartbeat never showed the mode asked for.
    ModeNotConfirmed,
    /// The vehicle disarmed during the take-off.
    DisarmedDuringTakeoff,
    /// Someone changed the mode during the take-off.
    ModeChangedDuringTakeoff(u32),
    /// The climb did not reach the start altitude in time.
    TakeoffTimeout,
}

/// How a companion's flight ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CompanionEnd {
    /// Every step flown; whether the hand-over was confirmed.
    Completed {
        /// The end mode showed in the heartbeat.
        handed_over: bool,
    },
    /// Someone else changed the mode; the companion stopped commanding.
    Yielded {
        /// The mode the heartbeat showed.
        custom_mode: u32,
    },
    /// The vehicle disarmed.
    Disarmed,
    /// Nothing from the vehicle for the loss time.
    HeartbeatLost,
    /// The vehicle's clock went back: it rebooted.
    VehicleRebooted,
    /// The set-up failed.
    Failed(CompanionError),
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Fix {
    time_ms: u64,
    enu: [f32; 3],
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct VehicleState {
    flavour: Flavour,
    custom_mode: u32,
    armed: bool,
}

/// A command waiting for its ack.
#[derive(Clone, Debug)]
struct Pending {
    command: MavCmd,
    message: MavMessage,
    attempt: u32,
    sent_at: u64,
    /// Refusals are retried until then (arm, take-off).
    retry_refused_until: Option<u64>,
    /// A refused command goes again at this time.
    resend_at: Option<u64>,
}

/// Where the flight is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    AwaitHeartbeat {
        deadline: u64,
    },
    RequestStream,
    AwaitPosition {
        deadline: u64,
    },
    AwaitOrigin {
        deadline: u64,
        next_request: u64,
        ask_home: bool,
    },
    Prestream {
        until_vehicle_ms: u64,
    },
    Arming,
    ConfirmArmed {
        deadline: u64,
    },
    Guiding,
    ConfirmGuided {
        deadline: u64,
    },
    TakingOff,
    Climbing {
        deadline: u64,
    },
    Flying,
    HandingOver {
        mode: u32,
    },
    ConfirmHandOver {
        deadline: u64,
        mode: u32,
    },
    HoldingLast {
        until_vehicle_ms: u64,
    },
    Finished(CompanionEnd),
}

/// The decision loop's state.
#[derive(Clone, Copy, Debug, Default)]
struct Loop {
    boundary: Option<u64>,
    used_fix: Option<u64>,
    first_ms: Option<u64>,
    lost_hold: Option<[f32; 3]>,
    step: u32,
    settle_until: u64,
}

/// A companion's whole flight (see the module notes).
#[derive(Clone, Debug)]
pub struct Companion {
    config: CompanionConfig,
    steps: u32,
    altitude_m: f32,
    phase: Phase,
    vehicle: Option<VehicleState>,
    fix: Option<Fix>,
    /// Companion time of the last accepted position stamp.
    fix_local_ms: u64,
    jump: Option<(u64, u64)>,
    backsteps: u8,
    rebooted: bool,
    target: Option<Fix>,
    origin: Option<LocalTangentPlane>,
    last_heard: Option<u64>,
    ack: Option<(MavCmd, MavResult)>,
    pending: Option<Pending>,
    armed_by_us: bool,
    start: [f32; 3],
    stream: Option<Stream>,
    schedule: SendSchedule,
    next_heartbeat: u64,
    flight: Loop,
    setpoints_sent: u32,
}

impl Companion {
    /// A companion that will fly `steps` decisions from `altitude_m` above
    /// the start; `now` is the companion's clock.
    pub fn new(config: CompanionConfig, steps: u32, altitude_m: f32, now: u64) -> Self {
        Self {
            config,
            steps,
            altitude_m,
            phase: Phase::AwaitHeartbeat {
                deadline: now + config.heartbeat_wait_ms,
            },
            vehicle: None,
            fix: None,
            fix_local_ms: now,
            jump: None,
            backsteps: 0,
            rebooted: false,
            target: None,
            origin: None,
            last_heard: None,
            ack: None,
            pending: None,
            armed_by_us: false,
            start: [0.0; 3],
            stream: None,
            schedule: SendSchedule::default(),
            next_heartbeat: now,
            flight: Loop::default(),
            setpoints_sent: 0,
        }
    }

    /// How the flight ended (`None` while it goes on).
    pub fn end(&self) -> Option<CompanionEnd> {
        match self.phase {
            Phase::Finished(end) => Some(end),
            _ => None,
        }
    }

    /// Whether the decision loop runs.
    pub fn flying(&self) -> bool {
        self.phase == Phase::Flying
    }

    /// Setpoints sent so far.
    pub fn setpoints_sent(&self) -> u32 {
        self.setpoints_sent
    }

    /// The vehicle's time now, ms (0 before its first position).
    pub fn vehicle_now_ms(&self, now: u64) -> u64 {
        self.fix
            .map_or(0, |f| f.time_ms + now.saturating_sub(self.fix_local_ms))
    }

    /// Takes one decoded frame.
    pub fn on_frame(&mut self, frame: &Frame, now: u64) {
        let from = (frame.header.system_id, frame.header.component_id);
        let vehicle = self.config.vehicle;
        if from == (u32::from(vehicle.system), vehicle.component) {
            self.take_vehicle_message(&frame.message, now);
        } else if from.0 == u32::from(self.config.target_system) {
            let report = read_report(
                self.config.target_source,
                &frame.message,
                self.origin.as_ref(),
            );
            if let TargetReport::At(enu) = report {
                if self.fix.is_some() {
                    let time_ms = self.vehicle_now_ms(now);
                    self.target = Some(Fix { time_ms, enu });
                }
            }
        }
    }

    fn take_vehicle_message(&mut self, message: &MavMessage, now: u64) {
        match message {
            MavMessage::HEARTBEAT(h) => {
                // A GCS or another companion on the vehicle's id is not the autopilot.
                let Some((flavour, custom_mode, armed)) = autopilot::heartbeat_state(h) else {
                    return;
                };
                self.vehicle = Some(VehicleState {
                    flavour,
                    custom_mode,
                    armed,
                });
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                if !self.accept_stamp(u64::from(p.time_boot_ms), now) {
                    return;
                }
                let enu = enu_from_ned([p.x, p.y, p.z]);
                if !enu.iter().all(|v| v.is_finite()) {
                    return;
                }
                self.fix = Some(Fix {
                    time_ms: u64::from(p.time_boot_ms),
                    enu,
                });
                self.fix_local_ms = now;
            }
            MavMessage::COMMAND_ACK(a) => self.ack = Some((a.command, a.result)),
            MavMessage::GPS_GLOBAL_ORIGIN(_) | MavMessage::HOME_POSITION(_) => {
                update_origin(&mut self.origin, message)
            }
            _ => {}
        }
        self.last_heard = Some(now);
    }

    /// Whether a position stamp fits the vehicle's clock (see the notes).
    fn accept_stamp(&mut self, stamp: u64, now: u64) -> bool {
        let Some(last) = self.fix.map(|f| f.time_ms) else {
            return true;
        };
        if stamp + REBOOT_BACKSTEP_MS <= last {
            self.backsteps = self.backsteps.saturating_add(1);
            self.rebooted |= self.backsteps >= 2;
            return false;
        }
        self.backsteps = 0;
        if stamp < last {
            return false;
        }
        if stamp > self.vehicle_now_ms(now) + JUMP_MS {
            // A jump: taken only when the next stamp continues from it.
            let confirmed = self
                .jump
                .is_some_and(|(s, at)| stamp >= s && stamp <= s + now.saturating_sub(at) + JUMP_MS);
            self.jump = (!confirmed).then_some((stamp, now));
            return confirmed;
        }
        self.jump = None;
        true
    }

    fn heartbeat_lost(&self, now: u64) -> bool {
        self.last_heard
            .is_none_or(|t| now.saturating_sub(t) > self.config.heartbeat_loss_ms)
    }

    /// Sends what is due and moves the flight on; `pilot` decides (it
    /// returns the decision and what it cost), `out` sends.
    pub fn poll(
        &mut self,
        now: u64,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(&MavMessage),
    ) {
        if self.end().is_none() && now >= self.next_heartbeat {
            self.next_heartbeat = now + HEARTBEAT_MS;
            out(&autopilot::companion_heartbeat());
        }
        // The phase first: a decision's new setpoint goes out at once and
        // restarts the schedule, rather than after a last copy of the old one.
        self.phase = self.next_phase(now, pilot, out);
        if self.end().is_some() {
            // Ended (yield, loss, hand-over done): not one setpoint more.
            self.stream = None;
        }
        self.send_due_setpoint(now, out);
        if let (Phase::Finished(CompanionEnd::Failed(_)), true) = (self.phase, self.armed_by_us) {
            // Gave up: a vehicle still on the ground is disarmed (best effort, once).
            self.armed_by_us = false;
            if self.fix.is_none_or(|f| f.enu[2] < ON_GROUND_M) {
                out(&autopilot::arm(self.config.vehicle, false));
            }
        }
    }

    fn stream_setpoint(
        &mut self,
        setpoint: Option<Stream>,
        now: u64,
        out: &mut impl FnMut(&MavMessage),
    ) {
        if setpoint != self.stream {
            self.stream = setpoint;
            self.schedule.now();
            self.send_due_setpoint(now, out);
        }
    }

    fn send_due_setpoint(&mut self, now: u64, out: &mut impl FnMut(&MavMessage)) {
        let Some(stream) = self.stream else {
            return;
        };
        let t = self.vehicle_now_ms(now);
        let Some(stamp) = self.schedule.due(t, self.config.setpoint_period_ms) else {
            return;
        };
        out(&setpoint_message(
            self.config.vehicle,
            stamp,
            stream.reference(t),
        ));
        self.setpoints_sent = self.setpoints_sent.wrapping_add(1);
    }
}
