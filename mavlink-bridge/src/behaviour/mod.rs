//! The behaviour layer (MAVSDK's plugins): what the bridge does with a
//! vehicle.
//!
//! - no_std: [`companion`] (the one session and flight machine, host and
//!   MCU), [`schedule`] (the decision loop's timing), [`decision_record`]
//!   (one step boundary as sixteen words);
//! - with `std`: [`driver`] (the machine on a host link), [`flight_log`]
//!   (the host's record of a flight).

pub mod companion;
pub mod decision_record;
pub mod schedule;

#[cfg(feature = "std")]
pub mod driver;
#[cfg(feature = "std")]
pub mod flight_log;
