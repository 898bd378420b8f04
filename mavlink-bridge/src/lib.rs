//! # mavlink-bridge
//!
//! Flies firmware-core's TF-DDQN [`Controller`](firmware_core::controller::Controller)
//! on a MAVLink autopilot as a companion computer: telemetry in, one decision
//! per step, position setpoints out.
//!
//! ## Layers (after MAVSDK: connection, system, plugin)
//!
//! - no_std, usable on a companion MCU: [`frame`] (ENU ↔ NED, the only place
//!   the axes change), [`wire`] (MAVLink 2 frames in and out, bad frames
//!   counted), [`address`] (connection strings), [`autopilot`] (PX4 and
//!   ArduPilot flavours, the commands they take), [`setpoint`] (a decision as
//!   `SET_POSITION_TARGET_LOCAL_NED`);
//! - with `std`: [`link`] (UDP, TCP and serial transports with timeouts),
//!   [`endpoint`] (a link that speaks frames and counts what it drops),
//!   [`telemetry`] (what the autopilot and the target report),
//!   [`session`] (heartbeat, arming, take-off, mode with retries),
//!   [`flight`] (the decision loop and its supervision).

#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod address;
pub mod autopilot;
pub mod frame;
pub mod setpoint;
pub mod wire;

#[cfg(feature = "std")]
pub mod endpoint;
#[cfg(feature = "std")]
pub mod flight;
#[cfg(feature = "std")]
pub mod link;
#[cfg(feature = "std")]
pub mod session;
#[cfg(feature = "std")]
pub mod telemetry;

/// The MAVLink message set the bridge speaks.
pub use mavlink::dialects::common::MavMessage;
