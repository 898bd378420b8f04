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
//! - An ack addressed to another system or component is not ours. (Without
//!   `std` the `mavlink` crate has no MAVLink 2 extension fields, so the
//!   addressee cannot be read: on the point-to-point wire a companion MCU
//!   sits on, every ack is ours.)
//!
//! The set-up phases are in `setup`, the decision loop in
//! `fly` (private); this file holds the state, the clocks and `poll`.
//!
//! Time: `now` is the companion's own clock in ms. The vehicle's clock is
//! its last position stamp plus the companion time since, at the rate it
//! has been seen to run ([`VehicleClock`]). Waits the autopilot paces (an
//! ack, a mode change, the heartbeat, a retry) are vehicle time; waits for
//! the world (the first heartbeat, a position, the climb) companion time.
//!
//! This is the only session and flight machine: the Cortex-M4 image runs
//! it over its USART, the host over UDP, TCP or serial through
//! [`crate::behaviour::driver`].

mod fly;
mod setup;
mod words;

pub use words::ErrorWords;

use crate::behaviour::decision_record::{command_code, BoundaryKind, DecisionRecord};
use crate::behaviour::schedule::FlightConfig;
use crate::link::wire::Frame;
use crate::protocol::autopilot::{self, Flavour, Target, LOCAL_POSITION_NED_ID};
use crate::protocol::autopilot::{GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID};
use crate::protocol::frame::enu_from_ned;
use crate::protocol::geodesy::LocalTangentPlane;
use crate::protocol::setpoint::{setpoint_message, SendSchedule, Stream};
pub use crate::protocol::target::TargetSource;
use crate::protocol::target::{read_report, update_origin, TargetReport};
use crate::protocol::telemetry::{Stamp, TelemetryStats, VehicleClock};
use crate::MavMessage;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Decision, Observation};
use firmware_core::safety::Command;
use mavlink::dialects::common::{MavCmd, MavResult};

/// Below this height (m above the start) the vehicle is on the ground.
const ON_GROUND_M: f32 = 0.5;
/// The take-off is done within this of the start altitude, m.
const TAKEOFF_TOLERANCE_M: f32 = 0.5;
/// Between two tries of a refused arm or take-off, vehicle ms.
const REFUSED_RETRY_MS: u64 = 1000;
/// How long a refused arm or take-off is retried, companion ms.
const REFUSED_RETRY_FOR_MS: u64 = 10_000;
/// Between two origin requests, companion ms.
const ORIGIN_REQUEST_MS: u64 = 2000;
/// The longest wait for the origin, companion ms.
const ORIGIN_WAIT_MS: u64 = 30_000;
/// PX4 wants a setpoint stream before OFFBOARD: this long, vehicle ms.
const PRESTREAM_MS: u64 = 1000;
/// Heartbeat period, vehicle ms.
const HEARTBEAT_MS: u64 = 1000;
/// ArduPilot's hold at the end: this many setpoint periods at the last
/// report, then silence (GUIDED holds it).
const END_HOLD_PERIODS: u64 = 4;

