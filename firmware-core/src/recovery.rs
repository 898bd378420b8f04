//! Finding a lost target again: the planner that scores the six actions
//! when the camera does not see the target, on the [`RoadBelief`] of where
//! it may be.
//!
//! An action's score is the best, over the [`PLAN_DEPTH`]-step action
//! sequences that start with it, of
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
//! where obstacles do not cut it off. The plan ignores the wind; only its
//! first action is flown, and the safety filter checks that one.
//!
//! ## Cost and memory
//!
//! A sighting term depends only on the UAV's state and the step, not on the
//! path there, so the planner scores each state reachable in `d` steps once
//! (dynamic programming): at most `MAX_PLAN_NODES` states, not the
//! 6 + 6² + 6³ + 6⁴ = 1 554 of the sequences. A state `d` steps on lies on
//! the lattice of moves within `d` of the start (clamped moves stay put), so
//! depth `d` holds at most `1 + Σ_{k=1..d}(4k² + 2)` states, each kept as
//! whole steps from the start and a level (16 bytes).
//!
//! The work is bounded by the fullest belief: every state is placed once
//! per depth ([`crate::belief::PlacedBelief`]), a camera position tests
//! only the states in its footprint's east window, and the lattice finds a
//! place already reached in a table of offsets instead of a search. Each
//! of these gives the same scores, bit for bit, as testing every state
//! (a property test in `belief` holds the window to it).

use crate::action::{Action, Motion, UavState, ACTION_COUNT};
use crate::belief::{PlacedBelief, RoadBelief, TargetMotion, TargetRoads};
use crate::config::ValidConfig;
use crate::geometry::{ObstacleMap, UavPosition, Vec2};

/// Steps the planner looks ahead (on the host, a 15° camera's target was
/// kept 80.5 % of the time at depth 3 and 85.5 % at depth 4, tuning seed
/// 777).
pub const PLAN_DEPTH: usize = 4;
/// States scored at depths 1 to 4: 7 + 25 + 63 + 129.
pub const MAX_PLAN_NODES: usize = 224;
/// Most belief states the look-ahead carries: the most probable of the
/// belief, and of each prediction. The plan's cost is its places times the
/// states in their footprints; this bounds it whatever the belief.
pub const PLAN_STATES: usize = 24;
/// Metres within which the look-ahead merges the states of one road
/// segment (at their weighted mean): a target whose speed is uncertain
/// spreads over many nearby states, closer together than a footprint
/// resolves.
pub const PLAN_RESOLUTION_M: f32 = 2.0;
/// Weight of a sighting one step later than another (γ).
const DISCOUNT: f32 = 0.9;
/// Sightings a metre of expected gap is worth.
const GAP_WEIGHT: f32 = 1e-2;
/// Sightings a metre of expected distance is worth.
const DISTANCE_WEIGHT: f32 = 1e-3;
/// Sightings the whole altitude band is worth: breaks ties only.
const ALTITUDE_TIE: f32 = 1e-3;

/// Why no plan was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanError {
    /// More distinct states than [`MAX_PLAN_NODES`] (the lattice bound
    /// rules it out; the check keeps the planner total).
    TooManyStates,
}

/// A state some steps on, as whole steps east and north of the start and
/// an altitude level (clamped into the band, as [`Motion::apply`] clamps).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Place {
    east: i8,
    north: i8,
    level: u8,
}

impl Place {
    /// Where `action` leads from here.
    fn after(self, action: Action, motion: &Motion) -> Self {
        let levels = motion.levels();
        let (de, dn) = match action {
            Action::North => (0, 1),
            Action::South => (0, -1),
            Action::West => (-1, 0),
            Action::East => (1, 0),
            Action::Up | Action::Down => (0, 0),
        };
        let level = match action {
            Action::Up => levels.up(self.level),
            Action::Down => levels.down(self.level),
            _ => self.level,
        };
        Self {
            east: self.east.saturating_add(de),
            north: self.north.saturating_add(dn),
            level,
        }
    }

