//! A companion computer's session with one autopilot: our 1 Hz heartbeat,
//! finding the configured vehicle and its flavour, commands with ack,
//! timeout and retries, the setpoint stream, taking control and handing it
//! back.
//!
//! Taking control, per flavour, as the autopilots document it:
//!
//! - **PX4** (offboard mode guide: "the vehicle must be receiving a stream of
//!   setpoints before entering offboard mode"): `SET_MESSAGE_INTERVAL`
//!   for `LOCAL_POSITION_NED`, wait for a position, stream the start
//!   setpoint for a second, arm, `OFFBOARD` (confirmed by the heartbeat);
//!   the stream's altitude is the take-off.
//! - **ArduPilot** (copter guided-mode guide: "take off with
//!   `MAV_CMD_NAV_TAKEOFF`, then send position targets"): wait, with
//!   progress, until the vehicle reports a local position (its EKF has an
//!   origin), `GUIDED` (confirmed), arm (retried while pre-arm checks
//!   refuse), `MAV_CMD_NAV_TAKEOFF` (retried while refused), and **no
//!   position target until the take-off altitude is reached**: a target
//!   received on the ground ends the take-off sub-mode and the copter stays
//!   down, then disarms.
//!
//! If the bridge armed the vehicle and gives up before it is under control
//! it disarms it while it is still on the ground. Every wait has a
//! deadline; nothing here blocks forever. Time comes from the endpoint's
//! clock, so all of this runs on a fake clock in tests.

use crate::autopilot::{
    self, EndAction, Flavour, Target, GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID, LOCAL_POSITION_NED_ID,
};
use crate::clock::SharedClock;
use crate::endpoint::Endpoint;
use crate::setpoint::{setpoint_message, SendSchedule, Stream};
use crate::telemetry::{TargetSource, Telemetry, VehicleStatus};
use crate::MavMessage;
use mavlink::dialects::common::{MavCmd, MavResult};
use std::fmt;
use std::io;
use std::time::{Duration, Instant};

/// Below this height (m above the start) the vehicle is on the ground.
pub const ON_GROUND_M: f32 = 0.5;
/// The take-off is done within this of the start altitude, m.
const TAKEOFF_TOLERANCE_M: f32 = 0.5;
/// How long a mode or arming change may take to show in the heartbeat
/// (five heartbeats at 1 Hz, for a lossy link), vehicle time.
const MODE_CONFIRM_WAIT: Duration = Duration::from_secs(5);
/// Longest wait between two looks at the link, wall.
const MAX_SLICE: Duration = Duration::from_millis(5);

/// Timing and identity of a session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SessionConfig {
    /// Our system id (a companion shares its vehicle's, by convention).
    pub system_id: u8,
    /// Our component id (191: `MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The vehicle flown: system id.
    pub vehicle_system: u8,
    /// The vehicle flown: component id (1: `MAV_COMP_ID_AUTOPILOT1`).
    pub vehicle_component: u8,
    /// The target's system id.
    pub target_system: u8,
    /// Which messages of the target's are its position.
    pub target_source: TargetSource,
    /// How long to wait for the vehicle's first heartbeat (wall).
    pub heartbeat_wait: Duration,
    /// How long to wait for a usable position, origin and arming (wall; an
    /// ArduPilot EKF needs tens of seconds after boot).
    pub position_wait: Duration,
    /// How long the take-off may take (wall).
    pub takeoff_wait: Duration,
    /// How long to wait for each `COMMAND_ACK`, in vehicle time (a SITL at
    /// 10× answers ten times as fast).
    pub ack_timeout: Duration,
    /// Tries per command.
    pub command_tries: u32,
    /// Setpoint re-send period, vehicle ms (PX4 leaves OFFBOARD below 2 Hz).
    pub setpoint_period_ms: u64,
    /// Requested `LOCAL_POSITION_NED` rate, Hz.
    pub position_rate_hz: u32,
    /// Vehicle time without any valid frame from the vehicle after which it
    /// is lost, ms (also as bridge time, for a vehicle whose clock stopped).
    pub heartbeat_loss_ms: u64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            vehicle_system: 1,
            vehicle_component: 1,
            target_system: 2,
            target_source: TargetSource::Global,
            heartbeat_wait: Duration::from_secs(10),
            position_wait: Duration::from_secs(180),
            takeoff_wait: Duration::from_secs(60),
            // MAVSDK's timeout; enough tries that a link losing 30 % each
            // way loses a command once in a thousand (0.51¹⁰).
            ack_timeout: Duration::from_millis(500),
            command_tries: 10,
            setpoint_period_ms: 50,
            position_rate_hz: 20,
            heartbeat_loss_ms: 3000,
        }
    }
}

