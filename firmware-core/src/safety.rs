//! The hard safety filter (beyond the paper): which of the six actions may be
//! flown from here, and what to fly when none may.
//!
//! Wind drifts the UAV up to `d` metres sideways after every step (the
//! configured drift bound, `vehicle.drift_bound_m`); the filter keeps
//! margin `m` from every obstacle *after* that drift. An action is allowed
//! when
//! 1. it stays in the altitude band and its end lies inside the geofence;
//! 2. its swept path cuts no obstacle (a step longer than an obstacle is
//!    wide must not tunnel through it);
//! 3. its end is more than `m + d` from every obstacle sideways (and above
//!    it by more than `m`), so wherever the drift puts the UAV it is more
//!    than `m` clear;
//! 4. **an escape exists**: from every point the drift can reach, one
//!    action again satisfies 1–3 — checked once for the whole disc, with
//!    that action's path and end grown by `d` and its end kept inside the
//!    fence by `d`.
//!
//! What this proves (property tests below): after an allowed move and any
//! drift up to `d`, the UAV is more than `m` clear of every obstacle, and
//! some move satisfying 1–3 exists from where it is. When no action is
//! allowed, [`SafetyFilter::fallback`] holds only where holding is safe
//! (more than `m + d` clear, so one drift leaves it `m` clear) and otherwise
//! flies the realizable move (1 and 2) whose end is farthest from every
//! obstacle: after an allowed move that is the escape 4 promised. What it
//! does not prove: that moves satisfying 4 exist forever in a map whose
//! obstacles stand closer than about `2(m + d)` plus a step; the
//! random-policy sweep (`sim-host filter-check`) measures that.
//!
//! The swept path is tested against the obstacle itself, not the grown
//! one, so a UAV that is inside the margin can still fly out of it.

use crate::action::{Action, Motion, UavState, ACTION_COUNT};
use crate::geometry::{segment_hits_cylinder, Geofence, ObstacleMap, UavPosition};

/// Largest accepted safety margin, metres.
pub const MAX_SAFETY_MARGIN_M: f32 = 50.0;
/// Largest accepted drift bound, metres per step.
pub const MAX_DRIFT_BOUND_M: f32 = 10.0;

/// A set of actions, one bit per stable action index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ActionMask(u8);

impl ActionMask {
    /// No action.
    pub const NONE: Self = Self(0);
    /// All six actions.
    pub const ALL: Self = Self((1 << ACTION_COUNT) - 1);

    /// The set with `action` added.
    pub const fn with(self, action: Action) -> Self {
        Self(self.0 | 1 << action as u8)
    }

    /// Whether `action` is in the set.
    pub const fn allows(self, action: Action) -> bool {
        self.0 & (1 << action as u8) != 0
    }

    /// The bits, bit `i` for action index `i`.
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Whether the set is empty.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// How many actions the set holds.
    pub const fn count(self) -> u32 {
        self.0.count_ones()
    }

    /// The actions in the set, in index order.
    pub fn iter(self) -> impl Iterator<Item = Action> {
        Action::ALL.into_iter().filter(move |a| self.allows(*a))
    }

    /// The allowed action of highest `score`, the lowest index winning ties
    /// (a NaN score never wins); `Hold` when the set is empty.
    pub fn best_by(self, mut score: impl FnMut(Action) -> f32) -> Command {
        let mut best: Option<(Action, f32)> = None;
        for action in self.iter() {
            let s = score(action);
            let better = match best {
                None => true,
                Some((_, b)) => s > b || b.is_nan() && !s.is_nan(),
            };
            if better {
                best = Some((action, s));
            }
        }
        best.map_or(Command::Hold, |(action, _)| Command::Move(action))
    }
}

/// What the controller tells the vehicle to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// Fly this action.
    Move(Action),
    /// Stay where you are: no action is safe, or the inputs cannot be trusted.
    Hold,
}

/// The filter: motion model, geofence, margin and drift bound.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyFilter {
    motion: Motion,
    geofence: Geofence,
    margin_m: f32,
    drift_m: f32,
}

