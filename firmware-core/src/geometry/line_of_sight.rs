//! Line of sight: the exact test of a 3-D segment against a solid cylinder
//! (replaces the paper's `I^i(p_D, p_T, p_i)`, Appendix B).
//!
//! The paper's closed form is wrong: it measures the obstacle centre's
//! distance to a line through the origin rather than through the UAV, ignores
//! where along the line the crossing happens (so obstacles behind the target
//! or behind the UAV block), and divides by zero when `x_T = x_D`. Here the
//! segment `P(t) = a + t·(b − a)`, `t ∈ [0, 1]`, meets the closed solid
//! `{ |p_xy − c| ≤ r, 0 ≤ z ≤ h }` iff some `t` satisfies both:
//!
//! 1. the height condition, linear in `t`, which clips `[0, 1]` to `[t_lo, t_hi]`;
//! 2. `|A + t·D|² ≤ r²` with `A = a_xy − c`, `D = b_xy − a_xy`, a convex
//!    quadratic whose minimum over `[t_lo, t_hi]` is at the vertex
//!    `−A·D / |D|²` clamped into the interval.
//!
//! No square root, no division by a quantity that can be zero, and the
//! vertical segment (`D = 0`) and the level segment (`Δz = 0`) fall out of the
//! same code. Boundaries count as blocked: a ray grazing a wall is not trusted.

use super::world::{Obstacle, ObstacleMap, Point3, TargetPosition, UavPosition};

/// Whether the segment from `a` to `b` meets the solid cylinder of `obstacle`
/// grown by `inflate` metres in radius and height (`inflate` below zero is
/// taken as zero).
pub fn segment_hits_obstacle(a: Point3, b: Point3, obstacle: &Obstacle, inflate: f32) -> bool {
    let inflate = inflate.max(0.0);
    segment_hits_cylinder(
        a,
        b,
        obstacle,
        obstacle.radius() + inflate,
        obstacle.height() + inflate,
    )
}

/// Whether the segment from `a` to `b` meets the solid cylinder on
/// `obstacle`'s axis with the given `radius` and `height` (the safety filter
/// grows obstacles sideways only: wind drifts the UAV horizontally).
pub fn segment_hits_cylinder(
    a: Point3,
    b: Point3,
    obstacle: &Obstacle,
    radius: f32,
    height: f32,
) -> bool {
    let Some((t_lo, t_hi)) = height_interval(a.z, b.z, height) else {
        return false;
    };

    let from_centre = a.horizontal - obstacle.centre();
    let direction = b.horizontal - a.horizontal;
    let length_squared = direction.norm_squared();
    let t_closest = if length_squared > 0.0 {
        // max/min, not clamp: clamp panics should its bounds cross, and
        // they come from the data (NaN lands on t_lo).
        (-from_centre.dot(direction) / length_squared)
            .max(t_lo)
            .min(t_hi)
    } else {
        t_lo
    };
    let closest = from_centre + direction * t_closest;
    closest.norm_squared() <= radius * radius
}

/// The sub-interval of `t ∈ [0, 1]` where `z(t) = z_a + t·(z_b − z_a)` lies
/// in `[0, height]`, or `None` when it is empty.
fn height_interval(z_a: f32, z_b: f32, height: f32) -> Option<(f32, f32)> {
    let dz = z_b - z_a;
    if dz == 0.0 {
        return (0.0..=height).contains(&z_a).then_some((0.0, 1.0));
    }
    let t_ground = -z_a / dz;
    let t_top = (height - z_a) / dz;
    let t_lo = t_ground.min(t_top).max(0.0);
    let t_hi = t_ground.max(t_top).min(1.0);
    (t_lo <= t_hi).then_some((t_lo, t_hi))
}

/// The first obstacle in `map` that blocks the sight line from the UAV to the
/// target on the ground, if any.
pub fn first_blocker<'m>(
    uav: &UavPosition,
    target: &TargetPosition,
    map: &'m ObstacleMap,
) -> Option<&'m Obstacle> {
    map.as_slice()
        .iter()
        .find(|obstacle| segment_hits_obstacle(uav.point(), target.point(), obstacle, 0.0))
}

/// Whether no obstacle in `map` blocks the sight line from the UAV to the
/// target.
pub fn line_of_sight_clear(uav: &UavPosition, target: &TargetPosition, map: &ObstacleMap) -> bool {
    first_blocker(uav, target, map).is_none()
}

