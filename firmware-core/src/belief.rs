//! Where a lost target may be: a probability over its states on the road
//! grid, the Bayes filter of a tracker that knows the roads and what it
//! assumes of the target and its camera ([`TargetAssumptions`]): a speed
//! it estimates from the sightings (`tracker`) with a spread, a weight
//! for turning against driving on at each junction (no U-turn), reports
//! with position noise, misses and false reports. None of these is the
//! simulator's: they are parameters a mission carries.
//!
//! Each step: [`predict`](RoadBelief::predict) moves every state by three
//! speeds (the estimate and one spread either side, weighted ¼ ½ ¼) over
//! its [`RoadState::branches`]; [`correct`](RoadBelief::correct) weighs the
//! states by the report's likelihood, or, with no report, weighs down the
//! states the camera would have seen (Algorithm 1's visible test: no
//! collision, a clear sight line, in the field of view) by the chance of a
//! missed report, `1 − detection`. A lost report is no proof that the
//! target is elsewhere: with a detection probability of 1, a report lost
//! on the link rules out the true state, and the plan then searches where
//! the target is not (at 30 % link loss the flight's TIME fell from 99 %
//! to 80 %).
//!
//! A report's likelihood for a state `d` metres from it is
//!
//! ```text
//! l = (1 − f)·P_d · N(d; σ)  +  f / A
//! ```
//!
//! (a true report, Gaussian noise σ cut at [`GATE_SIGMAS`]·σ, or a false
//! one, uniform over the camera's footprint of area `A`). A report the
//! belief does not explain (its false term outweighs its true one) may
//! still be the target where the model did not expect it (a speed outside
//! the spread): with prior [`REACQUIRE_PRIOR`] the target is anywhere on
//! the roads, and the report's places join the belief with that
//! hypothesis's likelihood. One false report barely moves the belief; a
//! second report where the first one was moves it there (with no false
//! reports assumed, the first does).
//!
//! ## Guarantees
//!
//! - Fixed memory: at most [`MAX_BELIEF_STATES`] states, updated in place.
//!   States of the same directed segment within half the speed spread
//!   merge (at their weighted mean); should a belief still fill up, the
//!   least probable state gives way, so it stays a bounded approximation
//!   rather than failing.
//! - Probabilities are `f32`, summed in the states' fixed order: the same
//!   bits on the host and the Cortex-M4.
//! - Never panics; an impossible observation (no state explains it) is a
//!   `None` the caller restarts from.

use crate::geometry::{
    collides_with_any, line_of_sight_clear, FieldOfView, FovShape, ObstacleMap, Sighting,
    TargetPosition, UavPosition, Vec2,
};
use crate::roads::{Heading, Junction, RoadGrid, RoadState};

/// Most states a belief holds: one per directed road segment of a grid of
/// 4 × 4 blocks (`4·b·(b+1)`), the training worlds' (a 100 m square with
/// roads every 25 to 50 m); a lost target's speed spreads its states along
/// their roads, and the least probable give way. Each state takes 20
/// bytes, and the planner keeps three beliefs at once; the paper's largest
/// map (200 m, roads every 25 m: 288 segments) needs this raised, at 17 KB
/// more RAM.
pub const MAX_BELIEF_STATES: usize = 80;
/// Largest report noise, as a fraction of the road spacing: a report's
/// gate ([`GATE_SIGMAS`]·σ) under a quarter block puts a place on at most
/// four states ([`crate::roads::MAX_PLACEMENTS`]).
pub const MAX_NOISE_BLOCKS: f32 = 0.25 / GATE_SIGMAS;
/// A report further than this many σ from a state is not that state's.
pub const GATE_SIGMAS: f32 = 3.0;
/// The prior probability that the target is not where the belief has it
/// (anywhere on the roads instead).
pub const REACQUIRE_PRIOR: f32 = 0.05;
/// √(2π).
const SQRT_2PI: f32 = 2.506_628_3;
/// States of one segment closer than this always merge (metres).
const MIN_MERGE_M: f32 = 0.01;
/// Least footprint area a false report is spread over (m²).
const MIN_FOOTPRINT_AREA_M2: f32 = 1.0;

/// Why the target's road model was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetRoadsError {
    /// The grid has more directed segments than [`MAX_BELIEF_STATES`].
    TooManySegments,
    /// The largest speed is not in `(0, road spacing]` (a longer step
    /// would pass two junctions in one step).
    SpeedOutOfRange,
    /// The speed spread is not in `[0, 1]`.
    SpreadOutOfRange,
    /// The turn weight is not a positive number.
    TurnWeightOutOfRange,
    /// The report noise is not in `(0, MAX_NOISE_BLOCKS · spacing)`.
    NoiseOutOfRange,
    /// The detection probability is not in `(0, 1]`.
    DetectionOutOfRange,
    /// The false-report probability is not in `[0, 1)`.
    FalseReportsOutOfRange,
}

