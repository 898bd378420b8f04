//! The six actions of the paper ("Urban Simulator": north, south, west, east,
//! up, down) and the motion they command.
//!
//! A horizontal action moves `step_m` along one ENU axis; a vertical one moves
//! one altitude level, clamped to the band. Wind and the autopilot's tracking
//! error are the world's business: the simulator adds its drift after
//! [`Motion::apply`], and the bridge reads the real position back.

use crate::geometry::{AltitudeLevels, UavPosition, Vec2, WorldError};

/// Number of actions; the Q-network has one output per action.
pub const ACTION_COUNT: usize = 6;

/// Longest accepted horizontal step, metres.
pub const MAX_STEP_M: f32 = 100.0;

/// One decision of the policy. The discriminants are the stable indices of
/// the Q-network's outputs and of every file that stores actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Action {
    /// +y (north), `step_m`.
    North = 0,
    /// −y (south), `step_m`.
    South = 1,
    /// −x (west), `step_m`.
    West = 2,
    /// +x (east), `step_m`.
    East = 3,
    /// One altitude level up.
    Up = 4,
    /// One altitude level down.
    Down = 5,
}

impl Action {
    /// All actions in index order.
    pub const ALL: [Action; ACTION_COUNT] = [
        Action::North,
        Action::South,
        Action::West,
        Action::East,
        Action::Up,
        Action::Down,
    ];

    /// The stable index, `0..ACTION_COUNT`.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The action of a stable index, if it is one.
    pub fn from_index(index: usize) -> Option<Self> {
        Self::ALL.get(index).copied()
    }

    /// The action that undoes this one.
    pub const fn opposite(self) -> Self {
        match self {
            Action::North => Action::South,
            Action::South => Action::North,
            Action::West => Action::East,
            Action::East => Action::West,
            Action::Up => Action::Down,
            Action::Down => Action::Up,
        }
    }

    /// Unit horizontal direction (zero for vertical actions).
    pub const fn direction(self) -> Vec2 {
        match self {
            Action::North => Vec2::new(0.0, 1.0),
            Action::South => Vec2::new(0.0, -1.0),
            Action::West => Vec2::new(-1.0, 0.0),
            Action::East => Vec2::new(1.0, 0.0),
            Action::Up | Action::Down => Vec2::new(0.0, 0.0),
        }
    }
}

/// Where the UAV is in the controller's terms: a horizontal position and an
/// altitude level, whose height the band gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavState {
    position: UavPosition,
    level: u8,
}

impl UavState {
    /// The UAV at `(x, y)` flying at `level` (clamped into the band).
    pub fn new(x: f32, y: f32, level: u8, levels: &AltitudeLevels) -> Result<Self, WorldError> {
        let level = levels.clamp(level);
        Ok(Self {
            position: UavPosition::new(x, y, levels.height(level))?,
            level,
        })
    }

    /// The same state moved horizontally to `horizontal` (clamped into the
    /// world's bounds), as wind drift does.
    pub fn moved_to(&self, horizontal: Vec2) -> Self {
        Self {
            position: UavPosition::saturating(horizontal, self.position.z()),
            level: self.level,
        }
    }

    /// 3-D position; `z` is the height of the level.
    pub fn position(&self) -> UavPosition {
        self.position
    }

    /// Altitude level index.
    pub fn level(&self) -> u8 {
        self.level
    }
}

/// Why a motion model was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotionError {
    /// `step_m` is not in `(0, MAX_STEP_M]` (or is NaN).
    StepOutOfRange,
}

/// The transition of the paper's action space: what each action commands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    step_m: f32,
    levels: AltitudeLevels,
}

impl Motion {
    /// A checked motion model.
    pub fn new(step_m: f32, levels: AltitudeLevels) -> Result<Self, MotionError> {
        if !(step_m > 0.0 && step_m <= MAX_STEP_M) {
            return Err(MotionError::StepOutOfRange);
        }
        Ok(Self { step_m, levels })
    }

    /// Horizontal step length, metres.
    pub fn step_m(&self) -> f32 {
        self.step_m
    }

    /// The altitude band.
    pub fn levels(&self) -> &AltitudeLevels {
        &self.levels
    }

