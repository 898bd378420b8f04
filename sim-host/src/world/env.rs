//! One episode of the urban target-tracking world.
//!
//! Each step: the UAV flies the commanded action with firmware-core's
//! [`Motion`](firmware_core::action::Motion) (the same transition the device
//! uses), the wind drifts it, the target drives on; then firmware-core's
//! geometry says whether the UAV collides and what its camera sees, and
//! Algorithm 1 gives the reward. `step` allocates nothing.
//!
//! With `[dynamics] model = "px4" | "ardupilot"` the action is not flown
//! exactly: it becomes the setpoint the bridge would stream
//! (`mavlink_bridge::protocol::setpoint`, shaped as configured), and the autopilot's
//! position controller ([`crate::world::dynamics`]) flies it for the step,
//! with the wind acting on that closed loop. The policies then see what the
//! bridge sees: the vehicle's true position, at the nearest altitude level.
//!
//! Randomness: episode `k` of seed `s` draws its obstacles, target and wind
//! (and, with `[randomize]`, its world's values) from ChaCha8 streams keyed
//! by `(s, k, purpose)`, so any episode can be replayed alone and the
//! streams do not disturb each other.

use crate::seeds::{stream, Purpose};
use crate::world::detector::Detector;
use crate::world::dynamics::Vehicle;
use crate::world::obstacles::{obstacle_map, ObstacleError};
use crate::world::percept::Percept;
use crate::world::randomize::{WorldDraws, MAX_WORLD_DRAWS};
use crate::world::reward::{classify, reward, RewardKind};
use crate::world::roads::RoadGrid;
use crate::world::settings::{SettingsError, ValidSettings};
use crate::world::target::{JunctionEvent, Target};
use crate::world::wind::Wind;
use firmware_core::action::{Motion, UavState};
use firmware_core::geometry::{
    collides_with_any, ObstacleMap, Sighting, TargetPosition, UavPosition, Vec2,
};
use firmware_core::safety::Command;
use firmware_core::track::TargetTrack;
use mavlink_bridge::protocol::setpoint::{Shaping, Stream};
use rand_chacha::ChaCha8Rng;

/// What happened in one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// Algorithm 1's reward.
    pub reward: f32,
    /// Its branch.
    pub kind: RewardKind,
    /// What the camera saw from the new position.
    pub sighting: Sighting,
    /// The UAV is inside an obstacle (no margin: the paper's `C^i`).
    pub collision: bool,
    /// The junction the target passed, if any.
    pub junction: Option<JunctionEvent>,
    /// The episode is over (`t_max` reached, or a collision when configured).
    pub done: bool,
}

/// What the world makes of one step's end state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Judgement {
    /// Algorithm 1's branch.
    pub kind: RewardKind,
    /// Its reward.
    pub reward: f32,
    /// What the camera saw.
    pub sighting: Sighting,
    /// The UAV is inside an obstacle (no margin).
    pub collision: bool,
}

/// Judges the state after step `step` (UAV at `uav`, target at `target`;
/// `passed_through`: its path here went through an obstacle): collision,
/// sighting, Algorithm 1's branch and reward; updates `track` (`t_nv`). The
/// simulator and the SITL flight's record both use it.
pub fn judge(
    settings: &ValidSettings,
    obstacles: &ObstacleMap,
    uav: &UavPosition,
    target: &TargetPosition,
    track: &mut TargetTrack,
    step: u32,
    passed_through: bool,
) -> Judgement {
    let collision = passed_through || collides_with_any(uav, obstacles, 0.0);
    let sighting = Sighting::assess(uav, target, obstacles, settings.core().fov());
    let kind = classify(collision, sighting.line_of_sight_clear, sighting.in_fov);
    track.update(step, kind.sees_target().then_some(*target));
    let distance = (uav.horizontal() - target.horizontal()).norm();
    let reward = reward(
        &settings.raw().reward,
        kind,
        distance,
        uav.z(),
        track.steps_not_visible(),
    );
    Judgement {
        kind,
        reward,
        sighting,
        collision,
    }
}

/// Where the UAV ends a step: `command` flown from `uav` with `motion`,
/// then `drift` added. Every step of [`Env`] and of the clairvoyant bound.
pub fn transition(motion: &Motion, uav: &UavState, command: Command, drift: Vec2) -> UavState {
    let flown = match command {
        Command::Move(action) => motion.apply(uav, action),
        Command::Hold => *uav,
    };
    flown.moved_to(flown.position().horizontal() + drift)
}

