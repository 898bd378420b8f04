//! A software-in-the-loop vehicle: the subset of PX4 the bridge uses, over
//! real MAVLink links, flying the simulator's world.
//!
//! It speaks as system 1 (a PX4 quadrotor) and as the target's system
//! (a ground rover reporting `LOCAL_POSITION_NED`), and honours:
//! HEARTBEAT out at 1 Hz; `COMMAND_LONG` arm/disarm, `DO_SET_MODE`,
//! `NAV_TAKEOFF` and `SET_MESSAGE_INTERVAL` with `COMMAND_ACK`; nothing streams
//! until asked (as ArduPilot); OFFBOARD only while setpoints stream, and left
//! for AUTO_LOITER when they stop for 500 ms (as PX4); position-only
//! `SET_POSITION_TARGET_LOCAL_NED` flown in OFFBOARD.
//!
//! Dynamics: the vehicle flies to its setpoint in a straight line at
//! `max_speed_mps`, arriving within a step. The wind is the simulator's: each
//! step's drift, drawn from the same stream, is the error with which the
//! vehicle reaches a setpoint that arrives during that step. The episode
//! starts when the vehicle holds exactly the simulator's start state; from
//! then on the target drives one simulator step per `period_ms`. So a flight
//! over MAVLink meets the same world, the same target path and the same wind
//! as `Env` on the same seed.
//!
//! Time is the vehicle's: `time_boot_ms` runs `speedup` times faster than the
//! wall clock.

use crate::env::Env;
use crate::target::JunctionPass;
use firmware_core::geometry::Vec2;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink_bridge::autopilot::{LOCAL_POSITION_NED_ID, PX4_MAIN_MODE_OFFBOARD};
use mavlink_bridge::endpoint::Endpoint;
use mavlink_bridge::frame::ned_from_enu;
use mavlink_bridge::setpoint::requested_enu;
use mavlink_bridge::wire::WireStats;
use mavlink_bridge::MavMessage;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// PX4 AUTO main mode.
const PX4_MAIN_MODE_AUTO: u32 = 4;
/// PX4 AUTO sub-modes.
const PX4_SUB_MODE_TAKEOFF: u32 = 2;
const PX4_SUB_MODE_LOITER: u32 = 3;
/// PX4's offboard-loss timeout (COM_OF_LOSS_T default 1 s; 0.5 s here, the
/// bridge's own staleness limit).
const OFFBOARD_LOSS_MS: u64 = 500;

/// Wall-clock lag behind schedule after which vehicle time slows instead.
const MAX_LAG: Duration = Duration::from_millis(2);

fn px4_mode(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

/// How the SITL vehicle runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SitlOptions {
    /// Vehicle time per wall time.
    pub speedup: f64,
    /// Vehicle ms per simulator step.
    pub period_ms: u64,
    /// Physics tick, vehicle ms.
    pub tick_ms: u64,
    /// Fastest flight, m/s (fast enough to reach any setpoint within a step).
    pub max_speed_mps: f32,
    /// Our system id.
    pub vehicle_system: u8,
    /// The target's system id.
    pub target_system: u8,
    /// Fault injection: no `LOCAL_POSITION_NED` from `.0` to `.1` ms after the
    /// episode start.
    pub telemetry_gap_ms: Option<(u64, u64)>,
    /// Fault injection: a garbage datagram and a bad-CRC frame to the first
    /// link every this many vehicle ms.
    pub noise_every_ms: Option<u64>,
    /// Fault injection: send nothing from this many ms after the episode
    /// start (a vehicle or link that died).
    pub silent_after_ms: Option<u64>,
    /// Stop after this much vehicle time whatever happens.
    pub max_vehicle_ms: u64,
}

