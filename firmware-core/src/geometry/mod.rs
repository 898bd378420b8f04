//! Geometry of the world the controller reasons about, all in ENU metres.
//!
//! Every function here is total: inputs are validated types, so no call can
//! panic, and the results are the same bit for bit on the host and on the
//! Cortex-M4 (plain IEEE-754 `f32` arithmetic in a fixed order; `libm` for
//! `sqrt` and `round`; `tan` in pairs of `f32`, see [`tangent`]).

pub mod altitude;
pub mod collision;
pub mod fov;
pub mod geofence;
pub mod line_of_sight;
pub mod tangent;
pub mod visibility;
pub mod world;

pub use altitude::{AltitudeError, AltitudeLevels, MAX_ALTITUDE_LEVELS};
pub use collision::{collides, collides_with_any};
pub use fov::{FieldOfView, FovError, FovShape};
pub use geofence::{Geofence, GeofenceError};
pub use line_of_sight::{
    first_blocker, line_of_sight_clear, segment_hits_cylinder, segment_hits_obstacle,
};
pub use visibility::Sighting;
pub use world::{
    MapFull, Obstacle, ObstacleMap, Point3, Quantity, TargetPosition, UavPosition, Vec2,
    WorldError, MAX_OBSTACLES,
};
