//! The road grid the target drives on: firmware-core's, so the simulator's
//! roads and the controller's are one type.

pub use firmware_core::roads::{Heading, Junction, RoadGrid};
