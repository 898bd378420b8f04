//! A rectangular geofence in the horizontal plane.
//!
//! The paper lets the UAV fly "a certain distance beyond" the target's square
//! of side `s`; the default fence is that square grown by a margin.

use super::world::{Vec2, MAX_ABS_COORDINATE_M};

/// Why a geofence was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeofenceError {
    /// A corner is NaN, infinite or beyond `MAX_ABS_COORDINATE_M`.
    CornerOutOfRange,
    /// The minimum corner is not strictly below the maximum on both axes.
    Empty,
}

/// An axis-aligned rectangle `[min.x, max.x] × [min.y, max.y]`, boundary
/// included.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geofence {
    min: Vec2,
    max: Vec2,
}

impl Geofence {
    /// A checked fence between two corners.
    pub fn new(min: Vec2, max: Vec2) -> Result<Self, GeofenceError> {
        let in_range = |v: f32| v.is_finite() && v.abs() <= MAX_ABS_COORDINATE_M;
        if ![min.x, min.y, max.x, max.y].into_iter().all(in_range) {
            return Err(GeofenceError::CornerOutOfRange);
        }
        if !(min.x < max.x && min.y < max.y) {
            return Err(GeofenceError::Empty);
        }
        Ok(Self { min, max })
    }

    /// The square `[0, side]²` grown by `margin` on every side.
    pub fn around_square(side: f32, margin: f32) -> Result<Self, GeofenceError> {
        Self::new(
            Vec2::new(-margin, -margin),
            Vec2::new(side + margin, side + margin),
        )
    }

    /// South-west corner.
    pub fn min(&self) -> Vec2 {
        self.min
    }

    /// North-east corner.
    pub fn max(&self) -> Vec2 {
        self.max
    }

    /// Whether `point` lies inside or on the fence.
    pub fn contains(&self, point: Vec2) -> bool {
        (self.min.x..=self.max.x).contains(&point.x) && (self.min.y..=self.max.y).contains(&point.y)
    }

    /// Whether every point within `radius` of `centre` lies inside or on
    /// the fence (a negative radius is taken as zero).
    pub fn contains_disc(&self, centre: Vec2, radius: f32) -> bool {
        let r = radius.max(0.0);
        (self.min.x + r..=self.max.x - r).contains(&centre.x)
            && (self.min.y + r..=self.max.y - r).contains(&centre.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_with_margin() {
        let fence = Geofence::around_square(100.0, 10.0).unwrap();
        assert!(fence.contains(Vec2::new(-10.0, 110.0)));
        assert!(!fence.contains(Vec2::new(-10.1, 50.0)));
        assert!(fence.contains_disc(Vec2::new(-8.0, 108.0), 2.0));
        assert!(!fence.contains_disc(Vec2::new(-8.0, 108.0), 2.1));
        assert!(
            !fence.contains_disc(Vec2::new(50.0, 50.0), 61.0),
            "wider than the fence"
        );
        assert!(!fence.contains(Vec2::new(f32::NAN, 50.0)));
    }

    #[test]
    fn rejects_bad_corners() {
        assert_eq!(
            Geofence::new(Vec2::new(0.0, 0.0), Vec2::new(0.0, 5.0)),
            Err(GeofenceError::Empty)
        );
        assert_eq!(
            Geofence::around_square(f32::NAN, 1.0),
            Err(GeofenceError::CornerOutOfRange)
        );
    }
}