impl Default for SitlOptions {
    fn default() -> Self {
        Self {
            speedup: 20.0,
            period_ms: 1000,
            tick_ms: 10,
            max_speed_mps: 30.0,
            vehicle_system: 1,
            target_system: 2,
            telemetry_gap_ms: None,
            noise_every_ms: None,
            silent_after_ms: None,
            max_vehicle_ms: 3_600_000,
        }
    }
}

/// The true state at one step boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// Vehicle time, ms.
    pub time_ms: u64,
    /// UAV, ENU metres.
    pub uav: [f32; 3],
    /// Target, east/north metres.
    pub target: [f32; 2],
    /// Junction the target passed on the way here.
    pub junction: &'static str,
}

/// What the SITL vehicle saw and did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SitlReport {
    /// Vehicle time the episode started, ms.
    pub episode_start_ms: Option<u64>,
    /// The truth at each step boundary from the start.
    pub truth: Vec<TruthSample>,
    /// Setpoints received.
    pub setpoints_received: u64,
    /// Commands received.
    pub commands_received: u64,
    /// Mode changes: (vehicle ms, new custom_mode).
    pub mode_changes: Vec<(u64, u32)>,
    /// Frames decoded and dropped, per link.
    pub wire: Vec<WireStats>,
    /// Sends that failed (a peer gone).
    pub send_errors: u64,
}

/// The SITL vehicle.
pub struct Sitl {
    env: Env,
    links: Vec<Endpoint>,
    options: SitlOptions,
    t_ms: u64,
    position: [f32; 3],
    goal: [f32; 3],
    requested: Option<[f32; 3]>,
    armed: bool,
    custom_mode: u32,
    last_setpoint_ms: Option<u64>,
    stream_every_ms: Option<u64>,
    start: [f32; 3],
    drift: Vec2,
    report: SitlReport,
}

impl Sitl {
    /// A vehicle on the ground at the start of `env`'s episode, talking on
    /// `links` (the companion computer first, then any GCS).
    pub fn new(env: Env, links: Vec<Endpoint>, options: SitlOptions) -> Self {
        let p = env.uav().position();
        let start = [p.horizontal().x, p.horizontal().y, p.z()];
        let ground = [start[0], start[1], 0.0];
        Self {
            env,
            links,
            options,
            t_ms: 0,
            position: ground,
            goal: ground,
            requested: None,
            armed: false,
            custom_mode: px4_mode(3, 0), // POSCTL on the ground
            last_setpoint_ms: None,
            stream_every_ms: None,
            start,
            drift: Vec2::new(0.0, 0.0),
            report: SitlReport::default(),
        }
    }

    /// Runs until `stop` is set or `max_vehicle_ms` passes.
    pub fn run(mut self, stop: &AtomicBool) -> io::Result<SitlReport> {
        let tick = self.options.tick_ms.max(1);
        // Vehicle time `t_origin` was due at wall time `wall_origin`.
        let (mut wall_origin, mut t_origin) = (Instant::now(), 0);
        while !stop.load(Ordering::Relaxed) && self.t_ms < self.options.max_vehicle_ms {
            self.t_ms += tick;
            self.physics(tick);
            self.episode_clock();
            self.telemetry()?;
            let ahead_s = (self.t_ms - t_origin) as f64 / 1000.0 / self.options.speedup;
            let due = wall_origin + Duration::from_secs_f64(ahead_s);
            let now = Instant::now();
            if now > due + MAX_LAG {
                // Fallen behind (a loaded machine): let vehicle time slow
                // down rather than catch up in a burst the companion cannot
                // follow.
                (wall_origin, t_origin) = (now, self.t_ms);
            }
            self.listen_until(due)?;
        }
        self.report.wire = self.links.iter().map(Endpoint::stats).collect();
        Ok(self.report)
    }

