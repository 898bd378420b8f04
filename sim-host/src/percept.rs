//! What the UAV knows at a decision: the input of every policy.
//!
//! It is what the device knows too (issue: observation encoding): its own
//! state, the obstacle map, the target's position when the camera sees it,
//! the last sighting and how long ago it was, and `t_nv`. The true target
//! position is not in it.

use firmware_core::action::UavState;
use firmware_core::geometry::{ObstacleMap, TargetPosition};

/// A sighting of the target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sighted {
    /// Where the target was.
    pub position: TargetPosition,
    /// At which step.
    pub step: u32,
}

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
    /// The last sighting, if any.
    pub last_seen: Option<Sighted>,
    /// Consecutive steps without seeing the target (`t_nv`).
    pub steps_not_visible: u32,
}

impl Percept<'_> {
    /// Steps since the last sighting.
    pub fn age(&self) -> Option<u32> {
        self.last_seen.map(|s| self.step.saturating_sub(s.step))
    }
}
