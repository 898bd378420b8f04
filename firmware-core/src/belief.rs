//! Where a lost target may be: a probability over its states on the road
//! grid, the Bayes filter of a tracker that knows the target's rules
//! (constant speed, a uniform choice of exit at each junction, no U-turn).
//!
//! Each step: [`predict`](RoadBelief::predict) spreads every state over its
//! [`RoadState::branches`]; [`correct`](RoadBelief::correct) keeps the
//! states at a sighting's position, or, with no sighting, weighs down the
//! states the camera would have seen (Algorithm 1's visible test: no
//! collision, a clear sight line, in the field of view) by the chance of a
//! missed report, `1 − detection probability`. A lost report is no proof
//! that the target is elsewhere: with a detection probability of 1, a
//! report lost on the link rules out the true state, and the plan then
//! searches where the target is not (at 30 % link loss the flight's TIME
//! fell from 99 % to 80 %).
//!
//! ## Guarantees
//!
//! - Fixed memory: at most [`MAX_BELIEF_STATES`] states, updated in place.
//!   States that start
//!   from one sighting (or from the junctions) all travel the same distance
//!   from their last junction, so a belief holds at most one state per
//!   directed road segment, which [`TargetRoads::new`] checks fits. States
//!   of the same segment within the sighting tolerance merge; should a
//!   belief still fill up, the least probable state gives way, so it stays
//!   a bounded approximation rather than failing.
//! - Probabilities are `f32`, summed in the states' fixed order: the same
//!   bits on the host and the Cortex-M4.
//! - Never panics; an impossible observation (no state explains it) is a
//!   `None` the caller restarts from.

use crate::geometry::{
    collides_with_any, line_of_sight_clear, FieldOfView, ObstacleMap, Sighting, TargetPosition,
    UavPosition, Vec2,
};
use crate::roads::{RoadGrid, RoadState};

/// Most states a belief holds: one per directed road segment of a grid of
/// 4 × 4 blocks (`4·b·(b+1)`), the training worlds' (a 100 m square with
/// roads every 25 to 50 m). Each state takes 20 bytes, and the planner
/// keeps three beliefs at once; the paper's largest map (200 m, roads every
/// 25 m: 288 segments) needs this raised, at 17 KB more RAM.
pub const MAX_BELIEF_STATES: usize = 80;
/// Largest sighting tolerance, as a fraction of the road spacing: below a
/// quarter block a place is on at most four states
/// ([`crate::roads::MAX_PLACEMENTS`]).
pub const MAX_TOLERANCE_BLOCKS: f32 = 0.25;

/// Why the target's road model was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetRoadsError {
    /// The grid has more directed segments than [`MAX_BELIEF_STATES`].
    TooManySegments,
    /// The speed is not in `[0, road spacing]` (a longer step would pass
    /// two junctions in one step).
    SpeedOutOfRange,
    /// The tolerance is not in `(0, MAX_TOLERANCE_BLOCKS · spacing)`.
    ToleranceOutOfRange,
    /// The detection probability is not in `(0, 1]`.
    DetectionOutOfRange,
}

/// What a tracker assumes about the target: its roads, its speed, how far
/// a report may lie from the road state it comes from, and how likely a
/// target in view is reported.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetRoads {
    grid: RoadGrid,
    speed_m: f32,
    tolerance_m: f32,
    detection: f32,
}

impl TargetRoads {
    /// A checked model: `speed_m` metres a step on `grid`, reports within
    /// `tolerance_m` of the true position, a target in view reported with
    /// probability `detection`.
    pub fn new(
        grid: RoadGrid,
        speed_m: f32,
        tolerance_m: f32,
        detection: f32,
    ) -> Result<Self, TargetRoadsError> {
        if grid.directed_segments() > MAX_BELIEF_STATES {
            return Err(TargetRoadsError::TooManySegments);
        }
        if !(0.0..=grid.spacing()).contains(&speed_m) {
            return Err(TargetRoadsError::SpeedOutOfRange);
        }
        if !(tolerance_m > 0.0 && tolerance_m < MAX_TOLERANCE_BLOCKS * grid.spacing()) {
            return Err(TargetRoadsError::ToleranceOutOfRange);
        }
        if !(detection > 0.0 && detection <= 1.0) {
            return Err(TargetRoadsError::DetectionOutOfRange);
        }
        Ok(Self {
            grid,
            speed_m,
            tolerance_m,
            detection,
        })
    }

