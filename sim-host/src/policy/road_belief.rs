//! Where the target may be, as a probability over its states on the road
//! grid: the exact Bayes filter of a tracker that knows the target's rules
//! (constant speed, a uniform choice of exit at each junction, no U-turn).
//!
//! Every state starts on a junction and all drive at the same speed, so
//! every hypothesis has travelled the same distance from its last junction:
//! the belief never holds more than one state per directed road segment
//! (80 on the paper's 100 m grid with roads every 25 m).
//!
//! Each step: [`predict`](RoadBelief::predict) spreads every state over its
//! [`Target::branches`]; [`correct`](RoadBelief::correct) keeps the states
//! at a sighting's position, or, with no sighting, drops the states the
//! camera would have seen. What the camera "would have seen" is the
//! simulator's own test (Algorithm 1's visible branch: no collision, a
//! clear sight line, in the field of view), so the filter and the world
//! agree on every step. The UAV's collision is tested once per position,
//! not once per state.

use crate::world::roads::{Junction, RoadGrid};
use crate::world::target::{Target, TargetKey};
use firmware_core::geometry::{
    collides_with_any, FieldOfView, FovShape, ObstacleMap, Sighting, TargetPosition, UavPosition,
};
use std::collections::BTreeMap;

/// Metres within which a sighting and a state are the same place (both
/// are computed by the same arithmetic, so they agree to the bit).
const SAME_PLACE_M: f32 = 1e-3;

/// The belief: states with their probabilities, in a fixed order.
#[derive(Clone, Debug, Default)]
pub struct RoadBelief {
    states: Vec<(Target, f64)>,
}

impl RoadBelief {
    /// Certain knowledge of nothing but the rules: a target on any
    /// junction, leaving it by any road, as [`Target::random_start`]
    /// draws it.
    pub fn anywhere(grid: &RoadGrid) -> Self {
        let mut states = Vec::new();
        for i in 0..=grid.blocks() {
            for j in 0..=grid.blocks() {
                let p = grid.position(Junction { i, j });
                let ways = Target::placements(grid, p, SAME_PLACE_M);
                let share = 1.0 / ways.len().max(1) as f64;
                states.extend(ways.into_iter().map(|t| (t, share)));
            }
        }
        Self::normalised(states)
    }

    /// A target seen at `p`, with no history: every state placed there,
    /// alike.
    pub fn seen_at(grid: &RoadGrid, p: &TargetPosition) -> Self {
        let states = Target::placements(grid, p.horizontal(), SAME_PLACE_M)
            .into_iter()
            .map(|t| (t, 1.0))
            .collect();
        Self::normalised(states)
    }

    /// The states and their probabilities.
    pub fn states(&self) -> &[(Target, f64)] {
        &self.states
    }

    /// Whether no state is left.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// One step of the target's motion at `speed` metres per step.
    pub fn predict(&self, grid: &RoadGrid, speed: f32) -> Self {
        let mut merged: BTreeMap<TargetKey, (Target, f64)> = BTreeMap::new();
        for (state, p) in &self.states {
            for (next, q) in state.branches(grid, speed) {
                merged.entry(next.key()).or_insert((next, 0.0)).1 += p * q;
            }
        }
        Self {
            states: merged.into_values().collect(),
        }
    }

    /// What this step's camera said: a sighting at `report`, or none from
    /// `uav`. Returns the posterior, or `None` when it contradicts every
    /// state (the caller decides how to start over).
    pub fn correct(
        &self,
        grid: &RoadGrid,
        report: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) -> Option<Self> {
        // A camera inside an obstacle sees nothing (Algorithm 1's collision
        // branch comes first), so its miss rules nothing out.
        let collided = collides_with_any(uav, obstacles, 0.0);
        let kept: Vec<(Target, f64)> = self
            .states
            .iter()
            .filter(|(state, _)| {
                let at = state.report(grid);
                match report {
                    Some(seen) => (at.horizontal() - seen.horizontal()).norm() <= SAME_PLACE_M,
                    None => collided || !Sighting::assess(uav, &at, obstacles, fov).visible(),
                }
            })
            .copied()
            .collect();
        let posterior = Self::normalised(kept);
        (!posterior.is_empty()).then_some(posterior)
    }

