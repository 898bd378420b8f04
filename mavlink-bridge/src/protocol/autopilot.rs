//! The two autopilots the bridge flies, and the commands it sends them.
//!
//! PX4 encodes its mode in `custom_mode` as `main_mode << 16 | sub_mode << 24`;
//! OFFBOARD is main mode 6, AUTO 4 with sub-modes LOITER 3, RTL 5, LAND 6
//! (`px4_custom_mode.h`). ArduPilot copter's `custom_mode` is the mode
//! number itself: GUIDED 4, LOITER 5, RTL 6, LAND 9 (`mode.h`). Both take
//! `MAV_CMD_DO_SET_MODE` with `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED` in param1.

use crate::MavMessage;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavModeFlag, MavState, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA,
};

/// PX4's OFFBOARD main mode.
pub const PX4_MAIN_MODE_OFFBOARD: u32 = 6;
/// ArduPilot copter's GUIDED mode.
pub const ARDUPILOT_MODE_GUIDED: u32 = 4;
/// PX4's AUTO main mode.
pub const PX4_MAIN_MODE_AUTO: u32 = 4;
/// PX4 AUTO sub-modes.
pub const PX4_SUB_MODE_LOITER: u32 = 3;
/// PX4 AUTO.RTL.
pub const PX4_SUB_MODE_RTL: u32 = 5;
/// PX4 AUTO.LAND.
pub const PX4_SUB_MODE_LAND: u32 = 6;
/// ArduPilot copter's RTL.
pub const ARDUPILOT_MODE_RTL: u32 = 6;
/// ArduPilot copter's LAND.
pub const ARDUPILOT_MODE_LAND: u32 = 9;
/// `LOCAL_POSITION_NED`'s message id.
pub const LOCAL_POSITION_NED_ID: u32 = 32;
/// `GPS_GLOBAL_ORIGIN`'s message id.
pub const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
/// `HOME_POSITION`'s message id.
pub const HOME_POSITION_ID: u32 = 242;

/// PX4's `custom_mode` for a main and sub mode.
pub fn px4_custom_mode(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

/// How a flight hands the vehicle over when it ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndAction {
    /// Hold where it is: PX4 AUTO.LOITER; ArduPilot stays in GUIDED at the
    /// last reported position (a position target is held with no timeout,
    /// where LOITER would follow the pilot's throttle stick, or its
    /// absence).
    Hold,
    /// Land where it is: PX4 AUTO.LAND, ArduPilot LAND.
    Land,
    /// Return to launch: PX4 AUTO.RTL, ArduPilot RTL.
    Rtl,
}

impl EndAction {
    /// The action in words.
    pub fn words(self) -> &'static str {
        match self {
            Self::Hold => "hold",
            Self::Land => "land",
            Self::Rtl => "return to launch",
        }
    }
}

impl EndAction {
    /// `hold`, `land` or `rtl`.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "hold" => Some(Self::Hold),
            "land" => Some(Self::Land),
            "rtl" => Some(Self::Rtl),
            _ => None,
        }
    }
}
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

    /// What `action` hands the vehicle over to, in words.
    pub fn end_words(self, action: EndAction) -> &'static str {
        match self.end_custom_mode(action) {
            Some(_) => action.words(),
            None => "GUIDED (holding the last reported position)",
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
        set_mode(target, main, sub)
    }

    /// The `custom_mode` an end action asks for (`None`: stay in the guided
    /// mode, holding).
    pub fn end_custom_mode(self, action: EndAction) -> Option<u32> {
        match (self, action) {
            (Self::Px4, EndAction::Hold) => {
                Some(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LOITER))
            }
            (Self::Px4, EndAction::Land) => {
                Some(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_LAND))
            }
            (Self::Px4, EndAction::Rtl) => {
                Some(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_RTL))
            }
            (Self::ArduPilot, EndAction::Hold) => None,
            (Self::ArduPilot, EndAction::Land) => Some(ARDUPILOT_MODE_LAND),
            (Self::ArduPilot, EndAction::Rtl) => Some(ARDUPILOT_MODE_RTL),
        }
    }

    /// `MAV_CMD_DO_SET_MODE` into `custom_mode`.
    pub fn set_custom_mode(self, target: Target, custom_mode: u32) -> MavMessage {
        match self {
            Self::Px4 => set_mode(target, (custom_mode >> 16) & 0xFF, custom_mode >> 24),
            Self::ArduPilot => set_mode(target, custom_mode, 0),
        }
    }

    /// Whether a heartbeat's `custom_mode` is `wanted` (PX4: main and sub
    /// mode bytes).
    pub fn is_mode(self, custom_mode: u32, wanted: u32) -> bool {
        match self {
            Self::Px4 => custom_mode & 0xFFFF_0000 == wanted & 0xFFFF_0000,
            Self::ArduPilot => custom_mode == wanted,
        }
    }
}

fn set_mode(target: Target, main: u32, sub: u32) -> MavMessage {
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

/// Ask for one `message_id` now (`MAV_CMD_REQUEST_MESSAGE`).
pub fn request_message(target: Target, message_id: u32) -> MavMessage {
    command(
        target,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [message_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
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

/// A companion computer's heartbeat (`MAV_TYPE_ONBOARD_CONTROLLER`, no
/// autopilot of its own).
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// What an autopilot's heartbeat says: its flavour, custom mode and
/// whether it is armed (`None`: not an autopilot this bridge flies — a GCS
/// or a companion sharing the id).
pub fn heartbeat_state(h: &HEARTBEAT_DATA) -> Option<(Flavour, u32, bool)> {
    let flavour = Flavour::of(h.autopilot)?;
    let armed = h
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
    Some((flavour, h.custom_mode, armed))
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
