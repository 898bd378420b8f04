//! Where a target is on the road grid, and how it drives (paper, "Urban
//! Simulator": constant speed, "choosing a direction randomly at each
//! junction"; never a U-turn).
//!
//! A state is the junction it left, its heading and the distance travelled,
//! so it stays exactly on a road centre line. The simulator drives one with
//! its random draws ([`RoadState::advance`]); a tracker enumerates the same
//! draws with their probabilities ([`RoadState::branches`]). Both go through
//! one drive step, so they cannot drift apart.

use super::grid::{Heading, Junction, RoadGrid};
use crate::geometry::{TargetPosition, Vec2};

/// Most junctions one [`RoadState::advance`] passes: each consumes a whole
/// block of at least [`super::MIN_ROAD_SPACING_M`], so this bounds the loop
/// for any speed up to 64 m a step; beyond it the target waits at the
/// junction it reached.
pub const MAX_JUNCTIONS_PER_STEP: usize = 64;
/// Most branches of one step: a step no longer than a block passes at most
/// one junction, which has at most three exits.
pub const MAX_BRANCHES: usize = 3;
/// Most states that lie at one place: on a junction, one per road leaving it
/// (for a tolerance under a quarter block, see [`RoadState::placements`]).
pub const MAX_PLACEMENTS: usize = 4;

/// A state as an ordered key: the junction it left, its heading, the bits of
/// the distance travelled. Equal states have equal keys.
pub type RoadKey = (Junction, Heading, u32);

/// A junction passed during a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JunctionPassage {
    /// Where.
    pub junction: Junction,
    /// The heading it arrived with.
    pub arriving: Heading,
    /// The heading it left by.
    pub leaving: Heading,
}

/// Why [`RoadState::branches`] cannot enumerate a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BranchError {
    /// The step passes more than one junction (its speed exceeds a block).
    StepLongerThanBlock,
}

/// A target on the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoadState {
    from: Junction,
    heading: Heading,
    travelled: f32,
}

impl RoadState {
    /// A target leaving `from` by `heading`.
    pub fn leaving(from: Junction, heading: Heading) -> Self {
        Self {
            from,
            heading,
            travelled: 0.0,
        }
    }

    /// The junction it last left.
    pub fn from(&self) -> Junction {
        self.from
    }

    /// The direction of travel.
    pub fn heading(&self) -> Heading {
        self.heading
    }

    /// Metres driven since the junction it left.
    pub fn travelled(&self) -> f32 {
        self.travelled
    }

    /// The same road and heading, `travelled` metres from the junction.
    pub(crate) fn with_travelled(self, travelled: f32) -> Self {
        Self { travelled, ..self }
    }

    /// Whether `other` is on the same road and heading within `merge_m`
    /// metres (a belief keeps the two as one state).
    pub(crate) fn merges_with(&self, other: &RoadState, merge_m: f32) -> bool {
        self.from == other.from
            && self.heading == other.heading
            && (self.travelled - other.travelled).abs() <= merge_m
    }

    /// Where the target is.
    pub fn position(&self, grid: &RoadGrid) -> Vec2 {
        grid.position(self.from) + self.heading.unit() * self.travelled
    }

    /// As a report (grid positions lie inside the square, which the
    /// configuration keeps inside the world's bounds).
    pub fn report(&self, grid: &RoadGrid) -> TargetPosition {
        TargetPosition::saturating(self.position(grid))
    }

    /// A key equal for equal states (a belief merges on it).
    pub fn key(&self) -> RoadKey {
        (self.from, self.heading, self.travelled.to_bits())
    }

    /// Drives `speed` metres, leaving each junction passed by the heading
    /// `choose` picks among its exits (given in [`Heading::ALL`] order,
    /// never empty); returns the last junction passed.
    pub fn advance(
        &mut self,
        grid: &RoadGrid,
        speed: f32,
        mut choose: impl FnMut(&[Heading]) -> Heading,
    ) -> Option<JunctionPassage> {
        let mut remaining = speed;
        let mut passage = None;
        for _ in 0..MAX_JUNCTIONS_PER_STEP {
            let Some(left) = self.drive(grid, remaining) else {
                break;
            };
            remaining = left;
            let exits = grid.exits(self.from, self.heading);
            let arriving = self.heading;
            let chosen = choose(&exits);
            // A choice outside the exits would leave the roads.
            self.heading = if exits.contains(&chosen) {
                chosen
            } else {
                exits.first().copied().unwrap_or(arriving.opposite())
            };
            passage = Some(JunctionPassage {
                junction: self.from,
                arriving,
                leaving: self.heading,
            });
        }
        passage
    }

    /// Every state this one can become after driving `speed` metres, with
    /// its probability: the draws of [`advance`](Self::advance) enumerated,
    /// each exit of a junction weighted `turn_weight` against 1 for keeping
    /// the heading (1: a uniform choice, as the simulator's target makes).
    pub fn branches(
        &self,
        grid: &RoadGrid,
        speed: f32,
        turn_weight: f32,
    ) -> Result<heapless::Vec<(RoadState, f32), MAX_BRANCHES>, BranchError> {
        let mut out = heapless::Vec::new();
        let mut target = *self;
        let Some(left) = target.drive(grid, speed) else {
            let _ = out.push((target, 1.0));
            return Ok(out);
        };
        let exits = grid.exits(target.from, target.heading);
        // A weight that is no positive number counts as 1 (uniform).
        let turn_weight = if turn_weight > 0.0 && turn_weight.is_finite() {
            turn_weight
        } else {
            1.0
        };
        let weight = |exit: Heading| {
            if exit == target.heading {
                1.0
            } else {
                turn_weight
            }
        };
        let total: f32 = exits.iter().map(|e| weight(*e)).sum();
        for exit in exits {
            let mut next = Self {
                heading: exit,
                ..target
            };
            if next.drive(grid, left).is_some() {
                return Err(BranchError::StepLongerThanBlock);
            }
            out.push((next, weight(exit) / total))
                .map_err(|_| BranchError::StepLongerThanBlock)?;
        }
        Ok(out)
    }