/// Why the session could not go on.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The link failed.
    #[error("link: {0}")]
    Io(#[from] io::Error),
    /// No heartbeat from the configured vehicle.
    #[error("no PX4 or ArduPilot heartbeat from system {system} component {component} within {waited:?}{heard}")]
    NoHeartbeat {
        /// The vehicle's system id.
        system: u8,
        /// Its component id.
        component: u8,
        /// How long.
        waited: Duration,
        /// Who was heard instead, as text.
        heard: String,
    },
    /// No ack after every try.
    #[error("{command:?}: no COMMAND_ACK after {tries} tries")]
    NoAck {
        /// The command.
        command: MavCmd,
        /// Tries made.
        tries: u32,
    },
    /// The autopilot refused.
    #[error("{command:?} refused: {result:?}")]
    Refused {
        /// The command.
        command: MavCmd,
        /// Its result.
        result: MavResult,
    },
    /// The mode did not show in the heartbeat.
    #[error("{wanted} not confirmed by the heartbeat (custom_mode {custom_mode:#x})")]
    ModeNotConfirmed {
        /// The mode asked for.
        wanted: &'static str,
        /// What the heartbeat says.
        custom_mode: u32,
    },
    /// No position report.
    #[error("no LOCAL_POSITION_NED from the vehicle within {0:?} (its EKF has no position yet?)")]
    NoPosition(Duration),
    /// No origin for a global target.
    #[error("no GPS_GLOBAL_ORIGIN or HOME_POSITION from the vehicle within {0:?}: cannot place a GLOBAL_POSITION_INT target (use --target-frame local-ned for a simulator sharing the vehicle's origin)")]
    NoOrigin(Duration),
    /// The vehicle did not reach the start altitude.
    #[error("take-off to {altitude_m} m not reached within {waited:?} (at {at_m:.1} m)")]
    TakeoffTimeout {
        /// Start altitude.
        altitude_m: f32,
        /// Last altitude.
        at_m: f32,
        /// How long.
        waited: Duration,
    },
    /// The arm command was accepted but the heartbeat never said armed.
    #[error("arming accepted but not confirmed by the heartbeat within 5 s")]
    ArmNotConfirmed,
    /// The vehicle disarmed while the bridge was taking control.
    #[error("the vehicle disarmed during take-off")]
    DisarmedDuringTakeoff,
    /// Someone else changed the mode while the bridge was taking control.
    #[error("the mode changed to {custom_mode:#x} during take-off; the bridge yields")]
    ModeChangedDuringTakeoff {
        /// The new mode.
        custom_mode: u32,
    },
    /// The autopilot's heartbeat stopped.
    #[error("autopilot heartbeat lost")]
    HeartbeatLost,
}

/// Progress lines for long waits.
pub struct Progress(Box<dyn FnMut(&str) + Send>);

impl Progress {
    /// Calls `f` with each line.
    pub fn new(f: impl FnMut(&str) + Send + 'static) -> Self {
        Self(Box::new(f))
    }
}

impl fmt::Debug for Progress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Progress(..)")
    }
}

/// A session with one autopilot.
#[derive(Debug)]
pub struct Session {
    endpoint: Endpoint,
    /// What the vehicle and the target report.
    pub telemetry: Telemetry,
    config: SessionConfig,
    clock: SharedClock,
    progress: Option<Progress>,
    next_heartbeat: Instant,
    stream: Option<Stream>,
    schedule: SendSchedule,
    setpoints_sent: u64,
    armed_by_us: bool,
}

impl Session {
    /// Starts sending our heartbeat on `endpoint` and waits for the
    /// configured vehicle's.
    pub fn connect(endpoint: Endpoint, config: SessionConfig) -> Result<Self, SessionError> {
        Self::connect_with_progress(endpoint, config, None)
    }