/// Flies one decision period: the step from the vehicle's position to
/// `goal`, streamed as the bridge streams it (a setpoint every
/// [`SETPOINT_PERIOD_MS`]), the physics at [`TICK_MS`], in the wind that
/// drifts an ideal UAV by `drift` in a step.
pub fn fly_step(
    vehicle: &mut Vehicle,
    shaping: Shaping,
    goal: [f32; 3],
    drift: Vec2,
    visit: &mut impl FnMut(&Vehicle),
) {
    let stream = shaping.step(vehicle.position(), goal, 0, STEP_MS);
    let step_s = STEP_MS as f32 / 1000.0;
    fly_stream(
        vehicle,
        &stream,
        0,
        STEP_MS,
        [drift.x / step_s, drift.y / step_s],
        visit,
    );
}

/// Flies `stream` from vehicle time `start_ms` for `duration_ms`, as the
/// bridge sends it (sampled every [`SETPOINT_PERIOD_MS`] from the start),
/// the physics at [`TICK_MS`], in `wind` (east, north; m/s); `visit` sees
/// the vehicle after each tick.
pub fn fly_stream(
    vehicle: &mut Vehicle,
    stream: &Stream,
    start_ms: u64,
    duration_ms: u64,
    wind: [f32; 2],
    visit: &mut impl FnMut(&Vehicle),
) {
    let mut t = 0;
    while t < duration_ms {
        let sent = start_ms + t / SETPOINT_PERIOD_MS * SETPOINT_PERIOD_MS;
        vehicle.tick(&stream.reference(sent), wind, TICK_MS as f32 / 1000.0);
        visit(vehicle);
        t += TICK_MS;
    }
}

/// The UAV at `position` (ENU) is inside an obstacle: the judge's
/// collision, at a point of the path between boundaries.
pub fn inside_an_obstacle(position: [f32; 3], obstacles: &ObstacleMap) -> bool {
    let [x, y, z] = position;
    collides_with_any(&UavPosition::saturating(Vec2::new(x, y), z), obstacles, 0.0)
}

/// A segment's speed as a multiple of the configured one: uniform within
/// `± variation` (exactly 1, drawing nothing, with none).
fn speed_factor(variation: f32, rng: &mut ChaCha8Rng) -> f32 {
    if variation == 0.0 {
        return 1.0;
    }
    use rand::Rng;
    1.0 + variation * (2.0 * rng.random::<f32>() - 1.0)
}

/// One decision period, vehicle ms (the bridge's default `period_ms`).
pub const STEP_MS: u64 = 1000;
/// The bridge's setpoint period, ms.
pub const SETPOINT_PERIOD_MS: u64 = 50;
/// The vehicle model's physics tick, ms (the SITL vehicle's too).
pub const TICK_MS: u64 = 10;

/// Why an episode's world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The obstacles do not fit the road grid.
    #[error(transparent)]
    Obstacles(#[from] ObstacleError),
    /// A drawn world does not validate (ranges are checked at their ends,
    /// so this names a bug, not a bad file).
    #[error("episode {episode}'s randomized world: {source}")]
    Drawn {
        /// The episode.
        episode: u64,
        /// Why.
        source: SettingsError,
    },
}

/// The world of one episode.
#[derive(Clone, Debug)]
pub struct Env {
    settings: ValidSettings,
    grid: RoadGrid,
    seed: u64,
    obstacles: ObstacleMap,
    target: Target,
    target_rng: ChaCha8Rng,
    /// This segment's speed as a multiple of `roads.target_speed_m`.
    target_speed_factor: f32,
    target_speed_rng: ChaCha8Rng,
    detector: Detector,
    /// This step's report of the target, as the camera's detector gives it.
    report: Option<TargetPosition>,
    /// The reports so far, as the device keeps them.
    report_track: TargetTrack,
    wind: Wind,
    wind_rng: ChaCha8Rng,
    uav: UavState,
    /// The autopilot-flown vehicle; `None` in the paper's ideal world.
    vehicle: Option<Vehicle>,
    step: u32,
    /// Sightings as Algorithm 1 counts them: the last one and `t_nv`.
    track: TargetTrack,
    sighting: Sighting,
    done: bool,
}

