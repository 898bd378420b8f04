//! The one configuration of the controller and its world, with the paper's
//! Table 1 defaults.
//!
//! [`Config`] is plain data (the simulator reads it from TOML). It becomes
//! usable only through [`Config::validate`], which checks every field and
//! returns a [`ValidConfig`] holding the geometry objects built from it, or a
//! [`ConfigError`] that names the field (by its TOML path) and the range it
//! accepts. Accepted ranges are physical limits and the fixed capacities;
//! each field's doc gives the paper's range beside it.
//!
//! The training-only entries of Table 1 (discount `γ`, learning rate) belong
//! to the trainer in `sim-host`, not to the device.

use crate::action::{Motion, MAX_STEP_M};
use crate::geometry::altitude::{MAX_ALTITUDE_M, MIN_ALTITUDE_LEVELS};
use crate::geometry::fov::MAX_FOV_HALF_ANGLE_DEG;
use crate::geometry::world::MAX_OBSTACLE_SIZE_M;
use crate::geometry::{
    AltitudeLevels, FieldOfView, FovShape, Geofence, MAX_ALTITUDE_LEVELS, MAX_OBSTACLES,
};
use crate::safety::{SafetyFilter, MAX_DRIFT_BOUND_M, MAX_SAFETY_MARGIN_M};

/// Largest accepted side of the target's square, metres.
pub const MAX_SIDE_M: f32 = 10_000.0;
/// Smallest accepted side, metres: room for one road block.
pub const MIN_SIDE_M: f32 = 10.0;
/// Largest accepted geofence margin, metres.
pub const MAX_GEOFENCE_MARGIN_M: f32 = 1_000.0;
/// Largest accepted magnitude of a reward constant.
pub const MAX_REWARD_MAGNITUDE: f32 = 1.0e6;
/// Shortest accepted step, metres: below a centimetre a UAV cannot follow
/// anything (a 1e-45 m step once validated and ran).
pub const MIN_STEP_M: f32 = 0.01;
/// Longest accepted episode, steps.
pub const MAX_EPISODE_STEPS: u32 = 100_000;

/// The target's world: the square it drives in and the obstacles in it.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct WorldConfig {
    /// Side `s` of the square the target drives in, metres. Paper: 100–200.
    pub side_m: f32,
    /// How far beyond the square the UAV may fly, metres (the geofence).
    pub geofence_margin_m: f32,
    /// Number of obstacles `n`. Paper: 2–7; accepted: 0 to `MAX_OBSTACLES`.
    pub obstacle_count: u8,
    /// Smallest obstacle radius `r_i`, metres. Paper: 2.5–10.
    pub obstacle_radius_min_m: f32,
    /// Largest obstacle radius, metres.
    pub obstacle_radius_max_m: f32,
    /// Lowest obstacle height `h_i`, metres. Paper: 1–50.
    pub obstacle_height_min_m: f32,
    /// Highest obstacle height, metres.
    pub obstacle_height_max_m: f32,
}

/// The UAV: altitude band, step, camera and safety margin.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct VehicleConfig {
    /// Lowest altitude `h_D^min`, metres. Paper: 1–10.
    pub h_min_m: f32,
    /// Highest altitude `h_D^max`, metres. Paper: 10–60.
    pub h_max_m: f32,
    /// Number of altitude levels `n_h`. Paper: 5–20. The level spacing (the
    /// paper's `h_c`, 1–10) follows: `(h_max − h_min)/(n_h − 1)`.
    pub altitude_levels: u8,
    /// Horizontal distance of one North/South/West/East action, metres. The
    /// paper gives none; it asks the UAV to be at least as fast as the target.
    pub step_m: f32,
    /// Half-angle `θ_FOV` of the camera from the vertical, degrees. Paper:
    /// 30–45.
    pub fov_half_angle_deg: f32,
    /// Footprint shape: circle (default) or the paper's square.
    pub fov_shape: FovShape,
    /// Distance the safety filter keeps from every obstacle *after* the
    /// worst drift (`drift_bound_m`), metres: with the default 1 m and 1 m of
    /// drift a move must end 2 m clear. Not in the paper (its reward keeps
    /// none).
    pub safety_margin_m: f32,
    /// Largest sideways drift one step can add (wind, position error),
    /// metres: the safety filter keeps its margin after it and checks an
    /// escape exists. At most half of `step_m` (a step must out-run the
    /// drift, in either direction). Not
    /// in the paper; the default covers its wind strength 2 (1 m per step).
    pub drift_bound_m: f32,
}

