//! A mission: everything a companion needs besides the model to fly one
//! episode — the configuration, the obstacle map it plans against, the
//! exploration seed, the number of steps and the start altitude — as a few
//! hundred bytes of [postcard](https://docs.rs/postcard) (serde's compact
//! binary format, no allocation).
//!
//! The simulator writes it for the episode it generates; the companion
//! image links it in as it links the model (a real companion would receive
//! the map from its ground station; the paper's map is known in advance).
//!
//! ## Guarantees
//!
//! - Decoding never panics; every failure is a [`MissionError`].
//! - A decoded mission is checked as the controller would check it: the
//!   configuration validates and every obstacle is a valid [`Obstacle`].

use crate::belief::{TargetAssumptions, TargetRoads};
use crate::config::{Config, ValidConfig};
use crate::geometry::{Obstacle, ObstacleMap, MAX_OBSTACLES};
use crate::roads::RoadGrid;
use heapless::Vec;

/// Bytes a mission takes at most (the configuration is ~150 bytes, each
/// obstacle 16).
pub const MAX_MISSION_BYTES: usize = 512;

/// One obstacle as it travels: east, north, radius, height (m).
pub type ObstacleRecord = [f32; 4];

/// The target's roads as they travel: road spacing (m), then the
/// tracker's [`TargetAssumptions`] in their order (largest speed, speed
/// spread, turn weight, report noise, detection, false reports); the
/// square is the configuration's.
pub type RoadsRecord = [f32; 7];

/// One episode for a companion to fly.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mission {
    /// The controller's configuration.
    pub config: Config,
    /// The obstacles, as records.
    pub obstacles: Vec<ObstacleRecord, MAX_OBSTACLES>,
    /// The seed of the episode's exploration (`Controller::reset`).
    pub exploration_seed: u64,
    /// Decisions to take.
    pub steps: u32,
    /// Take-off altitude above the start, m.
    pub start_altitude_m: f32,
    /// The target's roads, when the controller is to look for a lost
    /// target on them ([`crate::controller::Controller::set_roads`]).
    pub roads: Option<RoadsRecord>,
}

/// Why a mission was refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MissionError {
    /// The bytes are not a mission (truncated, corrupt, another format).
    Malformed,
    /// The buffer is too small for the encoding.
    TooLarge,
    /// The configuration does not validate (the field named).
    InvalidConfig(&'static str),
    /// Obstacle `n` is not a valid obstacle.
    InvalidObstacle(u8),
    /// The start altitude is not a finite positive height.
    InvalidAltitude,
    /// The roads make no grid in the square, or one the controller's
    /// belief cannot hold.
    InvalidRoads,
}

/// A mission that passed [`Mission::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct CheckedMission {
    /// The validated configuration.
    pub config: ValidConfig,
    /// The obstacle map.
    pub obstacles: ObstacleMap,
    /// As [`Mission::exploration_seed`].
    pub exploration_seed: u64,
    /// As [`Mission::steps`].
    pub steps: u32,
    /// As [`Mission::start_altitude_m`].
    pub start_altitude_m: f32,
    /// As [`Mission::roads`], checked.
    pub roads: Option<TargetRoads>,
}

impl Mission {
    /// The mission of an episode.
    pub fn new(
        config: Config,
        obstacles: &ObstacleMap,
        exploration_seed: u64,
        steps: u32,
        start_altitude_m: f32,
        roads: Option<&TargetRoads>,
    ) -> Self {
        let mut records = Vec::new();
        for o in obstacles.as_slice() {
            // A map holds at most MAX_OBSTACLES: every push fits.
            let _ = records.push([o.centre().x, o.centre().y, o.radius(), o.height()]);
        }
        Self {
            config,
            obstacles: records,
            exploration_seed,
            steps,
            start_altitude_m,
            roads: roads.map(|r| {
                let a = r.assumed();
                [
                    r.grid().spacing(),
                    a.max_speed_m,
                    a.speed_spread,
                    a.turn_weight,
                    a.report_sigma_m,
                    a.detection,
                    a.false_reports,
                ]
            }),
        }
    }

