//! World types in the local ENU frame, metres: x east, y north, z up (altitude
//! above the ground plane z = 0).
//!
//! Every constructor checks its inputs, so once a value of these types exists
//! its coordinates are finite and bounded by [`MAX_ABS_COORDINATE_M`]; the
//! geometry built on them can square and add without overflowing to infinity.

use heapless::Vec;

/// Largest accepted absolute coordinate, metres. A UAV flying a city block is
/// kilometres from its origin at most; the bound keeps every square of a
/// difference far below `f32::MAX`.
pub const MAX_ABS_COORDINATE_M: f32 = 100_000.0;

/// Largest accepted obstacle radius or height, metres.
pub const MAX_OBSTACLE_SIZE_M: f32 = 1_000.0;

/// How many obstacles an [`ObstacleMap`] holds. The paper uses 2–7 (Table 1);
/// the headroom leaves space for denser maps without changing memory layout.
pub const MAX_OBSTACLES: usize = 16;

/// Which quantity an invalid world value was given for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// East coordinate.
    X,
    /// North coordinate.
    Y,
    /// Altitude.
    Z,
    /// Obstacle radius.
    Radius,
    /// Obstacle height.
    Height,
}

/// Why a world value was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorldError {
    /// NaN or infinite.
    NotFinite(Quantity),
    /// Finite but beyond the accepted bound for that quantity.
    OutOfRange(Quantity),
    /// A size that must be strictly positive was zero or negative.
    NotPositive(Quantity),
}

impl core::fmt::Display for WorldError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotFinite(q) => write!(f, "{q:?} is not finite"),
            Self::OutOfRange(q) => write!(f, "{q:?} is out of range"),
            Self::NotPositive(q) => write!(f, "{q:?} must be positive"),
        }
    }
}

fn checked_coordinate(value: f32, quantity: Quantity) -> Result<f32, WorldError> {
    if !value.is_finite() {
        Err(WorldError::NotFinite(quantity))
    } else if value.abs() > MAX_ABS_COORDINATE_M {
        Err(WorldError::OutOfRange(quantity))
    } else {
        Ok(value)
    }
}

/// Clamps a coordinate into `±MAX_ABS_COORDINATE_M`; NaN becomes 0. For
/// results of arithmetic on already valid coordinates. Out of line: a
/// clamp copied into each of its callers took 550 bytes of flash.
#[inline(never)]
fn saturated_coordinate(value: f32) -> f32 {
    if value.is_nan() {
        0.0
    } else {
        value.clamp(-MAX_ABS_COORDINATE_M, MAX_ABS_COORDINATE_M)
    }
}

fn checked_size(value: f32, quantity: Quantity) -> Result<f32, WorldError> {
    if !value.is_finite() {
        Err(WorldError::NotFinite(quantity))
    } else if value <= 0.0 {
        Err(WorldError::NotPositive(quantity))
    } else if value > MAX_OBSTACLE_SIZE_M {
        Err(WorldError::OutOfRange(quantity))
    } else {
        Ok(value)
    }
}

/// A horizontal vector or point (east, north), metres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Vec2 {
    /// East component.
    pub x: f32,
    /// North component.
    pub y: f32,
}

impl Vec2 {
    /// A vector from its components.
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }

    /// Dot product.
    pub fn dot(self, other: Self) -> f32 {
        self.x * other.x + self.y * other.y
    }

    /// Squared Euclidean length.
    pub fn norm_squared(self) -> f32 {
        self.dot(self)
    }

    /// Euclidean length.
    pub fn norm(self) -> f32 {
        sqrt(self.norm_squared())
    }
}

