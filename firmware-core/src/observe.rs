//! The observation: the Q-network's input, computed from what the controller
//! knows (its state, the obstacle map, the target track), in fixed memory.
//! The simulator calls this same function to train, so the network sees on
//! the device exactly what it saw in training.
//!
//! An egocentric grid of [`GRID_SIZE`]² cells of [`CELL_M`] metres centred on
//! the UAV, north up (row 0 is the northern edge, column 0 the western), in
//! [`GRID_CHANNELS`] channels, followed by [`SCALARS`] scalars:
//!
//! | channel | value in a cell |
//! |---|---|
//! | 0 blocked | 1 where the UAV at its current altitude would collide (with the safety margin) or is outside the geofence |
//! | 1 obstacle height | 0 without obstacle, else `clamp(0.5 + (h − z)/(4·level spacing), 0.05, 1)`: above or below the UAV, in levels |
//! | 2 target | `e^{−age/TARGET_FADE_STEPS}` in the cell of the target estimate (clamped to the border when outside the grid) |
//! | 3 footprint | 1 inside the camera footprint at the current altitude |
//!
//! | scalar | value |
//! |---|---|
//! | 0 | altitude level / top level |
//! | 1 | 1 if the target was seen this step |
//! | 2, 3 | target estimate minus UAV, east and north, / `OFFSET_SCALE_M`, clamped to ±2 |
//! | 4, 5 | target velocity, east and north, / step length, clamped to ±2 |
//! | 6 | age of the sighting / `MAX_AGE_STEPS` (1 when never seen) |
//! | 7 | `t_nv` / `MAX_AGE_STEPS`, clamped to 1 |
//!
//! Layout in the flat array: channel-major grid `[c][row][col]`, then the
//! scalars.
//!
//! The target estimate is a [`TargetEstimate`], carried by the model file
//! (a network is trained for one): the last sighting itself, or the last
//! sighting dead-reckoned at the track's velocity for the sighting's age.
//! Dead reckoning is what lets a policy follow a target it has lost: with a
//! narrow camera the target leaves the footprint often, and a network does
//! not learn to multiply the velocity by the age itself.

use crate::action::UavState;
use crate::config::ValidConfig;
use crate::geometry::{ObstacleMap, UavPosition, Vec2};
use crate::track::TargetTrack;

/// Cells per side of the egocentric grid.
pub const GRID_SIZE: usize = 12;
/// Grid channels.
pub const GRID_CHANNELS: usize = 4;
/// Scalars after the grid.
pub const SCALARS: usize = 8;
/// Cell side, metres: the grid spans `GRID_SIZE·CELL_M` = 36 m, twice the
/// footprint radius at the 30 m ceiling with the default 30° camera.
pub const CELL_M: f32 = 3.0;
/// Values in the grid part.
pub const GRID_LEN: usize = GRID_CHANNELS * GRID_SIZE * GRID_SIZE;
/// Values in the whole observation.
pub const OBSERVATION_LEN: usize = GRID_LEN + SCALARS;
/// Steps over which the target mark fades by `e`.
pub const TARGET_FADE_STEPS: f32 = 10.0;
/// Scale of the target offset scalars, metres.
pub const OFFSET_SCALE_M: f32 = 50.0;
/// Ages and `t_nv` saturate at this many steps.
pub const MAX_AGE_STEPS: f32 = 50.0;

/// Channel indices.
const BLOCKED: usize = 0;
const HEIGHT: usize = 1;
const TARGET: usize = 2;
const FOOTPRINT: usize = 3;

/// The network input.
pub type NetworkInput = [f32; OBSERVATION_LEN];

/// Where the observation places the target (grid channel 2, scalars 2 and 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TargetEstimate {
    /// The last sighting (every model before format 4).
    LastSighting,
    /// The last sighting plus the track's velocity times the sighting's age.
    DeadReckoned,
}

impl TargetEstimate {
    /// Code in the model file.
    pub const fn code(self) -> u32 {
        match self {
            Self::LastSighting => 1,
            Self::DeadReckoned => 2,
        }
    }

    /// The estimate of a file's code.
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::LastSighting),
            2 => Some(Self::DeadReckoned),
            _ => None,
        }
    }

    /// The target's estimated horizontal position from `report`, `age`
    /// steps old, on `track`.
    fn position(self, report: Vec2, track: &TargetTrack, age: u32) -> Vec2 {
        match self {
            Self::LastSighting => report,
            Self::DeadReckoned => report + track.velocity() * (age as f32),
        }
    }
}

fn set(obs: &mut [f32], channel: usize, row: usize, col: usize, value: f32) {
    if let Some(v) = obs.get_mut((channel * GRID_SIZE + row) * GRID_SIZE + col) {
        *v = value;
    }
}

/// Horizontal offset of the centre of cell `(row, col)` from the UAV.
fn cell_offset(row: usize, col: usize) -> Vec2 {
    let half = (GRID_SIZE as f32 - 1.0) / 2.0;
    Vec2::new((col as f32 - half) * CELL_M, (half - row as f32) * CELL_M)
}