    /// As [`Session::connect`], reporting long waits to `progress`.
    pub fn connect_with_progress(
        endpoint: Endpoint,
        config: SessionConfig,
        progress: Option<Progress>,
    ) -> Result<Self, SessionError> {
        let clock = endpoint.clock().clone();
        let own = (config.system_id, config.component_id);
        let vehicle = (config.vehicle_system, config.vehicle_component);
        let mut s = Self {
            endpoint,
            telemetry: Telemetry::new(own, vehicle, config.target_system, config.target_source),
            config,
            next_heartbeat: clock.now(),
            clock,
            progress,
            stream: None,
            schedule: SendSchedule::default(),
            setpoints_sent: 0,
            armed_by_us: false,
        };
        if !s.wait_until(config.heartbeat_wait, |t| t.vehicle.is_some())? {
            let heard: Vec<String> = s
                .endpoint
                .routes()
                .iter()
                .map(|r| match r.address {
                    Some(a) => format!("{}:{} from {a}", r.system, r.component),
                    None => format!("{}:{}", r.system, r.component),
                })
                .collect();
            let mut heard = if heard.is_empty() {
                String::new()
            } else {
                format!(" (heard {})", heard.join(", "))
            };
            // Signing refuses frames before anyone is heard: say so, or the
            // line reads as silence.
            let stats = s.endpoint.stats();
            if stats.unsigned > 0 {
                heard.push_str(&format!(
                    "; {} unsigned frames were refused: is signing set up on the autopilot?",
                    stats.unsigned
                ));
            }
            if stats.bad_signature > 0 {
                heard.push_str(&format!(
                    "; {} frames signed with another key were refused: does the autopilot use the same key?",
                    stats.bad_signature
                ));
            }
            return Err(SessionError::NoHeartbeat {
                system: vehicle.0,
                component: vehicle.1,
                waited: config.heartbeat_wait,
                heard,
            });
        }
        Ok(s)
    }

    /// The autopilot (known once connected).
    pub fn vehicle(&self) -> Option<VehicleStatus> {
        self.telemetry.vehicle
    }

    /// The endpoint (for its counts).
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// The endpoint, to flush its log.
    pub fn endpoint_mut(&mut self) -> &mut Endpoint {
        &mut self.endpoint
    }

    /// Setpoints sent so far.
    pub fn setpoints_sent(&self) -> u64 {
        self.setpoints_sent
    }

    /// The session's configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// The session's clock.
    pub fn clock(&self) -> &SharedClock {
        &self.clock
    }

    /// The vehicle's time now, ms (0 before its first stamp).
    pub fn vehicle_now_ms(&self) -> u64 {
        self.telemetry.clock.now_ms(self.clock.now()).unwrap_or(0)
    }

    /// `d` of vehicle time as bridge time, at the rate the vehicle's clock
    /// runs (1 until it is measured).
    fn vehicle_time(&self, d: Duration) -> Duration {
        d.div_f64(self.telemetry.clock.rate().max(1.0))
    }

    fn target(&self) -> Target {
        Target {
            system: self.config.vehicle_system,
            component: self.config.vehicle_component,
        }
    }

    /// A progress line (nothing without a progress sink).
    pub(crate) fn say(&mut self, line: &str) {
        if let Some(p) = &mut self.progress {
            (p.0)(line);
        }
    }

    /// Streams `setpoint` every `setpoint_period_ms` of vehicle time from
    /// now on; `None` stops the stream.
    pub fn stream_setpoint(&mut self, setpoint: Option<Stream>) -> io::Result<()> {
        let changed = setpoint != self.stream;
        self.stream = setpoint;
        if changed {
            self.schedule.now();
            self.send_due_setpoint()?;
        }
        Ok(())
    }

    /// What is being streamed.
    pub fn streaming(&self) -> Option<Stream> {
        self.stream
    }

    fn send_due_setpoint(&mut self) -> io::Result<()> {
        let Some(stream) = self.stream else {
            return Ok(());
        };
        let now_ms = self.vehicle_now_ms();
        let Some(stamp) = self.schedule.due(now_ms, self.config.setpoint_period_ms) else {
            return Ok(());
        };
        let message = setpoint_message(self.target(), stamp, stream.reference(now_ms));
        let t = self.target();
        if self.endpoint.send_to(t.system, t.component, &message)? {
            self.setpoints_sent += 1;
        }
        Ok(())
    }

    fn send_heartbeat(&mut self) -> io::Result<()> {
        let now = self.clock.now();
        if now < self.next_heartbeat {
            return Ok(());
        }
        // 1 Hz of vehicle time (a fast SITL counts companion heartbeats in its time).
        let rate = self.telemetry.clock.rate().max(1.0);
        self.next_heartbeat = now + Duration::from_secs_f64(1.0 / rate);
        let vehicle = (self.config.vehicle_system, self.config.vehicle_component);
        let heartbeat = autopilot::companion_heartbeat();
        self.endpoint
            .send_where(&heartbeat, |r| (r.system, r.component) == vehicle || r.gcs)?;
        Ok(())
    }

