//! The hard safety filter (beyond the paper): which of the six actions may be
//! flown from here.
//!
//! An action is masked when the state it commands
//! - collides with an obstacle grown by the safety margin,
//! - or is reached along a path that cuts an obstacle (a step longer than an
//!   obstacle is wide must not tunnel through it),
//! - or lies outside the geofence,
//! - or would leave the altitude band.
//!
//! The learned policy chooses among the allowed actions only; when none is
//! allowed the command is [`Command::Hold`]. The swept path is tested against
//! the obstacle itself, not the grown one, so a UAV that wind pushed into the
//! margin can still fly out of it.

use crate::action::{Action, Motion, UavState, ACTION_COUNT};
use crate::geometry::{collides_with_any, segment_hits_obstacle, Geofence, ObstacleMap};

/// Largest accepted safety margin, metres.
pub const MAX_SAFETY_MARGIN_M: f32 = 50.0;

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

/// The filter: motion model, geofence and margin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyFilter {
    motion: Motion,
    geofence: Geofence,
    margin_m: f32,
}

impl SafetyFilter {
    /// A filter keeping `margin_m` (clamped into `[0, MAX_SAFETY_MARGIN_M]`;
    /// NaN is 0) from every obstacle.
    pub fn new(motion: Motion, geofence: Geofence, margin_m: f32) -> Self {
        let margin_m = if margin_m.is_nan() {
            0.0
        } else {
            margin_m.clamp(0.0, MAX_SAFETY_MARGIN_M)
        };
        Self {
            motion,
            geofence,
            margin_m,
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

    /// Whether `action` is safe from `state` among the obstacles of `map`.
    pub fn is_safe(&self, state: &UavState, action: Action, map: &ObstacleMap) -> bool {
        if self.motion.leaves_band(state, action) {
            return false;
        }
        let next = self.motion.apply(state, action);
        let (from, to) = (state.position(), next.position());
        self.geofence.contains(to.horizontal())
            && !collides_with_any(&to, map, self.margin_m)
            && !map
                .as_slice()
                .iter()
                .any(|o| segment_hits_obstacle(from.point(), to.point(), o, 0.0))
    }

    /// The safe actions from `state`.
    pub fn mask(&self, state: &UavState, map: &ObstacleMap) -> ActionMask {
        Action::ALL
            .into_iter()
            .filter(|a| self.is_safe(state, *a, map))
            .fold(ActionMask::NONE, ActionMask::with)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{collides, AltitudeLevels, Obstacle};
    use proptest::prelude::*;

    fn filter(margin: f32) -> SafetyFilter {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        SafetyFilter::new(
            Motion::new(5.0, levels).unwrap(),
            Geofence::around_square(100.0, 10.0).unwrap(),
            margin,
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
    }
}