impl Env {
    /// Episode `episode` of `seed`, in the world `settings` draws for it
    /// ([`Env::settings`]: `settings` itself unless it randomizes).
    pub fn new(settings: &ValidSettings, seed: u64, episode: u64) -> Result<Self, EpisodeError> {
        let map_episode = if settings.raw().run.new_obstacles_each_episode {
            episode
        } else {
            0
        };
        let mut obstacle_rng = stream(
            seed,
            Purpose::Obstacles {
                episode: map_episode,
            },
        );
        let mut draws = WorldDraws::new(settings, seed, episode);
        let mut attempts = 0;
        let (settings, grid, obstacles) = loop {
            let drawn = draws
                .next_world()
                .map_err(|source| EpisodeError::Drawn { episode, source })?;
            let grid = *drawn.road_grid();
            attempts += 1;
            match obstacle_map(&drawn, &grid, &mut obstacle_rng) {
                Ok(map) => break (drawn, grid, map),
                Err(ObstacleError::NoRoom { .. })
                    if draws.randomized() && attempts < MAX_WORLD_DRAWS => {}
                Err(e) => return Err(e.into()),
            }
        };
        let raw = settings.raw();
        let mut target_rng = stream(seed, Purpose::Target { episode });
        let target = Target::random_start(&grid, &mut target_rng);
        let mut wind_rng = stream(seed, Purpose::Wind { episode });
        let wind = Wind::new(&raw.wind, &mut wind_rng);
        let mut target_speed_rng = stream(seed, Purpose::TargetSpeed { episode });
        let target_speed_factor =
            speed_factor(raw.roads.target_speed_variation, &mut target_speed_rng);
        let detector = Detector::new(raw.detector, stream(seed, Purpose::Detector { episode }));
        let start = target.position(&grid);
        let uav = UavState::new(
            start.x,
            start.y,
            raw.run.start_level,
            settings.core().levels(),
        )
        .expect("the target's start lies inside the validated square");
        let vehicle = raw.dynamics.model.controller().map(|c| {
            let p = uav.position();
            Vehicle::at_rest(c, [p.horizontal().x, p.horizontal().y, p.z()])
        });
        let mut env = Self {
            settings,
            grid,
            seed,
            obstacles,
            target,
            target_rng,
            target_speed_factor,
            target_speed_rng,
            detector,
            report: None,
            report_track: TargetTrack::new(),
            wind,
            wind_rng,
            uav,
            vehicle,
            step: 0,
            track: TargetTrack::new(),
            sighting: Sighting {
                in_fov: false,
                line_of_sight_clear: true,
            },
            done: false,
        };
        env.sighting = env.look();
        let seen = env.sighting.visible().then(|| env.target_position());
        env.track.update(0, seen);
        env.detect(env.sighting.visible());
        Ok(env)
    }

    fn look(&self) -> Sighting {
        let core = self.settings.core();
        Sighting::assess(
            &self.uav_position(),
            &self.target_position(),
            &self.obstacles,
            core.fov(),
        )
    }

    /// This step's report from the camera's detector (the target in view:
    /// `in_view`), into the reports' track.
    fn detect(&mut self, in_view: bool) {
        let fov = self.settings.core().fov();
        let target = self.target_position();
        self.report = self
            .detector
            .report(in_view, &target, &self.uav_position(), fov);
        self.report_track.update(self.step, self.report);
    }