#[cfg(test)]
mod tests {
    use super::super::world::Vec2;
    use super::*;
    use proptest::prelude::*;

    fn obstacle(x: f32, y: f32, r: f32, h: f32) -> Obstacle {
        Obstacle::new(x, y, r, h).unwrap()
    }

    fn sees(uav: (f32, f32, f32), target: (f32, f32), obstacles: &[Obstacle]) -> bool {
        let uav = UavPosition::new(uav.0, uav.1, uav.2).unwrap();
        let target = TargetPosition::new(target.0, target.1).unwrap();
        line_of_sight_clear(&uav, &target, &ObstacleMap::from_slice(obstacles).unwrap())
    }

    #[test]
    fn obstacle_between_blocks_and_beside_does_not() {
        let wall = obstacle(10.0, 0.0, 2.0, 20.0);
        assert!(!sees((0.0, 0.0, 10.0), (20.0, 0.0), &[wall]));
        assert!(sees(
            (0.0, 0.0, 10.0),
            (20.0, 10.0),
            &[obstacle(10.0, -5.0, 2.0, 20.0)]
        ));
    }

    #[test]
    fn obstacles_behind_the_target_or_the_uav_do_not_block() {
        // The paper's closed form flags both: it tests the infinite line.
        assert!(sees(
            (0.0, 0.0, 10.0),
            (20.0, 0.0),
            &[obstacle(30.0, 0.0, 2.0, 20.0)]
        ));
        assert!(sees(
            (0.0, 0.0, 10.0),
            (20.0, 0.0),
            &[obstacle(-10.0, 0.0, 2.0, 20.0)]
        ));
    }

    #[test]
    fn a_low_obstacle_under_a_steep_ray_does_not_block() {
        // At x = 10 the ray is at z = 5: above a 4 m obstacle, below a 6 m one.
        assert!(sees(
            (0.0, 0.0, 10.0),
            (20.0, 0.0),
            &[obstacle(10.0, 0.0, 0.5, 4.0)]
        ));
        assert!(!sees(
            (0.0, 0.0, 10.0),
            (20.0, 0.0),
            &[obstacle(10.0, 0.0, 0.5, 6.0)]
        ));
    }

    #[test]
    fn vertical_ray_equal_x_and_directly_above() {
        // x_T = x_D: the paper divides by zero here.
        assert!(sees(
            (5.0, 0.0, 10.0),
            (5.0, 20.0),
            &[obstacle(20.0, 10.0, 2.0, 30.0)]
        ));
        assert!(!sees(
            (5.0, 0.0, 10.0),
            (5.0, 20.0),
            &[obstacle(5.0, 10.0, 2.0, 30.0)]
        ));
        // Straight down onto a target beside a tower.
        assert!(sees(
            (0.0, 0.0, 10.0),
            (0.0, 0.0),
            &[obstacle(3.0, 0.0, 2.0, 30.0)]
        ));
    }

    #[test]
    fn a_uav_above_an_obstacle_looking_past_its_edge() {
        // Above the roof: looking straight down onto the roof blocks.
        let tower = obstacle(0.0, 0.0, 5.0, 20.0);
        assert!(!sees((0.0, 0.0, 30.0), (0.0, 0.0), &[tower]));
        // Looking far away, the ray leaves the roof disc above the roof.
        assert!(sees((0.0, 0.0, 30.0), (40.0, 0.0), &[tower]));
        // Looking just beyond the edge, the ray cuts the wall.
        assert!(!sees((0.0, 0.0, 30.0), (6.0, 0.0), &[tower]));
    }

    #[test]
    fn a_target_inside_an_obstacle_footprint_is_hidden() {
        assert!(!sees(
            (30.0, 0.0, 10.0),
            (1.0, 0.0),
            &[obstacle(0.0, 0.0, 2.0, 5.0)]
        ));
    }

