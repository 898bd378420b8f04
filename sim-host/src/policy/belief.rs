//! `belief`: a causal tracker that knows the target's rules, to tell what a
//! policy that sees only what the device sees can reach. The clairvoyant
//! bound ([`crate::eval::clairvoyant`]) knows the target's future; this
//! knows only its past, so it settles whether a goal is out of reach of
//! every causal policy or only of the ones we have.
//!
//! It keeps the exact [`RoadBelief`] over the road grid and, among the
//! actions the safety filter allows, takes the first of the
//! [`PLAN_DEPTH`]-step action sequences that maximise
//!
//! ```text
//! Σ_{d=1..D} γ^(d−1) · P(target seen at step t+d       belief predicted d steps,
//!                        under any drift ≤ δ)          no sighting assumed
//!   − γ^(D−1) · (GAP_WEIGHT · E[gap at t+D]             gap: metres from the
//!               + DISTANCE_WEIGHT · E[distance at t+D])  footprint's edge to the target
//!   − ALTITUDE_TIE · z / h_max                          among equals, fly lower
//! ```
//!
//! δ is the safety filter's drift bound: a target at the footprint's edge
//! is lost to the wind, so the plan counts only targets δ inside it. The
//! gap term decides where no sequence sees the target soon (it is far, or
//! lost): fly towards where it probably is, and climb for a wider view;
//! the distance term keeps the UAV over the target, which is over a road,
//! where obstacles do not cut it off.
//!
//! Only the first action is checked by the safety filter; the later ones
//! of a sequence are scored as flown, and a sequence into an obstacle
//! sees nothing there. It knows the obstacle map, the road grid and the
//! target's speed (as `pursuit` knows the speed), but not the wind: it
//! plans without drift.
//! It is a baseline for the host, not a controller for the device.

use super::road_belief::RoadBelief;
use super::Policy;
use crate::world::percept::Percept;
use crate::world::roads::RoadGrid;
use crate::world::settings::ValidSettings;
use firmware_core::action::{Action, UavState};
use firmware_core::config::ValidConfig;
use firmware_core::geometry::ObstacleMap;
use firmware_core::safety::Command;

/// Steps the planner looks ahead (6^D = 1 296 sequences a decision; 3
/// kept a 15° camera's target 80.5 % of the time on the tuning seed 777,
/// 4 kept it 85.5 %).
pub const PLAN_DEPTH: usize = 4;
/// Weight of a sighting one step later than another.
const DISCOUNT: f64 = 0.9;
/// Sightings a metre of expected gap is worth.
const GAP_WEIGHT: f64 = 1e-2;
/// Sightings a metre of expected distance is worth.
const DISTANCE_WEIGHT: f64 = 1e-3;
/// Sightings the whole altitude band is worth: breaks ties only.
const ALTITUDE_TIE: f64 = 1e-3;

/// The tracker.
#[derive(Clone, Debug)]
pub struct BeliefTracker {
    config: ValidConfig,
    grid: RoadGrid,
    speed_m: f32,
    belief: RoadBelief,
    /// The step the belief is about; `None` before the episode's first.
    belief_step: Option<u32>,
}

impl BeliefTracker {
    /// A tracker in `world`.
    pub fn new(world: &ValidSettings) -> Self {
        let raw = world.raw();
        Self {
            config: *world.core(),
            grid: RoadGrid::new(raw.world.side_m, raw.roads.spacing_m),
            speed_m: raw.roads.target_speed_m,
            belief: RoadBelief::default(),
            belief_step: None,
        }
    }

    /// The belief after this step's camera.
    fn update(&mut self, percept: &Percept<'_>) {
        let here = percept.uav.position();
        let fov = self.config.fov();
        let report = percept.target_report.as_ref();
        let known = match self.belief_step {
            Some(step) if step.checked_add(1) == Some(percept.step) => self
                .belief
                .predict(&self.grid, self.speed_m)
                .correct(&self.grid, report, &here, percept.obstacles, fov),
            _ => None,
        };
        // At the first step (or, which the simulator never does, after a
        // skipped step or a sighting no state explains): start from this
        // step's camera alone.
        self.belief = known.unwrap_or_else(|| match report {
            Some(p) => RoadBelief::seen_at(&self.grid, p),
            None => {
                let anywhere = RoadBelief::anywhere(&self.grid);
                anywhere
                    .correct(&self.grid, None, &here, percept.obstacles, fov)
                    .unwrap_or(anywhere)
            }
        });
        self.belief_step = Some(percept.step);
    }