    /// What the UAV knows now: the input of every policy (the detector's
    /// reports, not the truth Algorithm 1 judges by).
    pub fn percept(&self) -> Percept<'_> {
        Percept {
            step: self.step,
            uav: self.uav,
            obstacles: &self.obstacles,
            target_report: self.report,
            track: self.report_track,
        }
    }

    /// Flies `command` for one step.
    pub fn step(&mut self, command: Command) -> StepOutcome {
        let drift = self.draw_drift();
        // A vehicle model's path between boundaries can pass through an
        // obstacle its ends clear (an overshoot, a cut corner): that is a
        // collision too. The ideal UAV flies the segment the safety filter
        // checked, judged at its end as in the paper.
        let mut passed_through = false;
        match self.vehicle.as_mut() {
            None => {
                self.uav = transition(self.settings.core().motion(), &self.uav, command, drift);
            }
            Some(vehicle) => {
                let core = self.settings.core();
                let goal = match command {
                    Command::Move(action) => core.motion().apply(&self.uav, action).position(),
                    Command::Hold => self.uav.position(),
                };
                let goal = [goal.horizontal().x, goal.horizontal().y, goal.z()];
                let shaping = self.settings.raw().dynamics.shaping;
                let obstacles = &self.obstacles;
                fly_step(vehicle, shaping, goal, drift, &mut |v| {
                    passed_through |= inside_an_obstacle(v.position(), obstacles);
                });
                let [x, y, z] = vehicle.position();
                let level = core.levels().nearest_level(z);
                self.uav = UavState::new(x, y, level, core.levels())
                    .unwrap_or_else(|_| self.uav.moved_to(Vec2::new(x, y)));
            }
        }
        let junction = self.advance_target();
        self.step += 1;
        let target = self.target_position();
        let judged = judge(
            &self.settings,
            &self.obstacles,
            &self.uav_position(),
            &target,
            &mut self.track,
            self.step,
            passed_through,
        );
        self.sighting = judged.sighting;
        self.detect(judged.kind.sees_target());
        let raw = self.settings.raw();
        self.done =
            self.step >= raw.episode.max_steps || judged.collision && raw.run.end_on_collision;
        StepOutcome {
            reward: judged.reward,
            kind: judged.kind,
            sighting: judged.sighting,
            collision: judged.collision,
            junction,
            done: self.done,
        }
    }

    /// The wind's displacement for the next step (the SITL vehicle draws it
    /// here too, so a flight over MAVLink meets the same wind).
    pub fn draw_drift(&mut self) -> Vec2 {
        self.wind.drift(&mut self.wind_rng)
    }

    /// Drives the target one step on, at this segment's speed; a junction
    /// passed draws the next segment's.
    pub fn advance_target(&mut self) -> Option<JunctionEvent> {
        let roads = &self.settings.raw().roads;
        let speed = roads.target_speed_m * self.target_speed_factor;
        let passed = self.target.advance(&self.grid, speed, &mut self.target_rng);
        if passed.is_some() {
            self.target_speed_factor =
                speed_factor(roads.target_speed_variation, &mut self.target_speed_rng);
        }
        passed
    }

    /// Whether the episode is over.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Steps flown so far.
    pub fn steps(&self) -> u32 {
        self.step
    }

    /// The UAV's state as the controller sees it (at the nearest altitude
    /// level).
    pub fn uav(&self) -> UavState {
        self.uav
    }

    /// Where the UAV truly is (between levels while it climbs, when an
    /// autopilot flies it).
    pub fn uav_position(&self) -> UavPosition {
        match &self.vehicle {
            None => self.uav.position(),
            Some(v) => {
                let [x, y, z] = v.position();
                UavPosition::saturating(Vec2::new(x, y), z)
            }
        }
    }

    /// Where the target truly is.
    pub fn target_position(&self) -> TargetPosition {
        self.target.report(&self.grid)
    }

    /// The obstacles.
    pub fn obstacles(&self) -> &ObstacleMap {
        &self.obstacles
    }

    /// The road grid.
    pub fn grid(&self) -> &RoadGrid {
        &self.grid
    }

    /// This episode's settings (drawn from the ranges when the run's
    /// settings randomize).
    pub fn settings(&self) -> &ValidSettings {
        &self.settings
    }

    /// The seed of the run.
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::settings::SimConfig;
    use firmware_core::action::Action;

    fn run(seed: u64, episode: u64) -> Vec<(f32, f32, f32, f32, f32)> {
        let settings = SimConfig::default().validate().unwrap();
        let mut env = Env::new(&settings, seed, episode).unwrap();
        let mut out = Vec::new();
        let mut k = 0;
        while !env.is_done() {
            let action = Action::ALL[k % 6];
            k += 1;
            let o = env.step(Command::Move(action));
            let (u, t) = (env.uav().position(), env.target_position());
            out.push((
                u.horizontal().x,
                u.horizontal().y,
                t.horizontal().x,
                t.horizontal().y,
                o.reward,
            ));
        }
        out
    }

    #[test]
    fn same_seed_same_trajectory_and_other_seeds_differ() {
        let a = run(7, 3);
        assert_eq!(a.len(), 500);
        assert_eq!(a, run(7, 3));
        assert_ne!(a, run(8, 3));
        assert_ne!(a, run(7, 4));
    }

    #[test]
    fn the_uav_starts_above_the_target_at_the_start_level() {
        let settings = SimConfig::default().validate().unwrap();
        let env = Env::new(&settings, 1, 0).unwrap();
        let (u, t) = (env.uav().position(), env.target_position());
        assert_eq!(u.horizontal(), t.horizontal());
        assert_eq!(env.uav().level(), 1);
        assert!(
            env.percept().target_report.is_some(),
            "directly below is visible"
        );
    }

    #[test]
    fn wind_drift_moves_the_uav_by_the_configured_amount() {
        let mut c = SimConfig::default();
        c.world.obstacle_count = 0;
        c.wind.strength = 4.0;
        let settings = c.validate().unwrap();
        let mut env = Env::new(&settings, 5, 0).unwrap();
        for _ in 0..100 {
            let before = env.uav().position();
            // Up and down cancel, leaving only the drift.
            let a = if env.steps().is_multiple_of(2) {
                Action::Up
            } else {
                Action::Down
            };
            env.step(Command::Move(a));
            let moved = (env.uav().position().horizontal() - before.horizontal()).norm();
            assert!((moved - 2.0).abs() < 1e-4, "{moved}");
        }
    }

    #[test]
    fn collision_can_end_the_episode() {
        let mut c = SimConfig::from_toml(
            "[[obstacles]]\nx = 0.0\ny = 0.0\nradius = 200.0\nheight = 100.0\n",
            "t",
        )
        .unwrap();
        c.run.end_on_collision = true;
        let settings = c.validate().unwrap();
        let mut env = Env::new(&settings, 1, 0).unwrap();
        let o = env.step(Command::Hold);
        assert!(o.collision && o.done && o.kind == RewardKind::Collision);
        assert_eq!(o.reward, settings.raw().reward.collision);
    }
}