    /// The road grid.
    pub fn grid(&self) -> &RoadGrid {
        &self.grid
    }

    /// Metres the target drives a step.
    pub fn speed_m(&self) -> f32 {
        self.speed_m
    }

    /// Metres within which a report and a state are the same place.
    pub fn tolerance_m(&self) -> f32 {
        self.tolerance_m
    }

    /// The probability that a target in view is reported.
    pub fn detection(&self) -> f32 {
        self.detection
    }
}

/// A belief's states where they are on the map (east, north) with their
/// probabilities, in the belief's order: what a camera position is scored
/// against ([`RoadBelief::placed`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlacedBelief {
    states: heapless::Vec<(Vec2, f32), MAX_BELIEF_STATES>,
    /// Each state's report's east coordinate and index, by east ascending:
    /// a camera's footprint is a window of it.
    by_east: heapless::Vec<(f32, u8), MAX_BELIEF_STATES>,
}

/// Words of a mask of a belief's states.
const MASK_WORDS: usize = MAX_BELIEF_STATES.div_ceil(32);

/// Metres the east window of [`PlacedBelief::seen_probability`] is widened
/// by: more than any rounding of a coordinate difference on the map.
const WINDOW_SLACK_M: f32 = 0.01;

impl PlacedBelief {
    /// `states` placed, and sorted by east (insertion: at most
    /// [`MAX_BELIEF_STATES`] states, and no panic path).
    fn new(states: heapless::Vec<(Vec2, f32), MAX_BELIEF_STATES>) -> Self {
        let mut by_east: heapless::Vec<(f32, u8), MAX_BELIEF_STATES> = heapless::Vec::new();
        for (i, (at, _)) in states.iter().enumerate() {
            let east = TargetPosition::saturating(*at).horizontal().x;
            // At most MAX_BELIEF_STATES (≤ 128) states: never full, i fits.
            let _ = by_east.push((east, i as u8));
            let mut j = by_east.len().saturating_sub(1);
            while j > 0 {
                match (by_east.get(j - 1), by_east.get(j)) {
                    (Some(a), Some(b)) if a.0 > b.0 => by_east.swap(j - 1, j),
                    _ => break,
                }
                j -= 1;
            }
        }
        Self { states, by_east }
    }

    /// The probability that a camera at `uav` sees the target, and would
    /// still see it moved by up to `inset_m` (a drift) in any direction.
    ///
    /// Only the states in the footprint's east window are tested; the
    /// probabilities of those in view are summed in the belief's order, so
    /// the sum is the one over every state, bit for bit.
    pub fn seen_probability(
        &self,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
        inset_m: f32,
    ) -> f32 {
        if collides_with_any(uav, obstacles, 0.0) {
            return 0.0;
        }
        let mut visible = [0u32; MASK_WORDS];
        let reach = fov.footprint_radius(uav.z()) - inset_m;
        if reach >= 0.0 {
            let east = uav.horizontal().x;
            let (lo, hi) = (
                east - (reach + WINDOW_SLACK_M),
                east + (reach + WINDOW_SLACK_M),
            );
            let first = self.by_east.partition_point(|(x, _)| *x < lo);
            let window = self.by_east.get(first..).unwrap_or(&[]);
            for (_, i) in window.iter().take_while(|(x, _)| *x <= hi) {
                let i = usize::from(*i);
                let (Some((at, _)), Some(word)) = (self.states.get(i), visible.get_mut(i / 32))
                else {
                    continue;
                };
                let at = TargetPosition::saturating(*at);
                if fov.contains_inset(uav, &at, inset_m) && line_of_sight_clear(uav, &at, obstacles)
                {
                    *word |= 1 << (i % 32);
                }
            }
        }
        // The visible states' probabilities in the belief's order.
        let mut word = 0;
        let mut bits = 0u32;
        core::iter::from_fn(|| {
            while bits == 0 {
                bits = *visible.get(word)?;
                word += 1;
            }
            let i = (word - 1) * 32 + bits.trailing_zeros() as usize;
            bits &= bits - 1;
            Some(i)
        })
        .filter_map(|i| self.states.get(i))
        .map(|(_, p)| p)
        .sum()
    }