/// What a tracker assumes of the target and its camera (a mission's
/// values; the target's speed itself is estimated from the sightings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetAssumptions {
    /// Most metres the target drives a step (a bound, such as the roads'
    /// speed limit; also the speed assumed before any estimate).
    pub max_speed_m: f32,
    /// How far the speed may be off its estimate in a step, as a fraction
    /// of it: the spread of [`RoadBelief::predict`]'s three speeds.
    pub speed_spread: f32,
    /// Weight of each turn at a junction against 1 for driving on.
    pub turn_weight: f32,
    /// σ of a report's position error, metres.
    pub report_sigma_m: f32,
    /// The probability that a target in view is reported.
    pub detection: f32,
    /// The probability that a step's report is false (something else in
    /// view taken for the target).
    pub false_reports: f32,
}

impl TargetAssumptions {
    /// A target at most 8 m a step whose speed drifts 20 % a step, turns
    /// as likely as driving on; reports within 1 m (σ), one in ten missed,
    /// one in twenty false.
    pub const DEFAULT: Self = Self {
        max_speed_m: 8.0,
        speed_spread: 0.2,
        turn_weight: 1.0,
        report_sigma_m: 1.0,
        detection: 0.9,
        false_reports: 0.05,
    };
}

/// What a tracker assumes about the target on its roads: the road grid
/// and the checked [`TargetAssumptions`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetRoads {
    grid: RoadGrid,
    assumed: TargetAssumptions,
}

impl TargetRoads {
    /// A checked model of a target on `grid`.
    pub fn new(grid: RoadGrid, assumed: TargetAssumptions) -> Result<Self, TargetRoadsError> {
        let a = &assumed;
        if grid.directed_segments() > MAX_BELIEF_STATES {
            return Err(TargetRoadsError::TooManySegments);
        }
        if !(a.max_speed_m > 0.0 && a.max_speed_m <= grid.spacing()) {
            return Err(TargetRoadsError::SpeedOutOfRange);
        }
        if !(0.0..=1.0).contains(&a.speed_spread) {
            return Err(TargetRoadsError::SpreadOutOfRange);
        }
        if !(a.turn_weight > 0.0 && a.turn_weight.is_finite()) {
            return Err(TargetRoadsError::TurnWeightOutOfRange);
        }
        if !(a.report_sigma_m > 0.0 && a.report_sigma_m < MAX_NOISE_BLOCKS * grid.spacing()) {
            return Err(TargetRoadsError::NoiseOutOfRange);
        }
        if !(a.detection > 0.0 && a.detection <= 1.0) {
            return Err(TargetRoadsError::DetectionOutOfRange);
        }
        if !(0.0..1.0).contains(&a.false_reports) {
            return Err(TargetRoadsError::FalseReportsOutOfRange);
        }
        Ok(Self { grid, assumed })
    }

    /// The road grid.
    pub fn grid(&self) -> &RoadGrid {
        &self.grid
    }

    /// What the tracker assumes.
    pub fn assumed(&self) -> &TargetAssumptions {
        &self.assumed
    }

    /// Metres within which a report may be a state's.
    pub fn gate_m(&self) -> f32 {
        GATE_SIGMAS * self.assumed.report_sigma_m
    }

    /// The motion [`RoadBelief::predict`] assumes for a speed estimate
    /// (metres a step; `None` before there is one: half the largest speed,
    /// spread over all of them).
    pub fn motion(&self, estimate_m: Option<f32>) -> TargetMotion {
        let max = self.assumed.max_speed_m;
        match estimate_m {
            Some(v) => {
                let speed = v.max(0.0).min(max);
                TargetMotion {
                    speed_m: speed,
                    spread_m: self.assumed.speed_spread * speed,
                }
            }
            None => TargetMotion {
                speed_m: 0.5 * max,
                spread_m: 0.5 * max,
            },
        }
    }
}

/// The target's motion for one prediction: a speed and the spread either
/// side of it (metres a step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetMotion {
    /// The speed.
    pub speed_m: f32,
    /// The spread: predictions also drive this much slower and faster.
    pub spread_m: f32,
}

impl TargetMotion {
    /// The same speed with no spread (the planner's look-ahead).
    pub fn mean(&self) -> Self {
        Self {
            spread_m: 0.0,
            ..*self
        }
    }

    /// The speeds of one step and their weights: one without a spread,
    /// else three (¼ ½ ¼), kept within `[0, max]`.
    fn speeds(&self, max: f32) -> heapless::Vec<(f32, f32), 3> {
        let clamp = |v: f32| v.max(0.0).min(max);
        let mut out = heapless::Vec::new();
        if self.spread_m > 0.0 {
            let _ = out.push((clamp(self.speed_m - self.spread_m), 0.25));
            let _ = out.push((clamp(self.speed_m), 0.5));
            let _ = out.push((clamp(self.speed_m + self.spread_m), 0.25));
        } else {
            let _ = out.push((clamp(self.speed_m), 1.0));
        }
        out
    }

    /// Metres within which states of one segment merge.
    fn merge_m(&self) -> f32 {
        (0.5 * self.spread_m).max(MIN_MERGE_M)
    }
}

