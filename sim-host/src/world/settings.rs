//! The simulator's configuration file: the core's [`Config`] sections plus
//! what only the simulated world needs (roads, target, wind, evaluation).
//!
//! Read from TOML with every field optional (defaults are the paper's Table 1
//! and the values documented here); unknown keys are errors, and every value
//! is range-checked before anything runs, with an error naming the field and
//! its allowed range.

use crate::world::dynamics::VehicleModel;
use crate::world::randomize::Randomization;
use firmware_core::belief::{TargetAssumptions, TargetRoads, TargetRoadsError};
use firmware_core::config::{
    Config, ConfigError, EpisodeConfig, ExplorationConfig, RewardConfig, ValidConfig,
    VehicleConfig, WorldConfig,
};
use firmware_core::roads::RoadGrid;
use mavlink_bridge::protocol::setpoint::Shaping;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How the wind's direction varies (paper, "Urban Simulator": "the direction
/// of this drift is arbitrary and unknown").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WindMode {
    /// A new uniformly random direction every step (gusts).
    #[default]
    PerStep,
    /// One random direction per episode (a steady wind).
    PerEpisode,
}

/// Wind drift added to the UAV's horizontal motion each step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindSettings {
    /// Strength `w` in the paper's units (its experiments use 2).
    pub strength: f32,
    /// Drift per step per unit of strength, metres. With the default 0.5 a
    /// strength of 2 drifts the UAV 1 m per step, a fifth of a step.
    pub drift_m_per_unit: f32,
    /// How the direction varies.
    pub mode: WindMode,
}

impl Default for WindSettings {
    fn default() -> Self {
        Self {
            strength: 2.0,
            drift_m_per_unit: 0.5,
            mode: WindMode::PerStep,
        }
    }
}

impl WindSettings {
    /// Drift per step, metres.
    pub fn drift_m(&self) -> f32 {
        self.strength * self.drift_m_per_unit
    }
}

/// The road grid, the target on it, and what the int8 controller assumes
/// of the target when it looks for it (`roads.recovery`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoadSettings {
    /// Distance between parallel roads, metres; roads run along x and y at
    /// every multiple of it from 0 to the side (paper's simulator: 25 m).
    pub spacing_m: f32,
    /// Target speed along the road, metres per step. At most the UAV's step.
    pub target_speed_m: f32,
    /// How much the target's speed changes from one road to the next: each
    /// segment's speed is drawn uniformly within ± this fraction of
    /// `target_speed_m` (0: the paper's constant speed).
    pub target_speed_variation: f32,
    /// Least gap between an obstacle's wall and a road's centre line, metres.
    pub obstacle_clearance_m: f32,
    /// Whether the int8 controller knows these roads and flies
    /// firmware-core's recovery plan on a belief over them while the target
    /// is out of view (not in the paper; `false` is the paper's agent, the
    /// network every step). The belief measures the target's speed from
    /// its reports; the fields below are what it assumes.
    pub recovery: bool,
    /// The most metres a step the controller assumes the target drives (a
    /// bound, like a speed limit; at most `spacing_m`).
    pub max_target_speed_m: f32,
    /// How far the controller assumes the speed may be off its estimate in
    /// a step, as a fraction of it.
    pub speed_spread: f32,
    /// The weight the controller gives each turn at a junction against 1
    /// for driving on (1: every exit alike).
    pub turn_weight: f32,
    /// σ of a report's position error the controller assumes, metres
    /// (below a twelfth of `spacing_m`).
    #[serde(alias = "sighting_tolerance_m")]
    pub report_sigma_m: f32,
    /// The probability the controller assumes that a target in view is
    /// reported: below 1, a step without a report only weighs down the
    /// places the camera covers, so a report lost on the link does not rule
    /// out where the target is.
    pub detection_probability: f32,
    /// The probability the controller assumes that a report is false.
    pub false_report_probability: f32,
}

impl Default for RoadSettings {
    fn default() -> Self {
        let assumed = TargetAssumptions::DEFAULT;
        Self {
            spacing_m: 25.0,
            target_speed_m: 4.0,
            target_speed_variation: 0.0,
            obstacle_clearance_m: 1.0,
            recovery: true,
            max_target_speed_m: assumed.max_speed_m,
            speed_spread: assumed.speed_spread,
            turn_weight: assumed.turn_weight,
            report_sigma_m: assumed.report_sigma_m,
            detection_probability: assumed.detection,
            false_report_probability: assumed.false_reports,
        }
    }
}

