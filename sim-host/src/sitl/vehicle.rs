//! A software-in-the-loop vehicle: the parts of PX4 and of ArduPilot copter
//! the bridge depends on, strict where the real autopilots are strict, over
//! real MAVLink links, flying the simulator's world.
//!
//! It speaks as the vehicle (system 1, component 1) and as the target's
//! system (a ground rover reporting `GLOBAL_POSITION_INT`, or
//! `LOCAL_POSITION_NED` with `target_frame = LocalNed`). Both flavours:
//! HEARTBEAT at 1 Hz with the flavour's autopilot id and modes; `COMMAND_LONG`
//! arm/disarm, `DO_SET_MODE`, `NAV_TAKEOFF`, `SET_MESSAGE_INTERVAL`,
//! `REQUEST_MESSAGE` (`GPS_GLOBAL_ORIGIN`, `HOME_POSITION`), each answered by
//! a `COMMAND_ACK` addressed to its sender; nothing streamed until asked;
//! `GPS_RAW_INT` at 1 Hz; auto-disarm after 10 s armed, landed and idle
//! (ArduPilot's `DISARM_DELAY`, PX4's `COM_DISARM_PRFLT`).
//!
//! - **PX4**: OFFBOARD only while setpoints stream; a stream that stops for
//!   1 s (`COM_OF_LOSS_T`) while in OFFBOARD is a *failsafe* (recorded),
//!   and the vehicle goes to AUTO.LOITER; AUTO.LOITER / LAND / RTL by
//!   `DO_SET_MODE`.
//! - **ArduPilot**: no `LOCAL_POSITION_NED`, origin or arming until its "EKF"
//!   is ready (`ekf_ready_ms`); GUIDED (4); `NAV_TAKEOFF` only armed in
//!   GUIDED; the motors spool up for 1.5 s before it lifts off, and a
//!   position target received while the take-off is still on the ground
//!   cancels it (the copter then stays down and auto-disarms), as
//!   ArduCopter does; a position target is held with no timeout; LOITER (5),
//!   RTL (6), LAND (9).
//!
//! Dynamics: the vehicle flies to its goal in a straight line at
//! `max_speed_mps`, arriving within a step. The wind is the simulator's:
//! each step's drift, drawn from the same stream, is the error with which
//! the vehicle reaches a setpoint that arrives during that step. The episode
//! starts with the companion's first decision once the vehicle holds exactly
//! the simulator's start state in the guided mode (dated back to the report
//! it was taken on); from then on the target drives one simulator step per
//! `period_ms`. So a flight over MAVLink meets the same world, the same
//! target path and the same wind as `Env` on the same seed.
//!
//! Time is the vehicle's: `time_boot_ms` runs `speedup` times faster than the
//! wall clock.

