//! What the bridge knows of the vehicle and the target, and the vehicle's
//! clock. Everything is timed by the vehicle's `time_boot_ms` (a SITL may run
//! faster than real time), extrapolated between messages by the rate the
//! vehicle's clock has been seen to run at against the bridge's own.
//!
//! Trust: only frames from the configured vehicle `(system, component)`
//! describe the vehicle, only frames from the target's system describe the
//! target, and only acks addressed to us (or to nobody, as MAVLink 1
//! autopilots send them) answer our commands. Stamps that do not fit the
//! vehicle's clock are dropped, never passed on (see [`VehicleClock`]).

use crate::autopilot::Flavour;
use crate::frame::enu_from_ned;
use crate::geodesy::LocalTangentPlane;
pub use crate::target::TargetSource;
use crate::target::{read_report, update_origin, TargetReport};
use crate::wire::Frame;
use crate::MavMessage;
use mavlink::dialects::common::{GpsFixType, MavCmd, MavResult};
use std::collections::VecDeque;
use std::time::Instant;

/// Acks kept for commands not yet waited on.
pub const MAX_PENDING_ACKS: usize = 8;
/// A stamp further back than this (vehicle ms) is a reboot, not reordering.
pub const REBOOT_BACKSTEP_MS: u64 = 1000;
/// Slack on top of twice the expected advance before a stamp is a jump, ms.
const JUMP_SLACK_MS: f64 = 1000.0;

/// What one `time_boot_ms` stamp did to the clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stamp {
    /// It fits: the clock moved on.
    Accepted,
    /// Slightly older than the last (a reordered datagram): dropped.
    Late,
    /// Far from where the clock should be, and not (yet) confirmed by a
    /// second stamp: dropped.
    Implausible,
    /// A second stamp confirmed the clock went back by more than
    /// [`REBOOT_BACKSTEP_MS`]: the vehicle rebooted; the clock starts over.
    Rebooted,
    /// A second stamp confirmed a jump forward: the clock re-anchors there.
    Resynced,
}

/// The vehicle's clock, estimated from `time_boot_ms` stamps.
///
/// A stamp is plausible if it lies within twice the advance the measured
/// rate predicts since the last one, plus a second. A single implausible
/// stamp (a corrupted or forged frame, `u32::MAX`) is dropped; if the next
/// stamp agrees with it, the vehicle's clock really moved (a reboot, or a
/// SITL that jumped) and the clock follows, so no stamp can latch it.
#[derive(Clone, Copy, Debug, Default)]
pub struct VehicleClock {
    first: Option<(u64, Instant)>,
    last: Option<(u64, Instant)>,
    candidate: Option<(u64, Instant)>,
}

impl VehicleClock {
    /// A clock that has seen no stamp.
    pub fn new() -> Self {
        Self::default()
    }

    fn plausible_advance_ms(&self, since: Instant, now: Instant) -> f64 {
        let wall_ms = now.saturating_duration_since(since).as_secs_f64() * 1000.0;
        wall_ms * self.rate().max(1.0) * 2.0 + JUMP_SLACK_MS
    }

    /// Takes a stamp received at `now`.
    pub fn observe(&mut self, time_boot_ms: u32, now: Instant) -> Stamp {
        let t = u64::from(time_boot_ms);
        let Some((last_t, last_w)) = self.last else {
            self.first = Some((t, now));
            self.last = Some((t, now));
            return Stamp::Accepted;
        };
        let fits = t >= last_t && ((t - last_t) as f64) <= self.plausible_advance_ms(last_w, now);
        if fits {
            self.last = Some((t, now));
            self.candidate = None;
            return Stamp::Accepted;
        }
        if t < last_t && last_t - t <= REBOOT_BACKSTEP_MS {
            return Stamp::Late;
        }
        let confirmed = self.candidate.is_some_and(|(ct, cw)| {
            t >= ct && ((t - ct) as f64) <= self.plausible_advance_ms(cw, now)
        });
        if !confirmed {
            self.candidate = Some((t, now));
            return Stamp::Implausible;
        }
        self.first = Some((t, now));
        self.last = Some((t, now));
        self.candidate = None;
        if t < last_t {
            Stamp::Rebooted
        } else {
            Stamp::Resynced
        }
    }