    /// The expected horizontal distance from the edge of a camera's
    /// footprint at `uav` to the target (0 for a target inside it: what the
    /// UAV still has to close to see it), and the expected horizontal
    /// distance from `uav` to the target: one distance per state for both.
    pub fn expected_gap_and_distance(&self, uav: &UavPosition, fov: &FieldOfView) -> (f32, f32) {
        let radius = fov.footprint_radius(uav.z());
        // −0.0, the neutral element `Sum` starts from.
        let (mut gap, mut distance) = (-0.0f32, -0.0f32);
        for (at, p) in &self.states {
            let d = (*at - uav.horizontal()).norm();
            gap += p * (d - radius).max(0.0);
            distance += p * d;
        }
        (gap, distance)
    }
}

/// The belief: states with their probabilities, in a fixed order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoadBelief {
    states: heapless::Vec<(RoadState, f32), MAX_BELIEF_STATES>,
}

impl RoadBelief {
    /// Knowledge of nothing but the rules: a target on any junction,
    /// leaving it by any road, every junction alike.
    pub fn anywhere(roads: &TargetRoads) -> Self {
        let grid = roads.grid();
        let mut belief = Self::default();
        for from in grid.junctions() {
            let ways = grid.leaving(from);
            let share = 1.0 / ways.len().max(1) as f32;
            for heading in ways {
                belief.insert(roads, RoadState::leaving(from, heading), share);
            }
        }
        belief.normalise();
        belief
    }

    /// A target seen at `p` with no history: every state placed there,
    /// alike; `None` when no road passes within the tolerance.
    pub fn seen_at(roads: &TargetRoads, p: &TargetPosition) -> Option<Self> {
        let mut belief = Self::default();
        for state in RoadState::placements(roads.grid(), p.horizontal(), roads.tolerance_m()) {
            belief.insert(roads, state, 1.0);
        }
        belief.normalise();
        (!belief.is_empty()).then_some(belief)
    }

    /// This step's camera (`seen`, from `uav`) on the belief: predicted
    /// and corrected when it is `fresh` (about the step before), else (the
    /// first step, or a sighting or miss no state explains) started from
    /// this camera alone: the sighting's placements, or every junction less
    /// what it would have seen. Empty only for a sighting no road passes
    /// near.
    pub fn update(
        &mut self,
        fresh: bool,
        roads: &TargetRoads,
        seen: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) {
        if fresh {
            self.predict(roads);
            if self.correct(roads, seen, uav, obstacles, fov) {
                return;
            }
        }
        *self = match seen {
            Some(p) => Self::seen_at(roads, p).unwrap_or_default(),
            None => {
                let mut rest = Self::anywhere(roads);
                if !rest.correct(roads, None, uav, obstacles, fov) {
                    rest = Self::anywhere(roads);
                }
                rest
            }
        };
    }

    /// The states and their probabilities.
    pub fn states(&self) -> &[(RoadState, f32)] {
        &self.states
    }

    /// Whether no state is left.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// One step of the target's motion. A state whose step cannot be
    /// enumerated (which [`TargetRoads::new`]'s speed check rules out) keeps
    /// its place.
    pub fn predict(&mut self, roads: &TargetRoads) {
        let mut next = Self::default();
        for (state, p) in &self.states {
            match state.branches(roads.grid(), roads.speed_m()) {
                Ok(branches) => {
                    for (branch, q) in branches {
                        next.insert(roads, branch, p * q);
                    }
                }
                Err(_) => next.insert(roads, *state, *p),
            }
        }
        *self = next;
    }

