//! What the setpoint stream asks of the vehicle, and the
//! `SET_POSITION_TARGET_LOCAL_NED` that says it (frame `MAV_FRAME_LOCAL_NED`).
//!
//! A decision is a step from where the vehicle is to the lattice point its
//! action names, to be flown within the decision period. How the stream
//! presents that step to the autopilot's position controller is the
//! [`Shaping`]:
//! - [`Shaping::PositionOnly`]: the step's end as a position target, the
//!   paper's setpoint. A real position controller flies it from a near
//!   standstill, slowing down as it gets close: PX4 and ArduPilot cover
//!   about half of a 5 m step in its second.
//! - [`Shaping::FeedForward`]: a reference that moves from the start to the
//!   end of the step at the step's speed, sent as position **and** velocity.
//!   Both autopilots add the velocity to their position loop's output (PX4
//!   `PositionControl::_positionControl`, ArduPilot `set_destination_posvel`),
//!   so the vehicle keeps the step's speed instead of braking at each
//!   setpoint.
//!
//! Everything here is `no_std`: the host bridge, the companion image and
//! the simulator's vehicle model use this one definition of a step.

use crate::protocol::autopilot::Target;
use crate::protocol::frame::ned_from_enu;
use crate::MavMessage;
use mavlink::dialects::common::{
    MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

/// How a decision's step is presented to the position controller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "std", serde(rename_all = "snake_case"))]
pub enum Shaping {
    /// The step's end, position only.
    #[default]
    PositionOnly,
    /// A reference moving along the step at its speed: position + velocity.
    FeedForward,
}

impl Shaping {
    /// The stream for a step from `from` to `to` (ENU metres) begun at
    /// vehicle time `start_ms` and lasting `duration_ms`.
    pub fn step(self, from: [f32; 3], to: [f32; 3], start_ms: u64, duration_ms: u64) -> Stream {
        match self {
            Shaping::PositionOnly => Stream::Hold(to),
            Shaping::FeedForward => Stream::Ramp {
                from,
                to,
                start_ms,
                duration_ms: duration_ms.max(1),
            },
        }
    }
}

/// What the setpoint stream flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stream {
    /// Go to and hold this point (ENU metres): take-off, holds, a
    /// position-only step.
    Hold([f32; 3]),
    /// Move from `from` to `to` at constant speed between `start_ms` and
    /// `start_ms + duration_ms` of vehicle time, then hold `to`.
    Ramp {
        /// Where the step starts, ENU metres.
        from: [f32; 3],
        /// Where it ends.
        to: [f32; 3],
        /// When it starts, vehicle ms.
        start_ms: u64,
        /// How long it lasts, ms (at least 1).
        duration_ms: u64,
    },
}

/// One setpoint: a position and, when the stream moves, its velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    /// ENU metres.
    pub position: [f32; 3],
    /// ENU m/s; `None` for a position-only setpoint.
    pub velocity: Option<[f32; 3]>,
}

impl Stream {
    /// The point the stream ends at.
    pub fn end(&self) -> [f32; 3] {
        match *self {
            Stream::Hold(p) => p,
            Stream::Ramp { to, .. } => to,
        }
    }

    /// The setpoint at vehicle time `now_ms`.
    pub fn reference(&self, now_ms: u64) -> Reference {
        match *self {
            Stream::Hold(position) => Reference {
                position,
                velocity: None,
            },
            Stream::Ramp {
                from,
                to,
                start_ms,
                duration_ms,
            } => {
                let elapsed = now_ms.saturating_sub(start_ms);
                let moving = elapsed < duration_ms;
                let s = if moving {
                    elapsed as f32 / duration_ms as f32
                } else {
                    1.0
                };
                let per_s = if moving {
                    1000.0 / duration_ms as f32
                } else {
                    0.0
                };
                let along = |a: f32, b: f32| (a + (b - a) * s, (b - a) * per_s);
                let (x, y, z) = (
                    along(from[0], to[0]),
                    along(from[1], to[1]),
                    along(from[2], to[2]),
                );
                let (position, velocity) = ([x.0, y.0, z.0], [x.1, y.1, z.1]);
                Reference {
                    position,
                    velocity: Some(velocity),
                }
            }
        }
    }
}

/// Everything but x, y, z ignored.
pub fn position_only() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | position_and_velocity()
}