/// `v` clamped into `[0, max]`, NaN taken as 0.
fn non_negative(v: f32, max: f32) -> f32 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(0.0, max)
    }
}

impl SafetyFilter {
    /// A filter keeping `margin_m` (clamped into `[0, MAX_SAFETY_MARGIN_M]`)
    /// from every obstacle under a drift of up to `drift_m` per step
    /// (clamped into `[0, MAX_DRIFT_BOUND_M]`); NaN is 0.
    pub fn new(motion: Motion, geofence: Geofence, margin_m: f32, drift_m: f32) -> Self {
        Self {
            motion,
            geofence,
            margin_m: non_negative(margin_m, MAX_SAFETY_MARGIN_M),
            drift_m: non_negative(drift_m, MAX_DRIFT_BOUND_M),
        }
    }

    /// The motion model the filter checks.
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    /// The geofence.
    pub fn geofence(&self) -> &Geofence {
        &self.geofence
    }

    /// The margin kept from obstacles, metres.
    pub fn margin_m(&self) -> f32 {
        self.margin_m
    }

    /// The largest drift one step can add, metres.
    pub fn drift_m(&self) -> f32 {
        self.drift_m
    }

    /// Whether `action` is safe from `state` among the obstacles of `map`
    /// (conditions 1–4 of the module note).
    pub fn is_safe(&self, state: &UavState, action: Action, map: &ObstacleMap) -> bool {
        let end = self.motion.apply(state, action);
        self.lands_clear(state, action, &end, map, 0.0) && self.escape_exists(&end, map)
    }

    /// The safe actions from `state`.
    pub fn mask(&self, state: &UavState, map: &ObstacleMap) -> ActionMask {
        Action::ALL
            .into_iter()
            .filter(|a| self.is_safe(state, *a, map))
            .fold(ActionMask::NONE, ActionMask::with)
    }

    /// The command `pick` chooses among the safe actions from `state`, or
    /// the [`fallback`](Self::fallback) when it holds: every simulated
    /// policy decides through here, so none can hold where holding is not
    /// safe.
    pub fn decide(
        &self,
        state: &UavState,
        map: &ObstacleMap,
        pick: impl FnOnce(ActionMask) -> Command,
    ) -> Command {
        match pick(self.mask(state, map)) {
            Command::Hold => self.fallback(state, map),
            other => other,
        }
    }

    /// What to fly when no action is safe: `Hold` where one drift cannot
    /// bring the UAV within the margin; else the realizable move (band,
    /// fence, swept path) whose end is farthest from every obstacle, when
    /// that is farther than here (lowest index on ties); `Hold` when none is.
    pub fn fallback(&self, state: &UavState, map: &ObstacleMap) -> Command {
        let here = self.clearance(&state.position(), map);
        if here > self.margin_m + self.drift_m {
            return Command::Hold;
        }
        let mut best = (Command::Hold, here);
        for action in Action::ALL {
            let end = self.motion.apply(state, action);
            if !self.realizable(state, action, &end, map, 0.0) {
                continue;
            }
            let clearance = self.clearance(&end.position(), map);
            if clearance > best.1 {
                best = (Command::Move(action), clearance);
            }
        }
        best.0
    }

    /// Conditions 1 and 2 for `action` from `state` to `end`, the start
    /// known to within `slack` metres sideways: the end's disc of radius
    /// `slack` inside the fence, the path clear of every obstacle grown
    /// sideways by `slack`.
    fn realizable(
        &self,
        state: &UavState,
        action: Action,
        end: &UavState,
        map: &ObstacleMap,
        slack: f32,
    ) -> bool {
        if self.motion.leaves_band(state, action) {
            return false;
        }
        let (from, to) = (state.position(), end.position());
        self.geofence.contains_disc(to.horizontal(), slack)
            && !map.as_slice().iter().any(|o| {
                segment_hits_cylinder(from.point(), to.point(), o, o.radius() + slack, o.height())
            })
    }

