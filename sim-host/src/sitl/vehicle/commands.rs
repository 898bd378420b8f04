//! What the vehicle hears: commands, mode changes, position targets,
//! each answered as the flavour does.

use super::*;
use firmware_core::geometry::Vec2;
use mavlink::dialects::common::{MavCmd, MavResult, COMMAND_ACK_DATA, COMMAND_LONG_DATA};
use mavlink::MavHeader;
use mavlink_bridge::protocol::autopilot::{
    px4_custom_mode, Flavour, ARDUPILOT_MODE_GUIDED, ARDUPILOT_MODE_LAND, ARDUPILOT_MODE_RTL,
    GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID, LOCAL_POSITION_NED_ID, PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD, PX4_SUB_MODE_LAND, PX4_SUB_MODE_RTL,
};
use mavlink_bridge::protocol::setpoint::{requested, Reference};
use mavlink_bridge::MavMessage;
use std::io;
use std::time::{Duration, Instant};

impl Sitl {
    pub(super) fn listen_until(&mut self, due: Instant) -> io::Result<()> {
        loop {
            let mut got = false;
            for i in 0..self.links.len() {
                let frame = match self.links.get_mut(i) {
                    Some(link) => link.recv(Duration::ZERO)?,
                    None => None,
                };
                if let Some(frame) = frame {
                    got = true;
                    self.handle(i, frame.header, &frame.message);
                }
            }
            let now = Instant::now();
            if now >= due {
                return Ok(());
            }
            if !got {
                std::thread::sleep((due - now).min(Duration::from_micros(200)));
            }
        }
    }

