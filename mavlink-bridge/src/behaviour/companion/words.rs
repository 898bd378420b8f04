//! The machine's ends, errors and stages in words (`core::fmt`, so the host
//! and a companion with a console say the same; an image that never formats
//! them links none of it).

use super::{CompanionConfig, CompanionError, FlightEnd, Stage, TargetSource};
use crate::protocol::autopilot::Flavour;
use core::fmt::{self, Display, Formatter};

/// Milliseconds as seconds: `10s`, `2.5s`.
struct Seconds(u64);

impl Display for Seconds {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        let (s, mut frac) = (self.0 / 1000, self.0 % 1000);
        if frac == 0 {
            return write!(f, "{s}s");
        }
        let mut width = 3;
        while frac % 10 == 0 {
            frac /= 10;
            width -= 1;
        }
        write!(f, "{s}.{frac:0width$}s")
    }
}

impl Display for FlightEnd {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        match self {
            Self::Completed { .. } => f.write_str("completed: every step flown"),
            Self::Yielded { custom_mode } => write!(
                f,
                "yielded: the mode changed to {custom_mode:#x} (pilot, GCS or failsafe); \
                 the bridge stopped commanding"
            ),
            Self::Disarmed => f.write_str("stopped: the vehicle disarmed"),
            Self::HeartbeatLost => f.write_str(
                "stopped: nothing heard from the vehicle for the heartbeat-loss time; \
                 its own failsafe applies",
            ),
            Self::VehicleRebooted => {
                f.write_str("stopped: the vehicle rebooted (its clock went back)")
            }
            Self::Failed(e) => write!(f, "the set-up failed: {e:?}"),
        }
    }
}

impl Display for Stage {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Connecting => "waiting for the vehicle's heartbeat",
            Self::RequestingStream => "asking for the position stream",
            Self::AwaitingPosition => "waiting for a local position from the vehicle (its EKF)",
            Self::AwaitingOrigin => "waiting for the vehicle's origin",
            Self::Prestreaming => "streaming the start setpoint",
            Self::Arming => "arming (the autopilot's pre-arm checks)",
            Self::EnteringGuided => "entering the guided mode",
            Self::TakingOff => "taking off",
            Self::Flying => "flying",
            Self::HandingOver => "handing over",
            Self::Finished => "finished",
        })
    }
}

/// An error in words, with the configuration's numbers.
pub struct ErrorWords<'a> {
    error: CompanionError,
    config: &'a CompanionConfig,
    flavour: Option<Flavour>,
}

impl CompanionError {
    /// This error in words, for `config`'s flight of a `flavour` vehicle.
    pub fn in_words<'a>(
        &self,
        config: &'a CompanionConfig,
        flavour: Option<Flavour>,
    ) -> ErrorWords<'a> {
        ErrorWords {
            error: *self,
            config,
            flavour,
        }
    }
}

impl Display for ErrorWords<'_> {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        let c = self.config;
        match self.error {
            CompanionError::NoHeartbeat => write!(
                f,
                "no PX4 or ArduPilot heartbeat from system {} component {} within {}",
                c.vehicle.system,
                c.vehicle.component,
                Seconds(c.heartbeat_wait_ms)
            ),
            CompanionError::HeartbeatLost => f.write_str("autopilot heartbeat lost"),
            CompanionError::NoAck(command) => write!(
                f,
                "{command:?}: no COMMAND_ACK after {} tries",
                c.command_tries.max(1)
            ),
            CompanionError::Refused(command, result) => {
                write!(f, "{command:?} refused: {result:?}")
            }
            CompanionError::NoPosition => write!(
                f,
                "no LOCAL_POSITION_NED from the vehicle within {} (its EKF has no position yet?)",
                Seconds(c.position_wait_ms)
            ),
            CompanionError::NoOrigin => {
                f.write_str(
                    "no GPS_GLOBAL_ORIGIN or HOME_POSITION from the vehicle in time: \
                     cannot place a GLOBAL_POSITION_INT target",
                )?;
                if c.target_source == TargetSource::Global {
                    f.write_str(
                        " (use --target-frame local-ned for a simulator sharing the vehicle's origin)",
                    )?;
                }
                Ok(())
            }
            CompanionError::ArmNotConfirmed => write!(
                f,
                "arming accepted but not confirmed by the heartbeat within {}",
                Seconds(c.confirm_ms)
            ),
            CompanionError::ModeNotConfirmed { custom_mode } => write!(
                f,
                "{} not confirmed by the heartbeat (custom_mode {custom_mode:#x})",
                self.flavour
                    .map_or("the guided mode", Flavour::guided_mode_name)
            ),
            CompanionError::DisarmedDuringTakeoff => {
                f.write_str("the vehicle disarmed during take-off")
            }
            CompanionError::ModeChangedDuringTakeoff(mode) => write!(
                f,
                "the mode changed to {mode:#x} during take-off; the bridge yields"
            ),
            CompanionError::TakeoffTimeout { wanted_m, at_m } => write!(
                f,
                "take-off to {wanted_m} m not reached within {} (at {at_m:.1} m)",
                Seconds(c.takeoff_wait_ms)
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_read_as_seconds() {
        extern crate std;
        use std::string::ToString;
        assert_eq!(Seconds(10_000).to_string(), "10s");
        assert_eq!(Seconds(2_500).to_string(), "2.5s");
        assert_eq!(Seconds(50).to_string(), "0.05s");
    }
}
