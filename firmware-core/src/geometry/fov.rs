//! The camera's field of view on the ground (paper, Appendix B: `V(p_D, p_T)`
//! and `d_FOV = 2·z_D·tan(θ_FOV)`).
//!
//! A downward camera whose widest ray makes `θ_FOV` with the vertical sees a
//! footprint of radius `z·tan(θ_FOV)` around the point below the UAV. The
//! paper tests a square of that half-side; a round lens sees a circle, which
//! is our default.

use super::tangent::tan_first_octants;
use super::world::{TargetPosition, UavPosition};

/// Largest accepted half-angle, degrees: beyond it the footprint grows without
/// bound (`tan 90° = ∞`). The paper uses 30°–45° (Table 1).
pub const MAX_FOV_HALF_ANGLE_DEG: f32 = 80.0;

/// Footprint shape on the ground.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum FovShape {
    /// Disc of radius `z·tan θ` (a round lens; our default).
    #[default]
    Circle,
    /// Axis-aligned square of half-side `z·tan θ` (the paper's `V`).
    Square,
}

/// Why a field of view was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FovError {
    /// The half-angle is not in `(0, MAX_FOV_HALF_ANGLE_DEG]` degrees (or NaN).
    HalfAngleOutOfRange,
}

/// A validated field of view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldOfView {
    tan_half_angle: f32,
    shape: FovShape,
}

impl FieldOfView {
    /// A field of view of half-angle `half_angle_deg` (the paper's `θ_FOV`).
    pub fn new(half_angle_deg: f32, shape: FovShape) -> Result<Self, FovError> {
        if !(half_angle_deg > 0.0 && half_angle_deg <= MAX_FOV_HALF_ANGLE_DEG) {
            return Err(FovError::HalfAngleOutOfRange);
        }
        Ok(Self {
            tan_half_angle: tan_first_octants(half_angle_deg.to_radians()),
            shape,
        })
    }

    /// The footprint shape.
    pub fn shape(&self) -> FovShape {
        self.shape
    }

    /// Footprint radius (or half-side) at altitude `z`; zero at or below the
    /// ground.
    pub fn footprint_radius(&self, z: f32) -> f32 {
        z.max(0.0) * self.tan_half_angle
    }

    /// Whether the target lies in the footprint (boundary included).
    pub fn contains(&self, uav: &UavPosition, target: &TargetPosition) -> bool {
        self.contains_inset(uav, target, 0.0)
    }

    /// Whether the target lies at least `inset` metres inside the
    /// footprint's edge (boundary included): where a drift of up to `inset`
    /// cannot carry it out of view. `inset` 0 is [`contains`](Self::contains),
    /// bit for bit (`r − 0 = r`).
    pub fn contains_inset(&self, uav: &UavPosition, target: &TargetPosition, inset: f32) -> bool {
        let radius = self.footprint_radius(uav.z()) - inset;
        if radius < 0.0 {
            return false;
        }
        let offset = target.horizontal() - uav.horizontal();
        match self.shape {
            FovShape::Circle => offset.norm_squared() <= radius * radius,
            FovShape::Square => offset.x.abs() <= radius && offset.y.abs() <= radius,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use proptest::prelude::*;

    #[test]
    fn forty_five_degrees_sees_as_far_as_it_is_high() {
        let fov = FieldOfView::new(45.0, FovShape::Circle).unwrap();
        assert!((fov.footprint_radius(20.0) - 20.0).abs() < 1e-5);
        let uav = UavPosition::new(0.0, 0.0, 20.0).unwrap();
        assert!(fov.contains(&uav, &TargetPosition::new(19.9, 0.0).unwrap()));
        // The square's corner lies outside the circle of the same radius.
        let corner = TargetPosition::new(15.0, 15.0).unwrap();
        assert!(!fov.contains(&uav, &corner));
        let square = FieldOfView::new(45.0, FovShape::Square).unwrap();
        assert!(square.contains(&uav, &corner));
    }

    #[test]
    fn rejects_bad_angles() {
        for angle in [0.0, -10.0, 90.0, f32::NAN, f32::INFINITY] {
            assert_eq!(
                FieldOfView::new(angle, FovShape::Circle),
                Err(FovError::HalfAngleOutOfRange)
            );
        }
    }

    #[test]
    fn below_ground_sees_nothing() {
        let fov = FieldOfView::new(40.0, FovShape::Circle).unwrap();
        assert_eq!(fov.footprint_radius(-3.0), 0.0);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]

        #[test]
        fn footprint_grows_with_altitude(
            angle in 1.0f32..=MAX_FOV_HALF_ANGLE_DEG,
            low in 0.0f32..500.0,
            rise in 0.01f32..500.0,
        ) {
            let fov = FieldOfView::new(angle, FovShape::Circle).unwrap();
            prop_assert!(fov.footprint_radius(low + rise) > fov.footprint_radius(low));
        }

        #[test]
        fn a_target_seen_stays_seen_when_climbing(
            angle in 1.0f32..=MAX_FOV_HALF_ANGLE_DEG,
            square in any::<bool>(),
            z in 0.0f32..200.0,
            rise in 0.0f32..200.0,
            dx in -300.0f32..300.0,
            dy in -300.0f32..300.0,
        ) {
            let shape = if square { FovShape::Square } else { FovShape::Circle };
            let fov = FieldOfView::new(angle, shape).unwrap();
            let target = TargetPosition::new(dx, dy).unwrap();
            let low = UavPosition::new(0.0, 0.0, z).unwrap();
            let high = UavPosition::new(0.0, 0.0, z + rise).unwrap();
            prop_assert!(!fov.contains(&low, &target) || fov.contains(&high, &target));
        }
    }
}
