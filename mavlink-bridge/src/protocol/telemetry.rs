//! The vehicle's clock as the companion sees it, and the counts of what
//! telemetry refused. `no_std`, integers only (no soft-float on the MCU).
//!
//! Everything the flight does is timed by the vehicle's `time_boot_ms` (a
//! SITL may run faster than real time), extrapolated between position
//! reports by the rate the vehicle's clock has been seen to run at against
//! the companion's own: a real autopilot measures 1, a SITL at 20× 20.
//!
//! A stamp is plausible if it lies within twice the advance the measured
//! rate predicts since the last one, plus a second. A single implausible
//! stamp (a corrupted or forged frame, `u32::MAX`) is dropped; if the next
//! stamp agrees with it, the vehicle's clock really moved (a reboot, or a
//! SITL that jumped) and the clock follows, so no stamp can latch it.

/// A stamp further back than this (vehicle ms) is a reboot, not reordering.
pub const REBOOT_BACKSTEP_MS: u64 = 1000;
/// Slack on top of twice the expected advance before a stamp is a jump, ms.
pub const JUMP_SLACK_MS: u64 = 1000;
/// Companion time the rate is measured over before it is used, ms.
pub const RATE_SPAN_MS: u64 = 200;
/// The measured rate is kept within `1/MAX_RATE ..= MAX_RATE`.
pub const MAX_RATE: u64 = 1000;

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

/// A vehicle stamp and the companion time it arrived, ms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Seen {
    vehicle: u64,
    local: u64,
}

/// The vehicle's clock, estimated from `time_boot_ms` stamps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VehicleClock {
    first: Option<Seen>,
    last: Option<Seen>,
    candidate: Option<Seen>,
}

impl VehicleClock {
    /// A clock that has seen no stamp.
    pub const fn new() -> Self {
        Self {
            first: None,
            last: None,
            candidate: None,
        }
    }

    /// Vehicle ms per companion ms as `(vehicle, local)` (1:1 until
    /// [`RATE_SPAN_MS`] of reports have been seen).
    pub fn rate(&self) -> (u64, u64) {
        match (self.first, self.last) {
            (Some(a), Some(b)) if b.local >= a.local + RATE_SPAN_MS && b.vehicle > a.vehicle => {
                let (v, l) = (b.vehicle - a.vehicle, b.local - a.local);
                (
                    v.min(l.saturating_mul(MAX_RATE)),
                    l.min(v.saturating_mul(MAX_RATE)),
                )
            }
            _ => (1, 1),
        }
    }

    /// `local_ms` of companion time as vehicle time.
    fn advance(&self, local_ms: u64) -> u64 {
        let (v, l) = self.rate();
        local_ms
            .saturating_mul(v)
            .checked_div(l)
            .unwrap_or(local_ms)
    }

    /// `vehicle_ms` of vehicle time as companion time, never longer than
    /// `vehicle_ms` itself (a slow vehicle does not stretch the waits).
    pub fn local_ms(&self, vehicle_ms: u64) -> u64 {
        let (v, l) = self.rate();
        if v <= l {
            vehicle_ms
        } else {
            vehicle_ms
                .saturating_mul(l)
                .checked_div(v)
                .unwrap_or(vehicle_ms)
        }
    }

    fn plausible_advance_ms(&self, since: u64, now: u64) -> u64 {
        let (v, l) = self.rate();
        let elapsed = now.saturating_sub(since);
        let fast = if v > l {
            self.advance(elapsed)
        } else {
            elapsed
        };
        fast.saturating_mul(2).saturating_add(JUMP_SLACK_MS)
    }

    /// Takes a stamp received at companion time `now`.
    pub fn observe(&mut self, time_boot_ms: u32, now: u64) -> Stamp {
        let seen = Seen {
            vehicle: u64::from(time_boot_ms),
            local: now,
        };
        let Some(last) = self.last else {
            self.first = Some(seen);
            self.last = Some(seen);
            return Stamp::Accepted;
        };
        let t = seen.vehicle;
        if t >= last.vehicle && t - last.vehicle <= self.plausible_advance_ms(last.local, now) {
            self.last = Some(seen);
            self.candidate = None;
            return Stamp::Accepted;
        }
        if t < last.vehicle && last.vehicle - t <= REBOOT_BACKSTEP_MS {
            return Stamp::Late;
        }
        let confirmed = self.candidate.is_some_and(|c| {
            t >= c.vehicle && t - c.vehicle <= self.plausible_advance_ms(c.local, now)
        });
        if !confirmed {
            self.candidate = Some(seen);
            return Stamp::Implausible;
        }
        self.first = Some(seen);
        self.last = Some(seen);
        self.candidate = None;
        if t < last.vehicle {
            Stamp::Rebooted
        } else {
            Stamp::Resynced
        }
    }

    /// The vehicle's time at companion time `now`, ms (`None` before the
    /// first stamp).
    pub fn now_ms(&self, now: u64) -> Option<u64> {
        let last = self.last?;
        Some(last.vehicle + self.advance(now.saturating_sub(last.local)))
    }
}

/// Counts of what telemetry refused.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    /// Vehicle stamps dropped as implausible.
    pub implausible_stamps: u32,
    /// Vehicle stamps dropped as reordered.
    pub late_stamps: u32,
    /// Vehicle reboots seen.
    pub reboots: u32,
    /// Acks refused (addressed to another system or component).
    pub acks_not_for_us: u32,
    /// Global target reports dropped: no origin known yet.
    pub target_without_origin: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_follows_a_fast_vehicle() {
        let mut c = VehicleClock::new();
        assert_eq!(c.now_ms(0), None);
        // 10× real time: 1000 vehicle ms per 100 companion ms, for a second.
        for i in 0..=10u32 {
            assert_eq!(c.observe(i * 1000, u64::from(i) * 100), Stamp::Accepted);
        }
        assert_eq!(c.rate(), (10_000, 1000));
        assert_eq!(c.now_ms(1050), Some(10_500));
        assert_eq!(c.local_ms(1000), 100);
    }

    #[test]
    fn one_stamp_from_the_far_future_is_dropped_and_does_not_latch() {
        let mut c = VehicleClock::new();
        assert_eq!(c.observe(1000, 0), Stamp::Accepted);
        assert_eq!(c.observe(u32::MAX, 50), Stamp::Implausible);
        assert_eq!(c.observe(1100, 100), Stamp::Accepted);
        assert_eq!(c.now_ms(100), Some(1100));
        // Two stamps that agree move the clock: the vehicle really jumped.
        assert_eq!(c.observe(900_000, 150), Stamp::Implausible);
        assert_eq!(c.observe(900_050, 200), Stamp::Resynced);
    }

    #[test]
    fn a_confirmed_step_back_is_a_reboot_a_small_one_is_reordering() {
        let mut c = VehicleClock::new();
        assert_eq!(c.observe(60_000, 0), Stamp::Accepted);
        assert_eq!(c.observe(59_950, 10), Stamp::Late);
        assert_eq!(c.observe(20, 20), Stamp::Implausible);
        assert_eq!(c.observe(70, 70), Stamp::Rebooted);
        assert_eq!(c.observe(120, 120), Stamp::Accepted);
    }

    #[test]
    fn a_slow_vehicle_does_not_stretch_the_waits() {
        let mut c = VehicleClock::new();
        for i in 0..=10u32 {
            assert_eq!(c.observe(i * 50, u64::from(i) * 100), Stamp::Accepted);
        }
        assert_eq!(c.rate(), (500, 1000));
        assert_eq!(c.local_ms(1000), 1000);
    }
}
