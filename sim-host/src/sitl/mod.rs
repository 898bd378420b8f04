//! The SITL vehicle and flights over MAVLink.
//!
//! - [`vehicle`]: the simulated autopilot;
//! - [`relay`]: a lossy, hostile link between bridge and vehicle;
//! - [`fly`]: one flight through the bridge;
//! - [`companion`]: the companion MCU's state machine on the host, and the
//!   bit-for-bit replay of a companion's decisions;
//! - [`pil`]: the Cortex-M4 companion image under QEMU on the SITL's link;
//! - [`link_faults`]: the flight through each link fault;
//! - [`identify`]: the vehicle model against a real autopilot's flight.

pub mod companion;
pub mod fly;
pub mod identify;
pub mod link_faults;
pub mod pil;
pub mod relay;
pub mod vehicle;