    /// Every state whose position is within `tolerance_m` of `p`: on a
    /// junction, one per road leaving it; between two, one per direction of
    /// travel. A state that has all but reached its next junction is that
    /// junction's, so each place is counted once; with `tolerance_m` under
    /// a quarter block no place has more than [`MAX_PLACEMENTS`] (the
    /// property test below), and any beyond would be dropped.
    pub fn placements(
        grid: &RoadGrid,
        p: Vec2,
        tolerance_m: f32,
    ) -> heapless::Vec<RoadState, MAX_PLACEMENTS> {
        let mut found = heapless::Vec::new();
        for from in grid.junctions() {
            for heading in grid.leaving(from) {
                let along = (p - grid.position(from)).dot(heading.unit());
                let state = Self {
                    from,
                    heading,
                    travelled: along.max(0.0),
                };
                let close = (state.position(grid) - p).norm() <= tolerance_m;
                if close && state.travelled < grid.spacing() - tolerance_m {
                    let _ = found.push(state);
                }
            }
        }
        found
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
    use proptest::prelude::*;

    fn paper() -> RoadGrid {
        RoadGrid::new(100.0, 25.0).unwrap()
    }

    #[test]
    fn a_step_through_a_junction_branches_over_its_exits() {
        let grid = paper();
        let mut state = RoadState::leaving(Junction { i: 2, j: 1 }, Heading::North);
        state.travelled = 24.0;
        let branches = state.branches(&grid, 2.0, 1.0).unwrap();
        assert_eq!(branches.len(), 3);
        for (next, p) in &branches {
            assert_eq!(next.from(), Junction { i: 2, j: 2 });
            assert_ne!(next.heading(), Heading::South);
            assert_eq!(next.travelled, 1.0);
            assert!((p - 1.0 / 3.0).abs() < 1e-7);
        }
        // Turns weighted half of going straight: 1/2 straight, 1/4 each turn.
        let weighted = state.branches(&grid, 2.0, 0.5).unwrap();
        for (next, p) in &weighted {
            let expected = if next.heading() == Heading::North {
                0.5
            } else {
                0.25
            };
            assert_eq!(*p, expected);
        }
        let along = RoadState::leaving(Junction { i: 0, j: 0 }, Heading::East);
        assert_eq!(along.branches(&grid, 4.0, 1.0).unwrap().len(), 1);
        assert_eq!(
            along.branches(&grid, 60.0, 1.0),
            Err(BranchError::StepLongerThanBlock)
        );
    }

    #[test]
    fn advance_takes_the_chosen_exit_and_never_leaves_the_roads() {
        let grid = paper();
        let mut state = RoadState::leaving(Junction { i: 0, j: 0 }, Heading::East);
        let passage = state.advance(&grid, 26.0, |exits| exits[0]);
        assert_eq!(
            passage,
            Some(JunctionPassage {
                junction: Junction { i: 1, j: 0 },
                arriving: Heading::East,
                leaving: Heading::North,
            })
        );
        // A choice that is no exit (a U-turn) is not taken.
        let mut state = RoadState::leaving(Junction { i: 0, j: 0 }, Heading::East);
        state.advance(&grid, 26.0, |_| Heading::West);
        assert_ne!(state.heading(), Heading::West);
        // Any speed ends: a 1 km step stops after MAX_JUNCTIONS_PER_STEP.
        let dense = RoadGrid::new(100.0, 1.0).unwrap();
        let mut fast = RoadState::leaving(Junction { i: 0, j: 0 }, Heading::East);
        fast.advance(&dense, 1_000.0, |e| e[0]);
        assert!(dense.distance_to_road(fast.position(&dense)) < 1e-3);
    }

    proptest! {
        #[test]
        fn branches_follow_advance_and_placements_find_the_state(
            seed in any::<u64>(),
            spacing in 10.0f32..50.0,
            speed in 0.5f32..5.0,
            steps in 1usize..200,
        ) {
            let grid = RoadGrid::new(100.0, spacing).unwrap();
            let mut draw = seed;
            let mut pick = |exits: &[Heading]| {
                draw = draw.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                exits[(draw >> 33) as usize % exits.len()]
            };
            let mut state = RoadState::leaving(Junction { i: 0, j: 0 }, Heading::North);
            for _ in 0..steps {
                let branches = state.branches(&grid, speed, 1.0).unwrap();
                let total: f32 = branches.iter().map(|(_, p)| p).sum();
                prop_assert!((total - 1.0).abs() < 1e-6);
                state.advance(&grid, speed, &mut pick);
                prop_assert!(branches.iter().any(|(b, _)| b.key() == state.key()));
                let found = RoadState::placements(&grid, state.position(&grid), spacing / 5.0);
                prop_assert!(found.iter().any(|s| (s.position(&grid) - state.position(&grid)).norm() <= spacing / 5.0));
                let exact = RoadState::placements(&grid, state.position(&grid), 1e-3);
                // The same road and direction (the distance travelled is
                // recomputed from the position, so it may differ in the
                // last bit), unless the state is all but at its next
                // junction, which places it there.
                let same_road = exact
                    .iter()
                    .any(|s| s.from() == state.from() && s.heading() == state.heading());
                prop_assert!(same_road || state.travelled >= spacing - 1e-3);
                prop_assert!((1..=MAX_PLACEMENTS).contains(&exact.len()));
            }
        }
    }
}