impl RoadSettings {
    /// What the controller assumes of the target (none of it the
    /// simulator's target speed).
    pub fn assumed(&self) -> TargetAssumptions {
        TargetAssumptions {
            max_speed_m: self.max_target_speed_m,
            speed_spread: self.speed_spread,
            turn_weight: self.turn_weight,
            report_sigma_m: self.report_sigma_m,
            detection: self.detection_probability,
            false_reports: self.false_report_probability,
        }
    }
}

/// The camera's target detector: how its reports differ from the truth
/// (not in the paper, whose reports are exact). The device does not know
/// these; it assumes its own values (`roads`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorSettings {
    /// σ of a report's position error on each axis, metres.
    pub noise_m: f32,
    /// The probability that a target in view is not reported.
    pub miss_probability: f32,
    /// The probability that a step's report is false: a point drawn
    /// uniformly in the camera's footprint, whether the target is in view
    /// or not.
    pub false_report_probability: f32,
}

impl DetectorSettings {
    /// Whether reports are the truth (the paper's).
    pub fn is_exact(&self) -> bool {
        *self == Self::default()
    }
}

/// How the vehicle flies each decision (not in the paper, whose UAV moves
/// exactly one step per action). The device does not know these: they are
/// the world's, so they live beside `[vehicle]` (firmware-core's section),
/// not in it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsSettings {
    /// `ideal` (the paper's), `px4` or `ardupilot`: the autopilot's
    /// position controller (`world::dynamics`).
    pub model: VehicleModel,
    /// How the bridge streams each decision: `position_only` (the step's
    /// end) or `feed_forward` (a reference moving along the step, with its
    /// velocity). The ideal vehicle flies both alike.
    pub shaping: Shaping,
}

/// Episode options the core does not need.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeSettings {
    /// Altitude level the UAV starts at, above the target's start.
    pub start_level: u8,
    /// End the episode at the first collision (the paper continues, with the
    /// penalty).
    pub end_on_collision: bool,
    /// Draw a new obstacle map every episode (otherwise one map per seed).
    pub new_obstacles_each_episode: bool,
}

impl Default for EpisodeSettings {
    fn default() -> Self {
        Self {
            start_level: 1,
            end_on_collision: false,
            new_obstacles_each_episode: true,
        }
    }
}

/// Checkpoints of the evaluation scheme.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluationSettings {
    /// Radius within which the UAV is at a checkpoint, metres (horizontal).
    pub checkpoint_radius_m: f32,
    /// Dense checkpoints per episode, evenly spaced in time (paper: 15).
    pub dense_checkpoints: u32,
    /// Sparse checkpoints per episode at corners, junctions and extremities
    /// of the target's path (paper: 10).
    pub sparse_checkpoints: u32,
}

impl Default for EvaluationSettings {
    fn default() -> Self {
        Self {
            checkpoint_radius_m: 10.0,
            dense_checkpoints: 15,
            sparse_checkpoints: 10,
        }
    }
}

/// A fixed obstacle from the configuration file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Centre, east, metres.
    pub x: f32,
    /// Centre, north, metres.
    pub y: f32,
    /// Radius, metres.
    pub radius: f32,
    /// Height, metres.
    pub height: f32,
}