    /// The encoding, in `out`.
    pub fn encode<'b>(&self, out: &'b mut [u8]) -> Result<&'b mut [u8], MissionError> {
        postcard::to_slice(self, out).map_err(|_| MissionError::TooLarge)
    }

    /// Decodes and checks a mission.
    pub fn decode(bytes: &[u8]) -> Result<CheckedMission, MissionError> {
        let mission: Self = postcard::from_bytes(bytes).map_err(|_| MissionError::Malformed)?;
        mission.check()
    }

    /// Validates the configuration, the obstacles, the altitude and the
    /// roads.
    pub fn check(&self) -> Result<CheckedMission, MissionError> {
        let config = self
            .config
            .validate()
            .map_err(|e| MissionError::InvalidConfig(e.field))?;
        let mut obstacles = ObstacleMap::new();
        for (n, [x, y, r, h]) in self.obstacles.iter().copied().enumerate() {
            let bad = MissionError::InvalidObstacle(n as u8);
            let o = Obstacle::new(x, y, r, h).map_err(|_| bad)?;
            obstacles.push(o).map_err(|_| bad)?;
        }
        if !(self.start_altitude_m.is_finite() && self.start_altitude_m > 0.0) {
            return Err(MissionError::InvalidAltitude);
        }
        let roads = match self.roads {
            None => None,
            Some(
                [spacing, max_speed_m, speed_spread, turn_weight, report_sigma_m, detection, false_reports],
            ) => {
                let grid = RoadGrid::new(self.config.world.side_m, spacing)
                    .map_err(|_| MissionError::InvalidRoads)?;
                let assumed = TargetAssumptions {
                    max_speed_m,
                    speed_spread,
                    turn_weight,
                    report_sigma_m,
                    detection,
                    false_reports,
                };
                let roads =
                    TargetRoads::new(grid, assumed).map_err(|_| MissionError::InvalidRoads)?;
                Some(roads)
            }
        };
        Ok(CheckedMission {
            config,
            obstacles,
            exploration_seed: self.exploration_seed,
            steps: self.steps,
            start_altitude_m: self.start_altitude_m,
            roads,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> Mission {
        let mut map = ObstacleMap::new();
        map.push(Obstacle::new(37.5, 62.5, 6.0, 40.0).unwrap())
            .unwrap();
        map.push(Obstacle::new(62.5, 37.5, 8.0, 12.0).unwrap())
            .unwrap();
        let grid = RoadGrid::new(100.0, 25.0).unwrap();
        let roads = TargetRoads::new(grid, TargetAssumptions::DEFAULT).unwrap();
        Mission::new(
            Config::default(),
            &map,
            0xDEAD_BEEF,
            500,
            20.0,
            Some(&roads),
        )
    }

    #[test]
    fn a_mission_survives_its_encoding() {
        let m = sample();
        let mut buf = [0u8; MAX_MISSION_BYTES];
        let bytes = m.encode(&mut buf).unwrap();
        let checked = Mission::decode(bytes).unwrap();
        assert_eq!(checked.obstacles.len(), 2);
        assert_eq!(checked.exploration_seed, 0xDEAD_BEEF);
        assert_eq!(*checked.config.config(), m.config);
        assert_eq!(checked.steps, 500);
        let roads = checked.roads.unwrap();
        assert_eq!(roads.grid().spacing(), 25.0);
        assert_eq!(roads.assumed(), &TargetAssumptions::DEFAULT);
    }

    #[test]
    fn bad_fields_are_named() {
        let mut m = sample();
        m.obstacles[1][2] = -1.0;
        assert_eq!(m.check(), Err(MissionError::InvalidObstacle(1)));
        let mut m = sample();
        m.config.vehicle.step_m = f32::NAN;
        assert!(matches!(m.check(), Err(MissionError::InvalidConfig(_))));
        let mut m = sample();
        m.start_altitude_m = 0.0;
        assert_eq!(m.check(), Err(MissionError::InvalidAltitude));
        // Roads wider than the square, a target faster than a block, each
        // assumption out of its range, a grid too large for the belief.
        let good = [25.0, 8.0, 0.2, 1.0, 1.0, 0.9, 0.05];
        for (field, bad) in [
            (0, 150.0),
            (1, 30.0),
            (2, -0.5),
            (3, 0.0),
            (4, 0.0),
            (5, 0.0),
            (6, 1.0),
        ] {
            let mut roads = good;
            roads[field] = bad;
            let mut m = sample();
            m.roads = Some(roads);
            assert_eq!(m.check(), Err(MissionError::InvalidRoads), "{roads:?}");
        }
        let mut m = sample();
        m.roads = Some(good);
        assert!(m.check().is_ok());
        m.config.world.side_m = 200.0;
        m.roads = Some([20.0, 8.0, 0.2, 1.0, 1.0, 0.9, 0.05]);
        assert_eq!(m.check(), Err(MissionError::InvalidRoads));
    }

    #[test]
    fn a_small_buffer_is_an_error() {
        let mut buf = [0u8; 16];
        assert_eq!(sample().encode(&mut buf), Err(MissionError::TooLarge));
    }

    proptest! {
        /// Any bytes — truncations and corruptions of a real mission
        /// included — decode to a checked mission or a typed error.
        #[test]
        fn any_bytes_decode_or_fail_cleanly(
            cut in 0usize..MAX_MISSION_BYTES,
            flips in proptest::collection::vec((0usize..MAX_MISSION_BYTES, any::<u8>()), 0..4),
        ) {
            let mut buf = [0u8; MAX_MISSION_BYTES];
            let len = sample().encode(&mut buf).unwrap().len();
            for (at, x) in flips {
                if let Some(b) = buf.get_mut(at % len) {
                    *b ^= x;
                }
            }
            let _ = Mission::decode(&buf[..cut.min(len)]);
        }
    }
}
