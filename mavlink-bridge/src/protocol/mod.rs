//! The protocol layer (MAVSDK's system): what the messages mean for one
//! vehicle and its target. All no_std.
//!
//! [`frame`] (ENU ↔ NED, the only place the axes change), [`geodesy`]
//! (latitude/longitude into the local frame), [`autopilot`] (PX4 and
//! ArduPilot flavours, their modes and commands), [`setpoint`] (a decision
//! as `SET_POSITION_TARGET_LOCAL_NED`), [`target`] (the target's reports),
//! [`telemetry`] (the vehicle's clock).

pub mod autopilot;
pub mod frame;
pub mod geodesy;
pub mod setpoint;
pub mod target;
pub mod telemetry;