    fn offboard(&self) -> bool {
        (self.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
    }

    fn set_mode(&mut self, custom_mode: u32) {
        if custom_mode != self.custom_mode {
            self.custom_mode = custom_mode;
            self.report.mode_changes.push((self.t_ms, custom_mode));
        }
    }

    fn physics(&mut self, tick_ms: u64) {
        if self.offboard()
            && self
                .last_setpoint_ms
                .is_none_or(|t| self.t_ms.saturating_sub(t) > OFFBOARD_LOSS_MS)
        {
            // PX4's offboard loss: hold where it is.
            self.goal = self.position;
            self.set_mode(px4_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER));
        }
        if !self.armed {
            return;
        }
        let d = [
            self.goal[0] - self.position[0],
            self.goal[1] - self.position[1],
            self.goal[2] - self.position[2],
        ];
        let distance = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let reach = self.options.max_speed_mps * tick_ms as f32 / 1000.0;
        if distance <= reach {
            self.position = self.goal;
        } else {
            for (p, d) in self.position.iter_mut().zip(d) {
                *p += d / distance * reach;
            }
        }
    }

    /// Starts the episode at the start state, then steps the world once per
    /// period and records the truth at each boundary.
    fn episode_clock(&mut self) {
        let start_ms = match self.report.episode_start_ms {
            Some(s) => s,
            None => {
                let holding = self.armed && self.offboard() && self.position == self.start;
                if !holding {
                    return;
                }
                self.report.episode_start_ms = Some(self.t_ms);
                self.t_ms
            }
        };
        let since = self.t_ms - start_ms;
        if !since.is_multiple_of(self.options.period_ms) {
            return;
        }
        let junction = if since > 0 {
            self.env.advance_target()
        } else {
            None
        };
        self.drift = self.env.draw_drift();
        let target = self.env.target_position().horizontal();
        self.report.truth.push(TruthSample {
            time_ms: self.t_ms,
            uav: self.position,
            target: [target.x, target.y],
            junction: match junction.map(|j| j.pass) {
                None => "",
                Some(JunctionPass::Straight) => "straight",
                Some(JunctionPass::Turn) => "turn",
            },
        });
    }

    /// Sends on every link. A vehicle does not stop because a peer went
    /// away (a closed socket, an unplugged cable): failures are counted.
    fn broadcast(&mut self, system: u8, message: &MavMessage) -> io::Result<()> {
        for link in &mut self.links {
            if link.send_as(system, 1, message).is_err() {
                self.report.send_errors += 1;
            }
        }
        Ok(())
    }

    fn telemetry(&mut self) -> io::Result<()> {
        let t = self.t_ms;
        let silent = match (self.options.silent_after_ms, self.report.episode_start_ms) {
            (Some(after), Some(s)) => t >= s + after,
            _ => false,
        };
        if silent {
            return Ok(());
        }
        if t % 1000 < self.options.tick_ms {
            let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let vehicle = heartbeat(
                MavType::MAV_TYPE_QUADROTOR,
                MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode,
                self.custom_mode,
            );
            self.broadcast(self.options.vehicle_system, &vehicle)?;
            let rover = heartbeat(
                MavType::MAV_TYPE_GROUND_ROVER,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavModeFlag::empty(),
                0,
            );
            self.broadcast(self.options.target_system, &rover)?;
        }
        let in_gap = match (self.options.telemetry_gap_ms, self.report.episode_start_ms) {
            (Some((from, to)), Some(s)) => (s + from..s + to).contains(&t),
            _ => false,
        };
        if let Some(every) = self.stream_every_ms {
            if t.is_multiple_of(every) && !in_gap {
                let uav = local_position(t, self.position);
                self.broadcast(self.options.vehicle_system, &uav)?;
                let target = self.env.target_position().horizontal();
                let target = local_position(t, [target.x, target.y, 0.0]);
                self.broadcast(self.options.target_system, &target)?;
            }
        }
        if let Some(every) = self.options.noise_every_ms {
            if t.is_multiple_of(every) {
                self.send_noise()?;
            }
        }
        Ok(())
    }