    /// What this step's camera said: a sighting at `report` (keeps the
    /// states there), or none from `uav` (weighs the states in view by
    /// `1 − detection`). Renormalised; `false` (and empty) when it
    /// contradicts every state (the caller decides how to start over).
    pub fn correct(
        &mut self,
        roads: &TargetRoads,
        report: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) -> bool {
        // A camera inside an obstacle sees nothing (Algorithm 1's collision
        // branch comes first), so its miss rules nothing out.
        let collided = collides_with_any(uav, obstacles, 0.0);
        let grid = roads.grid();
        let missed = 1.0 - roads.detection();
        for (state, p) in self.states.iter_mut() {
            let at = state.report(grid);
            let likelihood = match report {
                Some(seen) => {
                    let here = (at.horizontal() - seen.horizontal()).norm() <= roads.tolerance_m();
                    if here {
                        1.0
                    } else {
                        0.0
                    }
                }
                None if collided || !Sighting::assess(uav, &at, obstacles, fov).visible() => 1.0,
                None => missed,
            };
            *p *= likelihood;
        }
        self.states.retain(|(_, p)| *p > 0.0);
        self.normalise();
        !self.is_empty()
    }

    /// The states placed on the map, for the planner to score many camera
    /// positions against one prediction (each position computed once).
    pub fn placed(&self, roads: &TargetRoads) -> PlacedBelief {
        let mut states = heapless::Vec::new();
        for (state, p) in &self.states {
            // As many as the belief's states: never full.
            let _ = states.push((state.position(roads.grid()), *p));
        }
        PlacedBelief::new(states)
    }

    /// Adds `p` to the state on `state`'s segment within the tolerance, or
    /// appends it; a full belief drops its least probable state for a more
    /// probable newcomer.
    fn insert(&mut self, roads: &TargetRoads, state: RoadState, p: f32) {
        let grid = roads.grid();
        let same = self.states.iter_mut().find(|(s, _)| {
            s.from() == state.from()
                && s.heading() == state.heading()
                && (s.position(grid) - state.position(grid)).norm() <= roads.tolerance_m()
        });
        if let Some((_, mass)) = same {
            *mass += p;
            return;
        }
        if self.states.push((state, p)).is_ok() {
            return;
        }
        let least = self
            .states
            .iter_mut()
            .min_by(|(_, a), (_, b)| a.total_cmp(b));
        if let Some(slot) = least.filter(|(_, q)| *q < p) {
            *slot = (state, p);
        }
    }

    /// Scales the probabilities to sum to 1 (drops every state when they
    /// sum to nothing).
    fn normalise(&mut self) {
        let total: f32 = self.states.iter().map(|(_, p)| p).sum();
        if !(total > 0.0 && total.is_finite()) {
            self.states.clear();
            return;
        }
        for (_, p) in self.states.iter_mut() {
            *p /= total;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{FovShape, Vec2};
    use crate::roads::Heading;

    fn paper() -> TargetRoads {
        TargetRoads::new(RoadGrid::new(100.0, 25.0).unwrap(), 4.0, 0.01, 1.0).unwrap()
    }

    fn no_obstacles() -> ObstacleMap {
        ObstacleMap::from_slice(&[]).unwrap()
    }

    /// The sum [`PlacedBelief::seen_probability`] must equal: every state
    /// tested, in the belief's order.
    fn seen_by_every_state(
        placed: &PlacedBelief,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
        inset_m: f32,
    ) -> f32 {
        if collides_with_any(uav, obstacles, 0.0) {
            return 0.0;
        }
        placed
            .states
            .iter()
            .filter(|(at, _)| {
                let at = TargetPosition::saturating(*at);
                fov.contains_inset(uav, &at, inset_m) && line_of_sight_clear(uav, &at, obstacles)
            })
            .map(|(_, p)| p)
            .sum()
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(512))]

        /// The east window and the mask give the sum over every state, bit
        /// for bit, for any belief, camera, footprint, drift and obstacles.
        #[test]
        fn the_windowed_sight_sum_is_the_sum_over_every_state(
            steps in 0usize..6,
            speed in 1.0f32..12.0,
            x in -20.0f32..120.0,
            y in -20.0f32..120.0,
            z in 0.5f32..60.0,
            half_angle in 5.0f32..80.0,
            square in proptest::prelude::any::<bool>(),
            inset in 0.0f32..6.0,
            towers in proptest::collection::vec((0.0f32..100.0, 0.0f32..100.0, 1.0f32..8.0, 1.0f32..40.0), 0..5),
        ) {
            let roads = TargetRoads::new(RoadGrid::new(100.0, 25.0).unwrap(), speed, 0.01, 1.0).unwrap();
            let mut belief = RoadBelief::anywhere(&roads);
            for _ in 0..steps {
                belief.predict(&roads);
            }
            let placed = belief.placed(&roads);
            let shape = if square { FovShape::Square } else { FovShape::Circle };
            let fov = FieldOfView::new(half_angle, shape).unwrap();
            let uav = UavPosition::new(x, y, z).unwrap();
            let mut obstacles = ObstacleMap::new();
            for (ox, oy, r, h) in towers {
                obstacles.push(crate::geometry::Obstacle::new(ox, oy, r, h).unwrap()).unwrap();
            }
            let windowed = placed.seen_probability(&uav, &obstacles, &fov, inset);
            let every = seen_by_every_state(&placed, &uav, &obstacles, &fov, inset);
            proptest::prop_assert_eq!(windowed.to_bits(), every.to_bits());
        }
    }