/// How the not-visible penalty of Algorithm 1 depends on `t_nv`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum NotVisiblePenalty {
    /// `R_nv·(1 − e^{−t_nv/β})`: grows towards `R_nv` the longer the target
    /// stays lost, as the paper's text asks ("penalising not being able to
    /// track the target down for a long duration of time heavily").
    #[default]
    Growing,
    /// `R_nv·e^{−β·t_nv}`, Algorithm 1 as printed; it vanishes after a step
    /// or two.
    PaperLiteral,
}

/// Reward constants of Algorithm 1 (paper, Appendix B). Penalties are
/// negative numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct RewardConfig {
    /// Collision reward `R_c`. Paper: |R_c| 1000–2000.
    pub collision: f32,
    /// Obstruction ("intersection") reward `R_i`. Paper: |R_i| 30–100.
    pub obstruction: f32,
    /// Distance constant `R_v^c` of the visible reward
    /// `R_v^c / max(d, d_min) + h_v^c / z`. Paper: 3000–4500.
    pub visible_distance: f32,
    /// Height constant `h_v^c` of the visible reward. Paper: 1500–5000.
    pub visible_height: f32,
    /// Floor `d_min` on the horizontal distance in the visible reward, metres;
    /// the paper's `R_v^c / d` is unbounded as `d → 0`. Not in the paper.
    pub visible_min_distance_m: f32,
    /// Not-visible reward `R_nv`. Paper: |R_nv| 1–50.
    pub not_visible: f32,
    /// Time constant `β` of the not-visible reward. Paper: 1–10.
    pub not_visible_beta: f32,
    /// Form of the not-visible reward.
    pub not_visible_form: NotVisiblePenalty,
}

/// Exploration (paper, Appendices A and C).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct ExplorationConfig {
    /// Episode constant `α` of `p = (1 − p_sat)·e^{−α k} + p_sat`. Paper: 0.1–5.
    pub alpha: f32,
    /// Saturation probability `p_sat`. Paper: 0.1–0.4.
    pub p_sat: f32,
    /// Search-space probability `p_SS` of a random action once the target has
    /// been lost for more than the threshold. Paper: 0.9–0.95.
    pub p_search_space: f32,
    /// Threshold `t_nv^threshold`, steps. Paper: 3–10.
    pub search_space_threshold_steps: u16,
    /// Seed of every random choice the controller makes (ChaCha8).
    pub seed: u64,
}

/// Episode length.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct EpisodeConfig {
    /// `t_max`, steps. Paper: 500.
    pub max_steps: u32,
}

/// Everything the controller and its simulated world are configured by.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct Config {
    /// The world.
    pub world: WorldConfig,
    /// The UAV.
    pub vehicle: VehicleConfig,
    /// The reward.
    pub reward: RewardConfig,
    /// Exploration.
    pub exploration: ExplorationConfig,
    /// The episode.
    pub episode: EpisodeConfig,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            side_m: 100.0,
            geofence_margin_m: 10.0,
            obstacle_count: 3,
            obstacle_radius_min_m: 2.5,
            obstacle_radius_max_m: 10.0,
            obstacle_height_min_m: 1.0,
            obstacle_height_max_m: 50.0,
        }
    }
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            h_min_m: 5.0,
            h_max_m: 30.0,
            altitude_levels: 6,
            step_m: 5.0,
            fov_half_angle_deg: 30.0,
            fov_shape: FovShape::Circle,
            safety_margin_m: 1.0,
            drift_bound_m: 1.0,
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            collision: -1000.0,
            obstruction: -50.0,
            visible_distance: 3000.0,
            visible_height: 1500.0,
            visible_min_distance_m: 5.0,
            not_visible: -10.0,
            not_visible_beta: 5.0,
            not_visible_form: NotVisiblePenalty::Growing,
        }
    }
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        Self {
            alpha: 0.1,
            p_sat: 0.1,
            p_search_space: 0.9,
            search_space_threshold_steps: 5,
            seed: 0,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self { max_steps: 500 }
    }
}

