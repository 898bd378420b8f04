//! What the bridge knows of the vehicle and the target, and the vehicle's
//! clock. Everything is timed by the vehicle's `time_boot_ms` (a SITL may run
//! faster than real time), extrapolated between messages by the rate the
//! vehicle's clock has been seen to run at against the wall.

use crate::autopilot::Flavour;
use crate::frame::enu_from_ned;
use crate::wire::Frame;
use crate::MavMessage;
use mavlink::dialects::common::{MavCmd, MavModeFlag, MavResult};
use std::time::Instant;

/// The vehicle's clock, estimated from `time_boot_ms` stamps.
#[derive(Clone, Copy, Debug)]
pub struct VehicleClock {
    first: Option<(u64, Instant)>,
    last: Option<(u64, Instant)>,
}

impl Default for VehicleClock {
    fn default() -> Self {
        Self::new()
    }
}

impl VehicleClock {
    /// A clock that has seen no stamp.
    pub fn new() -> Self {
        Self {
            first: None,
            last: None,
        }
    }

    /// Records a stamp received now.
    pub fn observe(&mut self, time_boot_ms: u32, now: Instant) {
        let t = u64::from(time_boot_ms);
        if self.last.is_some_and(|(last, _)| t < last) {
            // The vehicle rebooted: start over.
            self.first = None;
        }
        if self.first.is_none() {
            self.first = Some((t, now));
        }
        self.last = Some((t, now));
    }

    /// Vehicle milliseconds per wall millisecond (1 until measurable).
    pub fn rate(&self) -> f64 {
        match (self.first, self.last) {
            (Some((t0, w0)), Some((t1, w1))) => {
                let wall = (w1 - w0).as_secs_f64() * 1000.0;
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

/// Telemetry from the vehicle and the target.
#[derive(Clone, Debug)]
pub struct Telemetry {
    /// The target's system id.
    pub target_system: u8,
    /// The vehicle, once a heartbeat came.
    pub vehicle: Option<VehicleStatus>,
    /// Vehicle time of its last heartbeat, ms; wall time of anything heard.
    pub last_heartbeat_ms: Option<u64>,
    /// Wall time anything was last heard from the vehicle.
    pub last_heard: Option<Instant>,
    /// The vehicle's last position.
    pub position: Option<Fix>,
    /// The target's last position (stamped with the vehicle clock at receipt).
    pub target: Option<Fix>,
    /// Acks not yet taken.
    pub acks: Vec<Ack>,
    /// The vehicle clock.
    pub clock: VehicleClock,
}

impl Telemetry {
    /// Nothing heard yet; the target speaks as `target_system`.
    pub fn new(target_system: u8) -> Self {
        Self {
            target_system,
            vehicle: None,
            last_heartbeat_ms: None,
            last_heard: None,
            position: None,
            target: None,
            acks: Vec::new(),
            clock: VehicleClock::new(),
        }
    }

    /// Takes in one frame received at `now`.
    pub fn update(&mut self, frame: &Frame, now: Instant) {
        let Ok(system) = u8::try_from(frame.header.system_id) else {
            return;
        };
        let from_vehicle = self.vehicle.is_some_and(|v| v.system == system);
        match &frame.message {
            MavMessage::HEARTBEAT(h) => {
                let Some(flavour) = Flavour::of(h.autopilot) else {
                    return;
                };
                if system == self.target_system {
                    // A target rover may run an autopilot too; it is not ours.
                    return;
                }
                if self.vehicle.is_some() && !from_vehicle {
                    return;
                }
                self.vehicle = Some(VehicleStatus {
                    system,
                    component: frame.header.component_id,
                    flavour,
                    custom_mode: h.custom_mode,
                    armed: h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                });
                self.last_heartbeat_ms = self.clock.now_ms(now).or(Some(0));
                self.last_heard = Some(now);
            }
            MavMessage::LOCAL_POSITION_NED(p) if system == self.target_system => {
                if let Some(time_ms) = self.clock.now_ms(now) {
                    self.target = Some(Fix {
                        time_ms,
                        enu: enu_from_ned([p.x, p.y, p.z]),
                    });
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) if from_vehicle => {
                self.clock.observe(p.time_boot_ms, now);
                self.last_heard = Some(now);
                self.position = Some(Fix {
                    time_ms: u64::from(p.time_boot_ms),
                    enu: enu_from_ned([p.x, p.y, p.z]),
                });
            }
            MavMessage::COMMAND_ACK(a) if from_vehicle => {
                self.last_heard = Some(now);
                self.acks.push(Ack {
                    command: a.command,
                    result: a.result,
                });
            }
            _ => {}
        }
    }

    /// Takes the first ack for `command`.
    pub fn take_ack(&mut self, command: MavCmd) -> Option<Ack> {
        let i = self.acks.iter().position(|a| a.command == command)?;
        Some(self.acks.remove(i))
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
            c.observe(i * 1000, w0 + Duration::from_millis(u64::from(i) * 100));
        }
        assert!((c.rate() - 10.0).abs() < 1e-9);
        let later = w0 + Duration::from_millis(1050);
        assert_eq!(c.now_ms(later), Some(10_500));
        // A reboot resets the estimate.
        c.observe(5, later);
        assert_eq!(c.rate(), 1.0);
    }
}