/// `√x`, correctly rounded (IEEE 754), as libm's `sqrtf` is everywhere: on
/// a hard-float Arm core the FPU's `VSQRT.F32`, one instruction where
/// libm's bit-by-bit integer loop takes about 60 (the recovery plan takes a
/// distance per state and camera position).
#[inline(always)]
fn sqrt(x: f32) -> f32 {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    {
        // Through s0, saved and restored: rustc offers no single-precision
        // register class to a core without double precision.
        let root: u32;
        // SAFETY: FPU and register moves; s0 is pushed and popped, so no
        // register but the output changes.
        unsafe {
            core::arch::asm!(
                "vpush {{s0}}",
                "vmov s0, {x}",
                "vsqrt.f32 s0, s0",
                "vmov {root}, s0",
                "vpop {{s0}}",
                x = in(reg) x.to_bits(),
                root = lateout(reg) root,
                options(pure, readonly, preserves_flags)
            );
        }
        f32::from_bits(root)
    }
    #[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

impl core::ops::Add for Vec2 {
    type Output = Self;
    fn add(self, other: Self) -> Self {
        Self::new(self.x + other.x, self.y + other.y)
    }
}

impl core::ops::Sub for Vec2 {
    type Output = Self;
    fn sub(self, other: Self) -> Self {
        Self::new(self.x - other.x, self.y - other.y)
    }
}

impl core::ops::Mul<f32> for Vec2 {
    type Output = Self;
    fn mul(self, k: f32) -> Self {
        Self::new(self.x * k, self.y * k)
    }
}

/// A point in 3-D ENU space. Unvalidated: used for intermediate geometry built
/// from validated types.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Point3 {
    /// Horizontal part.
    pub horizontal: Vec2,
    /// Altitude, metres above ground.
    pub z: f32,
}

/// Where the UAV is: finite, bounded ENU coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavPosition {
    horizontal: Vec2,
    z: f32,
}

impl UavPosition {
    /// A checked UAV position.
    pub fn new(x: f32, y: f32, z: f32) -> Result<Self, WorldError> {
        Ok(Self {
            horizontal: Vec2::new(
                checked_coordinate(x, Quantity::X)?,
                checked_coordinate(y, Quantity::Y)?,
            ),
            z: checked_coordinate(z, Quantity::Z)?,
        })
    }

    /// A position from any values, each clamped into the accepted range (NaN
    /// becomes 0). For the result of a motion step from a valid position.
    pub fn saturating(horizontal: Vec2, z: f32) -> Self {
        Self {
            horizontal: Vec2::new(
                saturated_coordinate(horizontal.x),
                saturated_coordinate(horizontal.y),
            ),
            z: saturated_coordinate(z),
        }
    }

    /// East and north.
    pub fn horizontal(&self) -> Vec2 {
        self.horizontal
    }

    /// Altitude above the ground plane.
    pub fn z(&self) -> f32 {
        self.z
    }

    /// As an unvalidated 3-D point.
    pub fn point(&self) -> Point3 {
        Point3 {
            horizontal: self.horizontal,
            z: self.z,
        }
    }
}

/// Where the ground target is; it lies on the ground, z = 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetPosition {
    horizontal: Vec2,
}

impl TargetPosition {
    /// A checked target position.
    pub fn new(x: f32, y: f32) -> Result<Self, WorldError> {
        Ok(Self {
            horizontal: Vec2::new(
                checked_coordinate(x, Quantity::X)?,
                checked_coordinate(y, Quantity::Y)?,
            ),
        })
    }

    /// A position from any values, each clamped into the accepted range (NaN
    /// becomes 0). For reports recorded outside the core.
    pub fn saturating(horizontal: Vec2) -> Self {
        Self {
            horizontal: Vec2::new(
                saturated_coordinate(horizontal.x),
                saturated_coordinate(horizontal.y),
            ),
        }
    }

    /// East and north.
    pub fn horizontal(&self) -> Vec2 {
        self.horizontal
    }

    /// As a 3-D point on the ground.
    pub fn point(&self) -> Point3 {
        Point3 {
            horizontal: self.horizontal,
            z: 0.0,
        }
    }
}

/// A solid vertical cylinder standing on the ground: the paper's obstacle
/// (centre `(x_Oi, y_Oi)`, radius `r_i`, height `h_i`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    centre: Vec2,
    radius: f32,
    height: f32,
}