    pub(super) fn handle(&mut self, link: usize, from: MavHeader, message: &MavMessage) {
        match message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m)
                if m.target_system == self.options.vehicle_system =>
            {
                self.report.setpoints_received += 1;
                self.last_setpoint_ms = Some(self.t_ms);
                if let Some(reference) = requested(m) {
                    let moving = reference.velocity.is_some_and(|v| v != [0.0; 3]);
                    let first_decision = self.report.episode_start_ms.is_none()
                        && self.ready_since.is_some()
                        && self.guided()
                        && (reference.position != self.start || moving);
                    if first_decision {
                        self.start_episode(u64::from(m.time_boot_ms));
                    }
                    self.position_target(reference);
                }
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == self.options.vehicle_system => {
                self.report.commands_received += 1;
                let result = self.command(c);
                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: u8::try_from(from.system_id).unwrap_or(0),
                    target_component: from.component_id,
                });
                let sent = self
                    .links
                    .get_mut(link)
                    .map(|l| l.send_as(self.options.vehicle_system, 1, &ack));
                if matches!(sent, Some(Err(_))) {
                    self.report.send_errors += 1;
                }
                self.answer_request(link, c);
            }
            _ => {}
        }
    }

    pub(super) fn position_target(&mut self, reference: Reference) {
        let enu = reference.position;
        if !self.guided() {
            return;
        }
        if self.takeoff_to.is_some() {
            if self.position[2] < TAKEOFF_GROUND_M {
                // ArduCopter: a position target ends the take-off sub-mode;
                // position control on the ground does not lift off.
                self.takeoff_to = None;
                self.aim_at(self.position);
                self.requested = Some(enu);
                self.event("take-off cancelled: position target received on the ground");
                return;
            }
            self.takeoff_to = None;
        }
        if self.position[2] <= LANDED_M && self.options.flavour == Flavour::ArduPilot {
            // Position control does nothing on the ground.
            self.requested = Some(enu);
            return;
        }
        self.goal_velocity = reference.velocity;
        if self.dynamics.is_some() {
            // The autopilot's controller flies it; the wind acts on that.
            self.goal = enu;
            self.landing = false;
            self.returning = false;
        } else if self.requested != Some(enu) {
            // A new setpoint: the vehicle reaches it off by this step's
            // wind drift.
            let d = if self.report.episode_start_ms.is_some() {
                self.drift
            } else {
                Vec2::new(0.0, 0.0)
            };
            self.goal = [enu[0] + d.x, enu[1] + d.y, enu[2]];
            self.landing = false;
            self.returning = false;
        }
        self.requested = Some(enu);
    }

    pub(super) fn answer_request(&mut self, link: usize, c: &COMMAND_LONG_DATA) {
        if c.command != MavCmd::MAV_CMD_REQUEST_MESSAGE || !self.ekf_ready() {
            return;
        }
        let message = match c.param1 as u32 {
            GPS_GLOBAL_ORIGIN_ID => self.origin_message(),
            HOME_POSITION_ID => self.home_message(),
            _ => return,
        };
        let system = self.options.vehicle_system;
        if let Some(l) = self.links.get_mut(link) {
            if l.send_as(system, 1, &message).is_err() {
                self.report.send_errors += 1;
            }
        }
    }

    pub(super) fn command(&mut self, c: &COMMAND_LONG_DATA) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let arm = c.param1 == 1.0;
                if arm && !self.ekf_ready() {
                    // ArduPilot's pre-arm checks: "EKF not ready".
                    return MavResult::MAV_RESULT_FAILED;
                }
                self.armed = arm;
                self.landed_since = None;
                if !arm {
                    self.hold_here();
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => self.set_mode_command(c.param2 as u32, c.param3 as u32),
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.armed || !c.param7.is_finite() || c.param7 <= 0.0 {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.aim_at([self.position[0], self.position[1], c.param7]);
                match self.options.flavour {
                    Flavour::Px4 => {
                        self.set_mode(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_TAKEOFF))
                    }
                    Flavour::ArduPilot => {
                        if !self.guided() {
                            return MavResult::MAV_RESULT_FAILED;
                        }
                        self.takeoff_to = Some(c.param7);
                        self.spool_up_until = Some(self.t_ms + TAKEOFF_SPOOL_UP_MS);
                    }
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL if c.param1 as u32 == LOCAL_POSITION_NED_ID => {
                self.stream_every_ms = match c.param2 {
                    us if us < 0.0 => None,
                    0.0 => Some(50),
                    us => Some(((us / 1000.0) as u64).max(self.options.tick_ms)),
                };
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match c.param1 as u32 {
                GPS_GLOBAL_ORIGIN_ID | HOME_POSITION_ID if self.ekf_ready() => {
                    MavResult::MAV_RESULT_ACCEPTED
                }
                GPS_GLOBAL_ORIGIN_ID | HOME_POSITION_ID => MavResult::MAV_RESULT_FAILED,
                _ => MavResult::MAV_RESULT_UNSUPPORTED,
            },
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    pub(super) fn set_mode_command(&mut self, main: u32, sub: u32) -> MavResult {
        let guided = match self.options.flavour {
            Flavour::Px4 => main == PX4_MAIN_MODE_OFFBOARD,
            Flavour::ArduPilot => main == ARDUPILOT_MODE_GUIDED,
        };
        if guided && self.options.refuse_guided_mode {
            return MavResult::MAV_RESULT_DENIED;
        }
        match self.options.flavour {
            Flavour::Px4 => {
                match (main, sub) {
                    (PX4_MAIN_MODE_OFFBOARD, _) => {
                        let streaming = self
                            .last_setpoint_ms
                            .is_some_and(|t| self.t_ms.saturating_sub(t) <= OFFBOARD_LOSS_MS);
                        if !streaming {
                            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                        }
                        if let Some(r) = self.requested {
                            self.aim_at(r);
                        }
                        self.landing = false;
                    }
                    (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LAND) => self.land(),
                    (PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_RTL) => self.return_to_launch(),
                    // AUTO.LOITER, POSCTL and the rest hold here.
                    _ => self.hold_here(),
                }
                self.set_mode(px4_custom_mode(main, sub));
            }
            Flavour::ArduPilot => {
                match main {
                    ARDUPILOT_MODE_GUIDED => {
                        if !self.ekf_ready() {
                            return MavResult::MAV_RESULT_FAILED;
                        }
                        self.hold_here();
                    }
                    ARDUPILOT_MODE_LAND => self.land(),
                    ARDUPILOT_MODE_RTL => self.return_to_launch(),
                    _ => self.hold_here(),
                }
                self.set_mode(main);
            }
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn return_to_launch(&mut self) {
        // Straight home at the RTL altitude, then down.
        self.aim_at([
            self.home[0],
            self.home[1],
            self.position[2].max(RTL_ALTITUDE_M),
        ]);
        self.takeoff_to = None;
        self.landing = false;
        self.returning = true;
    }
}