use crate::world::env::Env;
use crate::world::target::JunctionPass;
use firmware_core::geometry::Vec2;
use mavlink::dialects::common::{
    GpsFixType, MavAutopilot, MavCmd, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA,
    HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;
use mavlink_bridge::autopilot::{
    px4_custom_mode, Flavour, ARDUPILOT_MODE_GUIDED, ARDUPILOT_MODE_LAND, ARDUPILOT_MODE_RTL,
    GPS_GLOBAL_ORIGIN_ID, HOME_POSITION_ID, LOCAL_POSITION_NED_ID, PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD, PX4_SUB_MODE_LAND, PX4_SUB_MODE_LOITER, PX4_SUB_MODE_RTL,
};
use mavlink_bridge::endpoint::{Endpoint, LinkStats};
use mavlink_bridge::frame::ned_from_enu;
use mavlink_bridge::geodesy::{GeoPoint, LocalTangentPlane};
use mavlink_bridge::setpoint::requested_enu;
use mavlink_bridge::telemetry::TargetSource;
use mavlink_bridge::MavMessage;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// PX4 AUTO.TAKEOFF sub-mode.
const PX4_SUB_MODE_TAKEOFF: u32 = 2;
/// PX4 POSCTL main mode (on the ground at boot).
const PX4_MAIN_MODE_POSCTL: u32 = 3;
/// ArduPilot STABILIZE (on the ground at boot).
const ARDUPILOT_MODE_STABILIZE: u32 = 0;
/// PX4's offboard-loss timeout (`COM_OF_LOSS_T`, default 1 s).
const OFFBOARD_LOSS_MS: u64 = 1000;
/// ArduCopter spools its motors up before it leaves the ground on a
/// take-off; until then it is landed (vehicle ms).
const TAKEOFF_SPOOL_UP_MS: u64 = 1500;
/// Armed, landed and idle this long → disarm (vehicle ms).
const AUTO_DISARM_MS: u64 = 10_000;
/// Below this height the vehicle is landed, m.
const LANDED_M: f32 = 0.05;
/// A take-off below this height is still on the ground (ArduCopter's land
/// detector), m.
const TAKEOFF_GROUND_M: f32 = 0.5;
/// The RTL altitude, m.
const RTL_ALTITUDE_M: f32 = 15.0;

/// Wall-clock lag behind schedule after which vehicle time slows instead.
const MAX_LAG: Duration = Duration::from_millis(2);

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
    /// Which autopilot to behave as.
    pub flavour: Flavour,
    /// How the target reports its position.
    pub target_frame: TargetSource,
    /// The local frame's origin on the Earth.
    pub origin: GeoPoint,
    /// ArduPilot: vehicle ms after boot before the EKF has a position (the
    /// real one takes ~40 s with a simulated GPS).
    pub ekf_ready_ms: u64,
    /// Fault injection: no `LOCAL_POSITION_NED` from `.0` to `.1` ms after the
    /// episode start.
    pub telemetry_gap_ms: Option<(u64, u64)>,
    /// Fault injection: a garbage datagram and a bad-CRC frame to the first
    /// link every this many vehicle ms.
    pub noise_every_ms: Option<u64>,
    /// Fault injection: send nothing from this many ms after the episode
    /// start (a vehicle or link that died).
    pub silent_after_ms: Option<u64>,
    /// Fault injection: the target stops reporting this many ms after the
    /// episode start.
    pub target_silent_after_ms: Option<u64>,
    /// Fault injection: refuse every `DO_SET_MODE` into the guided mode.
    pub refuse_guided_mode: bool,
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
            flavour: Flavour::Px4,
            target_frame: TargetSource::Global,
            // PX4 SITL's default home (Zürich).
            origin: GeoPoint {
                lat_deg: 47.397_742,
                lon_deg: 8.545_594,
                alt_m: 488.0,
            },
            ekf_ready_ms: 3000,
            telemetry_gap_ms: None,
            noise_every_ms: None,
            silent_after_ms: None,
            target_silent_after_ms: None,
            refuse_guided_mode: false,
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
    /// Failsafes the autopilot would have raised: (vehicle ms, what).
    pub failsafes: Vec<(u64, &'static str)>,
    /// Other notable events: (vehicle ms, what).
    pub events: Vec<(u64, &'static str)>,
    /// Whether the vehicle was armed when it stopped.
    pub armed_at_end: bool,
    /// Its custom mode when it stopped.
    pub mode_at_end: u32,
    /// Frames decoded and dropped, per link.
    pub wire: Vec<LinkStats>,
    /// Sends that failed (a peer gone).
    pub send_errors: u64,
}

/// The SITL vehicle.
pub struct Sitl {
    env: Env,
    links: Vec<Endpoint>,
    options: SitlOptions,
    plane: Option<LocalTangentPlane>,
    t_ms: u64,
    position: [f32; 3],
    goal: [f32; 3],
    requested: Option<[f32; 3]>,
    armed: bool,
    custom_mode: u32,
    /// ArduPilot GUIDED take-off to this altitude, while climbing.
    takeoff_to: Option<f32>,
    /// ArduPilot: the motors spool up until this vehicle time.
    spool_up_until: Option<u64>,
    /// Since when the vehicle holds the start in the guided mode.
    ready_since: Option<u64>,
    /// Descending to land (disarms on the ground).
    landing: bool,
    /// Flying home to land there.
    returning: bool,
    landed_since: Option<u64>,
    last_setpoint_ms: Option<u64>,
    stream_every_ms: Option<u64>,
    ekf_announced: bool,
    start: [f32; 3],
    home: [f32; 3],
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
        let custom_mode = match options.flavour {
            Flavour::Px4 => px4_custom_mode(PX4_MAIN_MODE_POSCTL, 0),
            Flavour::ArduPilot => ARDUPILOT_MODE_STABILIZE,
        };
        Self {
            env,
            links,
            plane: LocalTangentPlane::through(options.origin, [0.0; 3]),
            options,
            t_ms: 0,
            position: ground,
            goal: ground,
            requested: None,
            armed: false,
            custom_mode,
            takeoff_to: None,
            spool_up_until: None,
            ready_since: None,
            landing: false,
            returning: false,
            landed_since: None,
            last_setpoint_ms: None,
            stream_every_ms: None,
            ekf_announced: false,
            start,
            home: ground,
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
        self.report.armed_at_end = self.armed;
        self.report.mode_at_end = self.custom_mode;
        Ok(self.report)
    }

    fn ekf_ready(&self) -> bool {
        self.options.flavour == Flavour::Px4 || self.t_ms >= self.options.ekf_ready_ms
    }

    /// In the mode the companion flies in.
    fn guided(&self) -> bool {
        match self.options.flavour {
            Flavour::Px4 => (self.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD,
            Flavour::ArduPilot => self.custom_mode == ARDUPILOT_MODE_GUIDED,
        }
    }

    fn set_mode(&mut self, custom_mode: u32) {
        if custom_mode != self.custom_mode {
            self.custom_mode = custom_mode;
            self.report.mode_changes.push((self.t_ms, custom_mode));
        }
    }

    fn event(&mut self, what: &'static str) {
        self.report.events.push((self.t_ms, what));
    }

    fn hold_here(&mut self) {
        self.goal = self.position;
        self.takeoff_to = None;
        self.landing = false;
        self.returning = false;
    }

    fn land(&mut self) {
        self.goal = [self.position[0], self.position[1], 0.0];
        self.takeoff_to = None;
        self.landing = true;
        self.returning = false;
    }

    fn physics(&mut self, tick_ms: u64) {
        let px4_offboard_lost = self.options.flavour == Flavour::Px4
            && self.guided()
            && self
                .last_setpoint_ms
                .is_none_or(|t| self.t_ms.saturating_sub(t) > OFFBOARD_LOSS_MS);
        if px4_offboard_lost {
            self.report
                .failsafes
                .push((self.t_ms, "offboard lost: no setpoint for 1 s"));
            self.hold_here();
            self.set_mode(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER));
        }
        if !self.armed {
            return;
        }
        if self
            .spool_up_until
            .is_some_and(|until| self.t_ms < until && self.takeoff_to.is_some())
        {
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
        if let Some(altitude) = self.takeoff_to {
            if self.position == self.goal {
                // Take-off done: it holds there as if asked to.
                self.takeoff_to = None;
                self.requested = Some([self.position[0], self.position[1], altitude]);
            }
        }
        if self.returning && self.position == self.goal {
            self.land();
        }
        if self.landing && self.position[2] <= LANDED_M {
            self.armed = false;
            self.landing = false;
            self.event("landed and disarmed");
        }
        let idle_on_ground = self.position[2] <= LANDED_M && self.goal[2] <= LANDED_M;
        if idle_on_ground {
            let since = *self.landed_since.get_or_insert(self.t_ms);
            if self.t_ms - since >= AUTO_DISARM_MS {
                self.armed = false;
                self.event("auto-disarmed: armed, landed and idle for 10 s");
            }
        } else {
            self.landed_since = None;
        }
    }

    /// Steps the world once per period from the episode's start and records
    /// the truth at each boundary.
    fn episode_clock(&mut self) {
        if self.ready_since.is_none() && self.holding_start() {
            self.ready_since = Some(self.t_ms);
        }
        let Some(start_ms) = self.report.episode_start_ms else {
            return;
        };
        let since = self.t_ms - start_ms;
        if since > 0 && since.is_multiple_of(self.options.period_ms) {
            let junction = self.env.advance_target();
            self.begin_step(junction.map(|j| j.pass));
        }
    }

    /// Armed, in the guided mode, holding exactly the simulator's start.
    fn holding_start(&self) -> bool {
        self.armed && self.guided() && self.takeoff_to.is_none() && self.position == self.start
    }

    /// The world starts with the companion's first decision: the first
    /// setpoint away from the start once the vehicle holds it. It is dated
    /// back to the position report that decision was taken on (the
    /// setpoint's stamp on the 50 ms report grid, less two reports of
    /// slack), so that each later boundary falls just before the report the
    /// companion decides on, however long the companion took to confirm its
    /// mode (on a lossy link, seconds).
    fn start_episode(&mut self, stamp_ms: u64) {
        let Some(ready) = self.ready_since else {
            return;
        };
        let start = (stamp_ms / 50 * 50)
            .saturating_sub(100)
            .clamp(ready, self.t_ms);
        self.report.episode_start_ms = Some(start);
        self.begin_step(None);
        if let Some(first) = self.report.truth.first_mut() {
            first.time_ms = start;
        }
    }

    fn begin_step(&mut self, pass: Option<JunctionPass>) {
        self.drift = self.env.draw_drift();
        let target = self.env.target_position().horizontal();
        self.report.truth.push(TruthSample {
            time_ms: self.t_ms,
            uav: self.position,
            target: [target.x, target.y],
            junction: match pass {
                None => "",
                Some(JunctionPass::Straight) => "straight",
                Some(JunctionPass::Turn) => "turn",
            },
        });
    }

    /// Sends on every link. A vehicle does not stop because a peer went
    /// away (a closed socket, an unplugged cable): failures are counted.
    fn broadcast(&mut self, system: u8, message: &MavMessage) {
        for link in &mut self.links {
            if link.send_as(system, 1, message).is_err() {
                self.report.send_errors += 1;
            }
        }
    }

    fn since_episode(&self, after: Option<u64>) -> bool {
        match (after, self.report.episode_start_ms) {
            (Some(after), Some(s)) => self.t_ms >= s + after,
            _ => false,
        }
    }

    fn telemetry(&mut self) -> io::Result<()> {
        let t = self.t_ms;
        if self.since_episode(self.options.silent_after_ms) {
            return Ok(());
        }
        if t % 1000 < self.options.tick_ms {
            self.heartbeats();
            let gps = self.gps_raw();
            self.broadcast(self.options.vehicle_system, &gps);
        }
        if self.ekf_ready() && !self.ekf_announced && self.stream_every_ms.is_some() {
            // ArduPilot announces its origin once the EKF has one.
            self.ekf_announced = true;
            let origin = self.origin_message();
            self.broadcast(self.options.vehicle_system, &origin);
        }
        let in_gap = match (self.options.telemetry_gap_ms, self.report.episode_start_ms) {
            (Some((from, to)), Some(s)) => (s + from..s + to).contains(&t),
            _ => false,
        };
        let every = self.stream_every_ms;
        if let Some(every) = every {
            if t.is_multiple_of(every) && !in_gap && self.ekf_ready() {
                let uav = local_position(t, self.position);
                self.broadcast(self.options.vehicle_system, &uav);
            }
        }
        let target_every = every.unwrap_or(50);
        if t.is_multiple_of(target_every)
            && !self.since_episode(self.options.target_silent_after_ms)
        {
            let target = self.env.target_position().horizontal();
            let message = self.target_message(t, [target.x, target.y, 0.0]);
            self.broadcast(self.options.target_system, &message);
        }
        if let Some(every) = self.options.noise_every_ms {
            if t.is_multiple_of(every) {
                self.send_noise();
            }
        }
        Ok(())
    }

    fn heartbeats(&mut self) {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let autopilot = match self.options.flavour {
            Flavour::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Flavour::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        };
        let vehicle = heartbeat(
            MavType::MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode,
            self.custom_mode,
        );
        self.broadcast(self.options.vehicle_system, &vehicle);
        let rover = heartbeat(
            MavType::MAV_TYPE_GROUND_ROVER,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            MavModeFlag::empty(),
            0,
        );
        self.broadcast(self.options.target_system, &rover);
    }

    fn geo(&self, enu: [f32; 3]) -> GeoPoint {
        self.plane.map_or(self.options.origin, |p| p.geo_of(enu))
    }

    fn gps_raw(&self) -> MavMessage {
        let fix = if self.ekf_ready() {
            GpsFixType::GPS_FIX_TYPE_3D_FIX
        } else {
            GpsFixType::GPS_FIX_TYPE_NO_FIX
        };
        let g = self.geo(self.position);
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: self.t_ms * 1000,
            lat: (g.lat_deg * 1e7).round() as i32,
            lon: (g.lon_deg * 1e7).round() as i32,
            alt: (g.alt_m * 1000.0).round() as i32,
            fix_type: fix,
            satellites_visible: if self.ekf_ready() { 12 } else { 3 },
            ..GPS_RAW_INT_DATA::default()
        })
    }

    fn origin_message(&self) -> MavMessage {
        let o = self.options.origin;
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: (o.lat_deg * 1e7).round() as i32,
            longitude: (o.lon_deg * 1e7).round() as i32,
            altitude: (o.alt_m * 1000.0).round() as i32,
            ..GPS_GLOBAL_ORIGIN_DATA::default()
        })
    }

    fn home_message(&self) -> MavMessage {
        let g = self.geo(self.home);
        let [x, y, z] = ned_from_enu(self.home);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: (g.lat_deg * 1e7).round() as i32,
            longitude: (g.lon_deg * 1e7).round() as i32,
            altitude: (g.alt_m * 1000.0).round() as i32,
            x,
            y,
            z,
            q: [1.0, 0.0, 0.0, 0.0],
            ..HOME_POSITION_DATA::default()
        })
    }

    fn target_message(&self, t: u64, enu: [f32; 3]) -> MavMessage {
        match self.options.target_frame {
            TargetSource::LocalNed => local_position(t, enu),
            TargetSource::Global => {
                let g = self.geo(enu);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t as u32,
                    lat: (g.lat_deg * 1e7).round() as i32,
                    lon: (g.lon_deg * 1e7).round() as i32,
                    alt: (g.alt_m * 1000.0).round() as i32,
                    relative_alt: 0,
                    vx: 0,
                    vy: 0,
                    vz: 0,
                    hdg: u16::MAX,
                })
            }
        }
    }

    fn send_noise(&mut self) {
        let Some(link) = self.links.first_mut() else {
            return;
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
        let header = MavHeader {
            system_id: u32::from(self.options.vehicle_system),
            component_id: 1,
            sequence: 0,
        };
        let n = mavlink_bridge::wire::encode(header, &message, &mut frame);
        if let Some(b) = frame.get_mut(12) {
            *b ^= 0x40;
        }
        let _ = link.send_raw(frame.get(..n).unwrap_or_default());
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

    fn handle(&mut self, link: usize, from: MavHeader, message: &MavMessage) {
        match message {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m)
                if m.target_system == self.options.vehicle_system =>
            {
                self.report.setpoints_received += 1;
                self.last_setpoint_ms = Some(self.t_ms);
                if let Some(enu) = requested_enu(m) {
                    let first_decision = self.report.episode_start_ms.is_none()
                        && self.ready_since.is_some()
                        && self.guided()
                        && enu != self.start;
                    if first_decision {
                        self.start_episode(u64::from(m.time_boot_ms));
                    }
                    self.position_target(enu);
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

    fn position_target(&mut self, enu: [f32; 3]) {
        if !self.guided() {
            return;
        }
        if self.takeoff_to.is_some() {
            if self.position[2] < TAKEOFF_GROUND_M {
                // ArduCopter: a position target ends the take-off sub-mode;
                // position control on the ground does not lift off.
                self.takeoff_to = None;
                self.goal = self.position;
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
        if self.requested != Some(enu) {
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

    fn answer_request(&mut self, link: usize, c: &COMMAND_LONG_DATA) {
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

    fn command(&mut self, c: &COMMAND_LONG_DATA) -> MavResult {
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
                self.goal = [self.position[0], self.position[1], c.param7];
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

    fn set_mode_command(&mut self, main: u32, sub: u32) -> MavResult {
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
                            self.goal = r;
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

    fn return_to_launch(&mut self) {
        // Straight home at the RTL altitude, then down.
        self.goal = [
            self.home[0],
            self.home[1],
            self.position[2].max(RTL_ALTITUDE_M),
        ];
        self.takeoff_to = None;
        self.landing = false;
        self.returning = true;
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