/// The whole simulator configuration, as in a TOML file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The square and the obstacle distribution.
    pub world: WorldConfig,
    /// The UAV.
    pub vehicle: VehicleConfig,
    /// Algorithm 1's constants.
    pub reward: RewardConfig,
    /// Exploration constants.
    pub exploration: ExplorationConfig,
    /// Episode length.
    pub episode: EpisodeConfig,
    /// Roads and target.
    pub roads: RoadSettings,
    /// Wind.
    pub wind: WindSettings,
    /// The camera's target detector.
    pub detector: DetectorSettings,
    /// How the vehicle flies a decision.
    pub dynamics: DynamicsSettings,
    /// Episode options.
    pub run: EpisodeSettings,
    /// Evaluation checkpoints.
    pub evaluation: EvaluationSettings,
    /// Ranges drawn per episode (training over randomized worlds); absent
    /// in a one-world file.
    #[serde(skip_serializing_if = "Randomization::is_none")]
    pub randomize: Randomization,
    /// Fixed obstacles; when given they replace the generated ones and
    /// `world.obstacle_count` is ignored.
    pub obstacles: Vec<ObstacleSpec>,
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid TOML, a wrong type, or an unknown key.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message, with line and key.
        message: String,
    },
    /// A core field out of its range.
    #[error("{0}")]
    Core(ConfigError),
    /// `roads.recovery` asks for a belief the core cannot keep.
    #[error(
        "roads.recovery = true, but the controller's belief cannot hold these roads ({0:?}): \
         at most 80 directed road segments (4 × 4 blocks), roads.max_target_speed_m above 0 \
         and at most roads.spacing_m, roads.speed_spread in [0, 1], roads.turn_weight above \
         0, roads.report_sigma_m above 0 and below a twelfth of roads.spacing_m, \
         roads.detection_probability in (0, 1], roads.false_report_probability in [0, 1); \
         or set roads.recovery = false (the network decides every step)"
    )]
    NoRecovery(TargetRoadsError),
    /// The wind drifts the UAV more per step than the safety filter can
    /// out-fly.
    #[error(
        "wind.strength × wind.drift_m_per_unit = {drift_m} m of drift per step exceeds half \
         of vehicle.step_m = {step_m} m: the safety filter could not guarantee an escape; \
         lower wind.strength or raise vehicle.step_m"
    )]
    WindTooStrong {
        /// Drift per step, metres.
        drift_m: f32,
        /// The step, metres.
        step_m: f32,
    },
    /// The world at one end of the `[randomize]` ranges does not validate.
    #[error("[randomize]: the world with every range at its {end} end is invalid: {source}")]
    RangeEnd {
        /// "least" or "most".
        end: &'static str,
        /// Why that world is invalid.
        source: Box<SettingsError>,
    },
    /// A simulator field out of its range.
    #[error("{field} = {value} is out of range: allowed {allowed}")]
    Range {
        /// TOML path of the field.
        field: String,
        /// The rejected value.
        value: f64,
        /// The accepted values.
        allowed: String,
    },
}

fn check(field: &str, value: f64, min: f64, max: f64) -> Result<(), SettingsError> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(SettingsError::Range {
            field: field.to_string(),
            value,
            allowed: format!("[{min}, {max}]"),
        })
    }
}

/// Longest parser message passed on, characters.
pub const MAX_ERROR_CHARS: usize = 600;

/// `message` on one line (the parser's caret lines dropped, its source
/// excerpt kept: it names the key), cut to [`MAX_ERROR_CHARS`] characters, marked where cut.
fn shortened(message: &str) -> String {
    let message = message
        .lines()
        .map(str::trim)
        .filter(|l| !l.chars().all(|c| matches!(c, '|' | '^' | ' ')))
        .collect::<Vec<_>>()
        .join(": ");
    let message = message.as_str();
    match message.char_indices().nth(MAX_ERROR_CHARS) {
        Some((at, _)) => format!(
            "{}… ({} more characters)",
            &message[..at],
            message[at..].chars().count()
        ),
        None => message.to_string(),
    }
}

/// A checked configuration, ready to run.
#[derive(Clone, Debug)]
pub struct ValidSettings {
    raw: SimConfig,
    core: ValidConfig,
    grid: RoadGrid,
    target_roads: Option<TargetRoads>,
}