    /// Whether `action` would push the UAV out of the altitude band: up at
    /// the top level or down at the bottom one. [`Motion::apply`] clamps such
    /// a move to staying put; the safety filter masks it.
    pub fn leaves_band(&self, state: &UavState, action: Action) -> bool {
        match action {
            Action::Up => state.level >= self.levels.top(),
            Action::Down => state.level == 0,
            _ => false,
        }
    }

    /// The state `action` commands from `state`.
    pub fn apply(&self, state: &UavState, action: Action) -> UavState {
        let level = match action {
            Action::Up => self.levels.up(state.level),
            Action::Down => self.levels.down(state.level),
            _ => self.levels.clamp(state.level),
        };
        let horizontal = state.position.horizontal() + action.direction() * self.step_m;
        UavState {
            position: UavPosition::saturating(horizontal, self.levels.height(level)),
            level,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn motion() -> Motion {
        Motion::new(5.0, AltitudeLevels::new(5.0, 30.0, 6).unwrap()).unwrap()
    }

    #[test]
    fn indices_are_stable() {
        for (i, action) in Action::ALL.iter().enumerate() {
            assert_eq!(action.index(), i);
            assert_eq!(Action::from_index(i), Some(*action));
        }
        assert_eq!(Action::from_index(ACTION_COUNT), None);
        assert_eq!(Action::Up as u8, 4);
    }

    #[test]
    fn actions_move_along_enu_axes() {
        let m = motion();
        let s = UavState::new(10.0, 20.0, 2, m.levels()).unwrap();
        let at = |a| {
            let p = m.apply(&s, a).position();
            (p.horizontal().x, p.horizontal().y, p.z())
        };
        assert_eq!(at(Action::North), (10.0, 25.0, 15.0));
        assert_eq!(at(Action::South), (10.0, 15.0, 15.0));
        assert_eq!(at(Action::West), (5.0, 20.0, 15.0));
        assert_eq!(at(Action::East), (15.0, 20.0, 15.0));
        assert_eq!(at(Action::Up), (10.0, 20.0, 20.0));
        assert_eq!(at(Action::Down), (10.0, 20.0, 10.0));
    }

    #[test]
    fn vertical_moves_clamp_to_the_band() {
        let m = motion();
        let top = UavState::new(0.0, 0.0, 200, m.levels()).unwrap();
        assert_eq!(top.level(), 5);
        assert!(m.leaves_band(&top, Action::Up));
        assert_eq!(m.apply(&top, Action::Up), top);
        let bottom = UavState::new(0.0, 0.0, 0, m.levels()).unwrap();
        assert!(m.leaves_band(&bottom, Action::Down));
        assert_eq!(m.apply(&bottom, Action::Down), bottom);
        assert!(!m.leaves_band(&bottom, Action::Up));
    }

    #[test]
    fn rejects_bad_steps() {
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        for step in [0.0, -1.0, f32::NAN, MAX_STEP_M * 2.0] {
            assert_eq!(Motion::new(step, levels), Err(MotionError::StepOutOfRange));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        /// On the grid of step multiples every move and its opposite cancel
        /// exactly.
        #[test]
        fn an_action_then_its_opposite_returns_on_the_grid(
            i in -40i32..40, j in -40i32..40, level in 0u8..6, a in 0usize..ACTION_COUNT,
        ) {
            let m = motion();
            let start = UavState::new(i as f32 * 5.0, j as f32 * 5.0, level, m.levels()).unwrap();
            let action = Action::from_index(a).unwrap();
            prop_assume!(!m.leaves_band(&start, action));
            let back = m.apply(&m.apply(&start, action), action.opposite());
            prop_assert_eq!(back, start);
        }

        /// Anywhere, North then South returns to the start up to one rounding
        /// of the coordinate.
        #[test]
        fn north_then_south_returns_to_the_start(
            x in -1000.0f32..1000.0, y in -1000.0f32..1000.0, step in 0.1f32..MAX_STEP_M,
        ) {
            let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
            let m = Motion::new(step, levels).unwrap();
            let start = UavState::new(x, y, 3, &levels).unwrap();
            let back = m.apply(&m.apply(&start, Action::North), Action::South);
            let (p, q) = (start.position(), back.position());
            prop_assert_eq!(p.horizontal().x, q.horizontal().x);
            prop_assert_eq!(p.z(), q.z());
            let slack = f32::EPSILON * (y.abs() + step);
            prop_assert!((p.horizontal().y - q.horizontal().y).abs() <= slack);
        }
    }
}
