//! A companion computer's session with one autopilot: our 1 Hz heartbeat,
//! finding the autopilot and its flavour, commands with ack, timeout and
//! retries, the setpoint stream, and taking control (arm, take-off, guided
//! mode confirmed from the heartbeat, not from the ack alone).
//!
//! Every wait has a deadline; nothing here blocks forever.

use crate::autopilot::{self, Flavour, Target, LOCAL_POSITION_NED_ID};
use crate::endpoint::Endpoint;
use crate::setpoint::position_target;
use crate::telemetry::{Telemetry, VehicleStatus};
use crate::MavMessage;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, HEARTBEAT_DATA,
};
use std::io;
use std::time::{Duration, Instant};

/// Timing and identity of a session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SessionConfig {
    /// Our system id (a companion shares its vehicle's, by convention).
    pub system_id: u8,
    /// Our component id (191: `MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The target's system id (its `LOCAL_POSITION_NED` is the target report).
    pub target_system: u8,
    /// How long to wait for the autopilot's first heartbeat (wall).
    pub heartbeat_wait: Duration,
    /// How long to wait for each `COMMAND_ACK` (wall).
    pub ack_timeout: Duration,
    /// Tries per command.
    pub command_tries: u32,
    /// Setpoint re-send period, vehicle ms (PX4 leaves OFFBOARD below 2 Hz).
    pub setpoint_period_ms: u64,
    /// Requested `LOCAL_POSITION_NED` rate, Hz.
    pub position_rate_hz: u32,
    /// Vehicle time without an autopilot heartbeat after which it is lost, ms.
    pub heartbeat_loss_ms: u64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            target_system: 2,
            heartbeat_wait: Duration::from_secs(10),
            ack_timeout: Duration::from_millis(1000),
            command_tries: 3,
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
    /// No autopilot heartbeat.
    #[error("no PX4 or ArduPilot heartbeat within {0:?}")]
    NoHeartbeat(Duration),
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
    #[error("no LOCAL_POSITION_NED from the vehicle within {0:?}")]
    NoPosition(Duration),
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
    /// The autopilot's heartbeat stopped.
    #[error("autopilot heartbeat lost")]
    HeartbeatLost,
}

/// A session with one autopilot.
#[derive(Debug)]
pub struct Session {
    endpoint: Endpoint,
    /// What the vehicle and the target report.
    pub telemetry: Telemetry,
    config: SessionConfig,
    next_heartbeat: Instant,
    stream: Option<[f32; 3]>,
    next_setpoint_ms: u64,
    setpoints_sent: u64,
}

impl Session {
    /// Starts sending our heartbeat on `endpoint` and waits for an
    /// autopilot's.
    pub fn connect(endpoint: Endpoint, config: SessionConfig) -> Result<Self, SessionError> {
        let mut s = Self {
            endpoint,
            telemetry: Telemetry::new(config.target_system),
            config,
            next_heartbeat: Instant::now(),
            stream: None,
            next_setpoint_ms: 0,
            setpoints_sent: 0,
        };
        if !s.wait_until(config.heartbeat_wait, |t| t.vehicle.is_some())? {
            return Err(SessionError::NoHeartbeat(config.heartbeat_wait));
        }
        Ok(s)
    }

    /// The autopilot (known once connected).
    pub fn vehicle(&self) -> Option<VehicleStatus> {
        self.telemetry.vehicle
    }

    /// The endpoint (for its drop counts).
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// Setpoints sent so far.
    pub fn setpoints_sent(&self) -> u64 {
        self.setpoints_sent
    }

