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
//! Dynamics (`dynamics`): with [`VehicleModel::Ideal`] the vehicle flies to
//! its goal in a straight line at `max_speed_mps`, arriving within a step,
//! and each step's wind drift, drawn from the simulator's stream, is the
//! error with which it reaches a setpoint that arrives during that step
//! (the paper's world). With `Px4` / `Ardupilot` the flavour's position
//! controller ([`crate::world::dynamics`]) flies every setpoint (position,
//! and velocity where the setpoint carries one), at the same tick as the
//! simulator, with the same drift as a wind on that closed loop; a vehicle
//! that comes to rest at a held point is placed exactly on it. The episode
//! starts with the companion's first decision once the vehicle holds exactly
//! the simulator's start state in the guided mode (dated back to the report
//! it was taken on); from then on the target drives one simulator step per
//! `period_ms`. So a flight over MAVLink meets the same world, the same
//! target path and the same wind as `Env` on the same seed.
//!
//! Time is the vehicle's: `time_boot_ms` runs `speedup` times faster than the
//! wall clock.

use crate::world::dynamics::{Vehicle, VehicleModel};
use crate::world::env::{inside_an_obstacle, Env};
use crate::world::target::JunctionPass;
use firmware_core::geometry::Vec2;
use mavlink_bridge::link::endpoint::{Endpoint, LinkStats};
use mavlink_bridge::protocol::autopilot::{
    px4_custom_mode, Flavour, ARDUPILOT_MODE_GUIDED, PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD,
    PX4_SUB_MODE_LOITER,
};
use mavlink_bridge::protocol::geodesy::{GeoPoint, LocalTangentPlane};
use mavlink_bridge::protocol::setpoint::Reference;
use mavlink_bridge::protocol::target::TargetSource;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

mod commands;
mod telemetry;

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
/// An autopilot-flown vehicle this close to the start while it holds it is
/// placed on it at rest, m (the bridge decides once the take-off is within
/// half a metre of its altitude).
const START_SNAP_M: f32 = 0.5;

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
    /// Fastest flight, m/s (fast enough to reach any setpoint within a
    /// step), with the ideal dynamics.
    pub max_speed_mps: f32,
    /// Who flies the setpoints: the ideal vehicle or an autopilot's
    /// position controller.
    pub dynamics: VehicleModel,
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
    /// Fault injection: from `.0` to `.1` ms after the episode start the
    /// target reports itself `.2` metres (east, north) from where it is, as
    /// a target that drove off the map and came back.
    pub target_away_ms: Option<(u64, u64, [f32; 2])>,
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
            dynamics: VehicleModel::Ideal,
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
            target_away_ms: None,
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
    /// The vehicle's path here went through an obstacle.
    pub passed_through: bool,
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
    /// The velocity feed-forward of the setpoint being flown.
    goal_velocity: Option<[f32; 3]>,
    /// The autopilot-flown vehicle; `None` with the ideal dynamics.
    dynamics: Option<Vehicle>,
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
    /// The vehicle went through an obstacle since the last boundary.
    passed_through: bool,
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
            goal_velocity: None,
            dynamics: options
                .dynamics
                .controller()
                .map(|c| Vehicle::at_rest(c, ground)),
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
            passed_through: false,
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

    /// A position target with no velocity: holds, take-offs, landings.
    fn aim_at(&mut self, position: [f32; 3]) {
        self.goal = position;
        self.goal_velocity = None;
    }

    fn hold_here(&mut self) {
        self.aim_at(self.position);
        self.takeoff_to = None;
        self.landing = false;
        self.returning = false;
    }

    fn land(&mut self) {
        self.aim_at([self.position[0], self.position[1], 0.0]);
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
        self.fly(tick_ms);
        if self.report.episode_start_ms.is_some() {
            self.passed_through |= inside_an_obstacle(self.position, self.env.obstacles());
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

    /// One tick of flight towards the goal.
    fn fly(&mut self, tick_ms: u64) {
        let Some(vehicle) = self.dynamics.as_mut() else {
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
            return;
        };
        // The drift of one simulator step, spread over its period.
        let step_s = self.options.period_ms.max(1) as f32 / 1000.0;
        let wind = if self.report.episode_start_ms.is_some() {
            [self.drift.x / step_s, self.drift.y / step_s]
        } else {
            [0.0; 2]
        };
        let reference = Reference {
            position: self.goal,
            velocity: self.goal_velocity,
        };
        vehicle.tick(&reference, wind, tick_ms as f32 / 1000.0);
        let at_rest_goal = wind == [0.0; 2] && self.goal_velocity.is_none_or(|v| v == [0.0; 3]);
        if at_rest_goal {
            vehicle.settle_at(self.goal);
        }
        let mut p = vehicle.position();
        if p[2] < 0.0 {
            // The ground.
            p[2] = 0.0;
            vehicle.rest_at(p);
        }
        self.position = p;
    }

    /// Steps the world once per period from the episode's start and records
    /// the truth at each boundary.
    fn episode_clock(&mut self) {
        if self.ready_since.is_none() {
            self.settle_at_start();
        }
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

    /// An autopilot-flown vehicle holding the start within [`START_SNAP_M`]
    /// is placed on it at rest: the simulator's episodes start there so.
    fn settle_at_start(&mut self) {
        let holding = self.armed && self.guided() && self.takeoff_to.is_none();
        let Some(vehicle) = self.dynamics.as_mut() else {
            return;
        };
        let d = [
            self.position[0] - self.start[0],
            self.position[1] - self.start[1],
            self.position[2] - self.start[2],
        ];
        let near = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < START_SNAP_M;
        if holding && near && self.goal == self.start && self.goal_velocity.is_none() {
            vehicle.rest_at(self.start);
            self.position = self.start;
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
            passed_through: std::mem::take(&mut self.passed_through),
        });
    }
}
