//! # mavlink-bridge
//!
//! Flies firmware-core's TF-DDQN [`Controller`](firmware_core::controller::Controller)
//! on a MAVLink autopilot as a companion computer: telemetry in, one decision
//! per step, position setpoints out.
//!
//! ## Layers (after MAVSDK: connection, system, plugin)
//!
//! - no_std, usable on a companion MCU: [`frame`] (ENU ↔ NED, the only place
//!   the axes change), [`geodesy`] (latitude/longitude into the local
//!   frame), [`wire`] (MAVLink frames in and out, bad frames counted, resync
//!   after corruption), [`address`] (connection strings), [`autopilot`] (PX4
//!   and ArduPilot flavours, their modes and commands), [`setpoint`] (a
//!   decision as `SET_POSITION_TARGET_LOCAL_NED`);
//!   [`telemetry`] (the vehicle's clock), [`companion`] (the one session
//!   and flight machine: heartbeat, take-off per flavour, the decision loop
//!   and its supervision, the hand-over);
//! - with `std`: [`clock`] (injectable time), [`link`] (UDP, TCP, serial and
//!   in-memory transports with timeouts), [`signing`] (MAVLink 2 signatures
//!   and the replay check), [`tlog`] (telemetry logs), [`endpoint`] (a
//!   participant on a link: routing table, signature check, counts),
//!   [`driver`] (the machine on a host link), [`flight_log`] (the host's
//!   record of a flight).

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
pub mod companion;
pub mod decision_record;
pub mod frame;
pub mod geodesy;
pub mod schedule;
pub mod setpoint;
pub mod target;
pub mod telemetry;
pub mod wire;

#[cfg(feature = "std")]
pub mod clock;
#[cfg(feature = "std")]
pub mod driver;
#[cfg(feature = "std")]
pub mod endpoint;
#[cfg(feature = "std")]
pub mod flight_log;
#[cfg(feature = "std")]
pub mod link;
#[cfg(feature = "std")]
pub mod signing;
#[cfg(feature = "std")]
pub mod tlog;

/// The MAVLink message set the bridge speaks.
pub use mavlink::dialects::common::MavMessage;
