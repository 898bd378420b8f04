//! The ground target: drives at constant speed along the roads and, at each
//! junction, picks uniformly among the ways on (paper, "Urban Simulator":
//! "choosing a direction randomly at each junction of the road").
//!
//! Its state and motion are firmware-core's [`RoadState`], the same a
//! controller's belief enumerates; this adds the random draws.

use crate::world::roads::{Heading, Junction, RoadGrid};
use firmware_core::geometry::{TargetPosition, Vec2};
use firmware_core::roads::{RoadKey, RoadState};
use rand::Rng;

/// What the target did at a junction it passed this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JunctionPass {
    /// Kept its heading.
    Straight,
    /// Turned onto a crossing road.
    Turn,
}

/// A junction the target passed, and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JunctionEvent {
    /// Where.
    pub position: Vec2,
    /// How.
    pub pass: JunctionPass,
}

/// The target on the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target(RoadState);

impl Target {
    /// A target at a uniformly random junction with a random heading that
    /// leads somewhere.
    pub fn random_start(grid: &RoadGrid, rng: &mut impl Rng) -> Self {
        let from = Junction {
            i: rng.random_range(0..=grid.blocks()),
            j: rng.random_range(0..=grid.blocks()),
        };
        let ways = grid.leaving(from);
        let heading = ways
            .get(rng.random_range(0..ways.len().max(1)))
            .copied()
            .unwrap_or(Heading::East);
        Self(RoadState::leaving(from, heading))
    }

    /// Its state on the roads.
    pub fn state(&self) -> &RoadState {
        &self.0
    }

    /// Where the target is.
    pub fn position(&self, grid: &RoadGrid) -> Vec2 {
        self.0.position(grid)
    }

    /// As the core's type.
    pub fn report(&self, grid: &RoadGrid) -> TargetPosition {
        self.0.report(grid)
    }

    /// The direction of travel.
    pub fn heading(&self) -> Heading {
        self.0.heading()
    }

    /// A key equal for equal states.
    pub fn key(&self) -> RoadKey {
        self.0.key()
    }

    /// Drives `speed` metres, choosing uniformly among each junction's
    /// exits; returns the last junction passed, if any.
    pub fn advance(
        &mut self,
        grid: &RoadGrid,
        speed: f32,
        rng: &mut impl Rng,
    ) -> Option<JunctionEvent> {
        let passage = self.0.advance(grid, speed, |exits| {
            exits
                .get(rng.random_range(0..exits.len().max(1)))
                .copied()
                .unwrap_or(Heading::East)
        })?;
        let pass = if passage.leaving == passage.arriving {
            JunctionPass::Straight
        } else {
            JunctionPass::Turn
        };
        Some(JunctionEvent {
            position: grid.position(passage.junction),
            pass,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::collections::HashMap;

    #[test]
    fn stays_on_roads_never_u_turns_and_takes_every_exit() {
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut target = Target::random_start(&grid, &mut rng);
        let mut choices: HashMap<(i32, i32, Heading, Heading), u32> = HashMap::new();
        for _ in 0..200_000 {
            let before = target;
            let heading_before = target.heading();
            let event = target.advance(&grid, 3.0, &mut rng);
            let p = target.position(&grid);
            assert!(grid.distance_to_road(p) < 1e-4, "off road at {p:?}");
            assert!((0.0..=100.0).contains(&p.x) && (0.0..=100.0).contains(&p.y));
            if event.is_some() {
                assert_ne!(target.heading(), heading_before.opposite(), "U-turn");
                *choices
                    .entry((
                        target.state().from().i,
                        target.state().from().j,
                        heading_before,
                        target.heading(),
                    ))
                    .or_default() += 1;
            }
            let moved = (target.position(&grid) - before.position(&grid)).norm();
            // Along one road the step is the speed; around a corner, less.
            assert!(moved <= 3.0 + 1e-4);
        }
        // Every (junction, arrival, exit) combination the grid allows occurs.
        let mut expected = 0;
        for i in 0..=4 {
            for j in 0..=4 {
                for arriving in Heading::ALL {
                    let from = Junction { i, j };
                    // Arrival is possible only from an existing neighbour.
                    if grid.neighbour(from, arriving.opposite()).is_none() {
                        continue;
                    }
                    for exit in grid.exits(from, arriving) {
                        expected += 1;
                        assert!(
                            choices.contains_key(&(i, j, arriving, exit)),
                            "never took {exit:?} at ({i},{j}) arriving {arriving:?}"
                        );
                    }
                }
            }
        }
        assert_eq!(choices.len(), expected);
    }

    #[test]
    fn exits_are_chosen_uniformly() {
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut counts: HashMap<Heading, u32> = HashMap::new();
        let n = 30_000;
        for _ in 0..n {
            let mut t = Target(RoadState::leaving(Junction { i: 2, j: 1 }, Heading::North));
            t.advance(&grid, 24.0, &mut rng);
            t.advance(&grid, 2.0, &mut rng);
            *counts.entry(t.heading()).or_default() += 1;
        }
        assert_eq!(counts.len(), 3);
        for c in counts.values() {
            let share = f64::from(*c) / f64::from(n);
            assert!((share - 1.0 / 3.0).abs() < 0.015, "{counts:?}");
        }
    }

    #[test]
    fn branches_are_the_draws_of_advance() {
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut target = Target::random_start(&grid, &mut rng);
        for step in 0..300 {
            let branches = target
                .state()
                .branches(&grid, 4.5, 1.0)
                .expect("one junction at most");
            let total: f32 = branches.iter().map(|(_, p)| p).sum();
            assert!((total - 1.0).abs() < 1e-6, "step {step}: {total}");
            if step % 50 == 0 {
                // Many draws from here land on the branches, as often as
                // their probabilities say.
                let mut counts: HashMap<RoadKey, u32> = HashMap::new();
                let n = 20_000;
                for _ in 0..n {
                    let mut t = target;
                    t.advance(&grid, 4.5, &mut rng);
                    *counts.entry(t.key()).or_default() += 1;
                }
                for (key, count) in &counts {
                    let p = branches
                        .iter()
                        .find(|(b, _)| b.key() == *key)
                        .map(|(_, p)| *p)
                        .expect("every draw is a branch");
                    assert!((f64::from(*count) / f64::from(n) - f64::from(p)).abs() < 0.02);
                }
            }
            target.advance(&grid, 4.5, &mut rng);
        }
    }

    #[test]
    fn placements_hold_the_true_state() {
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut target = Target::random_start(&grid, &mut rng);
        for _ in 0..2_000 {
            let found = RoadState::placements(&grid, target.position(&grid), 1e-3);
            assert!(found.iter().any(|t| t.key() == target.key()), "{target:?}");
            // On a junction every road out; between two, both directions.
            assert!((2..=4).contains(&found.len()), "{found:?}");
            target.advance(&grid, 3.5, &mut rng);
        }
    }
}