/// Position and velocity used; acceleration, yaw and yaw rate ignored.
pub fn position_and_velocity() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// A position setpoint at `enu` (east, north, up; metres) for `target`,
/// stamped with the vehicle's `time_boot_ms`.
pub fn position_target(target: Target, time_boot_ms: u32, enu: [f32; 3]) -> MavMessage {
    setpoint_message(
        target,
        time_boot_ms,
        Reference {
            position: enu,
            velocity: None,
        },
    )
}

/// `reference` as a setpoint for `target`, stamped with the vehicle's
/// `time_boot_ms`: position only, or position and velocity.
pub fn setpoint_message(target: Target, time_boot_ms: u32, reference: Reference) -> MavMessage {
    let [x, y, z] = ned_from_enu(reference.position);
    let ([vx, vy, vz], type_mask) = match reference.velocity {
        Some(v) => (ned_from_enu(v), position_and_velocity()),
        None => ([0.0; 3], position_only()),
    };
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x,
        y,
        z,
        vx,
        vy,
        vz,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask,
        target_system: target.system,
        target_component: target.component,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// What a `LOCAL_NED` setpoint asks for, if it names a finite position
/// (what the SITL vehicle honours): its velocity too where it is used and
/// finite.
pub fn requested(m: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<Reference> {
    let ignores = |bits| m.type_mask.intersects(bits);
    let ignores_position = ignores(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    );
    let ignores_velocity = ignores(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    );
    let finite = m.x.is_finite() && m.y.is_finite() && m.z.is_finite();
    if m.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED || ignores_position || !finite {
        return None;
    }
    let velocity_finite = m.vx.is_finite() && m.vy.is_finite() && m.vz.is_finite();
    Some(Reference {
        position: crate::protocol::frame::enu_from_ned([m.x, m.y, m.z]),
        velocity: (!ignores_velocity && velocity_finite)
            .then(|| crate::protocol::frame::enu_from_ned([m.vx, m.vy, m.vz])),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Target = Target {
        system: 1,
        component: 1,
    };

    #[test]
    fn an_enu_setpoint_goes_out_as_ned_position_only() {
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) =
            position_target(T, 1234, [10.0, 20.0, 15.0])
        else {
            panic!("wrong message")
        };
        assert_eq!((m.x, m.y, m.z), (20.0, 10.0, -15.0));
        assert_eq!(m.type_mask.bits(), 0b1101_1111_1000);
        assert_eq!(m.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        let r = requested(&m).expect("a position");
        assert_eq!((r.position, r.velocity), ([10.0, 20.0, 15.0], None));
    }

    #[test]
    fn a_position_only_step_is_its_end() {
        let s = Shaping::PositionOnly.step([0.0; 3], [5.0, 0.0, 10.0], 100, 1000);
        assert_eq!(s, Stream::Hold([5.0, 0.0, 10.0]));
        assert_eq!(s.reference(600).velocity, None);
    }

    #[test]
    fn a_feed_forward_step_moves_at_its_speed_then_holds_its_end() {
        let s = Shaping::FeedForward.step([0.0, 0.0, 10.0], [5.0, 0.0, 15.0], 1000, 1000);
        let half = s.reference(1500);
        assert_eq!(half.position, [2.5, 0.0, 12.5]);
        assert_eq!(half.velocity, Some([5.0, 0.0, 5.0]));
        // Before its start it waits at the start; after its end it holds.
        assert_eq!(s.reference(0).position, [0.0, 0.0, 10.0]);
        let after = s.reference(2500);
        assert_eq!(after.position, [5.0, 0.0, 15.0]);
        assert_eq!(after.velocity, Some([0.0; 3]));
        assert_eq!(s.end(), [5.0, 0.0, 15.0]);
    }

    #[test]
    fn position_and_velocity_go_out_in_ned_and_come_back() {
        let r = Reference {
            position: [1.0, 2.0, 3.0],
            velocity: Some([4.0, 5.0, 6.0]),
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) = setpoint_message(T, 7, r) else {
            panic!("wrong message")
        };
        assert_eq!((m.vx, m.vy, m.vz), (5.0, 4.0, -6.0));
        assert_eq!(m.type_mask.bits(), 0b1101_1100_0000);
        assert_eq!(requested(&m), Some(r));
    }

    #[test]
    fn a_non_finite_velocity_is_not_followed() {
        let r = Reference {
            position: [1.0, 2.0, 3.0],
            velocity: Some([f32::NAN, 0.0, 0.0]),
        };
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) = setpoint_message(T, 7, r) else {
            panic!("wrong message")
        };
        assert_eq!(requested(&m).map(|r| r.velocity), Some(None));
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
