//! The parity cases: one evaluation routine, compiled twice.
//!
//! `build.rs` includes this file, runs [`evaluate`] on the host for every
//! generated input and embeds inputs and outputs in the image; the image runs
//! the same [`evaluate`] on the Cortex-M4 and compares the outputs word for
//! word. Inputs and outputs are raw `u32` words (`f32` as its bits), so the
//! comparison is bit for bit.

use firmware_core::action::{Action, Motion, UavState, ACTION_COUNT};
use firmware_core::geometry::{
    collides, line_of_sight_clear, AltitudeLevels, FieldOfView, FovShape, Geofence, Obstacle,
    ObstacleMap, TargetPosition, UavPosition,
};
use firmware_core::safety::{Command, SafetyFilter};

/// Input words per case.
pub const INPUT_WORDS: usize = 16;
/// Output words per case.
pub const OUTPUT_WORDS: usize = 20;
/// Obstacles in a safety-filter case.
pub const SAFETY_OBSTACLES: usize = 2;

/// Output word marking an input that a constructor rejected.
pub const REJECTED: u32 = 0xDEAD_0000;

/// What a case exercises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// `[ux, uy, uz, tx, ty, ox, oy, r, h]` → `[clear]`.
    LineOfSight,
    /// `[half_angle_deg, square, ux, uy, uz, tx, ty]` → `[radius bits, contains]`.
    FieldOfView,
    /// `[ux, uy, uz, ox, oy, r, h, margin]` → `[collides]`.
    Collision,
    /// `[h_min, h_max, n_h, level, z]` → `[height(level), nearest(z), up, down, spacing]`.
    Altitude,
    /// `[x, y, level, margin, step, (ox, oy, r, h) × 2, drift]` →
    /// `[mask, (next x, next y, next z) × 6, fallback (action index, 6 = hold)]`.
    SafetyFilter,
}

/// One case: what it tests, its input and the host's output.
#[derive(Clone, Copy, Debug)]
pub struct Case {
    /// The routine under test.
    pub kind: Kind,
    /// Input words.
    pub input: [u32; INPUT_WORDS],
    /// The host's output words.
    pub expected: [u32; OUTPUT_WORDS],
}

fn f(input: &[u32; INPUT_WORDS], i: usize) -> f32 {
    input.get(i).map_or(f32::NAN, |w| f32::from_bits(*w))
}

fn obstacle(input: &[u32; INPUT_WORDS], at: usize) -> Option<Obstacle> {
    Obstacle::new(
        f(input, at),
        f(input, at + 1),
        f(input, at + 2),
        f(input, at + 3),
    )
    .ok()
}

/// Runs the routine of `kind` on `input`.
pub fn evaluate(kind: Kind, input: &[u32; INPUT_WORDS]) -> [u32; OUTPUT_WORDS] {
    let mut out = [0u32; OUTPUT_WORDS];
    let rejected = {
        let mut r = [0u32; OUTPUT_WORDS];
        r[0] = REJECTED;
        r
    };
    match kind {
        Kind::LineOfSight => {
            let (Ok(uav), Ok(target), Some(o)) = (
                UavPosition::new(f(input, 0), f(input, 1), f(input, 2)),
                TargetPosition::new(f(input, 3), f(input, 4)),
                obstacle(input, 5),
            ) else {
                return rejected;
            };
            let Ok(map) = ObstacleMap::from_slice(&[o]) else {
                return rejected;
            };
            out[0] = u32::from(line_of_sight_clear(&uav, &target, &map));
        }
        Kind::FieldOfView => {
            let shape = if input[1] != 0 {
                FovShape::Square
            } else {
                FovShape::Circle
            };
            let (Ok(fov), Ok(uav), Ok(target)) = (
                FieldOfView::new(f(input, 0), shape),
                UavPosition::new(f(input, 2), f(input, 3), f(input, 4)),
                TargetPosition::new(f(input, 5), f(input, 6)),
            ) else {
                return rejected;
            };
            out[0] = fov.footprint_radius(uav.z()).to_bits();
            out[1] = u32::from(fov.contains(&uav, &target));
        }
        Kind::Collision => {
            let (Ok(uav), Some(o)) = (
                UavPosition::new(f(input, 0), f(input, 1), f(input, 2)),
                obstacle(input, 3),
            ) else {
                return rejected;
            };
            out[0] = u32::from(collides(&uav, &o, f(input, 7)));
        }
        Kind::Altitude => {
            let Ok(levels) = AltitudeLevels::new(f(input, 0), f(input, 1), input[2] as u8) else {
                return rejected;
            };
            let level = input[3] as u8;
            out[0] = levels.height(level).to_bits();
            out[1] = u32::from(levels.nearest_level(f(input, 4)));
            out[2] = u32::from(levels.up(level));
            out[3] = u32::from(levels.down(level));
            out[4] = levels.spacing().to_bits();
        }
        Kind::SafetyFilter => {
            let Ok(levels) = AltitudeLevels::new(5.0, 30.0, 6) else {
                return rejected;
            };
            let (Ok(motion), Ok(fence), Ok(state)) = (
                Motion::new(f(input, 4), levels),
                Geofence::around_square(100.0, 10.0),
                UavState::new(f(input, 0), f(input, 1), input[2] as u8, &levels),
            ) else {
                return rejected;
            };
            let mut map = ObstacleMap::new();
            for k in 0..SAFETY_OBSTACLES {
                if let Some(o) = obstacle(input, 5 + 4 * k) {
                    if map.push(o).is_err() {
                        return rejected;
                    }
                }
            }
            let drift_at = 5 + 4 * SAFETY_OBSTACLES;
            let filter = SafetyFilter::new(motion, fence, f(input, 3), f(input, drift_at));
            out[0] = u32::from(filter.mask(&state, &map).bits());
            if let Some(slot) = out.get_mut(1 + 3 * ACTION_COUNT) {
                *slot = match filter.fallback(&state, &map) {
                    Command::Move(a) => a.index() as u32,
                    Command::Hold => ACTION_COUNT as u32,
                };
            }
            for (i, action) in Action::ALL.into_iter().enumerate() {
                let next = motion.apply(&state, action).position();
                let words = [
                    next.horizontal().x.to_bits(),
                    next.horizontal().y.to_bits(),
                    next.z().to_bits(),
                ];
                for (j, w) in words.into_iter().enumerate() {
                    if let Some(slot) = out.get_mut(1 + 3 * i + j) {
                        *slot = w;
                    }
                }
            }
        }
    }
    out
}