/// What a correction made of the step's report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReportFit {
    /// There was no report.
    NoReport,
    /// The belief explains the report: it is likelier the target's than a
    /// false one.
    Explained,
    /// The belief does not explain it: weighed as a likely false report,
    /// its places joined the belief with [`REACQUIRE_PRIOR`].
    Unexplained,
    /// The belief started over from the report (it was stale, or
    /// contradicted).
    StartedOver,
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
    /// No states.
    pub const fn new() -> Self {
        Self {
            states: heapless::Vec::new(),
            by_east: heapless::Vec::new(),
        }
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

/// Junction-and-heading keys a [`SegmentIndex`] holds: every junction of
/// the largest grid a belief holds (4 × 4 blocks), four headings each.
pub const MAX_SEGMENT_KEYS: usize = 100;
/// No state (a chain's end).
const NO_STATE: u8 = u8::MAX;

/// A belief's states by the segment they are on (the junction left and the
/// heading): for each segment the first state, and for each state the
/// next of its segment, in the belief's order.
struct SegmentIndex {
    blocks: i32,
    heads: [u8; MAX_SEGMENT_KEYS],
    links: [u8; MAX_BELIEF_STATES],
}

impl SegmentIndex {
    /// Nothing indexed, on `grid`.
    fn new(grid: &RoadGrid) -> Self {
        Self {
            blocks: grid.blocks(),
            heads: [NO_STATE; MAX_SEGMENT_KEYS],
            links: [NO_STATE; MAX_BELIEF_STATES],
        }
    }

    /// `states` (a belief's, in its order) indexed, on `grid`.
    fn of(grid: &RoadGrid, states: &[(RoadState, f32)]) -> Self {
        let mut index = Self::new(grid);
        for (at, (state, _)) in states.iter().enumerate() {
            if let Some(key) = index.key(state) {
                index.link(key, at);
            }
        }
        index
    }

    /// `state`'s segment key; `None` off the grid.
    fn key(&self, state: &RoadState) -> Option<usize> {
        let Junction { i, j } = state.from();
        let side = self.blocks.checked_add(1)?;
        if !(0..side).contains(&i) || !(0..side).contains(&j) {
            return None;
        }
        let heading = match state.heading() {
            Heading::North => 0,
            Heading::South => 1,
            Heading::West => 2,
            Heading::East => 3,
        };
        let key = usize::try_from((i * side + j) * 4 + heading).ok()?;
        (key < MAX_SEGMENT_KEYS).then_some(key)
    }

    /// The states of segment `key`, in the belief's order.
    fn chain(&self, key: usize) -> impl Iterator<Item = usize> + '_ {
        let mut next = self.heads.get(key).copied().unwrap_or(NO_STATE);
        // A chain is never longer than the belief.
        (0..MAX_BELIEF_STATES).map_while(move |_| {
            let at = usize::from(next);
            let link = *self.links.get(at)?;
            next = link;
            Some(at)
        })
    }

    /// Adds state `at` to segment `key`'s chain, in order.
    fn link(&mut self, key: usize, at: usize) {
        let Ok(at_u8) = u8::try_from(at) else {
            return;
        };
        let after = self.chain(key).take_while(|i| *i < at).last();
        let slot = match after {
            None => self.heads.get_mut(key),
            Some(before) => self.links.get_mut(before),
        };
        if let Some(slot) = slot {
            let next = core::mem::replace(slot, at_u8);
            if let Some(own) = self.links.get_mut(at) {
                *own = next;
            }
        }
    }

    /// Takes state `at` out of segment `key`'s chain.
    fn unlink(&mut self, key: usize, at: usize) {
        let next = self.links.get(at).copied().unwrap_or(NO_STATE);
        let before = self.chain(key).take_while(|i| *i != at).last();
        let slot = match before {
            None => self.heads.get_mut(key),
            Some(b) => self.links.get_mut(b),
        };
        if let Some(slot) = slot.filter(|s| usize::from(**s) == at) {
            *slot = next;
        }
    }
}

/// Adds `state` with probability `p` into `kept` of probability `mass`: the
/// masses summed, the place their weighted mean (every merge of a belief).
fn merge(kept: &mut RoadState, mass: &mut f32, state: &RoadState, p: f32) {
    let total = *mass + p;
    let travelled = (kept.travelled() * *mass + state.travelled() * p) / total;
    *kept = kept.with_travelled(travelled);
    *mass = total;
}

/// The belief: states with their probabilities, in a fixed order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoadBelief {
    states: heapless::Vec<(RoadState, f32), MAX_BELIEF_STATES>,
}

impl RoadBelief {
    /// No states.
    pub const fn new() -> Self {
        Self {
            states: heapless::Vec::new(),
        }
    }

    /// Knowledge of nothing but the rules: a target on any junction,
    /// leaving it by any road, every junction alike.
    pub fn anywhere(roads: &TargetRoads) -> Self {
        let mut belief = Self::default();
        belief.start_anywhere(roads);
        belief
    }

    /// Starts over as [`RoadBelief::anywhere`], in place (a belief is
    /// 1.6 KB: a device keeps no second one on its stack).
    pub fn start_anywhere(&mut self, roads: &TargetRoads) {
        let grid = roads.grid();
        self.states.clear();
        let (mut index, mut least) = (SegmentIndex::new(grid), None);
        for from in grid.junctions() {
            let ways = grid.leaving(from);
            let share = 1.0 / ways.len().max(1) as f32;
            for heading in ways {
                let state = RoadState::leaving(from, heading);
                self.insert(state, share, MIN_MERGE_M, &mut index, &mut least);
            }
        }
        self.normalise();
    }

    /// A target seen at `p` with no history: every state within the
    /// report's gate, alike; `None` when no road passes within it.
    pub fn seen_at(roads: &TargetRoads, p: &TargetPosition) -> Option<Self> {
        let mut belief = Self::default();
        belief.start_seen_at(roads, p);
        (!belief.is_empty()).then_some(belief)
    }