    #[test]
    fn degenerate_segments() {
        let tower = obstacle(0.0, 0.0, 2.0, 10.0);
        let on_wall = Point3 {
            horizontal: Vec2::new(2.0, 0.0),
            z: 3.0,
        };
        // A single point: inside (the boundary counts) or outside.
        assert!(segment_hits_obstacle(on_wall, on_wall, &tower, 0.0));
        let outside = Point3 {
            horizontal: Vec2::new(2.1, 0.0),
            z: 3.0,
        };
        assert!(!segment_hits_obstacle(outside, outside, &tower, 0.0));
        // A UAV on the ground next to a target on the ground.
        assert!(sees((-5.0, 0.0, 0.0), (5.0, 0.0), &[]));
        assert!(!sees((-5.0, 0.0, 0.0), (5.0, 0.0), &[tower]));
        // A level segment above the roof does not hit it; one level with the
        // roof touches it.
        let above = Point3 {
            horizontal: Vec2::new(-5.0, 0.0),
            z: 10.5,
        };
        let above_end = Point3 {
            horizontal: Vec2::new(5.0, 0.0),
            z: 10.5,
        };
        assert!(!segment_hits_obstacle(above, above_end, &tower, 0.0));
        assert!(segment_hits_obstacle(above, above_end, &tower, 0.5));
    }

    /// Whether the point at parameter `t` lies in the solid grown by `grow`.
    fn sample_inside(a: Point3, b: Point3, o: &Obstacle, t: f32, grow: f32) -> bool {
        let p = a.horizontal + (b.horizontal - a.horizontal) * t;
        let z = a.z + t * (b.z - a.z);
        let r = o.radius() + grow;
        (p - o.centre()).norm_squared() <= r * r && z >= -grow && z <= o.height() + grow
    }

    const SAMPLES: u32 = 4000;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        /// The exact test agrees with dense sampling of the segment: a sample
        /// inside the solid implies a hit, and a hit implies a sample inside
        /// the solid grown by the sampling step.
        #[test]
        fn exact_test_agrees_with_dense_sampling(
            ux in -60.0f32..60.0, uy in -60.0f32..60.0, uz in 0.0f32..60.0,
            tx in -60.0f32..60.0, ty in -60.0f32..60.0,
            ox in -40.0f32..40.0, oy in -40.0f32..40.0,
            r in 0.5f32..12.0, h in 1.0f32..50.0,
        ) {
            let o = obstacle(ox, oy, r, h);
            let uav = UavPosition::new(ux, uy, uz).unwrap();
            let target = TargetPosition::new(tx, ty).unwrap();
            let (a, b) = (uav.point(), target.point());
            let exact = segment_hits_obstacle(a, b, &o, 0.0);
            let length = libm::sqrtf(
                (b.horizontal - a.horizontal).norm_squared() + (b.z - a.z) * (b.z - a.z),
            );
            // Half a sample step, and float slack, from the nearest sample.
            let grow = length / (2.0 * SAMPLES as f32) + 1e-3;
            let ts = (0..=SAMPLES).map(|i| i as f32 / SAMPLES as f32);
            let any_inside = ts.clone().any(|t| sample_inside(a, b, &o, t, 0.0));
            let any_near = ts.clone().any(|t| sample_inside(a, b, &o, t, grow));
            prop_assert!(!any_inside || exact, "a sample is inside but the test says clear");
            prop_assert!(!exact || any_near, "the test says blocked but no sample is near");
            // The map-level answer is the same.
            let map = ObstacleMap::from_slice(&[o]).unwrap();
            prop_assert_eq!(line_of_sight_clear(&uav, &target, &map), !exact);
        }

        /// Reversing the segment never changes the answer.
        #[test]
        fn the_test_is_symmetric(
            ax in -60.0f32..60.0, ay in -60.0f32..60.0, az in -5.0f32..60.0,
            bx in -60.0f32..60.0, by in -60.0f32..60.0, bz in -5.0f32..60.0,
            r in 0.5f32..12.0, h in 1.0f32..50.0,
        ) {
            let o = obstacle(0.0, 0.0, r, h);
            let a = Point3 { horizontal: Vec2::new(ax, ay), z: az };
            let b = Point3 { horizontal: Vec2::new(bx, by), z: bz };
            let forward = segment_hits_obstacle(a, b, &o, 0.0);
            let backward = segment_hits_obstacle(b, a, &o, 0.0);
            // Only rays grazing the boundary within float error may differ.
            let near = |g: f32| (0..=SAMPLES).any(|i| {
                sample_inside(a, b, &o, i as f32 / SAMPLES as f32, g)
            });
            prop_assert!(forward == backward || near(0.05) && !near(-0.05));
        }
    }
}
