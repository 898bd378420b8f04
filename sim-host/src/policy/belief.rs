//! `belief`: a causal tracker that knows the target's rules, to tell what a
//! policy that sees only what the device sees can reach. The clairvoyant
//! bound ([`crate::eval::clairvoyant`]) knows the target's future; this
//! knows only its past, so it settles whether a goal is out of reach of
//! every causal policy or only of the ones we have.
//!
//! It is firmware-core's recovery plan flown every step, seen or not: the
//! core's [`RoadBelief`] over the road grid, and among the actions the
//! safety filter allows, the best by [`recovery::scores`] (the objective is
//! in that module's note). The int8 controller with `roads.recovery` flies
//! the same plan only while the target is out of view.
//!
//! It knows the obstacle map and the road grid, and measures the target's
//! speed from its reports as the controller does (firmware-core's
//! [`RoadTracker`]); it does not know the wind: it plans without drift.

use super::Policy;
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use anyhow::{Context, Result};
use firmware_core::belief::TargetRoads;
use firmware_core::config::ValidConfig;
use firmware_core::recovery::{self, PlanScratch};
use firmware_core::safety::Command;
use firmware_core::tracker::RoadTracker;

/// The tracker.
#[derive(Clone, Debug)]
pub struct BeliefTracker {
    config: ValidConfig,
    roads: TargetRoads,
    tracker: RoadTracker,
    scratch: Box<PlanScratch>,
}

impl BeliefTracker {
    /// A tracker in `world`; an error where the core's belief cannot hold
    /// its roads.
    pub fn new(world: &ValidSettings) -> Result<Self> {
        let roads = *world.target_roads().context(
            "the belief tracker needs at most 4 × 4 road blocks and a target no faster \
             than one block a step",
        )?;
        Ok(Self {
            config: *world.core(),
            roads,
            tracker: RoadTracker::new(),
            scratch: Box::default(),
        })
    }
}

impl Policy for BeliefTracker {
    fn name(&self) -> String {
        "belief".into()
    }

    fn begin_episode(&mut self, _seed: u64, _episode: u64, world: &ValidSettings) {
        self.config = *world.core();
        // A drawn world the belief cannot hold keeps the last roads; the
        // world's own validation refuses those with `roads.recovery`.
        if let Some(roads) = world.target_roads() {
            self.roads = *roads;
        }
        self.tracker = RoadTracker::new();
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let here = percept.uav.position();
        self.tracker.update(
            percept.step,
            &self.roads,
            percept.target_report.as_ref(),
            &here,
            percept.obstacles,
            self.config.fov(),
        );
        let plan = recovery::scores(
            &self.config,
            &self.roads,
            &self.tracker.motion(&self.roads),
            self.tracker.belief(),
            &percept.uav,
            percept.obstacles,
            &mut self.scratch,
        );
        self.config
            .safety()
            .decide(&percept.uav, percept.obstacles, |mask| match plan {
                Ok(scores) => mask.best_by(|a| scores.get(a.index()).copied().unwrap_or(f32::NAN)),
                Err(_) => Command::Hold,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::env::Env;
    use crate::world::roads::RoadGrid;
    use crate::world::settings::SimConfig;
    use crate::world::target::Target;
    use firmware_core::action::Action;
    use firmware_core::geometry::{
        FieldOfView, FovShape, ObstacleMap, Sighting, UavPosition, Vec2,
    };
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_true_state_is_never_ruled_out() {
        // The simulator's target under the core's belief, seen by a camera
        // that sees 5 m around a point that wanders: whatever it sees or
        // misses, the belief keeps the true state and stays small.
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let exact = firmware_core::belief::TargetAssumptions {
            report_sigma_m: 0.01,
            detection: 1.0,
            false_reports: 0.0,
            ..firmware_core::belief::TargetAssumptions::DEFAULT
        };
        let roads = TargetRoads::new(grid, exact).expect("fits");
        let motion = roads.motion(Some(4.0)).mean();
        let fov = FieldOfView::new(15.0, FovShape::Circle).expect("valid");
        let obstacles = ObstacleMap::new();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut target = Target::random_start(&grid, &mut rng);
        let mut belief = firmware_core::belief::RoadBelief::seen_at(&roads, &target.report(&grid))
            .expect("on a road");
        for step in 0..400 {
            target.advance(&grid, 4.0, &mut rng);
            let centre = target.position(&grid) + Vec2::new((step % 7) as f32, 3.0);
            let uav = UavPosition::saturating(centre, 20.0);
            let truth = target.report(&grid);
            let report = Sighting::assess(&uav, &truth, &obstacles, &fov)
                .visible()
                .then_some(truth);
            belief.predict(&roads, &motion);
            assert!(
                belief
                    .correct(&roads, report.as_ref(), &uav, &obstacles, &fov)
                    .is_some(),
                "the truth is consistent"
            );
            let near = |s: &firmware_core::roads::RoadState| {
                (s.position(&grid) - target.position(&grid)).norm() < 1e-3
            };
            assert!(belief.states().iter().any(|(s, _)| near(s)), "step {step}");
            assert!(belief.states().len() <= 80);
            let total: f32 = belief.states().iter().map(|(_, p)| p).sum();
            assert!((total - 1.0).abs() < 1e-4);
        }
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
            let mut tracker = BeliefTracker::new(env.settings()).expect("paper grid");
            let command = tracker.act(&env.percept());
            assert_eq!(command, Command::Move(Action::Up), "episode {episode}");
            assert!(env.step(command).kind.sees_target(), "episode {episode}");
        }
    }
}