    /// Starts over as [`RoadBelief::seen_at`], in place; empty when no road
    /// passes within the gate.
    pub fn start_seen_at(&mut self, roads: &TargetRoads, p: &TargetPosition) {
        self.states.clear();
        let (mut index, mut least) = (SegmentIndex::new(roads.grid()), None);
        for state in RoadState::placements(roads.grid(), p.horizontal(), roads.gate_m()) {
            self.insert(state, 1.0, MIN_MERGE_M, &mut index, &mut least);
        }
        self.normalise();
    }

    /// This step's camera (`seen`, from `uav`) on the belief: predicted
    /// with `motion` and corrected when it is `fresh` (about the step
    /// before), else (the first step, or a sighting or miss no state
    /// explains) started from this camera alone: the sighting's placements,
    /// or every junction less what it would have seen. Empty only for a
    /// sighting no road passes near.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        fresh: bool,
        roads: &TargetRoads,
        motion: &TargetMotion,
        seen: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) -> ReportFit {
        if fresh {
            self.predict(roads, motion);
            if let Some(fit) = self.correct(roads, seen, uav, obstacles, fov) {
                return fit;
            }
        }
        match seen {
            Some(p) => {
                self.start_seen_at(roads, p);
                ReportFit::StartedOver
            }
            None => {
                self.start_anywhere(roads);
                if self.correct(roads, None, uav, obstacles, fov).is_none() {
                    self.start_anywhere(roads);
                }
                ReportFit::NoReport
            }
        }
    }

    /// The states and their probabilities.
    pub fn states(&self) -> &[(RoadState, f32)] {
        &self.states
    }

    /// Whether no state is left.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// One step of the target's motion: each state driven at each of
    /// `motion`'s speeds, over each exit of a junction it passes. A state
    /// whose step cannot be enumerated (which [`TargetRoads::new`]'s speed
    /// check rules out) keeps its place.
    pub fn predict(&mut self, roads: &TargetRoads, motion: &TargetMotion) {
        let assumed = roads.assumed();
        let speeds = motion.speeds(assumed.max_speed_m);
        let merge_m = motion.merge_m();
        let mut next = Self::default();
        let mut index = SegmentIndex::new(roads.grid());
        let mut least = None;
        for (state, p) in &self.states {
            for (speed, w) in &speeds {
                match state.branches(roads.grid(), *speed, assumed.turn_weight) {
                    Ok(branches) => {
                        for (branch, q) in branches {
                            next.insert(branch, p * w * q, merge_m, &mut index, &mut least);
                        }
                    }
                    Err(_) => next.insert(*state, p * w, merge_m, &mut index, &mut least),
                }
            }
        }
        *self = next;
    }

    /// What this step's camera said: a report at `report` (each state
    /// weighed by its likelihood, see the module note), or none from `uav`
    /// (the states in view weighed by `1 − detection`). Renormalised;
    /// `None` (and empty) when it contradicts every state (the caller
    /// decides how to start over).
    pub fn correct(
        &mut self,
        roads: &TargetRoads,
        report: Option<&TargetPosition>,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) -> Option<ReportFit> {
        let fit = match report {
            Some(seen) => self.weigh_report(roads, seen, uav, fov),
            None => {
                self.weigh_miss(roads, uav, obstacles, fov);
                ReportFit::NoReport
            }
        };
        self.states.retain(|(_, p)| *p > 0.0);
        self.normalise();
        (!self.is_empty()).then_some(fit)
    }

    /// Multiplies each state by a report's likelihood; an unexplained
    /// report's places join with [`REACQUIRE_PRIOR`].
    fn weigh_report(
        &mut self,
        roads: &TargetRoads,
        seen: &TargetPosition,
        uav: &UavPosition,
        fov: &FieldOfView,
    ) -> ReportFit {
        let a = roads.assumed();
        let sigma = a.report_sigma_m;
        let gate = roads.gate_m();
        // (1 − f)·P_d·N(d; σ) at d = 0, and the false report's density f / A.
        let peak =
            (1.0 - a.false_reports) * a.detection / (2.0 * core::f32::consts::PI * sigma * sigma);
        let r = fov.footprint_radius(uav.z());
        let area = match fov.shape() {
            FovShape::Circle => core::f32::consts::PI * r * r,
            FovShape::Square => 4.0 * r * r,
        };
        let false_density = a.false_reports / area.max(MIN_FOOTPRINT_AREA_M2);
        let grid = roads.grid();
        let (mut true_mass, mut false_mass) = (-0.0f32, -0.0f32);
        for (state, p) in self.states.iter_mut() {
            let d = (state.position(grid) - seen.horizontal()).norm();
            let true_density = if d <= gate {
                peak * libm::expf(-0.5 * (d / sigma) * (d / sigma))
            } else {
                0.0
            };
            true_mass += *p * true_density;
            false_mass += *p * false_density;
            *p *= true_density + false_density;
        }
        if true_mass > 0.0 && true_mass >= false_mass {
            return ReportFit::Explained;
        }
        // The target elsewhere: anywhere on the roads, reported across
        // its road with the noise's density.
        let elsewhere = REACQUIRE_PRIOR * (1.0 - a.false_reports) * a.detection
            / (grid.road_length_m() * SQRT_2PI * sigma);
        let places = RoadState::placements(grid, seen.horizontal(), gate);
        let share = elsewhere / places.len().max(1) as f32;
        let (mut index, mut least) = (SegmentIndex::of(grid, &self.states), None);
        for state in places {
            self.insert(state, share, MIN_MERGE_M, &mut index, &mut least);
        }
        ReportFit::Unexplained
    }

    /// Multiplies each state the camera at `uav` would have seen by the
    /// chance of a missed report.
    fn weigh_miss(
        &mut self,
        roads: &TargetRoads,
        uav: &UavPosition,
        obstacles: &ObstacleMap,
        fov: &FieldOfView,
    ) {
        // A camera inside an obstacle sees nothing (Algorithm 1's collision
        // branch comes first), so its miss rules nothing out.
        if collides_with_any(uav, obstacles, 0.0) {
            return;
        }
        let grid = roads.grid();
        let missed = 1.0 - roads.assumed().detection;
        for (state, p) in self.states.iter_mut() {
            if Sighting::assess(uav, &state.report(grid), obstacles, fov).visible() {
                *p *= missed;
            }
        }
    }

    /// Merges the states of one segment within `merge_m` of each other, in
    /// place: each state in the belief's order joins the first earlier one
    /// it is close to (at their weighted mean), as inserting them in order
    /// into an empty belief would.
    pub fn coarsen(&mut self, merge_m: f32) {
        let mut kept = 0;
        for k in 0..self.states.len() {
            let Some(&(state, p)) = self.states.get(k) else {
                break;
            };
            let head = self.states.get_mut(..kept).unwrap_or(&mut []);
            let same = head
                .iter_mut()
                .find(|(s, _)| s.merges_with(&state, merge_m));
            match same {
                Some((into, mass)) => merge(into, mass, &state, p),
                None => {
                    if let Some(slot) = self.states.get_mut(kept) {
                        *slot = (state, p);
                    }
                    kept += 1;
                }
            }
        }
        self.states.truncate(kept);
    }

    /// Drops the least probable states (the first of equals) until at most
    /// `n` are left; the rest keep their order and probabilities.
    pub fn keep_most_probable(&mut self, n: usize) {
        while self.states.len() > n {
            let least = self
                .states
                .iter()
                .enumerate()
                .min_by(|(_, (_, a)), (_, (_, b))| a.total_cmp(b))
                .map(|(i, _)| i);
            let Some(i) = least else {
                break;
            };
            // Swapped to the end one place at a time, not `remove`d: the
            // shift `remove` makes pulls a 1.5 KB `memmove` into the image.
            for k in i..self.states.len().saturating_sub(1) {
                if let Some([a, b]) = self.states.get_mut(k..=k + 1) {
                    core::mem::swap(a, b);
                }
            }
            self.states.pop();
        }
    }

    /// The states placed on the map, for the planner to score many camera
    /// positions against one prediction (each position computed once).
    pub fn placed(&self, roads: &TargetRoads) -> PlacedBelief {
        let mut placed = PlacedBelief::new();
        self.place_into(roads, &mut placed);
        placed
    }

    /// [`RoadBelief::placed`] into `placed`, in place, sorted by east
    /// (insertion: at most [`MAX_BELIEF_STATES`] states, and no panic path).
    pub fn place_into(&self, roads: &TargetRoads, placed: &mut PlacedBelief) {
        placed.states.clear();
        placed.by_east.clear();
        for (i, (state, p)) in self.states.iter().enumerate() {
            let at = state.position(roads.grid());
            // As many as the belief's states (≤ 128): never full, i fits.
            let _ = placed.states.push((at, *p));
            let east = TargetPosition::saturating(at).horizontal().x;
            let _ = placed.by_east.push((east, i as u8));
            let mut j = placed.by_east.len().saturating_sub(1);
            while j > 0 {
                match (placed.by_east.get(j - 1), placed.by_east.get(j)) {
                    (Some(a), Some(b)) if a.0 > b.0 => placed.by_east.swap(j - 1, j),
                    _ => break,
                }
                j -= 1;
            }
        }
    }

    /// Becomes a copy of `other`, in place (`clone_from` would build the
    /// copy on the stack first).
    pub fn copy_from(&mut self, other: &RoadBelief) {
        self.states.clear();
        // The same capacity: never full.
        let _ = self.states.extend_from_slice(&other.states);
    }

    /// Adds `p` to the first state on `state`'s segment within `merge_m`
    /// (moved to their weighted mean), or appends it; a full belief drops
    /// its least probable state (the first of equals) for a more probable
    /// newcomer. The state of the same segment is found through `index`
    /// (which holds this belief's states by segment), and the least
    /// probable state of a full belief is kept in `least` between calls: a
    /// prediction inserts hundreds of states into a belief of up to
    /// [`MAX_BELIEF_STATES`], and a search of all of them for each would
    /// cost more than the rest of a step. The state found, the state
    /// replaced and the result are those of a search of every state in
    /// order, bit for bit (a property test holds it to one): a segment's
    /// chain holds its states in the belief's order, and merges other than
    /// into the least only add mass, so it stays the first least.
    fn insert(
        &mut self,
        state: RoadState,
        p: f32,
        merge_m: f32,
        index: &mut SegmentIndex,
        least: &mut Option<usize>,
    ) {
        if p.is_nan() || p <= 0.0 {
            return;
        }
        // Every state lies on the grid, and `TargetRoads::new` takes no
        // grid with more keys than the index holds: none is dropped here.
        let Some(key) = index.key(&state) else {
            return;
        };
        let same = index.chain(key).find(|i| {
            self.states
                .get(*i)
                .is_some_and(|(s, _)| s.merges_with(&state, merge_m))
        });
        if let Some((kept, mass)) = same.and_then(|i| self.states.get_mut(i)) {
            merge(kept, mass, &state, p);
            if *least == same {
                *least = None;
            }
            return;
        }
        let end = self.states.len();
        if self.states.push((state, p)).is_ok() {
            index.link(key, end);
            return;
        }
        let found = match *least {
            Some(i) => Some(i),
            None => self
                .states
                .iter()
                .enumerate()
                .min_by(|(_, (_, a)), (_, (_, b))| a.total_cmp(b))
                .map(|(i, _)| i),
        };
        *least = found;
        let Some(i) = found else {
            return;
        };
        let Some(slot) = self.states.get_mut(i).filter(|(_, q)| *q < p) else {
            return;
        };
        if let Some(old) = index.key(&slot.0) {
            index.unlink(old, i);
        }
        *slot = (state, p);
        index.link(key, i);
        *least = None;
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

    /// Exact reports, none missed or false.
    const EXACT: TargetAssumptions = TargetAssumptions {
        report_sigma_m: 0.01,
        detection: 1.0,
        false_reports: 0.0,
        ..TargetAssumptions::DEFAULT
    };

    /// The probability `belief` gives the states heading `heading`.
    fn mass_heading(belief: &RoadBelief, heading: Heading) -> f32 {
        belief
            .states()
            .iter()
            .filter(|(s, _)| s.heading() == heading)
            .map(|(_, p)| p)
            .sum()
    }

    /// 4 m a step, no spread.
    const FOUR: TargetMotion = TargetMotion {
        speed_m: 4.0,
        spread_m: 0.0,
    };

    fn paper() -> TargetRoads {
        TargetRoads::new(RoadGrid::new(100.0, 25.0).unwrap(), EXACT).unwrap()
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
            spread in 0.0f32..0.5,
            x in -20.0f32..120.0,
            y in -20.0f32..120.0,
            z in 0.5f32..60.0,
            half_angle in 5.0f32..80.0,
            square in proptest::prelude::any::<bool>(),
            inset in 0.0f32..6.0,
            towers in proptest::collection::vec((0.0f32..100.0, 0.0f32..100.0, 1.0f32..8.0, 1.0f32..40.0), 0..5),
        ) {
            let roads = paper();
            let motion = TargetMotion { speed_m: speed.min(8.0), spread_m: spread * speed.min(8.0) };
            let mut belief = RoadBelief::anywhere(&roads);
            for _ in 0..steps {
                belief.predict(&roads, &motion);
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

    /// The plain insertion [`RoadBelief::insert`] must match: a search of
    /// every state in order for one to merge with.
    fn insert_searching(belief: &mut RoadBelief, state: RoadState, p: f32, merge_m: f32) {
        if p.is_nan() || p <= 0.0 {
            return;
        }
        let same = belief
            .states
            .iter_mut()
            .find(|(s, _)| s.merges_with(&state, merge_m));
        if let Some((kept, mass)) = same {
            merge(kept, mass, &state, p);
            return;
        }
        if belief.states.push((state, p)).is_ok() {
            return;
        }
        let least = belief
            .states
            .iter_mut()
            .min_by(|(_, a), (_, b)| a.total_cmp(b));
        if let Some(slot) = least.filter(|(_, q)| *q < p) {
            *slot = (state, p);
        }
    }

    /// [`RoadBelief::insert`] of one state into `belief`, indexed afresh.
    fn insert_one(belief: &mut RoadBelief, roads: &TargetRoads, state: RoadState, p: f32) {
        let mut index = SegmentIndex::of(roads.grid(), &belief.states);
        belief.insert(state, p, MIN_MERGE_M, &mut index, &mut None);
    }

    /// [`RoadBelief::predict`] with the plain search of every state.
    fn predict_searching_every_state(
        belief: &RoadBelief,
        roads: &TargetRoads,
        motion: &TargetMotion,
    ) -> RoadBelief {
        let a = roads.assumed();
        let mut next = RoadBelief::default();
        for (state, p) in &belief.states {
            for (speed, w) in &motion.speeds(a.max_speed_m) {
                match state.branches(roads.grid(), *speed, a.turn_weight) {
                    Ok(branches) => {
                        for (branch, q) in branches {
                            insert_searching(&mut next, branch, p * w * q, motion.merge_m());
                        }
                    }
                    Err(_) => insert_searching(&mut next, *state, p * w, motion.merge_m()),
                }
            }
        }
        next
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// The segment index and the kept least give the prediction of the
        /// plain search, bit for bit, full beliefs included; so does the
        /// look-ahead's coarsening in place.
        #[test]
        fn the_indexed_prediction_and_the_coarsening_are_the_plain_ones(
            x in 0.0f32..100.0,
            along_x in proptest::prelude::any::<bool>(),
            speed in 0.5f32..8.0,
            spread in 0.0f32..0.5,
            steps in 1usize..12,
            spacing in proptest::sample::select(&[25.0f32, 33.0, 50.0][..]),
            from_anywhere in proptest::prelude::any::<bool>(),
        ) {
            let roads = TargetRoads::new(RoadGrid::new(100.0, spacing).unwrap(), EXACT).unwrap();
            let at = if along_x { Vec2::new(x, 50.0) } else { Vec2::new(50.0, x) };
            let start = TargetPosition::saturating(roads.grid().nearest_on_road(at));
            let seen = RoadBelief::seen_at(&roads, &start).filter(|_| !from_anywhere);
            let mut belief = seen.unwrap_or_else(|| RoadBelief::anywhere(&roads));
            let motion = TargetMotion { speed_m: speed, spread_m: spread * speed };
            for _ in 0..steps {
                let plain = predict_searching_every_state(&belief, &roads, &motion);
                belief.predict(&roads, &motion);
                proptest::prop_assert_eq!(&belief, &plain);
                // Coarsening in place is inserting in order afresh.
                let mut coarse = belief.clone();
                coarse.coarsen(2.0);
                let mut afresh = RoadBelief::default();
                for (state, p) in belief.states() {
                    insert_searching(&mut afresh, *state, *p, 2.0);
                }
                proptest::prop_assert_eq!(&coarse, &afresh);
            }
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
        let small = grid(100.0, 25.0);
        let with = |change: fn(&mut TargetAssumptions)| {
            let mut a = TargetAssumptions::DEFAULT;
            change(&mut a);
            TargetRoads::new(small, a)
        };
        assert_eq!(
            TargetRoads::new(grid(200.0, 25.0), TargetAssumptions::DEFAULT),
            Err(TargetRoadsError::TooManySegments)
        );
        assert!(TargetRoads::new(grid(200.0, 50.0), TargetAssumptions::DEFAULT).is_ok());
        use TargetRoadsError as E;
        type Change = fn(&mut TargetAssumptions);
        let refused: [(Change, E); 12] = [
            (|a| a.max_speed_m = 26.0, E::SpeedOutOfRange),
            (|a| a.max_speed_m = 0.0, E::SpeedOutOfRange),
            (|a| a.speed_spread = -0.1, E::SpreadOutOfRange),
            (|a| a.speed_spread = f32::NAN, E::SpreadOutOfRange),
            (|a| a.turn_weight = 0.0, E::TurnWeightOutOfRange),
            (|a| a.turn_weight = f32::INFINITY, E::TurnWeightOutOfRange),
            (|a| a.report_sigma_m = 0.0, E::NoiseOutOfRange),
            // A 3σ gate of a quarter block.
            (|a| a.report_sigma_m = 2.1, E::NoiseOutOfRange),
            (|a| a.detection = 0.0, E::DetectionOutOfRange),
            (|a| a.detection = 1.5, E::DetectionOutOfRange),
            (|a| a.false_reports = 1.0, E::FalseReportsOutOfRange),
            (|a| a.false_reports = f32::NAN, E::FalseReportsOutOfRange),
        ];
        for (change, error) in refused {
            assert_eq!(with(change), Err(error));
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
        next.predict(&roads, &FOUR);
        // A camera right above the junction at 10 m sees 5.8 m around it:
        // a miss there leaves nothing; one above the east road keeps the
        // three other roads.
        let above = UavPosition::saturating(start.horizontal(), 10.0);
        let mut nothing = next.clone();
        assert!(nothing
            .correct(&roads, None, &above, &obstacles, &fov)
            .is_none());
        assert!(nothing.is_empty());
        let east = UavPosition::saturating(start.horizontal() + Vec2::new(4.0, 0.0), 5.0);
        let mut missed = next.clone();
        assert_eq!(
            missed.correct(&roads, None, &east, &obstacles, &fov),
            Some(ReportFit::NoReport)
        );
        assert_eq!(missed.states().len(), 3);
        for (state, p) in missed.states() {
            assert_ne!(state.heading(), Heading::East);
            assert!((p - 1.0 / 3.0).abs() < 1e-6);
        }
        let east_position = TargetPosition::new(54.0, 50.0).unwrap();
        let mut seen = next.clone();
        assert_eq!(
            seen.correct(&roads, Some(&east_position), &east, &obstacles, &fov),
            Some(ReportFit::Explained)
        );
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
        let unsure = TargetRoads::new(
            *roads.grid(),
            TargetAssumptions {
                detection: 0.9,
                ..EXACT
            },
        )
        .unwrap();
        let mut kept = next.clone();
        assert!(kept
            .correct(&unsure, None, &above, &obstacles, &fov)
            .is_some());
        for ((a, p), (b, q)) in kept.states().iter().zip(next.states()) {
            assert!(a == b && (p - q).abs() < 1e-6);
        }
        let mut weighed = next.clone();
        assert!(weighed
            .correct(&unsure, None, &east, &obstacles, &fov)
            .is_some());
        let east_mass = mass_heading(&weighed, Heading::East);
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
                    insert_one(&mut belief, &roads, s, 1.0);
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
        insert_one(&mut belief, &roads, turned_away, 0.5);
        assert!(!belief.states().iter().any(|(s, _)| *s == turned_away));
        insert_one(&mut belief, &roads, newcomer, 5.0);
        assert!(belief
            .states()
            .iter()
            .any(|(s, p)| *s == newcomer && *p == 5.0));
    }

    #[test]
    fn a_spread_speed_fans_the_states_out_along_their_road() {
        let roads = paper();
        let start = TargetPosition::new(52.0, 50.0).unwrap();
        let mut belief = RoadBelief::seen_at(&roads, &start).unwrap();
        assert_eq!(belief.states().len(), 2);
        let motion = TargetMotion {
            speed_m: 4.0,
            spread_m: 1.0,
        };
        for _ in 0..3 {
            belief.predict(&roads, &motion);
        }
        // Each direction: 12 ± 3 m in whole metres, binomially weighted.
        let east: heapless::Vec<(f32, f32), 16> = belief
            .states()
            .iter()
            .filter(|(s, _)| s.heading() == Heading::East)
            .map(|(s, p)| (s.position(roads.grid()).x, *p))
            .collect();
        assert_eq!(east.len(), 7, "{east:?}");
        let mean: f32 = east.iter().map(|(x, p)| x * p).sum::<f32>() * 2.0;
        assert!((mean - 64.0).abs() < 1e-3, "{mean}");
        let most = east.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
        assert!((most.0 - 64.0).abs() < 1e-3);
    }

    #[test]
    fn a_noisy_report_weighs_the_near_states_up_and_a_false_one_barely_moves_the_belief() {
        let roads = TargetRoads::new(
            RoadGrid::new(100.0, 25.0).unwrap(),
            TargetAssumptions::DEFAULT,
        )
        .unwrap();
        let fov = FieldOfView::new(30.0, FovShape::Circle).unwrap();
        let obstacles = no_obstacles();
        let junction = TargetPosition::new(50.0, 50.0).unwrap();
        let mut belief = RoadBelief::seen_at(&roads, &junction).unwrap();
        let motion = TargetMotion {
            speed_m: 4.0,
            spread_m: 0.0,
        };
        belief.predict(&roads, &motion);
        // A report 0.8 m off the east road, 4.5 m on: the east state.
        let uav = UavPosition::saturating(Vec2::new(54.0, 50.0), 10.0);
        let mut seen = belief.clone();
        let noisy = TargetPosition::new(54.5, 50.8).unwrap();
        assert_eq!(
            seen.correct(&roads, Some(&noisy), &uav, &obstacles, &fov),
            Some(ReportFit::Explained)
        );
        let east = mass_heading(&seen, Heading::East);
        // The three other roads are each as likely as the east one before;
        // each keeps only the false report's weight.
        assert!(east > 0.98, "{east}");
        // A report nowhere near any state: a false one, most likely. The
        // four roads keep almost all the mass; the report's places get the
        // rest.
        let mut fooled = belief.clone();
        let nowhere = TargetPosition::new(50.0, 75.0).unwrap();
        let far = UavPosition::saturating(Vec2::new(50.0, 75.0), 10.0);
        assert_eq!(
            fooled.correct(&roads, Some(&nowhere), &far, &obstacles, &fov),
            Some(ReportFit::Unexplained)
        );
        // The probability within `radius` of (x, y).
        let mass_near = |belief: &RoadBelief, x: f32, y: f32, radius: f32| -> f32 {
            belief
                .states()
                .iter()
                .filter(|(s, _)| (s.position(roads.grid()) - Vec2::new(x, y)).norm() < radius)
                .map(|(_, p)| p)
                .sum()
        };
        let old = mass_near(&fooled, 50.0, 50.0, 5.0);
        assert!(old > 0.5, "{old}");
        // A second report where the first was, the step after, and most of
        // the belief moves there.
        let mut moved = fooled.clone();
        moved.predict(&roads, &motion);
        let again = TargetPosition::new(50.0, 79.0).unwrap();
        assert_eq!(
            moved.correct(&roads, Some(&again), &far, &obstacles, &fov),
            Some(ReportFit::Explained)
        );
        let there = mass_near(&moved, 50.0, 79.0, 3.0);
        assert!(there > 0.5, "{there}");
        // With no false reports assumed, the first such report moves it.
        let trusting = TargetRoads::new(*roads.grid(), EXACT).unwrap();
        let mut restarted = belief.clone();
        assert_eq!(
            restarted.correct(&trusting, Some(&nowhere), &far, &obstacles, &fov),
            Some(ReportFit::Unexplained)
        );
        assert!(restarted
            .states()
            .iter()
            .all(|(s, _)| (s.position(roads.grid()) - Vec2::new(50.0, 75.0)).norm() < 0.1));
    }

    #[test]
    fn keeping_the_most_probable_drops_the_least_and_keeps_the_order() {
        let roads = paper();
        let mut belief = RoadBelief::anywhere(&roads);
        // Weigh the states unevenly: state k gets k + 1.
        for (k, (_, p)) in belief.states.iter_mut().enumerate() {
            *p = (k + 1) as f32;
        }
        let before = belief.clone();
        belief.keep_most_probable(30);
        assert_eq!(belief.states().len(), 30);
        assert_eq!(belief.states(), &before.states()[50..]);
        belief.keep_most_probable(90);
        assert_eq!(belief.states().len(), 30);
    }
}
