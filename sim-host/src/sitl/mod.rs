//! The SITL vehicle and flights over MAVLink.
//!
//! - [`vehicle`]: the simulated autopilot;
//! - [`relay`]: a lossy, hostile link between bridge and vehicle;
//! - [`fly`]: one flight through the bridge;
//! - [`link_faults`]: the flight through each link fault.

pub mod fly;
pub mod link_faults;
pub mod relay;
pub mod vehicle;
