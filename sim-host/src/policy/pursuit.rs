//! `pursuit`: a classical baseline of our own, to tell whether learning earns
//! its keep.
//!
//! From the percept's track (last sighting, velocity from two consecutive
//! sightings) it predicts where the target is by extrapolating along
//! its road (clamped to the square), and picks, among the actions the safety
//! filter allows, the one whose commanded state minimises
//!
//! ```text
//! cost = |q − ĝ|                       distance to the predicted target
//!      + ALTITUDE_WEIGHT·|z − z*|      z* = lowest level that still sees a step ahead,
//!                                      raised while the target is lost
//!      + BLOCKED_COST·[sight line from q to ĝ blocked]
//! ```
//!
//! It knows the obstacle map (as the learned policy does) but not the wind.

use super::Policy;
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use firmware_core::action::{Action, UavState};
use firmware_core::config::ValidConfig;
use firmware_core::geometry::{line_of_sight_clear, ObstacleMap, TargetPosition, Vec2};
use firmware_core::safety::Command;

/// Metres of horizontal distance one metre of altitude error is worth.
const ALTITUDE_WEIGHT: f32 = 0.5;
/// Cost of a blocked sight line, metres.
const BLOCKED_COST: f32 = 15.0;
/// Steps of lost target per extra level of climb.
const STEPS_PER_CLIMB_LEVEL: u32 = 2;
/// The footprint must cover this many target steps plus one UAV step.
const FOOTPRINT_MARGIN_STEPS: f32 = 2.0;

/// The pursuit baseline.
#[derive(Clone, Debug)]
pub struct PursuitBaseline {
    config: ValidConfig,
    side_m: f32,
    target_speed_m: f32,
}

impl PursuitBaseline {
    /// A baseline for `config`, in a square of `side_m` with a target of
    /// `target_speed_m` per step.
    pub fn new(config: &ValidConfig, side_m: f32, target_speed_m: f32) -> Self {
        Self {
            config: *config,
            side_m,
            target_speed_m,
        }
    }

    /// Lowest level whose footprint covers the target's next steps.
    fn tracking_level(&self) -> u8 {
        let levels = self.config.levels();
        let need = FOOTPRINT_MARGIN_STEPS * self.target_speed_m + self.config.motion().step_m();
        (0..=levels.top())
            .find(|k| self.config.fov().footprint_radius(levels.height(*k)) >= need)
            .unwrap_or(levels.top())
    }

    /// Where the target is expected `ahead` steps after the percept's step.
    fn predicted(&self, percept: &Percept<'_>, ahead: u32) -> Option<Vec2> {
        let last = percept.track.last()?;
        let age = percept.step.saturating_sub(last.step) + ahead;
        let p = last.position.horizontal() + percept.track.velocity() * age as f32;
        Some(Vec2::new(
            p.x.clamp(0.0, self.side_m),
            p.y.clamp(0.0, self.side_m),
        ))
    }

    fn cost(
        &self,
        next: &UavState,
        goal: Option<Vec2>,
        wanted_level: u8,
        obstacles: &ObstacleMap,
    ) -> f32 {
        let levels = self.config.levels();
        let q = next.position();
        let altitude_error = (q.z() - levels.height(wanted_level)).abs();
        let Some(goal) = goal else {
            return ALTITUDE_WEIGHT * altitude_error;
        };
        let blocked = TargetPosition::new(goal.x, goal.y)
            .map(|g| !line_of_sight_clear(&q, &g, obstacles))
            .unwrap_or(false);
        (q.horizontal() - goal).norm()
            + ALTITUDE_WEIGHT * altitude_error
            + if blocked { BLOCKED_COST } else { 0.0 }
    }
}

impl Policy for PursuitBaseline {
    fn name(&self) -> String {
        "pursuit".into()
    }

    fn begin_episode(&mut self, _seed: u64, _episode: u64, world: &ValidSettings) {
        self.config = *world.core();
        self.side_m = world.raw().world.side_m;
        self.target_speed_m = world.raw().roads.target_speed_m;
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let lost_for = percept.age().unwrap_or(u32::MAX);
        let levels = self.config.levels();
        let wanted = (u32::from(self.tracking_level()) + lost_for / STEPS_PER_CLIMB_LEVEL)
            .min(u32::from(levels.top())) as u8;
        let goal = self.predicted(percept, 1);
        let motion = self.config.motion();
        self.config
            .safety()
            .decide(&percept.uav, percept.obstacles, |mask| {
                mask.best_by(|action: Action| {
                    let next = motion.apply(&percept.uav, action);
                    -self.cost(&next, goal, wanted, percept.obstacles)
                })
            })
    }
}