    /// The discounted sightings the best sequence from `uav` earns over
    /// `horizon` (the belief predicted one, two, … steps on).
    fn value(&self, uav: &UavState, horizon: &[RoadBelief], obstacles: &ObstacleMap) -> f64 {
        let Some((now, later)) = horizon.split_first() else {
            return 0.0;
        };
        let here = uav.position();
        let fov = self.config.fov();
        let drift = self.config.safety().drift_m();
        let seen = now.seen_probability(&self.grid, &here, obstacles, fov, drift);
        if later.is_empty() {
            return seen
                - GAP_WEIGHT * now.expected_gap(&self.grid, &here, fov)
                - DISTANCE_WEIGHT * now.expected_distance(&self.grid, &here);
        }
        let motion = self.config.motion();
        let best_later = Action::ALL
            .into_iter()
            .map(|a| self.value(&motion.apply(uav, a), later, obstacles))
            .fold(f64::NEG_INFINITY, f64::max);
        seen + DISCOUNT * best_later
    }
}

impl Policy for BeliefTracker {
    fn name(&self) -> String {
        "belief".into()
    }

    fn begin_episode(&mut self, _seed: u64, _episode: u64, world: &ValidSettings) {
        *self = Self::new(world);
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        self.update(percept);
        let (grid, speed) = (&self.grid, self.speed_m);
        let horizon: Vec<RoadBelief> =
            std::iter::successors(Some(self.belief.predict(grid, speed)), |b| {
                Some(b.predict(grid, speed))
            })
            .take(PLAN_DEPTH)
            .collect();
        let motion = self.config.motion();
        let h_max = f64::from(self.config.levels().h_max());
        self.config
            .safety()
            .decide(&percept.uav, percept.obstacles, |mask| {
                mask.best_by(|action| {
                    let end = motion.apply(&percept.uav, action);
                    let score = self.value(&end, &horizon, percept.obstacles)
                        - ALTITUDE_TIE * f64::from(end.position().z()) / h_max;
                    score as f32
                })
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::env::Env;
    use crate::world::settings::SimConfig;
    use firmware_core::geometry::TargetPosition;
    use firmware_core::track::TargetTrack;

    #[test]
    fn flies_towards_a_target_no_plan_can_see_yet() {
        // Seen 50 m east, beyond what four 5 m steps can bring into view:
        // every sequence sees nothing, and the gap to the footprint must
        // still decide (a max started at 0 once made this a tie, which
        // the altitude tie-break settled by descending).
        let settings = SimConfig::default().validate().expect("valid");
        let levels = settings.core().levels();
        let uav = UavState::new(25.0, 50.0, 1, levels).expect("inside");
        let obstacles = ObstacleMap::from_slice(&[]).expect("an empty map fits");
        let seen = TargetPosition::new(75.0, 50.0).expect("inside");
        let mut track = TargetTrack::new();
        track.update(0, Some(seen));
        let percept = Percept {
            step: 0,
            uav,
            obstacles: &obstacles,
            target_report: Some(seen),
            track,
        };
        let mut tracker = BeliefTracker::new(&settings);
        assert_eq!(tracker.act(&percept), Command::Move(Action::East));
    }

    #[test]
    fn climbs_where_the_start_footprint_is_smaller_than_a_target_step() {
        // 15°: from 10 m the footprint (2.7 m) is smaller than a 4 m target
        // step; one level up (4.02 m) it is not. Seeing the target after
        // the first step, whichever road it takes, needs that climb. (With
        // no wind: under drift the 2 cm to spare do not count.)
        let mut raw = SimConfig::default();
        raw.vehicle.fov_half_angle_deg = 15.0;
        raw.wind.strength = 0.0;
        raw.vehicle.drift_bound_m = 0.0;
        let settings = raw.validate().expect("valid");
        for episode in 0..20 {
            let mut env = Env::new(&settings, 7, episode).expect("world builds");
            let mut tracker = BeliefTracker::new(env.settings());
            let command = tracker.act(&env.percept());
            assert_eq!(command, Command::Move(Action::Up), "episode {episode}");
            assert!(env.step(command).kind.sees_target(), "episode {episode}");
        }
    }
}
