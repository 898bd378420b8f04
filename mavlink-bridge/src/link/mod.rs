//! The link layer (MAVSDK's connection): bytes to MAVLink frames and back,
//! the transports, and one participant on a link. It uses nothing of the
//! other layers: a frame's signature and its route are checked here,
//! before its payload is decoded.
//!
//! - no_std: [`wire`] (frames in and out, bad frames counted, resync after
//!   corruption), [`address`] (connection strings), [`signing`] (MAVLink 2
//!   signatures and the replay check), [`routing`] (who may speak for whom:
//!   the routing table with its signer);
//! - with `std`: [`clock`] (injectable time), the transports ([`Link`]: UDP,
//!   TCP, serial and in memory, with timeouts), [`tlog`] (telemetry logs),
//!   [`endpoint`] (a participant: routing table, signature check, counts).

pub mod address;
pub mod routing;
pub mod signing;
pub mod wire;

#[cfg(feature = "std")]
pub mod clock;
#[cfg(feature = "std")]
pub mod endpoint;
#[cfg(feature = "std")]
pub mod tlog;
#[cfg(feature = "std")]
mod transport;

#[cfg(feature = "std")]
pub use transport::{Link, LinkError, MemoryPeer, Received};