/// The values a field accepts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AllowedRange {
    /// Lower bound.
    pub min: f32,
    /// Whether the lower bound itself is excluded.
    pub min_exclusive: bool,
    /// Upper bound, included.
    pub max: f32,
}

impl AllowedRange {
    const fn closed(min: f32, max: f32) -> Self {
        Self {
            min,
            min_exclusive: false,
            max,
        }
    }

    const fn above(min: f32, max: f32) -> Self {
        Self {
            min,
            min_exclusive: true,
            max,
        }
    }

    fn contains(&self, value: f32) -> bool {
        let above_min = if self.min_exclusive {
            value > self.min
        } else {
            value >= self.min
        };
        above_min && value <= self.max
    }
}

impl core::fmt::Display for AllowedRange {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let open = if self.min_exclusive { '(' } else { '[' };
        write!(f, "{open}{}, {}]", self.min, self.max)
    }
}

/// A rejected field's value, as the file held it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FieldValue {
    /// A real (NaN for a non-finite one keeps its NaN).
    Real(f32),
    /// A count, exact (an `f32` would print 4294967295 as 4294967300).
    Count(u32),
}

impl core::fmt::Display for FieldValue {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Real(v) => write!(f, "{v}"),
            Self::Count(n) => write!(f, "{n}"),
        }
    }
}

/// A rejected configuration: which field, what it held, what it accepts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConfigError {
    /// The field's TOML path, for example `"vehicle.h_max_m"`.
    pub field: &'static str,
    /// The rejected value.
    pub value: FieldValue,
    /// The values the field accepts, given the other fields.
    pub allowed: AllowedRange,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} = {} is out of range: allowed {}",
            self.field, self.value, self.allowed
        )
    }
}

fn check(field: &'static str, value: f32, allowed: AllowedRange) -> Result<(), ConfigError> {
    if allowed.contains(value) {
        Ok(())
    } else {
        Err(ConfigError {
            field,
            value: FieldValue::Real(value),
            allowed,
        })
    }
}

/// A count in `lo..=hi`, compared as an integer (bounds small enough to
/// print exactly as `f32`).
fn check_count(field: &'static str, value: u32, lo: u32, hi: u32) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError {
            field,
            value: FieldValue::Count(value),
            allowed: AllowedRange::closed(lo as f32, hi as f32),
        })
    }
}

fn probability(field: &'static str, value: f32) -> Result<(), ConfigError> {
    check(field, value, AllowedRange::closed(0.0, 1.0))
}

fn penalty(field: &'static str, value: f32) -> Result<(), ConfigError> {
    check(
        field,
        value,
        AllowedRange::closed(-MAX_REWARD_MAGNITUDE, 0.0),
    )
}

fn bonus(field: &'static str, value: f32) -> Result<(), ConfigError> {
    check(
        field,
        value,
        AllowedRange::closed(0.0, MAX_REWARD_MAGNITUDE),
    )
}

/// A configuration that passed [`Config::validate`], with the geometry built
/// from it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidConfig {
    config: Config,
    fov: FieldOfView,
    safety: SafetyFilter,
}

impl ValidConfig {
    /// The checked values.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The altitude band.
    pub fn levels(&self) -> &AltitudeLevels {
        self.safety.motion().levels()
    }

    /// The motion model of the six actions.
    pub fn motion(&self) -> &Motion {
        self.safety.motion()
    }

    /// The camera's field of view.
    pub fn fov(&self) -> &FieldOfView {
        &self.fov
    }

    /// The geofence: the square grown by the margin.
    pub fn geofence(&self) -> &Geofence {
        self.safety.geofence()
    }

    /// The safety filter.
    pub fn safety(&self) -> &SafetyFilter {
        &self.safety
    }
}