    /// Vehicle milliseconds per bridge millisecond (1 until measurable).
    pub fn rate(&self) -> f64 {
        match (self.first, self.last) {
            (Some((t0, w0)), Some((t1, w1))) => {
                let wall = w1.saturating_duration_since(w0).as_secs_f64() * 1000.0;
                if wall < 200.0 || t1 <= t0 {
                    1.0
                } else {
                    ((t1 - t0) as f64 / wall).clamp(0.05, 1000.0)
                }
            }
            _ => 1.0,
        }
    }

    /// The vehicle's time now, ms (`None` before the first stamp).
    pub fn now_ms(&self, now: Instant) -> Option<u64> {
        let (t, at) = self.last?;
        let wall_ms = now.saturating_duration_since(at).as_secs_f64() * 1000.0;
        Some(t + (wall_ms * self.rate()) as u64)
    }
}

/// The autopilot as its heartbeat describes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VehicleStatus {
    /// Its system id.
    pub system: u8,
    /// Its component id.
    pub component: u8,
    /// PX4 or ArduPilot.
    pub flavour: Flavour,
    /// `custom_mode`.
    pub custom_mode: u32,
    /// `MAV_MODE_FLAG_SAFETY_ARMED`.
    pub armed: bool,
}

/// A position report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    /// The vehicle's clock when it was taken (or received), ms.
    pub time_ms: u64,
    /// ENU metres.
    pub enu: [f32; 3],
}

/// A `COMMAND_ACK`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ack {
    /// The command acknowledged.
    pub command: MavCmd,
    /// Its result.
    pub result: MavResult,
}

/// Counts of what telemetry refused.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    /// Vehicle stamps dropped as implausible.
    pub implausible_stamps: u64,
    /// Vehicle stamps dropped as reordered.
    pub late_stamps: u64,
    /// Vehicle reboots seen.
    pub reboots: u64,
    /// Acks refused (addressed to another system or component).
    pub acks_not_for_us: u64,
    /// Acks dropped because [`MAX_PENDING_ACKS`] were waiting.
    pub acks_overflow: u64,
    /// Global target reports dropped: no origin known yet.
    pub target_without_origin: u64,
}

/// Telemetry from the vehicle and the target.
#[derive(Clone, Debug)]
pub struct Telemetry {
    /// Our identity (acks must be addressed to it).
    pub own: (u8, u8),
    /// The vehicle's `(system, component)`.
    pub vehicle_id: (u8, u8),
    /// The target's system id.
    pub target_system: u8,
    /// How the target's position arrives.
    pub target_source: TargetSource,
    /// The vehicle, once a heartbeat came.
    pub vehicle: Option<VehicleStatus>,
    /// Vehicle time anything valid was last heard from the vehicle, ms.
    pub last_heard_ms: Option<u64>,
    /// Bridge time anything valid was last heard from the vehicle.
    pub last_heard: Option<Instant>,
    /// The vehicle's last position.
    pub position: Option<Fix>,
    /// The vehicle's GPS fix type (progress while waiting for a position).
    pub gps_fix: Option<GpsFixType>,
    /// The vehicle's local-frame origin, once it said.
    pub origin: Option<LocalTangentPlane>,
    /// The target's last position (stamped with the vehicle clock at receipt).
    pub target: Option<Fix>,
    /// Acks not yet taken, oldest first.
    pub acks: VecDeque<Ack>,
    /// The vehicle clock.
    pub clock: VehicleClock,
    /// What was refused.
    pub stats: TelemetryStats,
}

impl Telemetry {
    /// Nothing heard yet.
    pub fn new(
        own: (u8, u8),
        vehicle_id: (u8, u8),
        target_system: u8,
        source: TargetSource,
    ) -> Self {
        Self {
            own,
            vehicle_id,
            target_system,
            target_source: source,
            vehicle: None,
            last_heard_ms: None,
            last_heard: None,
            position: None,
            gps_fix: None,
            origin: None,
            target: None,
            acks: VecDeque::new(),
            clock: VehicleClock::new(),
            stats: TelemetryStats::default(),
        }
    }

    /// Takes in one frame received at `now`.
    pub fn update(&mut self, frame: &Frame, now: Instant) {
        let Ok(system) = u8::try_from(frame.header.system_id) else {
            return;
        };
        if (system, frame.header.component_id) == self.vehicle_id {
            self.take_vehicle_message(&frame.message, now);
        } else if system == self.target_system {
            self.take_target_message(&frame.message, now);
        }
    }

