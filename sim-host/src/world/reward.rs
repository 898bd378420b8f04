//! The reward of Algorithm 1 (paper, Appendix B) as a per-step priority:
//! collision, then obstruction, then visible, then not visible.
//!
//! Fixes (DESIGN.md): the visible reward divides by `max(d, d_min)`, not by a
//! distance that can be zero; the not-visible penalty grows with `t_nv` by
//! default (`R_nv·(1 − e^{−t_nv/β})`), with the literal `R_nv·e^{−β t_nv}`
//! selectable.

use firmware_core::config::{NotVisiblePenalty, RewardConfig};

/// Which branch of Algorithm 1 a step fell in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// The UAV is inside an obstacle (`C^i = 1`): `R_c`.
    Collision,
    /// An obstacle cuts the sight line (`I^i = 1`): `R_i`.
    Obstructed,
    /// The target is in the field of view (`V = 1`): `R_v`.
    Visible,
    /// Otherwise: the not-visible penalty.
    NotVisible,
}

impl RewardKind {
    /// Whether `t_nv` resets this step (Algorithm 1: only when visible).
    pub fn sees_target(self) -> bool {
        self == RewardKind::Visible
    }
}

/// The branch of Algorithm 1 for a step's facts.
pub fn classify(collision: bool, line_of_sight_clear: bool, in_fov: bool) -> RewardKind {
    if collision {
        RewardKind::Collision
    } else if !line_of_sight_clear {
        RewardKind::Obstructed
    } else if in_fov {
        RewardKind::Visible
    } else {
        RewardKind::NotVisible
    }
}

/// The reward of a step in branch `kind`. `distance_m` is the horizontal
/// distance UAV–target, `z_m` the UAV's altitude and `t_nv` the steps the
/// target has been out of sight, this one included (Algorithm 1 increments
/// before it returns).
pub fn reward(
    config: &RewardConfig,
    kind: RewardKind,
    distance_m: f32,
    z_m: f32,
    t_nv: u32,
) -> f32 {
    match kind {
        RewardKind::Collision => config.collision,
        RewardKind::Obstructed => config.obstruction,
        RewardKind::Visible => {
            config.visible_distance / distance_m.max(config.visible_min_distance_m)
                + config.visible_height / z_m.max(f32::MIN_POSITIVE)
        }
        RewardKind::NotVisible => {
            let t = t_nv as f32;
            match config.not_visible_form {
                NotVisiblePenalty::Growing => {
                    config.not_visible * (1.0 - (-t / config.not_visible_beta).exp())
                }
                NotVisiblePenalty::PaperLiteral => {
                    config.not_visible * (-config.not_visible_beta * t).exp()
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priority_is_collision_obstruction_visible_not_visible() {
        assert_eq!(classify(true, false, true), RewardKind::Collision);
        assert_eq!(classify(false, false, true), RewardKind::Obstructed);
        assert_eq!(classify(false, true, true), RewardKind::Visible);
        assert_eq!(classify(false, true, false), RewardKind::NotVisible);
    }

    #[test]
    fn visible_reward_is_bounded_near_the_target() {
        let c = RewardConfig::default();
        let at_zero = reward(&c, RewardKind::Visible, 0.0, 10.0, 0);
        let at_min = reward(&c, RewardKind::Visible, c.visible_min_distance_m, 10.0, 0);
        assert_eq!(at_zero, at_min);
        assert_eq!(at_min, 3000.0 / 5.0 + 1500.0 / 10.0);
        assert!(reward(&c, RewardKind::Visible, 20.0, 10.0, 0) < at_min);
    }

    #[test]
    fn not_visible_penalty_grows_by_default_and_fades_when_literal() {
        let mut c = RewardConfig::default();
        let growing: Vec<f32> = (1..20)
            .map(|t| reward(&c, RewardKind::NotVisible, 0.0, 10.0, t))
            .collect();
        assert!(growing.windows(2).all(|w| w[1] < w[0]), "{growing:?}");
        assert!(growing[18] > c.not_visible && growing[18] < 0.9 * c.not_visible);
        c.not_visible_form = NotVisiblePenalty::PaperLiteral;
        let literal = reward(&c, RewardKind::NotVisible, 0.0, 10.0, 3);
        assert!(literal.abs() < 1e-5 * c.not_visible.abs(), "{literal}");
    }
}
