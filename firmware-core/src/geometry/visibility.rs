//! Visibility of the target: in the field of view and not hidden by an
//! obstacle (the paper's `V` and `I^i` taken together, Appendix B).

use super::fov::FieldOfView;
use super::line_of_sight::line_of_sight_clear;
use super::world::{ObstacleMap, TargetPosition, UavPosition};

/// What the UAV's camera can say about the target this step. The reward
/// (Algorithm 1) needs both parts: an obstructed sight line is penalised even
/// when the target is outside the footprint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sighting {
    /// The target lies in the footprint.
    pub in_fov: bool,
    /// No obstacle cuts the segment from the UAV to the target.
    pub line_of_sight_clear: bool,
}

impl Sighting {
    /// Looks for the target from `uav`.
    pub fn assess(
        uav: &UavPosition,
        target: &TargetPosition,
        map: &ObstacleMap,
        fov: &FieldOfView,
    ) -> Self {
        Self {
            in_fov: fov.contains(uav, target),
            line_of_sight_clear: line_of_sight_clear(uav, target, map),
        }
    }

    /// The camera sees the target: in the footprint and unobstructed.
    pub fn visible(&self) -> bool {
        self.in_fov && self.line_of_sight_clear
    }
}

#[cfg(test)]
mod tests {
    use super::super::fov::FovShape;
    use super::super::world::Obstacle;
    use super::*;

    #[test]
    fn visible_needs_both_fov_and_clear_sight() {
        let fov = FieldOfView::new(45.0, FovShape::Circle).unwrap();
        let uav = UavPosition::new(0.0, 0.0, 20.0).unwrap();
        let near = TargetPosition::new(15.0, 0.0).unwrap();
        let far = TargetPosition::new(40.0, 0.0).unwrap();
        let empty = ObstacleMap::new();
        let wall = ObstacleMap::from_slice(&[Obstacle::new(8.0, 0.0, 1.0, 30.0).unwrap()]).unwrap();

        assert!(Sighting::assess(&uav, &near, &empty, &fov).visible());
        let hidden = Sighting::assess(&uav, &near, &wall, &fov);
        assert!(hidden.in_fov && !hidden.line_of_sight_clear && !hidden.visible());
        let out = Sighting::assess(&uav, &far, &empty, &fov);
        assert!(!out.in_fov && out.line_of_sight_clear && !out.visible());
    }
}