/// Index of the grid's last row and column.
const LAST_CELL: f32 = (GRID_SIZE - 1) as f32;

/// The cell holding horizontal offset `offset`, clamped to the border
/// (constant bounds: `clamp` cannot panic).
fn cell_of(offset: Vec2) -> (usize, usize) {
    let half = (GRID_SIZE as f32 - 1.0) / 2.0;
    let col = libm::roundf(offset.x / CELL_M + half).clamp(0.0, LAST_CELL);
    let row = libm::roundf(half - offset.y / CELL_M).clamp(0.0, LAST_CELL);
    // Both are integers in [0, GRID_SIZE − 1]; NaN clamps to NaN and casts to 0.
    (row as usize, col as usize)
}

/// Largest magnitude of an offset or velocity scalar (in its own units).
const SCALAR_BOUND: f32 = 2.0;

/// `v` within ±[`SCALAR_BOUND`] (constant bounds: `clamp` cannot panic);
/// NaN is 0.
fn clamp_unit(v: f32) -> f32 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(-SCALAR_BOUND, SCALAR_BOUND)
    }
}

/// Encodes the observation at decision step `step`, the target placed by
/// `estimate`.
pub fn encode(
    config: &ValidConfig,
    state: &UavState,
    obstacles: &ObstacleMap,
    track: &TargetTrack,
    step: u32,
    estimate: TargetEstimate,
) -> NetworkInput {
    let mut obs = [0.0f32; OBSERVATION_LEN];
    encode_into(&mut obs, config, state, obstacles, track, step, estimate);
    obs
}

