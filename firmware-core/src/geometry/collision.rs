//! Collision with an obstacle (paper, Appendix B: `C^i(p_D, p_i)`), with a
//! safety margin.
//!
//! The UAV collides with a cylinder when it is within `r + margin` of the axis
//! and no higher than `h + margin`. With `margin = 0` this is the paper's
//! `C^i`, used for the reward; the safety filter uses a positive margin.

use super::world::{Obstacle, ObstacleMap, UavPosition};

/// Whether the UAV is inside `obstacle` grown by `margin` metres (a negative
/// margin is taken as zero).
pub fn collides(uav: &UavPosition, obstacle: &Obstacle, margin: f32) -> bool {
    let margin = margin.max(0.0);
    let reach = obstacle.radius() + margin;
    let offset = uav.horizontal() - obstacle.centre();
    offset.norm_squared() <= reach * reach && uav.z() <= obstacle.height() + margin
}

/// Whether the UAV collides with any obstacle in `map`.
pub fn collides_with_any(uav: &UavPosition, map: &ObstacleMap, margin: f32) -> bool {
    map.as_slice()
        .iter()
        .any(|obstacle| collides(uav, obstacle, margin))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_radius_and_below_height_collides() {
        let tower = Obstacle::new(0.0, 0.0, 5.0, 20.0).unwrap();
        let at = |x, z| UavPosition::new(x, 0.0, z).unwrap();
        assert!(collides(&at(4.9, 19.9), &tower, 0.0));
        assert!(collides(&at(5.0, 20.0), &tower, 0.0), "the boundary counts");
        assert!(!collides(&at(5.1, 10.0), &tower, 0.0));
        assert!(!collides(&at(0.0, 20.1), &tower, 0.0), "above the roof");
        assert!(collides(&at(6.0, 21.0), &tower, 1.0), "within the margin");
        assert!(
            !collides(&at(5.5, 10.0), &tower, -3.0),
            "negative margin is zero"
        );
    }

    #[test]
    fn any_obstacle_of_the_map() {
        let map = ObstacleMap::from_slice(&[
            Obstacle::new(0.0, 0.0, 2.0, 10.0).unwrap(),
            Obstacle::new(50.0, 0.0, 2.0, 10.0).unwrap(),
        ])
        .unwrap();
        assert!(collides_with_any(
            &UavPosition::new(51.0, 0.0, 5.0).unwrap(),
            &map,
            0.0
        ));
        assert!(!collides_with_any(
            &UavPosition::new(25.0, 0.0, 5.0).unwrap(),
            &map,
            0.0
        ));
    }
}