    /// The UAV's position there, from `start`.
    fn position(self, start: &UavState, motion: &Motion) -> UavPosition {
        let offset = Vec2::new(f32::from(self.east), f32::from(self.north)) * motion.step_m();
        let height = motion.levels().height(self.level);
        UavPosition::saturating(start.position().horizontal() + offset, height)
    }
}

/// A place some steps on, its value, and the index (within the next
/// depth) of the place each action leads to.
#[derive(Clone, Copy, Debug)]
struct Node {
    place: Place,
    value: f32,
    children: [u8; ACTION_COUNT],
}

/// Places a depth holds so far, by their offset from the start: a place
/// `d` steps on lies within `d` steps east, north and in level, so a
/// (2·depth + 1)³ table finds one in a step instead of a search of the
/// depth (the lattice build's inner loop).
#[derive(Clone, Debug)]
struct Seen {
    origin: Place,
    /// 1 + the place's index within its depth; 0 for none yet.
    slots: heapless::Vec<u8, SEEN_SLOTS>,
}

/// Offsets from the start per axis: −[`PLAN_DEPTH`]..=[`PLAN_DEPTH`].
const SEEN_SIDE: usize = 2 * PLAN_DEPTH + 1;
/// Slots of [`Seen`].
const SEEN_SLOTS: usize = SEEN_SIDE * SEEN_SIDE * SEEN_SIDE;

impl Seen {
    const fn new() -> Self {
        Self {
            origin: Place {
                east: 0,
                north: 0,
                level: 0,
            },
            slots: heapless::Vec::new(),
        }
    }

    /// Nothing seen yet, around `origin`.
    fn clear(&mut self, origin: Place) {
        self.origin = origin;
        self.slots.clear();
        // As many as the capacity: never refused.
        let _ = self.slots.resize(SEEN_SLOTS, 0);
    }

    /// The slot of `place`; `None` beyond [`PLAN_DEPTH`] steps.
    fn slot(&self, place: Place) -> Option<usize> {
        let axis = |offset: i16| {
            usize::try_from(offset + PLAN_DEPTH as i16)
                .ok()
                .filter(|i| *i < SEEN_SIDE)
        };
        let east = axis(i16::from(place.east))?;
        let north = axis(i16::from(place.north))?;
        let level = axis(i16::from(place.level) - i16::from(self.origin.level))?;
        Some((east * SEEN_SIDE + north) * SEEN_SIDE + level)
    }

    fn get(&self, place: Place) -> Option<u8> {
        let slot = self.slots.get(self.slot(place)?)?;
        slot.checked_sub(1)
    }

    fn insert(&mut self, place: Place, index: u8) -> Result<(), PlanError> {
        let at = self.slot(place).ok_or(PlanError::TooManyStates)?;
        let slot = self.slots.get_mut(at).ok_or(PlanError::TooManyStates)?;
        *slot = index.checked_add(1).ok_or(PlanError::TooManyStates)?;
        Ok(())
    }
}

/// The places of every depth, each depth's slice after the one before.
#[derive(Clone, Debug)]
struct Lattice {
    nodes: heapless::Vec<Node, MAX_PLAN_NODES>,
    /// `depth_start[d]` is where depth `d + 1` begins; the last entry is
    /// the end. (A vector, like every buffer of [`PlanScratch`]: an empty
    /// one is made without writing its buffer, so a fresh scratch is
    /// written in place, not built on the stack and copied.)
    depth_start: heapless::Vec<usize, { PLAN_DEPTH + 1 }>,
}

impl Lattice {
    /// No places yet.
    const fn new() -> Self {
        Self {
            nodes: heapless::Vec::new(),
            depth_start: heapless::Vec::new(),
        }
    }