    /// The probability that a camera at `uav` sees the target, and would
    /// still see it moved by up to `margin_m` (a drift) in any direction.
    pub fn seen_probability(
        &self,
        grid: &RoadGrid,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
        margin_m: f32,
    ) -> f64 {
        if collides_with_any(uav, obstacles, 0.0) {
            return 0.0;
        }
        let radius = fov.footprint_radius(uav.z()) - margin_m;
        self.states
            .iter()
            .filter(|(state, _)| {
                let at = state.report(grid);
                let offset = at.horizontal() - uav.horizontal();
                let inside = match fov.shape() {
                    FovShape::Circle => offset.norm() <= radius,
                    FovShape::Square => offset.x.abs().max(offset.y.abs()) <= radius,
                };
                inside && Sighting::assess(uav, &at, obstacles, fov).visible()
            })
            .map(|(_, p)| p)
            .sum()
    }

    /// The expected horizontal distance from `uav` to the target.
    pub fn expected_distance(&self, grid: &RoadGrid, uav: &UavPosition) -> f64 {
        self.states
            .iter()
            .map(|(state, p)| p * f64::from((state.position(grid) - uav.horizontal()).norm()))
            .sum()
    }

    /// The expected horizontal distance from the edge of a camera's
    /// footprint at `uav` to the target (0 for a target inside it): what
    /// the UAV still has to close to see it, when no move sees it soon.
    pub fn expected_gap(&self, grid: &RoadGrid, uav: &UavPosition, fov: &FieldOfView) -> f64 {
        let radius = fov.footprint_radius(uav.z());
        self.states
            .iter()
            .map(|(state, p)| {
                let distance = (state.position(grid) - uav.horizontal()).norm();
                p * f64::from((distance - radius).max(0.0))
            })
            .sum()
    }

    fn normalised(states: Vec<(Target, f64)>) -> Self {
        let total: f64 = states.iter().map(|(_, p)| p).sum();
        if total <= 0.0 {
            return Self::default();
        }
        Self {
            states: states.into_iter().map(|(t, p)| (t, p / total)).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_core::geometry::Vec2;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn no_obstacles() -> ObstacleMap {
        ObstacleMap::from_slice(&[]).expect("an empty map fits")
    }

    #[test]
    fn the_true_state_is_never_ruled_out() {
        // A camera that sees 5 m around a point that wanders: whatever it
        // sees or misses, the filter keeps the true state and stays small.
        let grid = RoadGrid::new(100.0, 25.0);
        let fov = FieldOfView::new(15.0, FovShape::Circle).expect("valid");
        let obstacles = no_obstacles();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut target = Target::random_start(&grid, &mut rng);
        let mut belief = RoadBelief::seen_at(&grid, &target.report(&grid));
        for step in 0..400 {
            target.advance(&grid, 4.0, &mut rng);
            let centre = target.position(&grid) + Vec2::new((step % 7) as f32, 3.0);
            let uav = UavPosition::saturating(centre, 20.0);
            let truth = target.report(&grid);
            let report = Sighting::assess(&uav, &truth, &obstacles, &fov)
                .visible()
                .then_some(truth);
            belief = belief
                .predict(&grid, 4.0)
                .correct(&grid, report.as_ref(), &uav, &obstacles, &fov)
                .expect("the truth is consistent");
            assert!(belief.states().iter().any(|(t, _)| t.key() == target.key()));
            assert!(belief.states().len() <= 80);
            let total: f64 = belief.states().iter().map(|(_, p)| p).sum();
            assert!((total - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_sighting_collapses_and_a_miss_removes_what_was_in_view() {
        let grid = RoadGrid::new(100.0, 25.0);
        let fov = FieldOfView::new(30.0, FovShape::Circle).expect("valid");
        let obstacles = no_obstacles();
        let start = TargetPosition::new(50.0, 50.0).expect("inside");
        let belief = RoadBelief::seen_at(&grid, &start);
        assert_eq!(belief.states().len(), 4);
        let next = belief.predict(&grid, 4.0);
        // A camera right above the junction at 10 m sees 5.8 m around it:
        // a miss there leaves nothing; one above the east road keeps the
        // three other roads.
        let above = UavPosition::saturating(start.horizontal(), 10.0);
        assert!(next
            .correct(&grid, None, &above, &obstacles, &fov)
            .is_none());
        let east = UavPosition::saturating(start.horizontal() + Vec2::new(4.0, 0.0), 5.0);
        let missed = next
            .correct(&grid, None, &east, &obstacles, &fov)
            .expect("three left");
        assert_eq!(missed.states().len(), 3);
        for (_, p) in missed.states() {
            assert!((p - 1.0 / 3.0).abs() < 1e-12);
        }
        let east_position = TargetPosition::new(54.0, 50.0).expect("inside");
        let seen = next
            .correct(&grid, Some(&east_position), &east, &obstacles, &fov)
            .expect("one left");
        assert_eq!(seen.states().len(), 1);
        assert!((next.seen_probability(&grid, &east, &obstacles, &fov, 0.0) - 0.25).abs() < 1e-12);
    }
}