    #[test]
    fn sums_start_from_the_neutral_element_the_planner_assumes() {
        // expected_gap_and_distance starts its sums from −0.0, as `Sum` does.
        let empty: f32 = core::iter::empty::<f32>().sum();
        assert_eq!(empty.to_bits(), (-0.0f32).to_bits());
    }

    #[test]
    fn refuses_what_it_cannot_hold_or_enumerate() {
        let grid = |side, spacing| RoadGrid::new(side, spacing).unwrap();
        assert_eq!(
            TargetRoads::new(grid(200.0, 25.0), 4.0, 0.1, 1.0),
            Err(TargetRoadsError::TooManySegments)
        );
        assert!(TargetRoads::new(grid(200.0, 50.0), 4.0, 0.1, 1.0).is_ok());
        assert_eq!(
            TargetRoads::new(grid(100.0, 25.0), 26.0, 0.1, 1.0),
            Err(TargetRoadsError::SpeedOutOfRange)
        );
        for detection in [0.0, 1.5, f32::NAN] {
            assert_eq!(
                TargetRoads::new(grid(100.0, 25.0), 4.0, 0.1, detection),
                Err(TargetRoadsError::DetectionOutOfRange)
            );
        }
        for tolerance in [0.0, 6.25, f32::NAN] {
            assert_eq!(
                TargetRoads::new(grid(100.0, 25.0), 4.0, tolerance, 1.0),
                Err(TargetRoadsError::ToleranceOutOfRange)
            );
        }
    }

    #[test]
    fn anywhere_holds_every_way_out_of_every_junction() {
        let belief = RoadBelief::anywhere(&paper());
        // 4 corners × 2 + 12 edges × 3 + 9 inner × 4 ways.
        assert_eq!(belief.states().len(), 80);
        let total: f32 = belief.states().iter().map(|(_, p)| p).sum();
        assert!((total - 1.0).abs() < 1e-5);
    }