/// [`encode`] into `obs` (its first [`OBSERVATION_LEN`] values; the
/// controller writes the network's arena, see
/// [`crate::qnet::Arena::input_mut`]).
pub fn encode_into(
    obs: &mut [f32],
    config: &ValidConfig,
    state: &UavState,
    obstacles: &ObstacleMap,
    track: &TargetTrack,
    step: u32,
    estimate: TargetEstimate,
) {
    obs.fill(0.0);
    let uav = state.position();
    let z = uav.z();
    let margin = config.safety().margin_m();
    let spacing = config.levels().spacing();
    let footprint = config.fov().footprint_radius(z);
    for row in 0..GRID_SIZE {
        for col in 0..GRID_SIZE {
            let centre = uav.horizontal() + cell_offset(row, col);
            let cell = UavPosition::saturating(centre, z);
            let outside = !config.geofence().contains(centre);
            let collides = crate::geometry::collides_with_any(&cell, obstacles, margin);
            if outside || collides {
                set(obs, BLOCKED, row, col, 1.0);
            }
            let tallest = obstacles
                .as_slice()
                .iter()
                .filter(|o| (centre - o.centre()).norm_squared() <= o.radius() * o.radius())
                .map(|o| o.height())
                .fold(None, |m: Option<f32>, h| Some(m.map_or(h, |m| m.max(h))));
            if let Some(h) = tallest {
                let value = (0.5 + (h - z) / (4.0 * spacing)).clamp(0.05, 1.0);
                set(obs, HEIGHT, row, col, value);
            }
            if (centre - uav.horizontal()).norm_squared() <= footprint * footprint {
                set(obs, FOOTPRINT, row, col, 1.0);
            }
        }
    }

    let levels = config.levels();
    let step_m = config.motion().step_m();
    let mut scalars = [0.0f32; SCALARS];
    scalars[0] = f32::from(state.level()) / f32::from(levels.top());
    scalars[6] = 1.0;
    scalars[7] = (track.steps_not_visible() as f32 / MAX_AGE_STEPS).min(1.0);
    if let (Some(report), Some(age)) = (track.last(), track.age(step)) {
        let offset = estimate.position(report.position.horizontal(), track, age) - uav.horizontal();
        let (row, col) = cell_of(offset);
        set(
            obs,
            TARGET,
            row,
            col,
            libm::expf(-(age as f32) / TARGET_FADE_STEPS),
        );
        scalars[1] = if age == 0 { 1.0 } else { 0.0 };
        scalars[2] = clamp_unit(offset.x / OFFSET_SCALE_M);
        scalars[3] = clamp_unit(offset.y / OFFSET_SCALE_M);
        scalars[4] = clamp_unit(track.velocity().x / step_m);
        scalars[5] = clamp_unit(track.velocity().y / step_m);
        scalars[6] = (age as f32 / MAX_AGE_STEPS).min(1.0);
    }
    for (slot, value) in obs.iter_mut().skip(GRID_LEN).zip(scalars) {
        *slot = value;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::geometry::{Obstacle, TargetPosition};

    fn grid(obs: &NetworkInput, channel: usize, row: usize, col: usize) -> f32 {
        obs[(channel * GRID_SIZE + row) * GRID_SIZE + col]
    }

    #[test]
    fn obstacles_target_and_footprint_land_in_their_cells() {
        let config = Config::default().validate().unwrap();
        let state = UavState::new(50.0, 50.0, 1, config.levels()).unwrap();
        // A tall tower 9 m east: column 5.5 + 3 = 8.5 → cells 8 and 9.
        let map =
            ObstacleMap::from_slice(&[Obstacle::new(59.0, 50.0, 3.0, 40.0).unwrap()]).unwrap();
        let mut track = TargetTrack::new();
        track.update(0, TargetPosition::new(50.0, 56.0).ok());
        track.update(1, TargetPosition::new(50.0, 60.0).ok());
        let obs = encode(
            &config,
            &state,
            &map,
            &track,
            1,
            TargetEstimate::LastSighting,
        );
        // Row 5 and 6 straddle the UAV's latitude (cell centres at ±1.5 m).
        assert_eq!(grid(&obs, BLOCKED, 5, 8), 1.0);
        assert_eq!(grid(&obs, BLOCKED, 5, 2), 0.0);
        assert_eq!(grid(&obs, HEIGHT, 5, 8), 1.0, "far above the UAV at 10 m");
        assert_eq!(grid(&obs, HEIGHT, 5, 2), 0.0);
        // Target 10 m north: row 5.5 − 3.33 → row 2, column 5 or 6.
        assert_eq!(grid(&obs, TARGET, 2, 6), 1.0);
        // The 10 m footprint at 30° has radius 5.77 m: the centre cells only.
        assert_eq!(grid(&obs, FOOTPRINT, 5, 5), 1.0);
        assert_eq!(grid(&obs, FOOTPRINT, 0, 0), 0.0);
        let s = &obs[GRID_LEN..];
        assert_eq!(s[0], 0.2);
        assert_eq!(s[1], 1.0);
        assert_eq!((s[2], s[3]), (0.0, 10.0 / OFFSET_SCALE_M));
        assert_eq!((s[4], s[5]), (0.0, 4.0 / 5.0));
        assert_eq!((s[6], s[7]), (0.0, 0.0));
    }

    #[test]
    fn a_far_or_unknown_target_and_the_fence() {
        let config = Config::default().validate().unwrap();
        // At the fence's west edge: the western columns are outside.
        let state = UavState::new(-8.0, 50.0, 0, config.levels()).unwrap();
        let mut track = TargetTrack::new();
        let at = |track: &TargetTrack, step| {
            encode(
                &config,
                &state,
                &ObstacleMap::new(),
                track,
                step,
                TargetEstimate::LastSighting,
            )
        };
        let unknown = at(&track, 0);
        assert_eq!(grid(&unknown, BLOCKED, 5, 0), 1.0);
        assert_eq!(grid(&unknown, BLOCKED, 5, 11), 0.0);
        assert_eq!(unknown[GRID_LEN + 6], 1.0, "never seen");
        assert!(unknown[GRID_LEN + 2..GRID_LEN + 6]
            .iter()
            .all(|v| *v == 0.0));
        track.update(0, TargetPosition::new(200.0, 50.0).ok());
        track.update(1, None);
        let far = at(&track, 1);
        // Due east, on the eastern border (row 5.5 rounds to 6).
        assert!((grid(&far, TARGET, 6, 11) - libm::expf(-0.1)).abs() < 1e-7);
        assert_eq!(far[GRID_LEN + 2], 2.0, "clamped offset");
        assert_eq!(far[GRID_LEN + 7], 1.0 / MAX_AGE_STEPS);
    }

    #[test]
    fn dead_reckoning_moves_a_lost_target_along_its_track() {
        let config = Config::default().validate().unwrap();
        let state = UavState::new(50.0, 50.0, 1, config.levels()).unwrap();
        let mut track = TargetTrack::new();
        // Seen at 50 and 54 m east, moving 4 m a step; then lost for 2 steps.
        track.update(0, TargetPosition::new(50.0, 50.0).ok());
        track.update(1, TargetPosition::new(54.0, 50.0).ok());
        track.update(2, None);
        track.update(3, None);
        let at = |estimate| encode(&config, &state, &ObstacleMap::new(), &track, 3, estimate);
        let (last, reckoned) = (
            at(TargetEstimate::LastSighting),
            at(TargetEstimate::DeadReckoned),
        );
        assert_eq!(last[GRID_LEN + 2], 4.0 / OFFSET_SCALE_M);
        assert_eq!(reckoned[GRID_LEN + 2], 12.0 / OFFSET_SCALE_M, "54 + 2·4 m");
        // Column 5.5 + 4/3 → 7 for the sighting, 5.5 + 12/3 → 10 (9.5 rounds up) reckoned.
        assert!(grid(&last, TARGET, 6, 7) > 0.0 && grid(&reckoned, TARGET, 6, 7) == 0.0);
        assert!(grid(&reckoned, TARGET, 6, 10) > 0.0);
        // Everything else is the same observation.
        let differs = (0..OBSERVATION_LEN)
            .filter(|&i| last[i] != reckoned[i])
            .count();
        assert_eq!(differs, 3, "two grid cells and the east offset");
        for estimate in [TargetEstimate::LastSighting, TargetEstimate::DeadReckoned] {
            assert_eq!(TargetEstimate::from_code(estimate.code()), Some(estimate));
        }
        assert_eq!(TargetEstimate::from_code(0), None);
    }
}