    /// Fills in every place the six actions reach from `start` in 1 to
    /// [`PLAN_DEPTH`] steps (in place: the lattice is the planner's largest
    /// buffer), `seen` holding each depth's places as it is built; returns
    /// the indices of the first step's six.
    fn build(
        &mut self,
        motion: &Motion,
        start: &UavState,
        seen: &mut Seen,
    ) -> Result<[u8; ACTION_COUNT], PlanError> {
        let lattice = self;
        lattice.nodes.clear();
        lattice.depth_start.clear();
        // PLAN_DEPTH + 1 entries in all: never full.
        let _ = lattice.depth_start.push(0);
        let origin = Place {
            east: 0,
            north: 0,
            level: start.level(),
        };
        seen.clear(origin);
        let first = lattice.add_children(origin, 0, motion, seen)?;
        let mut parents = 0..lattice.nodes.len();
        for _ in 1..PLAN_DEPTH {
            let begin = lattice.nodes.len();
            let _ = lattice.depth_start.push(begin);
            seen.clear(origin);
            for parent in parents {
                let Some(place) = lattice.nodes.get(parent).map(|n| n.place) else {
                    continue;
                };
                let children = lattice.add_children(place, begin, motion, seen)?;
                if let Some(node) = lattice.nodes.get_mut(parent) {
                    node.children = children;
                }
            }
            parents = begin..lattice.nodes.len();
        }
        let _ = lattice.depth_start.push(lattice.nodes.len());
        Ok(first)
    }

    /// Adds the six successors of `place` to the depth starting at `begin`
    /// (once each: `seen` holds the depth's places so far); returns their
    /// indices from `begin`.
    fn add_children(
        &mut self,
        place: Place,
        begin: usize,
        motion: &Motion,
        seen: &mut Seen,
    ) -> Result<[u8; ACTION_COUNT], PlanError> {
        let mut children = [0u8; ACTION_COUNT];
        for (slot, action) in children.iter_mut().zip(Action::ALL) {
            let next = place.after(action, motion);
            let len = self.nodes.len().saturating_sub(begin);
            let index = match seen.get(next) {
                Some(found) => found,
                None => {
                    self.nodes
                        .push(Node {
                            place: next,
                            value: 0.0,
                            children: [0; ACTION_COUNT],
                        })
                        .map_err(|_| PlanError::TooManyStates)?;
                    let index = u8::try_from(len).map_err(|_| PlanError::TooManyStates)?;
                    seen.insert(next, index)?;
                    index
                }
            };
            *slot = index;
        }
        Ok(children)
    }

    /// The nodes of depth `d` (from 1) as an index range.
    fn depth(&self, d: usize) -> core::ops::Range<usize> {
        let start = d
            .checked_sub(1)
            .and_then(|i| self.depth_start.get(i))
            .copied()
            .unwrap_or(0);
        let end = self.depth_start.get(d).copied().unwrap_or(start);
        start..end
    }
}

/// The planner's working memory: the lattice, its table of places, the
/// belief it predicts and that belief placed on the map (about 7 KB, which
/// a device shares with the network's arena:
/// [`crate::workspace::Workspace`]).
#[derive(Clone, Debug)]
pub struct PlanScratch {
    lattice: Lattice,
    seen: Seen,
    predicted: RoadBelief,
    placed: PlacedBelief,
}

impl PlanScratch {
    /// Empty.
    pub const fn new() -> Self {
        Self {
            lattice: Lattice::new(),
            seen: Seen::new(),
            predicted: RoadBelief::new(),
            placed: PlacedBelief::new(),
        }
    }
}

impl Default for PlanScratch {
    fn default() -> Self {
        Self::new()
    }
}