/// Identity, timing and limits.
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
    /// Setpoint re-send period, vehicle ms (PX4 leaves OFFBOARD below 2 Hz).
    pub setpoint_period_ms: u64,
    /// Requested `LOCAL_POSITION_NED` rate, Hz.
    pub position_rate_hz: u32,
    /// Nothing valid from the vehicle for this long → lost, vehicle ms
    /// (also as companion time, for a vehicle whose clock stopped).
    pub heartbeat_loss_ms: u64,
    /// Wait for each `COMMAND_ACK`, vehicle ms.
    pub ack_timeout_ms: u64,
    /// Tries per command.
    pub command_tries: u32,
    /// Wait for a mode or arming change to show in the heartbeat, vehicle
    /// ms: ten heartbeats at 1 Hz. On a link losing 30 % one way, five
    /// miss a confirmation once in ~400 (0.3⁵; measured: one of 20
    /// flights of `link-faults`), ten once in ~170 000.
    pub confirm_ms: u64,
    /// Wait for the first heartbeat, companion ms.
    pub heartbeat_wait_ms: u64,
    /// Wait for a position (and the origin), companion ms (an ArduPilot
    /// EKF needs tens of seconds after boot).
    pub position_wait_ms: u64,
    /// Wait for the climb to the start altitude, companion ms.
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
            // MAVSDK's timeout. A try succeeds when neither the command nor
            // its ack is lost: 0.49 on a link losing 30 % each way, so ten
            // tries lose a command once in ~840 (0.51¹⁰; measured: one of
            // 20 flights of `link-faults`), twenty once in ~700 000. An
            // unanswered command is given up after 10 s.
            ack_timeout_ms: 500,
            command_tries: 20,
            confirm_ms: 10_000,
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
    ModeNotConfirmed {
        /// What the heartbeat showed.
        custom_mode: u32,
    },
    /// The vehicle disarmed during the take-off.
    DisarmedDuringTakeoff,
    /// Someone changed the mode during the take-off.
    ModeChangedDuringTakeoff(u32),
    /// The climb did not reach the start altitude in time.
    TakeoffTimeout {
        /// The start altitude, m.
        wanted_m: f32,
        /// The last altitude reported, m (NaN: none).
        at_m: f32,
    },
}

/// How a flight ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FlightEnd {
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

/// A position report: the vehicle's time and ENU metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    /// The vehicle's clock when it was taken (a target's: when received), ms.
    pub time_ms: u64,
    /// ENU metres.
    pub enu: [f32; 3],
}

/// The autopilot as its heartbeat describes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VehicleState {
    /// PX4 or ArduPilot.
    pub flavour: Flavour,
    /// `custom_mode`.
    pub custom_mode: u32,
    /// `MAV_MODE_FLAG_SAFETY_ARMED`.
    pub armed: bool,
}