impl Config {
    /// Checks every field, in declaration order, and builds the geometry.
    pub fn validate(&self) -> Result<ValidConfig, ConfigError> {
        let w = &self.world;
        check(
            "world.side_m",
            w.side_m,
            AllowedRange::closed(MIN_SIDE_M, MAX_SIDE_M),
        )?;
        check(
            "world.geofence_margin_m",
            w.geofence_margin_m,
            AllowedRange::closed(0.0, MAX_GEOFENCE_MARGIN_M),
        )?;
        check(
            "world.obstacle_count",
            f32::from(w.obstacle_count),
            AllowedRange::closed(0.0, MAX_OBSTACLES as f32),
        )?;
        check(
            "world.obstacle_radius_min_m",
            w.obstacle_radius_min_m,
            AllowedRange::above(0.0, MAX_OBSTACLE_SIZE_M),
        )?;
        check(
            "world.obstacle_radius_max_m",
            w.obstacle_radius_max_m,
            AllowedRange::closed(w.obstacle_radius_min_m, MAX_OBSTACLE_SIZE_M),
        )?;
        check(
            "world.obstacle_height_min_m",
            w.obstacle_height_min_m,
            AllowedRange::above(0.0, MAX_OBSTACLE_SIZE_M),
        )?;
        check(
            "world.obstacle_height_max_m",
            w.obstacle_height_max_m,
            AllowedRange::closed(w.obstacle_height_min_m, MAX_OBSTACLE_SIZE_M),
        )?;

        let v = &self.vehicle;
        check(
            "vehicle.h_min_m",
            v.h_min_m,
            AllowedRange::above(0.0, MAX_ALTITUDE_M),
        )?;
        check(
            "vehicle.h_max_m",
            v.h_max_m,
            AllowedRange::above(v.h_min_m, MAX_ALTITUDE_M),
        )?;
        check_count(
            "vehicle.altitude_levels",
            u32::from(v.altitude_levels),
            u32::from(MIN_ALTITUDE_LEVELS),
            u32::from(MAX_ALTITUDE_LEVELS),
        )?;
        check(
            "vehicle.step_m",
            v.step_m,
            AllowedRange::closed(MIN_STEP_M, MAX_STEP_M),
        )?;
        check(
            "vehicle.fov_half_angle_deg",
            v.fov_half_angle_deg,
            AllowedRange::above(0.0, MAX_FOV_HALF_ANGLE_DEG),
        )?;
        check(
            "vehicle.safety_margin_m",
            v.safety_margin_m,
            AllowedRange::closed(0.0, MAX_SAFETY_MARGIN_M),
        )?;
        check(
            "vehicle.drift_bound_m",
            v.drift_bound_m,
            AllowedRange::closed(0.0, MAX_DRIFT_BOUND_M.min(v.step_m * 0.5)),
        )?;

        let r = &self.reward;
        penalty("reward.collision", r.collision)?;
        penalty("reward.obstruction", r.obstruction)?;
        bonus("reward.visible_distance", r.visible_distance)?;
        bonus("reward.visible_height", r.visible_height)?;
        check(
            "reward.visible_min_distance_m",
            r.visible_min_distance_m,
            AllowedRange::above(0.0, MAX_SIDE_M),
        )?;
        penalty("reward.not_visible", r.not_visible)?;
        check(
            "reward.not_visible_beta",
            r.not_visible_beta,
            AllowedRange::above(0.0, 1000.0),
        )?;

        let e = &self.exploration;
        check(
            "exploration.alpha",
            e.alpha,
            AllowedRange::closed(0.0, 100.0),
        )?;
        probability("exploration.p_sat", e.p_sat)?;
        probability("exploration.p_search_space", e.p_search_space)?;

        check_count(
            "episode.max_steps",
            self.episode.max_steps,
            1,
            MAX_EPISODE_STEPS,
        )?;

        self.build_geometry()
    }

