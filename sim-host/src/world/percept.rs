//! What the UAV knows at a decision: the input of every policy.
//!
//! It is what the device knows too: its own state, the obstacle map, the
//! target's position when the camera sees it, and firmware-core's
//! [`TargetTrack`] (last sighting, velocity, `t_nv`), updated by the
//! simulator exactly as the controller updates its own. The true target
//! position is not in it.

use firmware_core::action::UavState;
use firmware_core::geometry::{ObstacleMap, TargetPosition};
use firmware_core::track::TargetTrack;

/// The UAV's knowledge at step `step`.
#[derive(Clone, Copy, Debug)]
pub struct Percept<'a> {
    /// Steps flown so far.
    pub step: u32,
    /// The UAV's position and altitude level.
    pub uav: UavState,
    /// The obstacle map.
    pub obstacles: &'a ObstacleMap,
    /// The target, when the camera sees it this step.
    pub target_report: Option<TargetPosition>,
    /// Sightings so far: last report, velocity, `t_nv`.
    pub track: TargetTrack,
}

impl Percept<'_> {
    /// Steps since the last sighting.
    pub fn age(&self) -> Option<u32> {
        self.track.age(self.step)
    }
}