/// What [`Companion::poll`] hands the caller.
#[derive(Clone, Copy, Debug)]
pub enum Output<'a> {
    /// A message for the vehicle (a heartbeat: for the vehicle and any
    /// ground station).
    Send(&'a MavMessage),
    /// The report of one step boundary (the MCU sends it on its link as
    /// two `MEMORY_VECT`; the host keeps it in the flight log).
    Record(&'a DecisionRecord),
}

/// Where the flight is, for progress lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Waiting for the vehicle's heartbeat.
    Connecting,
    /// Asking for the position stream.
    RequestingStream,
    /// Waiting for a local position.
    AwaitingPosition,
    /// Waiting for the local frame's origin.
    AwaitingOrigin,
    /// Streaming the start setpoint before OFFBOARD.
    Prestreaming,
    /// Arming and waiting for the heartbeat to show it.
    Arming,
    /// Entering the guided mode and waiting for the heartbeat to show it.
    EnteringGuided,
    /// Taking off and climbing to the start altitude.
    TakingOff,
    /// The decision loop.
    Flying,
    /// Handing the vehicle over.
    HandingOver,
    /// Over.
    Finished,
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
    Finished(FlightEnd),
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
    clock: VehicleClock,
    rebooted: bool,
    stats: TelemetryStats,
    target: Option<Fix>,
    origin: Option<LocalTangentPlane>,
    /// Companion and vehicle time anything valid was last heard from the vehicle.
    last_heard: Option<(u64, Option<u64>)>,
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
            clock: VehicleClock::new(),
            rebooted: false,
            stats: TelemetryStats::default(),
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
    pub fn end(&self) -> Option<FlightEnd> {
        match self.phase {
            Phase::Finished(end) => Some(end),
            _ => None,
        }
    }

    /// Whether the decision loop runs.
    pub fn flying(&self) -> bool {
        self.phase == Phase::Flying
    }

    /// Where the flight is.
    pub fn stage(&self) -> Stage {
        match self.phase {
            Phase::AwaitHeartbeat { .. } => Stage::Connecting,
            Phase::RequestStream => Stage::RequestingStream,
            Phase::AwaitPosition { .. } => Stage::AwaitingPosition,
            Phase::AwaitOrigin { .. } => Stage::AwaitingOrigin,
            Phase::Prestream { .. } => Stage::Prestreaming,
            Phase::Arming | Phase::ConfirmArmed { .. } => Stage::Arming,
            Phase::Guiding | Phase::ConfirmGuided { .. } => Stage::EnteringGuided,
            Phase::TakingOff | Phase::Climbing { .. } => Stage::TakingOff,
            Phase::Flying => Stage::Flying,
            Phase::HandingOver { .. }
            | Phase::ConfirmHandOver { .. }
            | Phase::HoldingLast { .. } => Stage::HandingOver,
            Phase::Finished(_) => Stage::Finished,
        }
    }

    /// The configuration flown.
    pub fn config(&self) -> &CompanionConfig {
        &self.config
    }

    /// From now on, each decision's step is streamed this way.
    pub fn set_shaping(&mut self, shaping: crate::protocol::setpoint::Shaping) {
        self.config.flight.shaping = shaping;
    }

    /// Setpoints sent so far.
    pub fn setpoints_sent(&self) -> u32 {
        self.setpoints_sent
    }

    /// What telemetry refused.
    pub fn stats(&self) -> TelemetryStats {
        self.stats
    }

    /// The autopilot, once its heartbeat came.
    pub fn vehicle(&self) -> Option<VehicleState> {
        self.vehicle
    }

    /// The point the flight starts from and holds before the first
    /// decision (known once a position came), ENU.
    pub fn start(&self) -> [f32; 3] {
        self.start
    }

    /// The vehicle's last position report.
    pub fn position(&self) -> Option<Fix> {
        self.fix
    }

    /// The vehicle's time now, ms (0 before its first position).
    pub fn vehicle_now_ms(&self, now: u64) -> u64 {
        self.clock.now_ms(now).unwrap_or(0)
    }

    /// When [`Companion::poll`] next has something to send (companion
    /// ms): the caller may wait for frames until then.
    pub fn next_due(&self, now: u64) -> u64 {
        let setpoint = self.stream.map_or(u64::MAX, |_| {
            let wait = self
                .schedule
                .next_ms()
                .saturating_sub(self.vehicle_now_ms(now));
            now.saturating_add(self.local_ms(wait))
        });
        match self.end() {
            Some(_) => setpoint,
            None => setpoint.min(self.next_heartbeat),
        }
    }

    /// `vehicle_ms` of vehicle time as companion time.
    fn local_ms(&self, vehicle_ms: u64) -> u64 {
        self.clock.local_ms(vehicle_ms)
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
            match report {
                TargetReport::At(enu) if self.fix.is_some() => {
                    let time_ms = self.vehicle_now_ms(now);
                    self.target = Some(Fix { time_ms, enu });
                }
                TargetReport::WithoutOrigin => {
                    self.stats.target_without_origin =
                        self.stats.target_without_origin.saturating_add(1)
                }
                _ => {}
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
                let enu = enu_from_ned([p.x, p.y, p.z]);
                if !enu.iter().all(|v| v.is_finite()) {
                    return;
                }
                let count = |n: &mut u32| *n = n.saturating_add(1);
                match self.clock.observe(p.time_boot_ms, now) {
                    Stamp::Late => return count(&mut self.stats.late_stamps),
                    Stamp::Implausible => return count(&mut self.stats.implausible_stamps),
                    Stamp::Rebooted => {
                        count(&mut self.stats.reboots);
                        self.rebooted = true;
                    }
                    Stamp::Accepted | Stamp::Resynced => {}
                }
                self.fix = Some(Fix {
                    time_ms: u64::from(p.time_boot_ms),
                    enu,
                });
            }
            MavMessage::COMMAND_ACK(a) => {
                if !self.ack_is_ours(a) {
                    self.stats.acks_not_for_us = self.stats.acks_not_for_us.saturating_add(1);
                    return;
                }
                self.ack = Some((a.command, a.result))
            }
            MavMessage::GPS_GLOBAL_ORIGIN(_) | MavMessage::HOME_POSITION(_) => {
                update_origin(&mut self.origin, message)
            }
            _ => {}
        }
        self.last_heard = Some((now, self.clock.now_ms(now)));
    }

    /// Whether an ack answers us: addressed to us, or to nobody (MAVLink 1
    /// autopilots send them so).
    #[cfg(feature = "std")]
    fn ack_is_ours(&self, a: &mavlink::dialects::common::COMMAND_ACK_DATA) -> bool {
        (a.target_system == 0 || a.target_system == self.config.system_id)
            && (a.target_component == 0 || a.target_component == self.config.component_id)
    }

    /// Without `std` the addressee cannot be read (see the notes).
    #[cfg(not(feature = "std"))]
    fn ack_is_ours(&self, _: &mavlink::dialects::common::COMMAND_ACK_DATA) -> bool {
        true
    }

    /// Nothing valid from the vehicle for `heartbeat_loss_ms` of vehicle
    /// time, or that long of companion time (the machine then stops
    /// commanding).
    pub fn heartbeat_lost(&self, now: u64) -> bool {
        let limit = self.config.heartbeat_loss_ms;
        self.last_heard.is_none_or(|(local, vehicle)| {
            let vehicle_silent = match (self.clock.now_ms(now), vehicle) {
                (Some(t), Some(heard)) => t.saturating_sub(heard) > limit,
                _ => false,
            };
            now.saturating_sub(local) > limit || vehicle_silent
        })
    }

    /// Sends what is due and moves the flight on; `pilot` decides (it
    /// returns the decision and what it cost), `out` sends.
    pub fn poll(
        &mut self,
        now: u64,
        pilot: &mut impl FnMut(u64, &Observation) -> (Decision, u32),
        out: &mut impl FnMut(Output<'_>),
    ) {
        if self.end().is_none() && now >= self.next_heartbeat {
            self.next_heartbeat = now + self.local_ms(HEARTBEAT_MS);
            out(Output::Send(&autopilot::companion_heartbeat()));
        }
        // The phase first: a decision's new setpoint goes out at once and
        // restarts the schedule, rather than after a last copy of the old one.
        self.phase = self.next_phase(now, pilot, out);
        if self.end().is_some() {
            // Ended (yield, loss, hand-over done): not one setpoint more.
            self.stream = None;
        }
        self.send_due_setpoint(now, out);
        if let (Phase::Finished(FlightEnd::Failed(_)), true) = (self.phase, self.armed_by_us) {
            // Gave up: a vehicle still on the ground is disarmed (best effort, once).
            self.armed_by_us = false;
            if self.fix.is_none_or(|f| f.enu[2] < ON_GROUND_M) {
                out(Output::Send(&autopilot::arm(self.config.vehicle, false)));
            }
        }
    }

    fn stream_setpoint(
        &mut self,
        setpoint: Option<Stream>,
        now: u64,
        out: &mut impl FnMut(Output<'_>),
    ) {
        if setpoint != self.stream {
            self.stream = setpoint;
            self.schedule.now();
            self.send_due_setpoint(now, out);
        }
    }

    fn send_due_setpoint(&mut self, now: u64, out: &mut impl FnMut(Output<'_>)) {
        let Some(stream) = self.stream else {
            return;
        };
        let t = self.vehicle_now_ms(now);
        let Some(stamp) = self.schedule.due(t, self.config.setpoint_period_ms) else {
            return;
        };
        out(Output::Send(&setpoint_message(
            self.config.vehicle,
            stamp,
            stream.reference(t),
        )));
        self.setpoints_sent = self.setpoints_sent.wrapping_add(1);
    }
}