    /// Wall time until the next setpoint or heartbeat is due.
    fn until_due(&self) -> Duration {
        let now = self.clock.now();
        let heartbeat = self.next_heartbeat.saturating_duration_since(now);
        let setpoint = match self.stream {
            Some(_) => {
                let ms = self
                    .schedule
                    .next_ms()
                    .saturating_sub(self.vehicle_now_ms());
                Duration::from_secs_f64(ms as f64 / 1000.0 / self.telemetry.clock.rate())
            }
            None => MAX_SLICE,
        };
        heartbeat.min(setpoint)
    }

    /// Handles what arrives within `timeout` (returning after the first
    /// frame), keeping the heartbeat and the setpoint stream going.
    pub fn pump(&mut self, timeout: Duration) -> io::Result<bool> {
        self.send_heartbeat()?;
        self.send_due_setpoint()?;
        let slice = timeout.min(MAX_SLICE).min(self.until_due());
        let frame = self.endpoint.recv(slice)?;
        if let Some(f) = &frame {
            self.telemetry.update(f, self.clock.now());
        }
        Ok(frame.is_some())
    }

    /// Pumps until `done` holds or `timeout` (wall) passes; says which.
    pub fn wait_until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&Telemetry) -> bool,
    ) -> Result<bool, SessionError> {
        let deadline = self.clock.now() + timeout;
        while !done(&self.telemetry) {
            let now = self.clock.now();
            if now >= deadline {
                return Ok(false);
            }
            self.pump(deadline - now)?;
        }
        Ok(true)
    }

    /// Pumps for `duration` of vehicle time (at most `limit` of wall time).
    fn wait_vehicle_ms(&mut self, duration_ms: u64, limit: Duration) -> Result<(), SessionError> {
        let until = self.vehicle_now_ms() + duration_ms;
        let clock = self.clock.clone();
        self.wait_until(limit, |t| t.clock.now_ms(clock.now()).unwrap_or(0) >= until)?;
        Ok(())
    }

    /// Whether the vehicle is lost: `heartbeat_loss_ms` of vehicle time, or
    /// that long of bridge time, without any valid frame from it.
    pub fn heartbeat_lost(&self) -> bool {
        let now = self.clock.now();
        let limit = self.config.heartbeat_loss_ms;
        let silent = self
            .telemetry
            .last_heard
            .is_none_or(|t| now.saturating_duration_since(t) > Duration::from_millis(limit));
        let vehicle_late = match (
            self.telemetry.clock.now_ms(now),
            self.telemetry.last_heard_ms,
        ) {
            (Some(t), Some(heard)) => t.saturating_sub(heard) > limit,
            _ => false,
        };
        silent || vehicle_late
    }

    /// Sends `message` (a `COMMAND_LONG`) until acked; `Ok` only for
    /// `MAV_RESULT_ACCEPTED` (or `IN_PROGRESS`).
    pub fn command(&mut self, command: MavCmd, message: &MavMessage) -> Result<(), SessionError> {
        let tries = self.config.command_tries.max(1);
        self.telemetry.acks.retain(|a| a.command != command);
        let t = self.target();
        let mut message = message.clone();
        for attempt in 0..tries {
            // The command protocol numbers retransmissions in `confirmation`.
            if let MavMessage::COMMAND_LONG(c) = &mut message {
                c.confirmation = u8::try_from(attempt).unwrap_or(u8::MAX);
            }
            self.endpoint.send_to(t.system, t.component, &message)?;
            let mut ack = None;
            self.wait_until(self.vehicle_time(self.config.ack_timeout), |t| {
                ack = t.acks.iter().find(|a| a.command == command).copied();
                ack.is_some()
            })?;
            if let Some(a) = ack {
                self.telemetry.take_ack(command);
                return match a.result {
                    MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => Ok(()),
                    result => Err(SessionError::Refused { command, result }),
                };
            }
        }
        Err(SessionError::NoAck { command, tries })
    }

    /// Sends `command` while the autopilot refuses it, once a second, until
    /// `limit` (wall) has passed.
    fn command_until_accepted(
        &mut self,
        command: MavCmd,
        message: &MavMessage,
        limit: Duration,
    ) -> Result<(), SessionError> {
        let deadline = self.clock.now() + limit;
        loop {
            match self.command(command, message) {
                Err(SessionError::Refused { result, .. }) if self.clock.now() < deadline => {
                    self.say(&format!("{command:?} refused ({result:?}); retrying"));
                    let clock = self.clock.clone();
                    let pause = self.vehicle_time(Duration::from_secs(1));
                    let retry_at = clock.now() + pause;
                    self.wait_until(pause, |_| clock.now() >= retry_at)?;
                }
                other => return other,
            }
        }
    }

    /// Arms, takes off to `altitude_m` above the first position report and
    /// enters the guided mode of the autopilot's flavour (see the module
    /// notes). Returns the start position (ENU) the vehicle holds. On
    /// failure after arming, a vehicle still on the ground is disarmed.
    pub fn take_control(&mut self, altitude_m: f32) -> Result<[f32; 3], SessionError> {
        let result = self.take_control_inner(altitude_m);
        if result.is_err() && self.armed_by_us {
            let on_ground = self
                .telemetry
                .position
                .is_none_or(|p| p.enu[2] < ON_GROUND_M);
            if on_ground {
                self.stream = None;
                let t = self.target();
                // Best effort: the error that brought us here is the one to report.
                let _ = self.command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    &autopilot::arm(t, false),
                );
                self.say("gave up on the ground: disarmed the vehicle");
            }
        }
        result
    }

    fn take_control_inner(&mut self, altitude_m: f32) -> Result<[f32; 3], SessionError> {
        let flavour = self
            .vehicle()
            .map(|v| v.flavour)
            .ok_or(SessionError::HeartbeatLost)?;
        let target = self.target();
        let interval_us = 1_000_000 / self.config.position_rate_hz.max(1);
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            &autopilot::message_interval(target, LOCAL_POSITION_NED_ID, interval_us),
        )?;
        self.wait_for_position()?;
        if self.config.target_source == TargetSource::Global {
            self.wait_for_origin()?;
        }
        let here = self.telemetry.position.map_or([0.0; 3], |p| p.enu);
        let start = [here[0], here[1], altitude_m];
        match flavour {
            Flavour::Px4 => {
                self.stream_setpoint(Some(Stream::Hold(start)))?;
                self.wait_vehicle_ms(1000, Duration::from_secs(5))?;
                self.arm()?;
                self.enter_guided(flavour)?;
            }
            Flavour::ArduPilot => {
                self.enter_guided(flavour)?;
                self.arm()?;
                self.command_until_accepted(
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    &autopilot::takeoff(target, altitude_m),
                    Duration::from_secs(10),
                )?;
            }
        }
        let wait = self.config.takeoff_wait;
        let deadline = self.clock.now() + wait;
        loop {
            let t = &self.telemetry;
            if let Some(v) = t.vehicle {
                if !v.armed {
                    return Err(SessionError::DisarmedDuringTakeoff);
                }
                if !flavour.is_guided(v.custom_mode) {
                    return Err(SessionError::ModeChangedDuringTakeoff {
                        custom_mode: v.custom_mode,
                    });
                }
            }
            if t.position
                .is_some_and(|p| (p.enu[2] - altitude_m).abs() < TAKEOFF_TOLERANCE_M)
            {
                break;
            }
            if self.heartbeat_lost() {
                return Err(SessionError::HeartbeatLost);
            }
            let now = self.clock.now();
            if now >= deadline {
                return Err(SessionError::TakeoffTimeout {
                    altitude_m,
                    at_m: self.telemetry.position.map_or(f32::NAN, |p| p.enu[2]),
                    waited: wait,
                });
            }
            self.pump(deadline - now)?;
        }
        // ArduPilot: only now, in the air, the position target.
        self.stream_setpoint(Some(Stream::Hold(start)))?;
        Ok(start)
    }

    fn arm(&mut self) -> Result<(), SessionError> {
        let message = autopilot::arm(self.target(), true);
        self.command_until_accepted(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            &message,
            Duration::from_secs(10),
        )?;
        self.armed_by_us = true;
        // Later checks read "disarmed" from the heartbeat: wait until it
        // says armed.
        let confirmed = self.wait_until(self.vehicle_time(MODE_CONFIRM_WAIT), |t| {
            t.vehicle.is_some_and(|v| v.armed)
        })?;
        if confirmed {
            Ok(())
        } else {
            Err(SessionError::ArmNotConfirmed)
        }
    }

    fn wait_for_position(&mut self) -> Result<(), SessionError> {
        let wait = self.config.position_wait;
        let deadline = self.clock.now() + wait;
        let mut next_note = self.clock.now() + Duration::from_secs(5);
        let started = self.clock.now();
        while self.telemetry.position.is_none() {
            let now = self.clock.now();
            if now >= deadline {
                return Err(SessionError::NoPosition(wait));
            }
            if now >= next_note {
                next_note = now + Duration::from_secs(5);
                let fix = self
                    .telemetry
                    .gps_fix
                    .map_or("no GPS_RAW_INT yet".to_string(), |f| format!("GPS {f:?}"));
                let line = format!(
                    "waiting for a local position from the vehicle: {:.0} s of {:.0} s ({fix})",
                    (now - started).as_secs_f64(),
                    wait.as_secs_f64()
                );
                self.say(&line);
            }
            self.pump(deadline - now)?;
        }
        Ok(())
    }

    fn wait_for_origin(&mut self) -> Result<(), SessionError> {
        let target = self.target();
        let wait = self.config.position_wait.min(Duration::from_secs(30));
        let deadline = self.clock.now() + wait;
        let mut next_request = self.clock.now();
        let mut ask_home = false;
        while self.telemetry.origin.is_none() {
            let now = self.clock.now();
            if now >= deadline {
                return Err(SessionError::NoOrigin(wait));
            }
            if now >= next_request {
                next_request = now + Duration::from_secs(2);
                let id = if ask_home {
                    HOME_POSITION_ID
                } else {
                    GPS_GLOBAL_ORIGIN_ID
                };
                ask_home = !ask_home;
                // Unsupported or refused requests are answered by the other message.
                let _ = self.endpoint.send_to(
                    target.system,
                    target.component,
                    &autopilot::request_message(target, id),
                );
            }
            self.pump(deadline - now)?;
        }
        Ok(())
    }

    fn enter_guided(&mut self, flavour: Flavour) -> Result<(), SessionError> {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            &flavour.set_guided_mode(self.target()),
        )?;
        let confirmed = self.wait_until(self.vehicle_time(MODE_CONFIRM_WAIT), |t| {
            t.vehicle.is_some_and(|v| flavour.is_guided(v.custom_mode))
        })?;
        if confirmed {
            Ok(())
        } else {
            Err(SessionError::ModeNotConfirmed {
                wanted: flavour.guided_mode_name(),
                custom_mode: self.vehicle().map_or(0, |v| v.custom_mode),
            })
        }
    }

    /// Hands the vehicle over at the end of a flight, before the stream
    /// stops, so that no autopilot failsafe fires: `action`'s mode,
    /// confirmed by the heartbeat (ArduPilot's hold stays in GUIDED at the
    /// last reported position). Returns the mode's name.
    pub fn hand_over(&mut self, action: EndAction) -> Result<&'static str, SessionError> {
        let flavour = self
            .vehicle()
            .map(|v| v.flavour)
            .ok_or(SessionError::HeartbeatLost)?;
        let Some(mode) = flavour.end_custom_mode(action) else {
            let here = self.telemetry.position.map(|p| p.enu);
            if here.is_some() {
                self.stream_setpoint(here.map(Stream::Hold))?;
            }
            // A few setpoints at the last report, then silence: GUIDED holds it.
            self.wait_vehicle_ms(4 * self.config.setpoint_period_ms, Duration::from_secs(1))?;
            self.stream_setpoint(None)?;
            return Ok("GUIDED (holding the last reported position)");
        };
        let name = match action {
            EndAction::Hold => "hold",
            EndAction::Land => "land",
            EndAction::Rtl => "return to launch",
        };
        let result = self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            &flavour.set_custom_mode(self.target(), mode),
        );
        let confirmed = result.is_ok()
            && self.wait_until(self.vehicle_time(MODE_CONFIRM_WAIT), |t| {
                t.vehicle
                    .is_some_and(|v| flavour.is_mode(v.custom_mode, mode))
            })?;
        self.stream_setpoint(None)?;
        result?;
        if confirmed {
            Ok(name)
        } else {
            Err(SessionError::ModeNotConfirmed {
                wanted: name,
                custom_mode: self.vehicle().map_or(0, |v| v.custom_mode),
            })
        }
    }
}