impl SimConfig {
    /// Reads and checks a TOML file.
    pub fn load(path: &Path) -> Result<ValidSettings, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())?.validate()
    }

    /// Parses TOML text (`origin` names it in errors, which are cut to
    /// [`MAX_ERROR_CHARS`]: a 10 MiB key must not make a 31 MB message).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, SettingsError> {
        toml::from_str(text).map_err(|e| SettingsError::Parse {
            path: origin.to_string(),
            message: shortened(&e.to_string()),
        })
    }

    /// The core's part. The safety filter's drift bound covers this
    /// world's wind: `vehicle.drift_bound_m` is raised to the wind's drift
    /// per step when that is larger (the configured value is a floor, for
    /// position error on top of the wind).
    pub fn core(&self) -> Config {
        let mut vehicle = self.vehicle;
        vehicle.drift_bound_m = vehicle.drift_bound_m.max(self.wind.drift_m());
        Config {
            world: self.world,
            vehicle,
            reward: self.reward,
            exploration: self.exploration,
            episode: self.episode,
        }
    }

    /// Checks every field.
    pub fn validate(self) -> Result<ValidSettings, SettingsError> {
        check("wind.strength", self.wind.strength.into(), 0.0, 100.0)?;
        check(
            "wind.drift_m_per_unit",
            self.wind.drift_m_per_unit.into(),
            0.0,
            10.0,
        )?;
        // The core's own fields first (with the configured drift bound), so
        // a bad step is named as such before it is compared with the wind.
        let mut configured = self.core();
        configured.vehicle.drift_bound_m = self.vehicle.drift_bound_m;
        configured.validate().map_err(SettingsError::Core)?;
        let step = self.vehicle.step_m;
        if self.wind.drift_m() > step / 2.0 {
            return Err(SettingsError::WindTooStrong {
                drift_m: self.wind.drift_m(),
                step_m: step,
            });
        }
        let core = self.core().validate().map_err(SettingsError::Core)?;
        let side = f64::from(self.world.side_m);
        let r = &self.roads;
        check("roads.spacing_m", r.spacing_m.into(), 1.0, side)?;
        check(
            "roads.target_speed_m",
            r.target_speed_m.into(),
            0.0,
            self.vehicle.step_m.into(),
        )?;
        check(
            "roads.target_speed_variation",
            r.target_speed_variation.into(),
            0.0,
            0.9,
        )?;
        let d = &self.detector;
        check("detector.noise_m", d.noise_m.into(), 0.0, 5.0)?;
        check(
            "detector.miss_probability",
            d.miss_probability.into(),
            0.0,
            0.99,
        )?;
        check(
            "detector.false_report_probability",
            d.false_report_probability.into(),
            0.0,
            0.99,
        )?;
        check(
            "roads.obstacle_clearance_m",
            r.obstacle_clearance_m.into(),
            0.0,
            f64::from(r.spacing_m) / 2.0,
        )?;
        check(
            "run.start_level",
            self.run.start_level.into(),
            0.0,
            f64::from(core.levels().top()),
        )?;
        let e = &self.evaluation;
        check(
            "evaluation.checkpoint_radius_m",
            e.checkpoint_radius_m.into(),
            0.0,
            side,
        )?;
        let steps = f64::from(self.episode.max_steps);
        check(
            "evaluation.dense_checkpoints",
            e.dense_checkpoints.into(),
            1.0,
            steps,
        )?;
        check(
            "evaluation.sparse_checkpoints",
            e.sparse_checkpoints.into(),
            1.0,
            steps,
        )?;
        check(
            "obstacles",
            self.obstacles.len() as f64,
            0.0,
            firmware_core::geometry::MAX_OBSTACLES as f64,
        )?;
        // Each field by name, with its own range (firmware-core's bounds).
        use firmware_core::geometry::world::{MAX_ABS_COORDINATE_M, MAX_OBSTACLE_SIZE_M};
        let (reach, size) = (
            f64::from(MAX_ABS_COORDINATE_M),
            f64::from(MAX_OBSTACLE_SIZE_M),
        );
        for (i, o) in self.obstacles.iter().enumerate() {
            check(&format!("obstacles[{i}].x"), o.x.into(), -reach, reach)?;
            check(&format!("obstacles[{i}].y"), o.y.into(), -reach, reach)?;
            for (name, value) in [("radius", o.radius), ("height", o.height)] {
                let v = f64::from(value);
                if !(v > 0.0 && v <= size) {
                    return Err(SettingsError::Range {
                        field: format!("obstacles[{i}].{name}"),
                        value: v,
                        allowed: format!("(0, {size}]"),
                    });
                }
            }
        }
        self.randomize.check(&self)?;
        // The spacing was checked to lie in [1, side] above.
        let grid = RoadGrid::new(self.world.side_m, self.roads.spacing_m).map_err(|_| {
            SettingsError::Range {
                field: "roads.spacing_m".into(),
                value: self.roads.spacing_m.into(),
                allowed: format!("[1, {}]", self.world.side_m),
            }
        })?;
        let target_roads = TargetRoads::new(grid, r.assumed());
        if let (true, Err(e)) = (r.recovery, target_roads) {
            return Err(SettingsError::NoRecovery(e));
        }
        Ok(ValidSettings {
            target_roads: target_roads.ok(),
            raw: self,
            core,
            grid,
        })
    }
}

impl ValidSettings {
    /// The checked values.
    pub fn raw(&self) -> &SimConfig {
        &self.raw
    }

    /// The road grid the target drives on.
    pub fn road_grid(&self) -> &RoadGrid {
        &self.grid
    }

    /// The roads and what a belief over the target's state assumes;
    /// `None` where the grid is too large for the core's belief or an
    /// assumption is out of its range.
    pub fn target_roads(&self) -> Option<&TargetRoads> {
        self.target_roads.as_ref()
    }

    /// The roads the int8 controller looks for a lost target on: the
    /// target's, with `roads.recovery`; else `None`.
    pub fn recovery_roads(&self) -> Option<TargetRoads> {
        self.target_roads.filter(|_| self.raw.roads.recovery)
    }