/// The six actions' scores from `uav` (higher is better; see the module
/// note), for the target `belief` holds now, driving at `target`'s speed
/// (its spread is the belief's to carry: the look-ahead predicts the mean,
/// which keeps the plan's cost that of one speed), worked out in
/// `scratch`.
pub fn scores(
    config: &ValidConfig,
    roads: &TargetRoads,
    target: &TargetMotion,
    belief: &RoadBelief,
    uav: &UavState,
    obstacles: &ObstacleMap,
    scratch: &mut PlanScratch,
) -> Result<[f32; ACTION_COUNT], PlanError> {
    let PlanScratch {
        lattice,
        seen,
        predicted,
        placed,
    } = scratch;
    let motion = config.motion();
    let first = lattice.build(motion, uav, seen)?;
    let fov = config.fov();
    let inset = config.safety().drift_m();
    // Forward: the sighting terms, one predicted belief at a time.
    let mean = target.mean();
    predicted.copy_from(belief);
    predicted.coarsen(PLAN_RESOLUTION_M);
    predicted.keep_most_probable(PLAN_STATES);
    predicted.predict(roads, &mean);
    predicted.keep_most_probable(PLAN_STATES);
    for d in 1..=PLAN_DEPTH {
        predicted.place_into(roads, placed);
        for index in lattice.depth(d) {
            let Some(node) = lattice.nodes.get_mut(index) else {
                continue;
            };
            let here = node.place.position(uav, motion);
            let mut value = placed.seen_probability(&here, obstacles, fov, inset);
            if d == PLAN_DEPTH {
                let (gap, distance) = placed.expected_gap_and_distance(&here, fov);
                value -= GAP_WEIGHT * gap + DISTANCE_WEIGHT * distance;
            }
            node.value = value;
        }
        if d < PLAN_DEPTH {
            predicted.predict(roads, &mean);
            predicted.keep_most_probable(PLAN_STATES);
        }
    }
    // Backward: each state's best continuation.
    for d in (1..PLAN_DEPTH).rev() {
        let next = lattice.depth(d + 1).start;
        for index in lattice.depth(d) {
            let Some(children) = lattice.nodes.get(index).map(|n| n.children) else {
                continue;
            };
            let best = children
                .iter()
                .filter_map(|c| lattice.nodes.get(next + usize::from(*c)))
                .map(|n| n.value)
                .fold(f32::NEG_INFINITY, f32::max);
            if let Some(node) = lattice.nodes.get_mut(index) {
                node.value += DISCOUNT * best;
            }
        }
    }
    let h_max = config.levels().h_max();
    let mut out = [f32::NEG_INFINITY; ACTION_COUNT];
    for (score, child) in out.iter_mut().zip(first) {
        if let Some(node) = lattice.nodes.get(usize::from(child)) {
            *score = node.value - ALTITUDE_TIE * motion.levels().height(node.place.level) / h_max;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::geometry::{Obstacle, TargetPosition};
    use crate::roads::RoadGrid;
    use proptest::prelude::*;

    fn setup() -> (ValidConfig, TargetRoads, TargetMotion) {
        let config = Config::default().validate().unwrap();
        let assumed = crate::belief::TargetAssumptions {
            report_sigma_m: 0.01,
            detection: 1.0,
            false_reports: 0.0,
            ..crate::belief::TargetAssumptions::DEFAULT
        };
        let roads = TargetRoads::new(RoadGrid::new(100.0, 25.0).unwrap(), assumed).unwrap();
        let motion = TargetMotion {
            speed_m: 4.0,
            spread_m: 0.0,
        };
        (config, roads, motion)
    }

    #[test]
    fn flies_towards_a_target_no_plan_can_see_yet() {
        // Seen 50 m east, beyond what four 5 m steps bring into view: every
        // sequence sees nothing, and the gap to the footprint decides.
        let (config, roads, motion) = setup();
        let uav = UavState::new(25.0, 50.0, 1, config.levels()).unwrap();
        let belief =
            RoadBelief::seen_at(&roads, &TargetPosition::new(75.0, 50.0).unwrap()).unwrap();
        let obstacles = ObstacleMap::new();
        let s = plan(&config, &roads, &motion, &belief, &uav, &obstacles);
        let best = ActionMaskAll::best(&s);
        assert_eq!(best, Action::East, "{s:?}");
    }

    /// [`scores`] in a scratch of its own.
    fn plan(
        config: &ValidConfig,
        roads: &TargetRoads,
        motion: &TargetMotion,
        belief: &RoadBelief,
        uav: &UavState,
        obstacles: &ObstacleMap,
    ) -> [f32; ACTION_COUNT] {
        let mut scratch = PlanScratch::new();
        scores(config, roads, motion, belief, uav, obstacles, &mut scratch).unwrap()
    }

    /// The highest score, lowest index on ties.
    struct ActionMaskAll;
    impl ActionMaskAll {
        fn best(s: &[f32; ACTION_COUNT]) -> Action {
            match crate::safety::ActionMask::ALL.best_by(|a| s[a.index()]) {
                crate::safety::Command::Move(a) => a,
                crate::safety::Command::Hold => panic!("six actions"),
            }
        }
    }

    #[test]
    fn matches_the_enumeration_of_every_sequence() {
        // The dynamic programme against the 1 554 sequences it replaces.
        let (config, roads, motion) = setup();
        let obstacles =
            ObstacleMap::from_slice(&[Obstacle::new(40.0, 45.0, 4.0, 20.0).unwrap()]).unwrap();
        let belief =
            RoadBelief::seen_at(&roads, &TargetPosition::new(50.0, 50.0).unwrap()).unwrap();
        let uav = UavState::new(46.0, 52.0, 2, config.levels()).unwrap();
        let mut horizon = [
            belief.clone(),
            belief.clone(),
            belief.clone(),
            belief.clone(),
        ];
        for d in 0..PLAN_DEPTH {
            for later in horizon.iter_mut().skip(d) {
                later.predict(&roads, &motion);
            }
        }
        fn value(
            config: &ValidConfig,
            roads: &TargetRoads,
            uav: &UavState,
            horizon: &[RoadBelief],
            obstacles: &ObstacleMap,
        ) -> f32 {
            let (now, later) = horizon.split_first().unwrap();
            let here = uav.position();
            let fov = config.fov();
            let now = now.placed(roads);
            let seen = now.seen_probability(&here, obstacles, fov, config.safety().drift_m());
            if later.is_empty() {
                let (gap, distance) = now.expected_gap_and_distance(&here, fov);
                return seen - (GAP_WEIGHT * gap + DISTANCE_WEIGHT * distance);
            }
            let best = Action::ALL
                .into_iter()
                .map(|a| {
                    value(
                        config,
                        roads,
                        &config.motion().apply(uav, a),
                        later,
                        obstacles,
                    )
                })
                .fold(f32::NEG_INFINITY, f32::max);
            seen + DISCOUNT * best
        }
        let s = plan(&config, &roads, &motion, &belief, &uav, &obstacles);
        for a in Action::ALL {
            let end = config.motion().apply(&uav, a);
            let expected = value(&config, &roads, &end, &horizon, &obstacles)
                - ALTITUDE_TIE * end.position().z() / config.levels().h_max();
            assert!(
                (s[a.index()] - expected).abs() < 1e-6,
                "{a:?}: {} vs {expected}",
                s[a.index()]
            );
        }
    }

    proptest! {
        #[test]
        fn the_lattice_bound_holds_anywhere_in_the_band(
            x in -20.0f32..120.0, y in -20.0f32..120.0, level in 0u8..10, step in 2.0f32..10.0,
        ) {
            let mut raw = Config::default();
            raw.vehicle.step_m = step;
            let config = raw.validate().unwrap();
            let uav = UavState::new(x, y, level, config.levels()).unwrap();
            let mut lattice = Lattice::new();
            lattice.build(config.motion(), &uav, &mut Seen::new()).unwrap();
            for (d, bound) in [(1, 7), (2, 25), (3, 63), (4, 129)] {
                prop_assert!(lattice.depth(d).len() <= bound);
            }
        }
    }
}