    /// The session's configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    fn target(&self) -> Target {
        let v = self.telemetry.vehicle;
        Target {
            system: v.map_or(1, |v| v.system),
            component: v.map_or(1, |v| v.component),
        }
    }

    /// Streams `setpoint` (ENU) every `setpoint_period_ms` of vehicle time
    /// from now on; `None` stops the stream.
    pub fn stream_setpoint(&mut self, setpoint: Option<[f32; 3]>) -> io::Result<()> {
        let changed = setpoint != self.stream;
        self.stream = setpoint;
        if changed {
            self.next_setpoint_ms = 0;
            self.send_due_setpoint()?;
        }
        Ok(())
    }

    fn send_due_setpoint(&mut self) -> io::Result<()> {
        let Some(enu) = self.stream else {
            return Ok(());
        };
        let now = self.telemetry.clock.now_ms(Instant::now()).unwrap_or(0);
        if now < self.next_setpoint_ms {
            return Ok(());
        }
        self.next_setpoint_ms = now + self.config.setpoint_period_ms;
        let message = position_target(self.target(), now as u32, enu);
        if self.endpoint.send(&message)? {
            self.setpoints_sent += 1;
        }
        Ok(())
    }

    fn send_heartbeat(&mut self) -> io::Result<()> {
        let now = Instant::now();
        if now < self.next_heartbeat {
            return Ok(());
        }
        // 1 Hz of vehicle time (a fast SITL counts companion heartbeats in its time).
        let rate = self.telemetry.clock.rate().max(1.0);
        self.next_heartbeat = now + Duration::from_secs_f64(1.0 / rate);
        self.endpoint.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))?;
        Ok(())
    }

    /// Handles what arrives within `timeout` (returning after the first
    /// frame), keeping the heartbeat and the setpoint stream going.
    pub fn pump(&mut self, timeout: Duration) -> io::Result<bool> {
        self.send_heartbeat()?;
        self.send_due_setpoint()?;
        let slice = timeout.min(Duration::from_millis(5));
        let frame = self.endpoint.recv(slice)?;
        if let Some(f) = &frame {
            self.telemetry.update(f, Instant::now());
        }
        Ok(frame.is_some())
    }

    /// Pumps until `done` holds or `timeout` (wall) passes; says which.
    pub fn wait_until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&Telemetry) -> bool,
    ) -> Result<bool, SessionError> {
        let deadline = Instant::now() + timeout;
        while !done(&self.telemetry) {
            let now = Instant::now();
            if now >= deadline {
                return Ok(false);
            }
            self.pump(deadline - now)?;
        }
        Ok(true)
    }

    /// Whether the autopilot's heartbeat is lost: `heartbeat_loss_ms` of
    /// vehicle time without one, or that long of wall time without hearing
    /// anything at all.
    pub fn heartbeat_lost(&self) -> bool {
        let now = Instant::now();
        let limit = self.config.heartbeat_loss_ms;
        let silent = self
            .telemetry
            .last_heard
            .is_none_or(|t| now.duration_since(t) > Duration::from_millis(limit));
        let vehicle_late = match (
            self.telemetry.clock.now_ms(now),
            self.telemetry.last_heartbeat_ms,
        ) {
            (Some(t), Some(hb)) => t.saturating_sub(hb) > limit,
            _ => false,
        };
        silent || vehicle_late
    }

    /// Sends `message` (a `COMMAND_LONG`) until acked; `Ok` only for
    /// `MAV_RESULT_ACCEPTED`.
    pub fn command(&mut self, command: MavCmd, message: &MavMessage) -> Result<(), SessionError> {
        let tries = self.config.command_tries.max(1);
        self.telemetry.acks.retain(|a| a.command != command);
        for _ in 0..tries {
            self.endpoint.send(message)?;
            let mut ack = None;
            self.wait_until(self.config.ack_timeout, |t| {
                ack = t.acks.iter().find(|a| a.command == command).copied();
                ack.is_some()
            })?;
            if let Some(a) = ack {
                self.telemetry.take_ack(command);
                return match a.result {
                    MavResult::MAV_RESULT_ACCEPTED => Ok(()),
                    MavResult::MAV_RESULT_IN_PROGRESS => Ok(()),
                    result => Err(SessionError::Refused { command, result }),
                };
            }
        }
        Err(SessionError::NoAck { command, tries })
    }

    /// Arms, takes off to `altitude_m` above the first position report and
    /// enters the guided mode of the autopilot's flavour:
    ///
    /// - PX4: setpoints stream for a second first (PX4 refuses OFFBOARD
    ///   otherwise), arm, OFFBOARD, then the stream's own altitude is the
    ///   take-off;
    /// - ArduPilot: GUIDED, arm, `MAV_CMD_NAV_TAKEOFF` retried while refused
    ///   (no EKF position yet), then wait for the altitude.
    ///
    /// Returns the start position (ENU) the vehicle holds.
    pub fn take_control(&mut self, altitude_m: f32) -> Result<[f32; 3], SessionError> {
        let flavour = self
            .vehicle()
            .map(|v| v.flavour)
            .ok_or(SessionError::NoHeartbeat(self.config.heartbeat_wait))?;
        let target = self.target();
        let interval_us = 1_000_000 / self.config.position_rate_hz.max(1);
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            &autopilot::message_interval(target, LOCAL_POSITION_NED_ID, interval_us),
        )?;
        let wait = Duration::from_secs(5);
        if !self.wait_until(wait, |t| t.position.is_some())? {
            return Err(SessionError::NoPosition(wait));
        }
        let here = self.telemetry.position.map_or([0.0; 3], |p| p.enu);
        let start = [here[0], here[1], altitude_m];
        match flavour {
            Flavour::Px4 => {
                self.stream_setpoint(Some(start))?;
                let warm_up = self.telemetry.clock.now_ms(Instant::now()).unwrap_or(0) + 1000;
                self.wait_until(Duration::from_secs(5), |t| {
                    t.clock.now_ms(Instant::now()).unwrap_or(0) >= warm_up
                })?;
                self.command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    &autopilot::arm(target, true),
                )?;
                self.enter_guided(flavour)?;
            }
            Flavour::ArduPilot => {
                self.enter_guided(flavour)?;
                self.command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    &autopilot::arm(target, true),
                )?;
                let mut tries = 0;
                loop {
                    match self.command(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        &autopilot::takeoff(target, altitude_m),
                    ) {
                        Ok(()) => break,
                        Err(SessionError::Refused { .. }) if tries < 10 => {
                            tries += 1;
                            self.wait_until(Duration::from_secs(1), |_| false)?;
                        }
                        Err(e) => return Err(e),
                    }
                }
                self.stream_setpoint(Some(start))?;
            }
        }
        let wait = Duration::from_secs(60);
        let reached = self.wait_until(wait, |t| {
            t.position
                .is_some_and(|p| (p.enu[2] - altitude_m).abs() < 0.5)
        })?;
        if !reached {
            return Err(SessionError::TakeoffTimeout {
                altitude_m,
                at_m: self.telemetry.position.map_or(f32::NAN, |p| p.enu[2]),
                waited: wait,
            });
        }
        Ok(start)
    }

    fn enter_guided(&mut self, flavour: Flavour) -> Result<(), SessionError> {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            &flavour.set_guided_mode(self.target()),
        )?;
        let confirmed = self.wait_until(Duration::from_secs(3), |t| {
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
}