    /// Conditions 1–3, the cheap clearance of the end before the swept
    /// path (the mask asks this 42 times per decision).
    fn lands_clear(
        &self,
        state: &UavState,
        action: Action,
        end: &UavState,
        map: &ObstacleMap,
        slack: f32,
    ) -> bool {
        self.clearance(&end.position(), map) > self.margin_m + self.drift_m + slack
            && self.realizable(state, action, end, map, slack)
    }

    /// Condition 4: from every point within the drift of `end`, some action
    /// satisfies 1–3.
    fn escape_exists(&self, end: &UavState, map: &ObstacleMap) -> bool {
        Action::ALL.into_iter().any(|next| {
            let after = self.motion.apply(end, next);
            self.lands_clear(end, next, &after, map, self.drift_m)
        })
    }

    /// Sideways distance from `position` to the nearest obstacle that
    /// reaches within the margin below it (`f32::INFINITY` when none does);
    /// negative inside one.
    pub fn clearance(&self, position: &UavPosition, map: &ObstacleMap) -> f32 {
        map.as_slice()
            .iter()
            .filter(|o| position.z() <= o.height() + self.margin_m)
            .map(|o| (position.horizontal() - o.centre()).norm() - o.radius())
            .fold(f32::INFINITY, f32::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{collides, AltitudeLevels, Obstacle};
    use proptest::prelude::*;

    fn filter(margin: f32) -> SafetyFilter {
        drifting(margin, 0.0)
    }

    fn drifting(margin: f32, drift: f32) -> SafetyFilter {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        SafetyFilter::new(
            Motion::new(5.0, levels).unwrap(),
            Geofence::around_square(100.0, 10.0).unwrap(),
            margin,
            drift,
        )
    }

    fn state(f: &SafetyFilter, x: f32, y: f32, level: u8) -> UavState {
        UavState::new(x, y, level, f.motion().levels()).unwrap()
    }

    #[test]
    fn masks_collisions_fence_and_band() {
        let f = filter(2.0);
        // East of the UAV, 8 m away: a 2 m radius tower plus 2 m margin
        // reaches 4 m from its axis; East lands at 3 m.
        let map =
            ObstacleMap::from_slice(&[Obstacle::new(58.0, 50.0, 2.0, 40.0).unwrap()]).unwrap();
        let mask = f.mask(&state(&f, 50.0, 50.0, 0), &map);
        assert!(!mask.allows(Action::East));
        assert!(!mask.allows(Action::Down), "bottom level");
        assert!(mask.allows(Action::West) && mask.allows(Action::Up));
        // At the fence's north edge.
        let edge = f.mask(&state(&f, 50.0, 108.0, 5), &ObstacleMap::new());
        assert!(!edge.allows(Action::North) && !edge.allows(Action::Up));
        assert!(edge.allows(Action::South));
    }

    #[test]
    fn a_long_step_cannot_tunnel_through_a_thin_obstacle() {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        let f = SafetyFilter::new(
            Motion::new(20.0, levels).unwrap(),
            Geofence::around_square(100.0, 10.0).unwrap(),
            0.5,
            0.0,
        );
        let pole =
            ObstacleMap::from_slice(&[Obstacle::new(60.0, 50.0, 1.0, 40.0).unwrap()]).unwrap();
        assert!(!f.is_safe(&state(&f, 50.0, 50.0, 2), Action::East, &pole));
    }

    #[test]
    fn the_uav_can_leave_the_margin_it_drifted_into() {
        let f = filter(3.0);
        let map =
            ObstacleMap::from_slice(&[Obstacle::new(52.0, 50.0, 1.0, 40.0).unwrap()]).unwrap();
        let mask = f.mask(&state(&f, 50.0, 50.0, 1), &map);
        assert!(mask.allows(Action::West));
    }

    #[test]
    fn hold_when_nothing_is_safe() {
        let f = filter(1.0);
        // At the top level, above a roof 1.5 m below the next level down,
        // boxed in by four towers taller than the band.
        let mut map =
            ObstacleMap::from_slice(&[Obstacle::new(50.0, 50.0, 10.0, 24.5).unwrap()]).unwrap();
        for (x, y) in [(55.0, 50.0), (45.0, 50.0), (50.0, 55.0), (50.0, 45.0)] {
            map.push(Obstacle::new(x, y, 1.0, 100.0).unwrap()).unwrap();
        }
        let mask = f.mask(&state(&f, 50.0, 50.0, 5), &map);
        assert_eq!(mask, ActionMask::NONE);
        assert_eq!(mask.best_by(|_| 1.0), Command::Hold);
    }

    #[test]
    fn the_drift_bound_widens_the_margin_sideways_only() {
        // A 2 m tower 8.5 m east, 10 m high; East lands 3.5 m from its axis,
        // 1.5 m from its wall.
        let map =
            ObstacleMap::from_slice(&[Obstacle::new(58.5, 50.0, 2.0, 10.0).unwrap()]).unwrap();
        let at = |f: &SafetyFilter, level| state(f, 50.0, 50.0, level);
        let calm = drifting(1.0, 0.0);
        assert!(calm.mask(&at(&calm, 0), &map).allows(Action::East));
        let windy = drifting(1.0, 1.0);
        assert!(!windy.mask(&at(&windy, 0), &map).allows(Action::East));
        // Above the roof plus the margin, drift does not matter.
        assert!(windy.mask(&at(&windy, 2), &map).allows(Action::East));
    }

    #[test]
    fn a_move_into_a_dead_end_is_refused() {
        // A corridor running north between two walls of towers taller than
        // the band, 2 m from its centre line to either wall: wide enough to
        // land in with margin 0.5 m + drift 1 m, too narrow for any move out
        // of it to keep the drift's slack as well.
        let mut map = ObstacleMap::new();
        for k in 0..5 {
            let y = 50.0 + 4.0 * k as f32;
            map.push(Obstacle::new(46.0, y, 2.0, 100.0).unwrap())
                .unwrap();
            map.push(Obstacle::new(54.0, y, 2.0, 100.0).unwrap())
                .unwrap();
        }
        let f = drifting(0.5, 1.0);
        let mouth = state(&f, 50.0, 48.0, 5);
        let north = f.motion().apply(&mouth, Action::North);
        assert!(f.lands_clear(&mouth, Action::North, &north, &map, 0.0));
        assert!(!f.is_safe(&mouth, Action::North, &map));
        assert!(f.mask(&mouth, &map).allows(Action::South));
    }

    #[test]
    fn the_fallback_holds_only_where_a_drift_cannot_reach_the_margin() {
        let f = drifting(2.0, 2.0);
        let tower =
            ObstacleMap::from_slice(&[Obstacle::new(50.0, 50.0, 5.0, 100.0).unwrap()]).unwrap();
        // 9.5 m from the wall: holding is safe.
        assert_eq!(f.fallback(&state(&f, 64.5, 50.0, 0), &tower), Command::Hold);
        // 3 m from the wall, inside margin + drift: fly away, east.
        assert_eq!(
            f.fallback(&state(&f, 58.0, 50.0, 0), &tower),
            Command::Move(Action::East)
        );
        // Boxed in with nothing farther: hold.
        let mut boxed = ObstacleMap::new();
        for (x, y) in [(55.0, 50.0), (45.0, 50.0), (50.0, 55.0), (50.0, 45.0)] {
            boxed
                .push(Obstacle::new(x, y, 2.5, 100.0).unwrap())
                .unwrap();
        }
        assert_eq!(f.fallback(&state(&f, 50.0, 50.0, 5), &boxed), Command::Hold);
    }

    #[test]
    fn best_by_breaks_ties_by_lowest_index_and_ignores_nan() {
        let all = ActionMask::ALL;
        assert_eq!(all.best_by(|_| 0.0), Command::Move(Action::North));
        let q = [1.0, 3.0, 3.0, f32::NAN, 2.0, 0.0];
        assert_eq!(all.best_by(|a| q[a.index()]), Command::Move(Action::South));
        let only_nan = ActionMask::NONE.with(Action::East);
        assert_eq!(only_nan.best_by(|_| f32::NAN), Command::Move(Action::East));
        let nan_first = ActionMask::NONE.with(Action::North).with(Action::Up);
        assert_eq!(
            nan_first.best_by(|a| if a == Action::North { f32::NAN } else { -5.0 }),
            Command::Move(Action::Up)
        );
    }

    prop_compose! {
        fn scene()(
            obstacles in proptest::collection::vec(
                (-20.0f32..120.0, -20.0f32..120.0, 0.5f32..10.0, 1.0f32..50.0), 0..8),
        ) -> ObstacleMap {
            let list: heapless::Vec<Obstacle, 8> = obstacles
                .into_iter()
                .map(|(x, y, r, h)| Obstacle::new(x, y, r, h).unwrap())
                .collect();
            ObstacleMap::from_slice(&list).unwrap()
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        /// No allowed action ends in a collision, outside the fence or the
        /// band, or crosses an obstacle on its way.
        #[test]
        fn allowed_actions_are_safe(
            map in scene(),
            x in -10.0f32..110.0, y in -10.0f32..110.0, level in 0u8..6,
            margin in 0.0f32..5.0,
        ) {
            let f = filter(margin);
            let s = state(&f, x, y, level);
            for action in f.mask(&s, &map).iter() {
                let next = f.motion().apply(&s, action);
                let to = next.position();
                prop_assert!(f.geofence().contains(to.horizontal()));
                prop_assert!(next.level() != s.level() || action.direction().norm() > 0.0);
                for o in map.as_slice() {
                    prop_assert!(!collides(&to, o, margin));
                    for i in 0..=64 {
                        let t = i as f32 / 64.0;
                        let p = s.position().horizontal()
                            + (to.horizontal() - s.position().horizontal()) * t;
                        let z = s.position().z() + t * (to.z() - s.position().z());
                        let inside = (p - o.centre()).norm() <= o.radius() && z <= o.height();
                        prop_assert!(!inside, "{:?} passes through {:?}", action, o);
                    }
                }
            }
        }

        /// After an allowed move and any drift up to the bound, the UAV is
        /// more than the margin clear of every obstacle, and the fallback
        /// from there either holds more than margin + drift clear or flies
        /// a move that lands that clear.
        #[test]
        fn allowed_moves_survive_any_drift_and_leave_an_escape(
            map in scene(),
            x in -10.0f32..110.0, y in -10.0f32..110.0, level in 0u8..6,
            margin in 0.0f32..4.0,
            drift in 0.0f32..2.5,
            angle in 0.0f32..core::f32::consts::TAU,
            reach in 0.0f32..0.999,
        ) {
            let f = drifting(margin, drift);
            let s = state(&f, x, y, level);
            let push = crate::geometry::Vec2::new(libm::cosf(angle), libm::sinf(angle)) * (drift * reach);
            for action in f.mask(&s, &map).iter() {
                let end = f.motion().apply(&s, action);
                let p = end.position().horizontal() + push;
                let Ok(drifted) = UavState::new(p.x, p.y, end.level(), f.motion().levels()) else {
                    continue;
                };
                let here = f.clearance(&drifted.position(), &map);
                prop_assert!(here > margin, "{action:?}: {here} m clear after drift");
                let escape = Action::ALL.iter().any(|b| {
                    let after = f.motion().apply(&drifted, *b);
                    f.lands_clear(&drifted, *b, &after, &map, 0.0)
                });
                prop_assert!(escape);
                match f.fallback(&drifted, &map) {
                    Command::Hold => prop_assert!(here > margin + drift),
                    Command::Move(b) => {
                        let to = f.motion().apply(&drifted, b).position();
                        prop_assert!(f.clearance(&to, &map) > margin + drift);
                    }
                }
            }
        }
    }
}