    fn take_vehicle_message(&mut self, message: &MavMessage, now: Instant) {
        let (system, component) = self.vehicle_id;
        match message {
            MavMessage::HEARTBEAT(h) => {
                // A GCS or a companion sharing the id is not the autopilot.
                let Some((flavour, custom_mode, armed)) = crate::autopilot::heartbeat_state(h)
                else {
                    return;
                };
                self.vehicle = Some(VehicleStatus {
                    system,
                    component,
                    flavour,
                    custom_mode,
                    armed,
                });
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                match self.clock.observe(p.time_boot_ms, now) {
                    Stamp::Late => return self.stats.late_stamps += 1,
                    Stamp::Implausible => return self.stats.implausible_stamps += 1,
                    Stamp::Rebooted => self.stats.reboots += 1,
                    Stamp::Accepted | Stamp::Resynced => {}
                }
                self.position = Some(Fix {
                    time_ms: u64::from(p.time_boot_ms),
                    enu: enu_from_ned([p.x, p.y, p.z]),
                });
            }
            MavMessage::COMMAND_ACK(a) => {
                let to_us = (a.target_system == 0 || a.target_system == self.own.0)
                    && (a.target_component == 0 || a.target_component == self.own.1);
                if !to_us {
                    self.stats.acks_not_for_us += 1;
                } else {
                    if self.acks.len() >= MAX_PENDING_ACKS {
                        self.acks.pop_front();
                        self.stats.acks_overflow += 1;
                    }
                    self.acks.push_back(Ack {
                        command: a.command,
                        result: a.result,
                    });
                }
            }
            MavMessage::GPS_RAW_INT(g) => self.gps_fix = Some(g.fix_type),
            MavMessage::GPS_GLOBAL_ORIGIN(_) | MavMessage::HOME_POSITION(_) => {
                update_origin(&mut self.origin, message)
            }
            _ => {}
        }
        self.last_heard = Some(now);
        self.last_heard_ms = self.clock.now_ms(now);
    }

    fn take_target_message(&mut self, message: &MavMessage, now: Instant) {
        let Some(time_ms) = self.clock.now_ms(now) else {
            return;
        };
        match read_report(self.target_source, message, self.origin.as_ref()) {
            TargetReport::At(enu) => self.target = Some(Fix { time_ms, enu }),
            TargetReport::WithoutOrigin => self.stats.target_without_origin += 1,
            TargetReport::Ignored => {}
        }
    }

    /// Takes the first ack for `command`.
    pub fn take_ack(&mut self, command: MavCmd) -> Option<Ack> {
        let i = self.acks.iter().position(|a| a.command == command)?;
        self.acks.remove(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_clock_follows_a_fast_vehicle() {
        let w0 = Instant::now();
        let mut c = VehicleClock::new();
        assert_eq!(c.now_ms(w0), None);
        // 10× real time: 1000 vehicle ms per 100 wall ms, for a second.
        for i in 0..=10u32 {
            let s = c.observe(i * 1000, w0 + Duration::from_millis(u64::from(i) * 100));
            assert_eq!(s, Stamp::Accepted);
        }
        assert!((c.rate() - 10.0).abs() < 1e-9);
        let later = w0 + Duration::from_millis(1050);
        assert_eq!(c.now_ms(later), Some(10_500));
    }

    #[test]
    fn one_stamp_from_the_far_future_is_dropped_and_does_not_latch() {
        let w0 = Instant::now();
        let ms = |i: u64| w0 + Duration::from_millis(i);
        let mut c = VehicleClock::new();
        assert_eq!(c.observe(1000, ms(0)), Stamp::Accepted);
        assert_eq!(c.observe(u32::MAX, ms(50)), Stamp::Implausible);
        assert_eq!(c.observe(1100, ms(100)), Stamp::Accepted);
        assert_eq!(c.now_ms(ms(100)), Some(1100));
        // Two stamps that agree move the clock: the vehicle really jumped.
        assert_eq!(c.observe(900_000, ms(150)), Stamp::Implausible);
        assert_eq!(c.observe(900_050, ms(200)), Stamp::Resynced);
    }

    #[test]
    fn a_confirmed_step_back_is_a_reboot_a_small_one_is_reordering() {
        let w0 = Instant::now();
        let ms = |i: u64| w0 + Duration::from_millis(i);
        let mut c = VehicleClock::new();
        assert_eq!(c.observe(60_000, ms(0)), Stamp::Accepted);
        assert_eq!(c.observe(59_950, ms(10)), Stamp::Late);
        assert_eq!(c.observe(20, ms(20)), Stamp::Implausible);
        assert_eq!(c.observe(70, ms(70)), Stamp::Rebooted);
        assert_eq!(c.observe(120, ms(120)), Stamp::Accepted);
    }
}