    /// Builds the geometry from fields already range-checked; the
    /// constructors' own checks agree with the ranges above, so their errors
    /// are reported against the field they concern.
    fn build_geometry(&self) -> Result<ValidConfig, ConfigError> {
        let v = &self.vehicle;
        let w = &self.world;
        let field_error = |field, value, allowed| ConfigError {
            field,
            value: FieldValue::Real(value),
            allowed,
        };
        let levels =
            AltitudeLevels::new(v.h_min_m, v.h_max_m, v.altitude_levels).map_err(|_| {
                field_error(
                    "vehicle.h_max_m",
                    v.h_max_m,
                    AllowedRange::above(v.h_min_m, MAX_ALTITUDE_M),
                )
            })?;
        let motion = Motion::new(v.step_m, levels).map_err(|_| {
            field_error(
                "vehicle.step_m",
                v.step_m,
                AllowedRange::above(0.0, MAX_STEP_M),
            )
        })?;
        let fov = FieldOfView::new(v.fov_half_angle_deg, v.fov_shape).map_err(|_| {
            field_error(
                "vehicle.fov_half_angle_deg",
                v.fov_half_angle_deg,
                AllowedRange::above(0.0, MAX_FOV_HALF_ANGLE_DEG),
            )
        })?;
        let geofence = Geofence::around_square(w.side_m, w.geofence_margin_m).map_err(|_| {
            field_error(
                "world.geofence_margin_m",
                w.geofence_margin_m,
                AllowedRange::closed(0.0, MAX_GEOFENCE_MARGIN_M),
            )
        })?;
        Ok(ValidConfig {
            config: *self,
            fov,
            safety: SafetyFilter::new(motion, geofence, v.safety_margin_m, v.drift_bound_m),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn defaults_are_valid_and_inside_the_papers_ranges() {
        let valid = Config::default().validate().unwrap();
        let c = valid.config();
        assert!((100.0..=200.0).contains(&c.world.side_m));
        assert!((2..=7).contains(&c.world.obstacle_count));
        assert!((1.0..=10.0).contains(&c.vehicle.h_min_m));
        assert!((10.0..=60.0).contains(&c.vehicle.h_max_m));
        assert!((5..=20).contains(&c.vehicle.altitude_levels));
        assert!((1.0..=10.0).contains(&valid.levels().spacing()), "h_c");
        assert!((30.0..=45.0).contains(&c.vehicle.fov_half_angle_deg));
        assert!((1000.0..=2000.0).contains(&-c.reward.collision));
        assert!((30.0..=100.0).contains(&-c.reward.obstruction));
        assert!((3000.0..=4500.0).contains(&c.reward.visible_distance));
        assert!((1500.0..=5000.0).contains(&c.reward.visible_height));
        assert!((1.0..=50.0).contains(&-c.reward.not_visible));
        assert!((1.0..=10.0).contains(&c.reward.not_visible_beta));
        assert!((0.1..=5.0).contains(&c.exploration.alpha));
        assert!((0.1..=0.4).contains(&c.exploration.p_sat));
        assert!((0.9..=0.95).contains(&c.exploration.p_search_space));
        assert!((3..=10).contains(&c.exploration.search_space_threshold_steps));
        assert_eq!(c.episode.max_steps, 500);
        assert_eq!(valid.geofence().max().x, 110.0);
    }

    #[test]
    fn errors_name_the_field_and_range() {
        let mut c = Config::default();
        c.vehicle.h_max_m = 4.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "vehicle.h_max_m");
        assert_eq!(e.allowed, AllowedRange::above(5.0, MAX_ALTITUDE_M));

        let mut c = Config::default();
        c.exploration.p_sat = f32::NAN;
        assert_eq!(c.validate().unwrap_err().field, "exploration.p_sat");

        let mut c = Config::default();
        c.world.obstacle_count = MAX_OBSTACLES as u8 + 1;
        assert_eq!(c.validate().unwrap_err().field, "world.obstacle_count");

        let mut c = Config::default();
        c.reward.collision = 1000.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "reward.collision");
        extern crate std;
        use std::string::ToString;
        assert_eq!(
            e.to_string(),
            "reward.collision = 1000 is out of range: allowed [-1000000, 0]"
        );

        // A count prints as the file held it, not through an f32.
        let mut c = Config::default();
        c.episode.max_steps = u32::MAX;
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "episode.max_steps = 4294967295 is out of range: allowed [1, 100000]"
        );
    }

