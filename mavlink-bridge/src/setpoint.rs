//! A decision's setpoint as `SET_POSITION_TARGET_LOCAL_NED`: frame
//! `MAV_FRAME_LOCAL_NED`, position only (velocity, acceleration, yaw and yaw
//! rate ignored), so the autopilot's own position controller flies the step.

use crate::autopilot::Target;
use crate::frame::ned_from_enu;
use crate::MavMessage;
use mavlink::dialects::common::{
    MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

/// Everything but x, y, z ignored.
pub fn position_only() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// A position setpoint at `enu` (east, north, up; metres) for `target`,
/// stamped with the vehicle's `time_boot_ms`.
pub fn position_target(target: Target, time_boot_ms: u32, enu: [f32; 3]) -> MavMessage {
    let [x, y, z] = ned_from_enu(enu);
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x,
        y,
        z,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: position_only(),
        target_system: target.system,
        target_component: target.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The ENU position a setpoint asks for, if it is a position-only
/// `LOCAL_NED` setpoint (what the SITL vehicle honours).
pub fn requested_enu(m: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<[f32; 3]> {
    let ignores_position = m.type_mask.intersects(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    );
    let finite = m.x.is_finite() && m.y.is_finite() && m.z.is_finite();
    (m.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED && !ignores_position && finite)
        .then(|| crate::frame::enu_from_ned([m.x, m.y, m.z]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_enu_setpoint_goes_out_as_ned_position_only() {
        let t = Target {
            system: 1,
            component: 1,
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) =
            position_target(t, 1234, [10.0, 20.0, 15.0])
        else {
            panic!("wrong message")
        };
        assert_eq!((m.x, m.y, m.z), (20.0, 10.0, -15.0));
        assert_eq!(m.type_mask.bits(), 0b1101_1111_1000);
        assert_eq!(m.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(requested_enu(&m), Some([10.0, 20.0, 15.0]));
    }
}

/// When the next setpoint of a stream is due, in vehicle ms: on schedule
/// rather than drifting by each send's lateness, from now rather than a
/// burst after a stall, and stamps that never step back.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SendSchedule {
    next_ms: u64,
    last_stamp_ms: u32,
}

impl SendSchedule {
    /// Makes the next look due at once (the setpoint changed).
    pub fn now(&mut self) {
        self.next_ms = 0;
    }

    /// When the next send is due.
    pub fn next_ms(&self) -> u64 {
        self.next_ms
    }

    /// At vehicle time `now_ms`, with sends every `period_ms`: the stamp to
    /// send with, if a send is due.
    pub fn due(&mut self, now_ms: u64, period_ms: u64) -> Option<u32> {
        if now_ms < self.next_ms {
            return None;
        }
        let period = period_ms.max(1);
        self.next_ms = if self.next_ms + period > now_ms {
            self.next_ms + period
        } else {
            now_ms + period
        };
        let stamp = (now_ms as u32).max(self.last_stamp_ms);
        self.last_stamp_ms = stamp;
        Some(stamp)
    }
}