impl Obstacle {
    /// A checked obstacle: finite bounded centre, radius and height in
    /// `(0, MAX_OBSTACLE_SIZE_M]`.
    pub fn new(x: f32, y: f32, radius: f32, height: f32) -> Result<Self, WorldError> {
        Ok(Self {
            centre: Vec2::new(
                checked_coordinate(x, Quantity::X)?,
                checked_coordinate(y, Quantity::Y)?,
            ),
            radius: checked_size(radius, Quantity::Radius)?,
            height: checked_size(height, Quantity::Height)?,
        })
    }

    /// Centre of the base disc.
    pub fn centre(&self) -> Vec2 {
        self.centre
    }

    /// Radius, metres.
    pub fn radius(&self) -> f32 {
        self.radius
    }

    /// Height of the top disc above the ground, metres.
    pub fn height(&self) -> f32 {
        self.height
    }
}

/// Returned when an [`ObstacleMap`] is full; hands the obstacle back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapFull(pub Obstacle);

/// The obstacles the controller knows of, in fixed memory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObstacleMap {
    obstacles: Vec<Obstacle, MAX_OBSTACLES>,
}

impl ObstacleMap {
    /// An empty map.
    pub const fn new() -> Self {
        Self {
            obstacles: Vec::new(),
        }
    }

    /// A map holding `obstacles`, or the first one that did not fit.
    pub fn from_slice(obstacles: &[Obstacle]) -> Result<Self, MapFull> {
        let mut map = Self::new();
        for obstacle in obstacles {
            map.push(*obstacle)?;
        }
        Ok(map)
    }

    /// Adds an obstacle, or hands it back when the map holds [`MAX_OBSTACLES`].
    pub fn push(&mut self, obstacle: Obstacle) -> Result<(), MapFull> {
        self.obstacles.push(obstacle).map_err(MapFull)
    }

    /// The obstacles, in insertion order.
    pub fn as_slice(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// How many obstacles the map holds.
    pub fn len(&self) -> usize {
        self.obstacles.len()
    }

    /// Whether the map holds no obstacle.
    pub fn is_empty(&self) -> bool {
        self.obstacles.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_finite_and_out_of_range_coordinates() {
        assert_eq!(
            UavPosition::new(f32::NAN, 0.0, 10.0),
            Err(WorldError::NotFinite(Quantity::X))
        );
        assert_eq!(
            UavPosition::new(0.0, f32::INFINITY, 10.0),
            Err(WorldError::NotFinite(Quantity::Y))
        );
        assert_eq!(
            UavPosition::new(0.0, 0.0, 2.0e5),
            Err(WorldError::OutOfRange(Quantity::Z))
        );
        assert_eq!(
            TargetPosition::new(-1.0e6, 0.0),
            Err(WorldError::OutOfRange(Quantity::X))
        );
    }

    #[test]
    fn rejects_non_positive_and_non_finite_sizes() {
        assert_eq!(
            Obstacle::new(0.0, 0.0, 0.0, 5.0),
            Err(WorldError::NotPositive(Quantity::Radius))
        );
        assert_eq!(
            Obstacle::new(0.0, 0.0, 3.0, -1.0),
            Err(WorldError::NotPositive(Quantity::Height))
        );
        assert_eq!(
            Obstacle::new(0.0, 0.0, f32::NAN, 1.0),
            Err(WorldError::NotFinite(Quantity::Radius))
        );
        assert_eq!(
            Obstacle::new(0.0, 0.0, 3.0, 5.0e3),
            Err(WorldError::OutOfRange(Quantity::Height))
        );
    }

    #[test]
    fn full_map_hands_the_obstacle_back() {
        let obstacle = Obstacle::new(1.0, 2.0, 3.0, 4.0).unwrap();
        let mut map = ObstacleMap::new();
        for _ in 0..MAX_OBSTACLES {
            map.push(obstacle).unwrap();
        }
        assert_eq!(map.push(obstacle), Err(MapFull(obstacle)));
        assert_eq!(map.len(), MAX_OBSTACLES);
    }
}
