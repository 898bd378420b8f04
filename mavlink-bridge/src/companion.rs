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
//!   `target_wait_ms`); no fix within `stale_ms` → Hold at the last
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
//! Time: `now` is the companion's own clock in ms. The vehicle's clock is
//! its last position stamp plus the companion time since, i.e. taken to run
//! at the companion's rate (a real autopilot does; the host bridge measures
//! the rate because its SITL may run faster).

use crate::autopilot::{self, Flavour, Target, LOCAL_POSITION_NED_ID};
use crate::autopilot::{GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID};
use crate::decision_record::{command_code, BoundaryKind, DecisionRecord};
use crate::frame::enu_from_ned;
use crate::geodesy::LocalTangentPlane;
use crate::schedule::FlightConfig;
use crate::setpoint::{position_target, SendSchedule};
use crate::target::{read_report, update_origin, TargetReport, TargetSource};
use crate::wire::Frame;
use crate::MavMessage;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Decision, Observation};
use firmware_core::safety::Command;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, HEARTBEAT_DATA,
};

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
    stream: Option<[f32; 3]>,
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
                let Some(flavour) = Flavour::of(h.autopilot) else {
                    return;
                };
                self.vehicle = Some(VehicleState {
                    flavour,
                    custom_mode: h.custom_mode,
                    armed: h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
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
            out(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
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
        setpoint: Option<[f32; 3]>,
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
        let Some(enu) = self.stream else {
            return;
        };
        let t = self.vehicle_now_ms(now);
        let Some(stamp) = self.schedule.due(t, self.config.setpoint_period_ms) else {
            return;
        };
        out(&position_target(self.config.vehicle, stamp, enu));
        self.setpoints_sent = self.setpoints_sent.wrapping_add(1);
    }

    fn start_command(
        &mut self,
        message: MavMessage,
        retry_refused: bool,
        now: u64,
        out: &mut impl FnMut(&MavMessage),
    ) {
        let MavMessage::COMMAND_LONG(c) = &message else {
            return;
        };
        self.ack = None;
        self.pending = Some(Pending {
            command: c.command,
            message: message.clone(),
            attempt: 0,
            sent_at: now,
            retry_refused_until: retry_refused.then_some(now + REFUSED_RETRY_FOR_MS),
            resend_at: None,
        });
        out(&message);
    }

    /// The pending command's fate: `None` while it waits.
    fn command_result(
        &mut self,
        now: u64,
        out: &mut impl FnMut(&MavMessage),
    ) -> Option<Result<(), CompanionError>> {
        let p = self.pending.as_mut()?;
        let mut send = |p: &mut Pending| {
            if let MavMessage::COMMAND_LONG(c) = &mut p.message {
                c.confirmation = u8::try_from(p.attempt).unwrap_or(u8::MAX);
            }
            p.sent_at = now;
            out(&p.message);
        };
        if let Some(at) = p.resend_at {
            if now >= at {
                p.resend_at = None;
                p.attempt = 0;
                send(p);
            }
            return None;
        }
        match self.ack.take() {
            Some((command, result)) if command == p.command => match result {
                MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => {
                    self.pending = None;
                    Some(Ok(()))
                }
                _ if p.retry_refused_until.is_some_and(|until| now < until) => {
                    p.resend_at = Some(now + REFUSED_RETRY_MS);
                    None
                }
                result => {
                    let command = p.command;
                    self.pending = None;
                    Some(Err(CompanionError::Refused(command, result)))
                }
            },
            _ if now >= p.sent_at + self.config.ack_timeout_ms => {
                p.attempt += 1;
                if p.attempt >= self.config.command_tries.max(1) {
                    let command = p.command;
                    self.pending = None;
                    return Some(Err(CompanionError::NoAck(command)));
                }
                send(p);
                None
            }
            _ => None,
        }
    }

    /// The phase after the set-up step `done`, in the flavour's order.
    fn after(&self, done: Phase, flavour: Flavour, now: u64) -> Phase {
        let confirm = now + self.config.confirm_ms;
        let climb = Phase::Climbing {
            deadline: now + self.config.takeoff_wait_ms,
        };
        match (flavour, done) {
            (Flavour::Px4, Phase::AwaitPosition { .. } | Phase::AwaitOrigin { .. }) => {
                Phase::Prestream {
                    until_vehicle_ms: self.vehicle_now_ms(now) + PRESTREAM_MS,
                }
            }
            (Flavour::Px4, Phase::Prestream { .. }) => Phase::Arming,
            (Flavour::Px4, Phase::ConfirmArmed { .. }) => Phase::Guiding,
            (Flavour::Px4, Phase::ConfirmGuided { .. }) => climb,
            (Flavour::ArduPilot, Phase::AwaitPosition { .. } | Phase::AwaitOrigin { .. }) => {
                Phase::Guiding
            }
            (Flavour::ArduPilot, Phase::ConfirmGuided { .. }) => Phase::Arming,
            (Flavour::ArduPilot, Phase::ConfirmArmed { .. }) => Phase::TakingOff,
            (Flavour::ArduPilot, Phase::TakingOff) => climb,
            (_, Phase::Arming) => Phase::ConfirmArmed { deadline: confirm },
            (_, Phase::Guiding) => Phase::ConfirmGuided { deadline: confirm },
            (_, other) => other,
        }
    }

    fn next_phase(
        &mut self,
        now: u64,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(&MavMessage),
    ) -> Phase {
        let phase = self.phase;
        let fail = |e| Phase::Finished(CompanionEnd::Failed(e));
        let Some(vehicle) = self.vehicle else {
            return match phase {
                Phase::AwaitHeartbeat { deadline } if now >= deadline => {
                    fail(CompanionError::NoHeartbeat)
                }
                other => other,
            };
        };
        let setting_up = !matches!(phase, Phase::Flying | Phase::Finished(_))
            && !matches!(
                phase,
                Phase::HandingOver { .. }
                    | Phase::ConfirmHandOver { .. }
                    | Phase::HoldingLast { .. }
            );
        if setting_up && self.heartbeat_lost(now) {
            return fail(CompanionError::HeartbeatLost);
        }
        let flavour = vehicle.flavour;
        let target = self.config.vehicle;
        match phase {
            Phase::AwaitHeartbeat { .. } => {
                let interval_us = 1_000_000 / self.config.position_rate_hz.max(1);
                let m = autopilot::message_interval(target, LOCAL_POSITION_NED_ID, interval_us);
                self.start_command(m, false, now, out);
                Phase::RequestStream
            }
            Phase::RequestStream => match self.command_result(now, out) {
                None => phase,
                Some(Err(e)) => fail(e),
                Some(Ok(())) => Phase::AwaitPosition {
                    deadline: now + self.config.position_wait_ms,
                },
            },
            Phase::AwaitPosition { deadline } => match self.fix {
                Some(f) => {
                    self.start = [f.enu[0], f.enu[1], self.altitude_m];
                    if self.config.target_source == TargetSource::Global {
                        Phase::AwaitOrigin {
                            deadline: now + self.config.position_wait_ms.min(30_000),
                            next_request: now,
                            ask_home: false,
                        }
                    } else {
                        self.advance(phase, flavour, now, out)
                    }
                }
                None if now >= deadline => fail(CompanionError::NoPosition),
                None => phase,
            },
            Phase::AwaitOrigin {
                deadline,
                next_request,
                ask_home,
            } => {
                if self.origin.is_some() {
                    if flavour == Flavour::Px4 {
                        self.stream_setpoint(Some(self.start), now, out);
                    }
                    return self.advance(phase, flavour, now, out);
                }
                if now >= deadline {
                    return fail(CompanionError::NoOrigin);
                }
                if now < next_request {
                    return phase;
                }
                let id = if ask_home {
                    HOME_POSITION_ID
                } else {
                    GPS_GLOBAL_ORIGIN_ID
                };
                out(&autopilot::request_message(target, id));
                Phase::AwaitOrigin {
                    deadline,
                    next_request: now + ORIGIN_REQUEST_MS,
                    ask_home: !ask_home,
                }
            }
            Phase::Prestream { until_vehicle_ms } => {
                self.stream_setpoint(Some(self.start), now, out);
                if self.vehicle_now_ms(now) >= until_vehicle_ms {
                    self.advance(phase, flavour, now, out)
                } else {
                    phase
                }
            }
            Phase::Arming | Phase::Guiding | Phase::TakingOff => {
                match self.command_result(now, out) {
                    None => phase,
                    Some(Err(e)) => fail(e),
                    Some(Ok(())) => {
                        self.armed_by_us |= phase == Phase::Arming;
                        self.advance(phase, flavour, now, out)
                    }
                }
            }
            Phase::ConfirmArmed { deadline } => {
                if vehicle.armed {
                    self.advance(phase, flavour, now, out)
                } else if now >= deadline {
                    fail(CompanionError::ArmNotConfirmed)
                } else {
                    phase
                }
            }
            Phase::ConfirmGuided { deadline } => {
                if flavour.is_guided(vehicle.custom_mode) {
                    self.advance(phase, flavour, now, out)
                } else if now >= deadline {
                    fail(CompanionError::ModeNotConfirmed)
                } else {
                    phase
                }
            }
            Phase::Climbing { deadline } => {
                if !vehicle.armed {
                    fail(CompanionError::DisarmedDuringTakeoff)
                } else if !flavour.is_guided(vehicle.custom_mode) {
                    fail(CompanionError::ModeChangedDuringTakeoff(
                        vehicle.custom_mode,
                    ))
                } else if self
                    .fix
                    .is_some_and(|f| (f.enu[2] - self.altitude_m).abs() < TAKEOFF_TOLERANCE_M)
                {
                    // ArduPilot: only now, in the air, the position target.
                    self.stream_setpoint(Some(self.start), now, out);
                    self.flight = Loop {
                        settle_until: self.vehicle_now_ms(now) + self.config.flight.settle_ms,
                        ..Loop::default()
                    };
                    Phase::Flying
                } else if now >= deadline {
                    fail(CompanionError::TakeoffTimeout)
                } else {
                    phase
                }
            }
            Phase::Flying => self.fly(now, vehicle, pilot, out),
            Phase::HandingOver { mode } => match self.command_result(now, out) {
                None => phase,
                Some(Err(_)) => Phase::Finished(CompanionEnd::Completed { handed_over: false }),
                Some(Ok(())) => Phase::ConfirmHandOver {
                    deadline: now + self.config.confirm_ms,
                    mode,
                },
            },
            Phase::ConfirmHandOver { deadline, mode } => {
                if flavour.is_mode(vehicle.custom_mode, mode) {
                    Phase::Finished(CompanionEnd::Completed { handed_over: true })
                } else if now >= deadline {
                    Phase::Finished(CompanionEnd::Completed { handed_over: false })
                } else {
                    phase
                }
            }
            Phase::HoldingLast { until_vehicle_ms } => {
                if self.vehicle_now_ms(now) >= until_vehicle_ms {
                    Phase::Finished(CompanionEnd::Completed { handed_over: true })
                } else {
                    phase
                }
            }
            Phase::Finished(_) => phase,
        }
    }

    /// The phase after `done`, its command sent.
    fn advance(
        &mut self,
        done: Phase,
        flavour: Flavour,
        now: u64,
        out: &mut impl FnMut(&MavMessage),
    ) -> Phase {
        let next = self.after(done, flavour, now);
        self.begin(next, flavour, now, out);
        next
    }

    /// Sends the command a phase starts with.
    fn begin(
        &mut self,
        phase: Phase,
        flavour: Flavour,
        now: u64,
        out: &mut impl FnMut(&MavMessage),
    ) {
        let target = self.config.vehicle;
        match phase {
            Phase::Arming => self.start_command(autopilot::arm(target, true), true, now, out),
            Phase::Guiding => self.start_command(flavour.set_guided_mode(target), false, now, out),
            Phase::TakingOff => {
                self.start_command(autopilot::takeoff(target, self.altitude_m), true, now, out)
            }
            _ => {}
        }
    }

    /// One look at the decision loop (the host's [`crate::flight`] rules).
    fn fly(
        &mut self,
        now: u64,
        vehicle: VehicleState,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(&MavMessage),
    ) -> Phase {
        let flight = self.config.flight;
        if self.heartbeat_lost(now) {
            return Phase::Finished(CompanionEnd::HeartbeatLost);
        }
        if self.rebooted {
            return Phase::Finished(CompanionEnd::VehicleRebooted);
        }
        if !vehicle.flavour.is_guided(vehicle.custom_mode) {
            return Phase::Finished(CompanionEnd::Yielded {
                custom_mode: vehicle.custom_mode,
            });
        }
        if !vehicle.armed {
            return Phase::Finished(CompanionEnd::Disarmed);
        }
        let clock_ms = self.vehicle_now_ms(now);
        let l = &mut self.flight;
        let next = match (l.boundary, self.fix) {
            (Some(b), _) => b,
            (None, Some(f)) if f.time_ms >= l.settle_until => {
                l.boundary = Some(f.time_ms);
                l.first_ms = Some(f.time_ms);
                f.time_ms
            }
            _ => return Phase::Flying,
        };
        let step = l.step;
        let fresh = self
            .fix
            .filter(|f| f.time_ms >= next && l.used_fix != Some(f.time_ms));
        if let Some(f) = fresh {
            let behind = self
                .target
                .is_some_and(|r| r.time_ms + flight.target_align_ms < f.time_ms);
            if behind && clock_ms < next + flight.target_wait_ms {
                return Phase::Flying;
            }
        }
        let mut record = DecisionRecord {
            step,
            time_ms: 0,
            kind: BoundaryKind::Last,
            observation: Observation {
                uav: [0.0; 3],
                target: None,
            },
            q: [f32::NAN; ACTION_COUNT],
            command: None,
            flags: 0,
            mask: 0,
            cost: 0,
        };
        let hold = Some(command_code(Command::Hold) as u8);
        if let Some(f) = fresh {
            l.used_fix = Some(f.time_ms);
            let target = self
                .target
                .filter(|r| clock_ms.saturating_sub(r.time_ms) <= flight.target_fresh_ms)
                .map(|r| [r.enu[0], r.enu[1]]);
            let lost = self
                .target
                .is_none_or(|r| clock_ms.saturating_sub(r.time_ms) > flight.target_lost_ms)
                && f.time_ms >= l.first_ms.unwrap_or(0) + flight.target_lost_ms;
            let observation = Observation { uav: f.enu, target };
            record.time_ms = f.time_ms as u32;
            record.observation = observation;
            if step == self.steps {
                // The last boundary: nothing more to fly.
            } else if lost {
                // One hold point for the whole loss.
                let at = *l.lost_hold.get_or_insert(f.enu);
                self.stream_setpoint(Some(at), now, out);
                record.kind = BoundaryKind::TargetLost;
                record.command = hold;
            } else {
                l.lost_hold = None;
                let (d, cost) = pilot(f.time_ms, &observation);
                let setpoint = d
                    .setpoint
                    .map_or(f.enu, |p| [p.horizontal().x, p.horizontal().y, p.z()]);
                self.stream_setpoint(Some(setpoint), now, out);
                record = DecisionRecord::decided(step, f.time_ms, &observation, &d, cost);
            }
        } else if clock_ms >= next + flight.stale_ms {
            // Hold where the vehicle last said it was.
            let hold_at = self.fix.map_or(self.start, |f| f.enu);
            self.stream_setpoint(Some(hold_at), now, out);
            record.time_ms = clock_ms as u32;
            record.kind = if step == self.steps {
                BoundaryKind::Last
            } else {
                BoundaryKind::StaleTelemetry
            };
            record.observation.uav = hold_at;
            record.command = (step < self.steps).then_some(hold).flatten();
        } else {
            return Phase::Flying;
        }
        for m in record.messages() {
            out(&m);
        }
        let l = &mut self.flight;
        l.boundary = Some(next + flight.period_ms);
        l.step += 1;
        if step < self.steps {
            return Phase::Flying;
        }
        match vehicle.flavour.end_custom_mode(flight.on_end) {
            Some(mode) => {
                let m = vehicle.flavour.set_custom_mode(self.config.vehicle, mode);
                self.start_command(m, false, now, out);
                Phase::HandingOver { mode }
            }
            None => {
                // ArduPilot's hold: a few setpoints at the last report, then silence.
                let here = self.fix.map_or(self.start, |f| f.enu);
                self.stream_setpoint(Some(here), now, out);
                Phase::HoldingLast {
                    until_vehicle_ms: self.vehicle_now_ms(now) + 4 * self.config.setpoint_period_ms,
                }
            }
        }
    }
}
