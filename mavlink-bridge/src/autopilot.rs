//! The two autopilots the bridge flies, and the commands it sends them.
//!
//! PX4 encodes its mode in `custom_mode` as `main_mode << 16 | sub_mode << 24`;
//! OFFBOARD is main mode 6. ArduPilot copter's `custom_mode` is the mode
//! number itself; GUIDED is 4. Both take `MAV_CMD_DO_SET_MODE` with
//! `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED` in param1.

use crate::MavMessage;
use mavlink::dialects::common::{MavAutopilot, MavCmd, COMMAND_LONG_DATA};

/// PX4's OFFBOARD main mode.
pub const PX4_MAIN_MODE_OFFBOARD: u32 = 6;
/// ArduPilot copter's GUIDED mode.
pub const ARDUPILOT_MODE_GUIDED: u32 = 4;
/// `LOCAL_POSITION_NED`'s message id.
pub const LOCAL_POSITION_NED_ID: u32 = 32;
/// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`.
const CUSTOM_MODE_ENABLED: f32 = 1.0;

/// Which autopilot is on the other end, from its HEARTBEAT's `autopilot`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flavour {
    /// PX4: OFFBOARD, setpoints must stream before the mode is accepted.
    Px4,
    /// ArduPilot: GUIDED, take-off by command.
    ArduPilot,
}

impl Flavour {
    /// The flavour of a heartbeat's `autopilot`, `None` for others (a GCS
    /// sends `MAV_AUTOPILOT_INVALID`).
    pub fn of(autopilot: MavAutopilot) -> Option<Self> {
        match autopilot {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Self::Px4),
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Self::ArduPilot),
            _ => None,
        }
    }

    /// The `custom_mode` the bridge flies in.
    pub fn guided_custom_mode(self) -> u32 {
        match self {
            Self::Px4 => PX4_MAIN_MODE_OFFBOARD << 16,
            Self::ArduPilot => ARDUPILOT_MODE_GUIDED,
        }
    }

    /// Whether a heartbeat's `custom_mode` is the mode the bridge flies in
    /// (PX4: the main-mode byte only).
    pub fn is_guided(self, custom_mode: u32) -> bool {
        match self {
            Self::Px4 => (custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD,
            Self::ArduPilot => custom_mode == ARDUPILOT_MODE_GUIDED,
        }
    }

    /// The name of the mode the bridge flies in.
    pub fn guided_mode_name(self) -> &'static str {
        match self {
            Self::Px4 => "OFFBOARD",
            Self::ArduPilot => "GUIDED",
        }
    }

    /// `MAV_CMD_DO_SET_MODE` into the guided mode.
    pub fn set_guided_mode(self, target: Target) -> MavMessage {
        let (main, sub) = match self {
            Self::Px4 => (PX4_MAIN_MODE_OFFBOARD, 0),
            Self::ArduPilot => (ARDUPILOT_MODE_GUIDED, 0),
        };
        command(
            target,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                CUSTOM_MODE_ENABLED,
                main as f32,
                sub as f32,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        )
    }
}

/// The system and component a command is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Target {
    /// System id.
    pub system: u8,
    /// Component id.
    pub component: u8,
}

/// A `COMMAND_LONG`.
pub fn command(target: Target, command: MavCmd, p: [f32; 7]) -> MavMessage {
    let [param1, param2, param3, param4, param5, param6, param7] = p;
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1,
        param2,
        param3,
        param4,
        param5,
        param6,
        param7,
        command,
        target_system: target.system,
        target_component: target.component,
        confirmation: 0,
    })
}

/// Arm (`true`) or disarm.
pub fn arm(target: Target, armed: bool) -> MavMessage {
    let p1 = if armed { 1.0 } else { 0.0 };
    command(
        target,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// Take off to `altitude_m` above home (ArduPilot's reading of param7).
pub fn takeoff(target: Target, altitude_m: f32) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, altitude_m],
    )
}

/// Ask for `message_id` every `interval_us` microseconds.
pub fn message_interval(target: Target, message_id: u32, interval_us: u32) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [
            message_id as f32,
            interval_us as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_offboard_is_read_from_the_main_mode_byte() {
        let px4 = Flavour::Px4;
        assert_eq!(px4.guided_custom_mode(), 0x0006_0000);
        assert!(px4.is_guided(0x0006_0000));
        // Sub-mode bits do not matter; POSCTL (main 3) is not offboard.
        assert!(px4.is_guided(0x0106_0000));
        assert!(!px4.is_guided(0x0003_0000));
        assert!(!px4.is_guided(6));
    }

    #[test]
    fn ardupilot_guided_is_mode_four() {
        let ap = Flavour::ArduPilot;
        assert!(ap.is_guided(4));
        assert!(!ap.is_guided(5));
        assert_eq!(
            Flavour::of(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
            Some(ap)
        );
        assert_eq!(Flavour::of(MavAutopilot::MAV_AUTOPILOT_INVALID), None);
    }

    #[test]
    fn set_mode_carries_the_custom_mode_flag_and_mode() {
        let t = Target {
            system: 1,
            component: 1,
        };
        let MavMessage::COMMAND_LONG(c) = Flavour::Px4.set_guided_mode(t) else {
            panic!("not a COMMAND_LONG")
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.param1, c.param2), (1.0, 6.0));
        let MavMessage::COMMAND_LONG(c) = message_interval(t, 32, 50_000) else {
            panic!("not a COMMAND_LONG")
        };
        assert_eq!((c.param1, c.param2), (32.0, 50_000.0));
    }
}
