//! Obstacle maps: from the configuration file or drawn from a seed.
//!
//! Drawn obstacles stand inside city blocks, clear of every road by the
//! configured clearance (buildings do not stand on roads, and so never on the
//! target's start or path), and do not overlap each other. Radius and height
//! are uniform in the configured ranges (paper, Table 1: 2.5–10 m, 1–50 m).

use crate::world::roads::RoadGrid;
use crate::world::settings::ValidSettings;
use firmware_core::geometry::{MapFull, Obstacle, ObstacleMap, WorldError};
use rand::Rng;

/// Attempts to place one obstacle before giving up on the map.
pub const MAX_PLACEMENT_TRIES: u32 = 10_000;

/// Why no obstacle map could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObstacleError {
    /// The configured obstacle is not valid.
    #[error("invalid obstacle: {0}")]
    Invalid(WorldError),
    /// More obstacles than the map holds.
    #[error(
        "too many obstacles: the map holds {}",
        firmware_core::geometry::MAX_OBSTACLES
    )]
    Full,
    /// The blocks are too small or too crowded for the requested obstacles.
    #[error(
        "cannot place obstacle {index} of radius {radius:.1} m clear of the roads and the \
         other obstacles after {MAX_PLACEMENT_TRIES} tries; lower world.obstacle_count or \
         world.obstacle_radius_max_m, or roads.obstacle_clearance_m"
    )]
    NoRoom {
        /// Which obstacle.
        index: u8,
        /// Its drawn radius.
        radius: f32,
    },
}

impl From<MapFull> for ObstacleError {
    fn from(_: MapFull) -> Self {
        Self::Full
    }
}

/// The fixed obstacles of the settings, or a map drawn with `rng`.
pub fn obstacle_map(
    settings: &ValidSettings,
    grid: &RoadGrid,
    rng: &mut impl Rng,
) -> Result<ObstacleMap, ObstacleError> {
    let raw = settings.raw();
    if !raw.obstacles.is_empty() {
        let mut map = ObstacleMap::new();
        for o in &raw.obstacles {
            map.push(Obstacle::new(o.x, o.y, o.radius, o.height).map_err(ObstacleError::Invalid)?)?;
        }
        return Ok(map);
    }
    let w = &raw.world;
    let clearance = raw.roads.obstacle_clearance_m;
    let mut map = ObstacleMap::new();
    for index in 0..w.obstacle_count {
        let radius = rng.random_range(w.obstacle_radius_min_m..=w.obstacle_radius_max_m);
        let height = rng.random_range(w.obstacle_height_min_m..=w.obstacle_height_max_m);
        let inset = radius + clearance;
        let free = grid.spacing() - 2.0 * inset;
        if free < 0.0 {
            return Err(ObstacleError::NoRoom { index, radius });
        }
        let placed = (0..MAX_PLACEMENT_TRIES).find_map(|_| {
            let bi = rng.random_range(0..grid.blocks());
            let bj = rng.random_range(0..grid.blocks());
            let x = grid.road(bi) + inset + rng.random_range(0.0..=free);
            let y = grid.road(bj) + inset + rng.random_range(0.0..=free);
            let candidate = Obstacle::new(x, y, radius, height).ok()?;
            let overlaps = map.as_slice().iter().any(|o| {
                (o.centre() - candidate.centre()).norm() < o.radius() + radius + clearance
            });
            (!overlaps).then_some(candidate)
        });
        map.push(placed.ok_or(ObstacleError::NoRoom { index, radius })?)?;
    }
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::settings::SimConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn drawn_obstacles_are_off_road_apart_and_in_range() {
        let mut c = SimConfig::default();
        c.world.obstacle_count = 7;
        let settings = c.validate().unwrap();
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        for seed in 0..200 {
            let map = obstacle_map(&settings, &grid, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            assert_eq!(map.len(), 7);
            for (k, o) in map.as_slice().iter().enumerate() {
                assert!(grid.distance_to_road(o.centre()) >= o.radius() + 1.0 - 1e-4);
                assert!((2.5..=10.0).contains(&o.radius()));
                assert!((1.0..=50.0).contains(&o.height()));
                for p in &map.as_slice()[k + 1..] {
                    assert!((p.centre() - o.centre()).norm() >= p.radius() + o.radius());
                }
            }
        }
    }

    #[test]
    fn crowded_maps_fail_with_advice() {
        let mut c = SimConfig::default();
        // Four blocks, room for one 10 m obstacle each.
        c.world.side_m = 50.0;
        c.world.obstacle_count = 5;
        c.world.obstacle_radius_min_m = 10.0;
        let settings = c.validate().unwrap();
        let grid = RoadGrid::new(50.0, 25.0).expect("valid grid");
        let e = obstacle_map(&settings, &grid, &mut ChaCha8Rng::seed_from_u64(0)).unwrap_err();
        assert!(matches!(e, ObstacleError::NoRoom { .. }), "{e}");
    }

    #[test]
    fn fixed_obstacles_come_from_the_file() {
        let c = SimConfig::from_toml(
            "[[obstacles]]\nx = 10.0\ny = 12.0\nradius = 3.0\nheight = 20.0\n",
            "t",
        )
        .unwrap();
        let settings = c.validate().unwrap();
        let grid = RoadGrid::new(100.0, 25.0).expect("valid grid");
        let map = obstacle_map(&settings, &grid, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert_eq!(map.len(), 1);
        assert_eq!(map.as_slice()[0].height(), 20.0);
    }
}