    /// The core's validated configuration and geometry.
    pub fn core(&self) -> &ValidConfig {
        &self.core
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_huge_key_gives_a_short_error() {
        let key = "k".repeat(10 << 20);
        let e = SimConfig::from_toml(&format!("[world]\n{key} = 1\n"), "big.toml").unwrap_err();
        let text = e.to_string();
        assert!(text.len() < 2 * MAX_ERROR_CHARS, "{} bytes", text.len());
        assert!(text.contains("more characters"), "{text}");
    }

    #[test]
    fn empty_file_gives_the_defaults() {
        let c = SimConfig::from_toml("", "test").unwrap();
        assert_eq!(c, SimConfig::default());
        assert!(c.validate().is_ok());
    }

    #[test]
    fn a_partial_file_overrides_only_its_fields() {
        let c = SimConfig::from_toml(
            "[vehicle]\nh_max_m = 40.0\n[wind]\nmode = \"per_episode\"",
            "t",
        )
        .unwrap();
        assert_eq!(c.vehicle.h_max_m, 40.0);
        assert_eq!(c.vehicle.h_min_m, VehicleConfig::default().h_min_m);
        assert_eq!(c.wind.mode, WindMode::PerEpisode);
    }

    #[test]
    fn unknown_keys_and_wrong_types_are_errors_naming_the_key() {
        let e = SimConfig::from_toml("[vehicle]\nh_maxx = 4.0", "cfg.toml").unwrap_err();
        assert!(e.to_string().contains("h_maxx"), "{e}");
        let e = SimConfig::from_toml("[wind]\nstrength = \"strong\"", "cfg.toml").unwrap_err();
        assert!(e.to_string().contains("strength"), "{e}");
    }

    #[test]
    fn recovery_is_on_by_default_and_refused_where_the_belief_cannot_hold_the_roads() {
        let settings = SimConfig::default().validate().unwrap();
        assert!(settings.recovery_roads().is_some());
        // A 200 m square with roads every 25 m has 288 directed segments.
        let mut c = SimConfig::default();
        c.world.side_m = 200.0;
        let e = c.clone().validate().unwrap_err().to_string();
        assert!(e.contains("roads.recovery") && e.contains("80"), "{e}");
        c.roads.recovery = false;
        let settings = c.validate().unwrap();
        assert!(settings.recovery_roads().is_none());
        assert!(settings.target_roads().is_none());
    }

    #[test]
    fn the_controller_is_not_told_the_simulators_target_speed() {
        // Whatever the target's speed or how it varies, the controller is
        // handed the same roads and assumptions: it measures the speed.
        let base = SimConfig::default().validate().unwrap().recovery_roads();
        for (speed, variation) in [(1.0, 0.0), (2.5, 0.3), (5.0, 0.9)] {
            let mut c = SimConfig::default();
            c.roads.target_speed_m = speed;
            c.roads.target_speed_variation = variation;
            assert_eq!(c.validate().unwrap().recovery_roads(), base);
        }
        // An old file's sighting tolerance reads as the report noise.
        let old = SimConfig::from_toml("[roads]\nsighting_tolerance_m = 0.01", "t").unwrap();
        assert_eq!(old.roads.report_sigma_m, 0.01);
    }

    #[test]
    fn range_errors_name_the_field_and_range() {
        let mut c = SimConfig::default();
        c.roads.target_speed_m = 6.0;
        let e = c.validate().unwrap_err().to_string();
        assert_eq!(
            e,
            "roads.target_speed_m = 6 is out of range: allowed [0, 5]"
        );
        let mut c = SimConfig::default();
        c.vehicle.fov_half_angle_deg = 95.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.starts_with("vehicle.fov_half_angle_deg = 95"), "{e}");
        let mut c = SimConfig::default();
        c.run.start_level = 9;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .starts_with("run.start_level"));
        let mut c = SimConfig::default();
        c.obstacles.push(ObstacleSpec {
            x: 1.0,
            y: 1.0,
            radius: -1.0,
            height: 3.0,
        });
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "obstacles[0].radius = -1 is out of range: allowed (0, 1000]"
        );
        let mut c = SimConfig::default();
        c.obstacles.push(ObstacleSpec {
            x: 1.0e6,
            y: 1.0,
            radius: 1.0,
            height: 3.0,
        });
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "obstacles[0].x = 1000000 is out of range: allowed [-100000, 100000]"
        );
    }
}
