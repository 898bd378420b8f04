//! What the controller knows about the target: its last report, a velocity
//! from two consecutive reports, how old the report is, and `t_nv`, the
//! consecutive steps without a sighting (paper, Algorithm 1 and Appendix C).
//!
//! The controller feeds it only reports its own visibility check accepted,
//! so a report of a target the camera cannot see never enters the track.

use crate::geometry::{TargetPosition, Vec2};

/// The target as the controller last saw it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetReport {
    /// Where it was.
    pub position: TargetPosition,
    /// At which decision step.
    pub step: u32,
}

/// The controller's knowledge of the target.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TargetTrack {
    last: Option<TargetReport>,
    velocity: Vec2,
    steps_not_visible: u32,
}

impl TargetTrack {
    /// Nothing known yet.
    pub const fn new() -> Self {
        Self {
            last: None,
            velocity: Vec2::new(0.0, 0.0),
            steps_not_visible: 0,
        }
    }

    /// Records decision step `step`: the target seen at `seen`, or not seen.
    pub fn update(&mut self, step: u32, seen: Option<TargetPosition>) {
        match seen {
            Some(position) => {
                if let Some(last) = self.last {
                    if last.step.checked_add(1) == Some(step) {
                        self.velocity = position.horizontal() - last.position.horizontal();
                    }
                }
                self.last = Some(TargetReport { position, step });
                self.steps_not_visible = 0;
            }
            None => self.steps_not_visible = self.steps_not_visible.saturating_add(1),
        }
    }

    /// The last sighting.
    pub fn last(&self) -> Option<TargetReport> {
        self.last
    }

    /// Displacement per step between the last two consecutive sightings
    /// (zero until there were two).
    pub fn velocity(&self) -> Vec2 {
        self.velocity
    }

    /// `t_nv`: consecutive steps without a sighting.
    pub fn steps_not_visible(&self) -> u32 {
        self.steps_not_visible
    }

    /// Steps since the last sighting at decision step `step`.
    pub fn age(&self, step: u32) -> Option<u32> {
        self.last.map(|r| step.saturating_sub(r.step))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f32, y: f32) -> Option<TargetPosition> {
        TargetPosition::new(x, y).ok()
    }

    #[test]
    fn velocity_needs_consecutive_sightings_and_t_nv_counts_misses() {
        let mut track = TargetTrack::new();
        track.update(0, at(0.0, 0.0));
        track.update(1, at(4.0, 0.0));
        assert_eq!(track.velocity(), Vec2::new(4.0, 0.0));
        track.update(2, None);
        track.update(3, None);
        assert_eq!(track.steps_not_visible(), 2);
        assert_eq!(track.age(3), Some(2));
        // A sighting after a gap keeps the old velocity.
        track.update(4, at(20.0, 0.0));
        assert_eq!(track.velocity(), Vec2::new(4.0, 0.0));
        assert_eq!(track.steps_not_visible(), 0);
        assert_eq!(track.last().map(|r| r.step), Some(4));
    }
}