    /// Every numeric field, with a setter and a value its range rejects.
    type Mutation = (&'static str, fn(&mut Config, f32));

    const MUTATIONS: [Mutation; 25] = [
        ("world.side_m", |c, v| c.world.side_m = v),
        ("world.geofence_margin_m", |c, v| {
            c.world.geofence_margin_m = v
        }),
        ("world.obstacle_count", |c, v| {
            c.world.obstacle_count = v as u8
        }),
        ("world.obstacle_radius_min_m", |c, v| {
            c.world.obstacle_radius_min_m = v
        }),
        ("world.obstacle_radius_max_m", |c, v| {
            c.world.obstacle_radius_max_m = v
        }),
        ("world.obstacle_height_min_m", |c, v| {
            c.world.obstacle_height_min_m = v
        }),
        ("world.obstacle_height_max_m", |c, v| {
            c.world.obstacle_height_max_m = v
        }),
        ("vehicle.h_min_m", |c, v| c.vehicle.h_min_m = v),
        ("vehicle.h_max_m", |c, v| c.vehicle.h_max_m = v),
        ("vehicle.altitude_levels", |c, v| {
            c.vehicle.altitude_levels = v as u8
        }),
        ("vehicle.step_m", |c, v| c.vehicle.step_m = v),
        ("vehicle.fov_half_angle_deg", |c, v| {
            c.vehicle.fov_half_angle_deg = v
        }),
        ("vehicle.safety_margin_m", |c, v| {
            c.vehicle.safety_margin_m = v
        }),
        ("vehicle.drift_bound_m", |c, v| c.vehicle.drift_bound_m = v),
        ("reward.collision", |c, v| c.reward.collision = v),
        ("reward.obstruction", |c, v| c.reward.obstruction = v),
        ("reward.visible_distance", |c, v| {
            c.reward.visible_distance = v
        }),
        ("reward.visible_height", |c, v| c.reward.visible_height = v),
        ("reward.visible_min_distance_m", |c, v| {
            c.reward.visible_min_distance_m = v
        }),
        ("reward.not_visible", |c, v| c.reward.not_visible = v),
        ("reward.not_visible_beta", |c, v| {
            c.reward.not_visible_beta = v
        }),
        ("exploration.alpha", |c, v| c.exploration.alpha = v),
        ("exploration.p_sat", |c, v| c.exploration.p_sat = v),
        ("exploration.p_search_space", |c, v| {
            c.exploration.p_search_space = v
        }),
        ("episode.max_steps", |c, v| c.episode.max_steps = v as u32),
    ];

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        /// Any single field set to a value outside what it accepts (NaN,
        /// ±infinity, or huge) is rejected, and the error names that field.
        #[test]
        fn invalid_configs_are_rejected_with_the_field_named(
            which in 0..MUTATIONS.len(),
            bad in prop_oneof![
                Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY),
                1.0e7f32..1.0e30, -1.0e30f32..-1.0e7,
            ],
        ) {
            let (field, set) = MUTATIONS[which];
            let mut c = Config::default();
            set(&mut c, bad);
            // Integer fields saturate: the cast of NaN is 0, which
            // `episode.max_steps` and `vehicle.altitude_levels` reject and
            // `world.obstacle_count` accepts.
            let expect_ok = field == "world.obstacle_count" && c.world.obstacle_count == 0;
            match c.validate() {
                Ok(_) => prop_assert!(expect_ok, "{} = {} accepted", field, bad),
                Err(e) => prop_assert_eq!(e.field, field),
            }
        }

        /// Any value inside every field's accepted range validates.
        #[test]
        fn in_range_configs_are_accepted(
            side in MIN_SIDE_M..MAX_SIDE_M,
            h_min in 0.1f32..100.0, span in 0.1f32..100.0, n_h in 2u8..=MAX_ALTITUDE_LEVELS,
            step in 0.01f32..MAX_STEP_M, angle in 0.1f32..MAX_FOV_HALF_ANGLE_DEG,
            p in 0.0f32..=1.0,
        ) {
            let mut c = Config::default();
            c.vehicle.drift_bound_m = p * (0.5 * step).min(MAX_DRIFT_BOUND_M);
            c.world.side_m = side;
            c.vehicle.h_min_m = h_min;
            c.vehicle.h_max_m = h_min + span;
            c.vehicle.altitude_levels = n_h;
            c.vehicle.step_m = step;
            c.vehicle.fov_half_angle_deg = angle;
            c.exploration.p_sat = p;
            prop_assert!(c.validate().is_ok());
            // A drift bound above half the step is refused.
            c.vehicle.drift_bound_m = 0.51 * step;
            prop_assert_eq!(c.validate().unwrap_err().field, "vehicle.drift_bound_m");
        }
    }
}