    #[test]
    fn a_sighting_collapses_and_a_miss_removes_what_was_in_view() {
        let roads = paper();
        let fov = FieldOfView::new(30.0, FovShape::Circle).unwrap();
        let obstacles = no_obstacles();
        let start = TargetPosition::new(50.0, 50.0).unwrap();
        let belief = RoadBelief::seen_at(&roads, &start).unwrap();
        assert_eq!(belief.states().len(), 4);
        let mut next = belief.clone();
        next.predict(&roads);
        // A camera right above the junction at 10 m sees 5.8 m around it:
        // a miss there leaves nothing; one above the east road keeps the
        // three other roads.
        let above = UavPosition::saturating(start.horizontal(), 10.0);
        let mut nothing = next.clone();
        assert!(!nothing.correct(&roads, None, &above, &obstacles, &fov));
        assert!(nothing.is_empty());
        let east = UavPosition::saturating(start.horizontal() + Vec2::new(4.0, 0.0), 5.0);
        let mut missed = next.clone();
        assert!(missed.correct(&roads, None, &east, &obstacles, &fov));
        assert_eq!(missed.states().len(), 3);
        for (state, p) in missed.states() {
            assert_ne!(state.heading(), Heading::East);
            assert!((p - 1.0 / 3.0).abs() < 1e-6);
        }
        let east_position = TargetPosition::new(54.0, 50.0).unwrap();
        let mut seen = next.clone();
        assert!(seen.correct(&roads, Some(&east_position), &east, &obstacles, &fov));
        assert_eq!(seen.states().len(), 1);
        let p = next
            .placed(&roads)
            .seen_probability(&east, &obstacles, &fov, 0.0);
        assert!((p - 0.25).abs() < 1e-6);
        // The east state is right below: 2 m inside the 2.9 m footprint it
        // still counts; 3 m inside there is no footprint left.
        assert!(
            (next
                .placed(&roads)
                .seen_probability(&east, &obstacles, &fov, 2.0)
                - 0.25)
                .abs()
                < 1e-6
        );
        assert_eq!(
            next.placed(&roads)
                .seen_probability(&east, &obstacles, &fov, 3.0),
            0.0
        );
        assert!(RoadBelief::seen_at(&roads, &TargetPosition::new(12.0, 12.0).unwrap()).is_none());
        // A camera that misses one report in ten: the miss above the
        // junction leaves the four roads as they were, relative to each
        // other, and the one above the east road weighs that road by 0.1.
        let unsure = TargetRoads::new(*roads.grid(), 4.0, 0.01, 0.9).unwrap();
        let mut kept = next.clone();
        assert!(kept.correct(&unsure, None, &above, &obstacles, &fov));
        for ((a, p), (b, q)) in kept.states().iter().zip(next.states()) {
            assert!(a == b && (p - q).abs() < 1e-6);
        }
        let mut weighed = next.clone();
        assert!(weighed.correct(&unsure, None, &east, &obstacles, &fov));
        let east_mass: f32 = weighed
            .states()
            .iter()
            .filter(|(s, _)| s.heading() == Heading::East)
            .map(|(_, p)| p)
            .sum();
        assert!((east_mass - 0.1 / 3.1).abs() < 1e-6, "{east_mass}");
    }

    #[test]
    fn a_full_belief_keeps_its_most_probable_states() {
        let roads = paper();
        let mut belief = RoadBelief::default();
        let grid = roads.grid();
        let mut n = 0;
        'fill: for from in grid.junctions() {
            for heading in grid.leaving(from) {
                for k in 0..4 {
                    let mut s = RoadState::leaving(from, heading);
                    s.advance(grid, k as f32 * 5.0, |e| e[0]);
                    belief.insert(&roads, s, 1.0);
                    n += 1;
                    if n > MAX_BELIEF_STATES + 10 {
                        break 'fill;
                    }
                }
            }
        }
        assert_eq!(belief.states().len(), MAX_BELIEF_STATES);
        // Every state above has probability 1: a likelier newcomer takes
        // one's place, a less likely one is turned away.
        let newcomer = RoadState::leaving(crate::roads::Junction { i: 4, j: 4 }, Heading::West);
        let mut turned_away =
            RoadState::leaving(crate::roads::Junction { i: 4, j: 4 }, Heading::South);
        turned_away.advance(grid, 1.0, |e| e[0]);
        belief.insert(&roads, turned_away, 0.5);
        assert!(!belief.states().iter().any(|(s, _)| *s == turned_away));
        belief.insert(&roads, newcomer, 5.0);
        assert!(belief
            .states()
            .iter()
            .any(|(s, p)| *s == newcomer && *p == 5.0));
    }
}