    fn send_noise(&mut self) -> io::Result<()> {
        let Some(link) = self.links.first_mut() else {
            return Ok(());
        };
        // Bytes that are no frame, a frame whose payload is corrupted, and a
        // frame cut short.
        let _ = link.send_raw(&[0x00, 0x13, 0x37, 0xFD, 0x09]);
        let mut frame = [0u8; mavlink_bridge::wire::MAX_FRAME_LEN];
        let message = heartbeat(
            MavType::MAV_TYPE_QUADROTOR,
            MavAutopilot::MAV_AUTOPILOT_PX4,
            MavModeFlag::empty(),
            0,
        );
        let header = mavlink::MavHeader {
            system_id: u32::from(self.options.vehicle_system),
            component_id: 1,
            sequence: 0,
        };
        let n = mavlink_bridge::wire::encode(header, &message, &mut frame);
        if let Some(b) = frame.get_mut(12) {
            *b ^= 0x40;
        }
        let _ = link.send_raw(frame.get(..n).unwrap_or_default());
        Ok(())
    }

    fn listen_until(&mut self, due: Instant) -> io::Result<()> {
        loop {
            let mut got = false;
            for i in 0..self.links.len() {
                let frame = match self.links.get_mut(i) {
                    Some(link) => link.recv(Duration::ZERO)?,
                    None => None,
                };
                if let Some(frame) = frame {
                    got = true;
                    self.handle(i, &frame.message)?;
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

    fn handle(&mut self, link: usize, message: &MavMessage) -> io::Result<()> {
        match message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m)
                if m.target_system == self.options.vehicle_system =>
            {
                self.report.setpoints_received += 1;
                self.last_setpoint_ms = Some(self.t_ms);
                let Some(enu) = requested_enu(m) else {
                    return Ok(());
                };
                if self.offboard() && self.requested != Some(enu) {
                    // A new setpoint: the vehicle reaches it off by this
                    // step's wind drift.
                    let during_episode = self.report.episode_start_ms.is_some();
                    let d = if during_episode {
                        self.drift
                    } else {
                        Vec2::new(0.0, 0.0)
                    };
                    self.goal = [enu[0] + d.x, enu[1] + d.y, enu[2]];
                }
                self.requested = Some(enu);
                Ok(())
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == self.options.vehicle_system => {
                self.report.commands_received += 1;
                let result = self.command(c);
                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                });
                let sent = self
                    .links
                    .get_mut(link)
                    .map(|l| l.send_as(self.options.vehicle_system, 1, &ack));
                if matches!(sent, Some(Err(_))) {
                    self.report.send_errors += 1;
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn command(&mut self, c: &COMMAND_LONG_DATA) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = c.param1 == 1.0;
                if !self.armed {
                    self.goal = self.position;
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let main = c.param2 as u32;
                let sub = c.param3 as u32;
                if main == PX4_MAIN_MODE_OFFBOARD {
                    let streaming = self
                        .last_setpoint_ms
                        .is_some_and(|t| self.t_ms.saturating_sub(t) <= OFFBOARD_LOSS_MS);
                    if !streaming {
                        return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                    }
                    if let Some(r) = self.requested {
                        self.goal = r;
                    }
                } else {
                    // Any other mode holds position here.
                    self.goal = self.position;
                }
                self.set_mode(px4_mode(main, sub));
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.armed || !c.param7.is_finite() {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.goal = [self.position[0], self.position[1], c.param7];
                self.set_mode(px4_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_TAKEOFF));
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
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}

fn heartbeat(
    mavtype: MavType,
    autopilot: MavAutopilot,
    base_mode: MavModeFlag,
    custom_mode: u32,
) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype,
        autopilot,
        base_mode,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn local_position(time_ms: u64, enu: [f32; 3]) -> MavMessage {
    let [x, y, z] = ned_from_enu(enu);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: time_ms as u32,
        x,
        y,
        z,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
    })
}
