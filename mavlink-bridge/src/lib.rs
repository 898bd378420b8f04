//! # mavlink-bridge
//!
//! Flies firmware-core's TF-DDQN [`Controller`](firmware_core::controller::Controller)
//! on a MAVLink autopilot as a companion computer: telemetry in, one decision
//! per step, position setpoints out.
//!
//! ## Layers (after MAVSDK: connection, system, plugin), one folder each
//!
//! - [`link`]: bytes to frames and back, the transports, signatures and
//!   the routing table, one participant on a link;
//! - [`protocol`]: what the messages mean (axes, geodesy, autopilot
//!   flavours, setpoints, the target's reports, the vehicle's clock);
//! - [`behaviour`]: the one session and flight machine (no_std: the host
//!   and a companion MCU run the same code), the host's driver of it and
//!   its flight log.
//!
//! `link` and `protocol` use nothing of each other; `behaviour` uses both.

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

pub mod behaviour;
pub mod link;
pub mod protocol;

/// The MAVLink message set the bridge speaks.
pub use mavlink::dialects::common::MavMessage;
