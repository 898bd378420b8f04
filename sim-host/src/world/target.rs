//! The ground target: drives at constant speed along the roads and, at each
//! junction, picks uniformly among the ways on (paper, "Urban Simulator":
//! "choosing a direction randomly at each junction of the road").
//!
//! Its position is kept as the junction it left, its heading and the
//! distance travelled, so it stays exactly on a road centre line.

use crate::world::roads::{Heading, Junction, RoadGrid};
use firmware_core::geometry::{TargetPosition, Vec2};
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

/// A target state as an ordered key: the junction it left, its heading,
/// the bits of the distance travelled.
pub type TargetKey = (Junction, Heading, u32);

/// The target on the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    from: Junction,
    heading: Heading,
    travelled: f32,
}

impl Target {
    /// A target at a uniformly random junction with a random heading that
    /// leads somewhere.
    pub fn random_start(grid: &RoadGrid, rng: &mut impl Rng) -> Self {
        let from = Junction {
            i: rng.random_range(0..=grid.blocks()),
            j: rng.random_range(0..=grid.blocks()),
        };
        let ways: heapless::Vec<Heading, 4> = Heading::ALL
            .into_iter()
            .filter(|h| grid.neighbour(from, *h).is_some())
            .collect();
        let heading = ways
            .get(rng.random_range(0..ways.len().max(1)))
            .copied()
            .unwrap_or(Heading::East);
        Self {
            from,
            heading,
            travelled: 0.0,
        }
    }

    /// Where the target is.
    pub fn position(&self, grid: &RoadGrid) -> Vec2 {
        grid.position(self.from) + self.heading.unit() * self.travelled
    }

    /// As the core's type (always valid: the grid is inside the square).
    pub fn report(&self, grid: &RoadGrid) -> TargetPosition {
        let p = self.position(grid);
        TargetPosition::new(p.x, p.y).expect("grid positions lie inside the validated square")
    }

    /// The direction of travel.
    pub fn heading(&self) -> Heading {
        self.heading
    }

    /// Drives `speed` metres; returns the last junction passed, if any.
    pub fn advance(
        &mut self,
        grid: &RoadGrid,
        speed: f32,
        rng: &mut impl Rng,
    ) -> Option<JunctionEvent> {
        let mut remaining = speed;
        let mut event = None;
        // A step is at most `MAX_STEP_M` and a block at least 1 m long, so
        // this loop passes a bounded number of junctions.
        while let Some(left) = self.drive(grid, remaining) {
            remaining = left;
            let exits = grid.exits(self.from, self.heading);
            let chosen = exits
                .get(rng.random_range(0..exits.len()))
                .copied()
                .unwrap_or(self.heading.opposite());
            let pass = if chosen == self.heading {
                JunctionPass::Straight
            } else {
                JunctionPass::Turn
            };
            self.heading = chosen;
            event = Some(JunctionEvent {
                position: grid.position(self.from),
                pass,
            });
        }
        event
    }

    /// Every target this one can become after driving `speed` metres, with
    /// its probability: the draws of [`advance`](Self::advance) enumerated
    /// (uniform among the exits at each junction passed). A causal tracker
    /// that knows the target's rules predicts with it.
    pub fn branches(&self, grid: &RoadGrid, speed: f32) -> Vec<(Target, f64)> {
        let mut done = Vec::new();
        let mut driving = vec![(*self, speed, 1.0_f64)];
        // Bounded as `advance` is: each junction consumes a whole block.
        while let Some((mut target, remaining, p)) = driving.pop() {
            let Some(left) = target.drive(grid, remaining) else {
                done.push((target, p));
                continue;
            };
            let exits = grid.exits(target.from, target.heading);
            let share = p / exits.len().max(1) as f64;
            for exit in exits {
                driving.push((
                    Target {
                        heading: exit,
                        ..target
                    },
                    left,
                    share,
                ));
            }
        }
        done
    }

    /// Every target state whose position is within `tolerance_m` of `p`:
    /// on a junction, one per road leaving it; between two, one per
    /// direction of travel.
    pub fn placements(grid: &RoadGrid, p: Vec2, tolerance_m: f32) -> Vec<Target> {
        let mut found = Vec::new();
        for i in 0..=grid.blocks() {
            for j in 0..=grid.blocks() {
                let from = Junction { i, j };
                for heading in Heading::ALL {
                    if grid.neighbour(from, heading).is_none() {
                        continue;
                    }
                    let along = (p - grid.position(from)).dot(heading.unit());
                    let travelled = along.max(0.0);
                    let target = Target {
                        from,
                        heading,
                        travelled,
                    };
                    let close = (target.position(grid) - p).norm() <= tolerance_m;
                    if close && travelled < grid.spacing() - tolerance_m {
                        found.push(target);
                    }
                }
            }
        }
        found
    }

    /// A key equal for equal states (the tracker merges on it).
    pub fn key(&self) -> TargetKey {
        (self.from, self.heading, self.travelled.to_bits())
    }

    /// Drives towards the next junction for at most `remaining` metres; on
    /// reaching it, stops there and returns the metres still to drive.
    /// (With no junction ahead, which exits never allow, it stays.)
    fn drive(&mut self, grid: &RoadGrid, remaining: f32) -> Option<f32> {
        if self.travelled + remaining < grid.spacing() {
            self.travelled += remaining;
            return None;
        }
        let left = remaining - (grid.spacing() - self.travelled);
        self.from = grid.neighbour(self.from, self.heading)?;
        self.travelled = 0.0;
        Some(left)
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
        let grid = RoadGrid::new(100.0, 25.0);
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
                        target.from.i,
                        target.from.j,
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
        let grid = RoadGrid::new(100.0, 25.0);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut counts: HashMap<Heading, u32> = HashMap::new();
        let n = 30_000;
        for _ in 0..n {
            let mut t = Target {
                from: Junction { i: 2, j: 1 },
                heading: Heading::North,
                travelled: 24.0,
            };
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
        let grid = RoadGrid::new(100.0, 25.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut target = Target::random_start(&grid, &mut rng);
        for step in 0..300 {
            let branches = target.branches(&grid, 4.5);
            let total: f64 = branches.iter().map(|(_, p)| p).sum();
            assert!((total - 1.0).abs() < 1e-12, "step {step}: {total}");
            if step % 50 == 0 {
                // Many draws from here land on the branches, as often as
                // their probabilities say.
                let mut counts: HashMap<TargetKey, u32> = HashMap::new();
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
                    assert!((f64::from(*count) / f64::from(n) - p).abs() < 0.02);
                }
            }
            target.advance(&grid, 4.5, &mut rng);
        }
    }

    #[test]
    fn placements_hold_the_true_state() {
        let grid = RoadGrid::new(100.0, 25.0);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut target = Target::random_start(&grid, &mut rng);
        for _ in 0..2_000 {
            let found = Target::placements(&grid, target.position(&grid), 1e-3);
            assert!(found.iter().any(|t| t.key() == target.key()), "{target:?}");
            // On a junction every road out; between two, both directions.
            assert!((2..=4).contains(&found.len()), "{found:?}");
            target.advance(&grid, 3.5, &mut rng);
        }
    }
}
