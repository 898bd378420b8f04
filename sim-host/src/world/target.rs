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
        while self.travelled + remaining >= grid.spacing() {
            remaining -= grid.spacing() - self.travelled;
            let Some(next) = grid.neighbour(self.from, self.heading) else {
                // Headings always lead to a neighbour (exits are checked);
                // stop at the junction rather than leave the grid.
                remaining = 0.0;
                break;
            };
            self.from = next;
            self.travelled = 0.0;
            let exits = grid.exits(next, self.heading);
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
                position: grid.position(next),
                pass,
            });
        }
        self.travelled += remaining;
        event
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
}
