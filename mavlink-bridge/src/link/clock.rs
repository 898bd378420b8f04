//! The bridge's own time: a monotonic clock for deadlines and supervision,
//! and the wall clock for signing timestamps and telemetry logs.
//!
//! Injected, as MAVSDK's `FakeTime` is, so that supervision (heartbeat loss,
//! stale telemetry, clock jumps) is tested to the millisecond with a
//! [`FakeClock`] and an in-memory peer instead of sockets and tolerances.

use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Where the bridge reads time.
pub trait Clock: Debug + Send + Sync {
    /// Monotonic time.
    fn now(&self) -> Instant;
    /// Microseconds since the Unix epoch (signing, `.tlog`).
    fn unix_micros(&self) -> u64;
}

/// The machine's clocks.
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn unix_micros(&self) -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
    }
}

/// A clock that moves only when told.
#[derive(Debug)]
pub struct FakeClock {
    origin: Instant,
    unix_origin_us: u64,
    elapsed_us: AtomicU64,
}

impl FakeClock {
    /// A fake clock at `unix_origin_us` on the wall.
    pub fn new(unix_origin_us: u64) -> Arc<Self> {
        Arc::new(Self {
            origin: Instant::now(),
            unix_origin_us,
            elapsed_us: AtomicU64::new(0),
        })
    }

    /// Moves time on by `d`.
    pub fn advance(&self, d: Duration) {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        self.elapsed_us.fetch_add(us, Ordering::SeqCst);
    }

    /// Time since the clock was made.
    pub fn elapsed(&self) -> Duration {
        Duration::from_micros(self.elapsed_us.load(Ordering::SeqCst))
    }
}

impl Clock for FakeClock {
    fn now(&self) -> Instant {
        self.origin + self.elapsed()
    }

    fn unix_micros(&self) -> u64 {
        self.unix_origin_us + self.elapsed_us.load(Ordering::SeqCst)
    }
}

/// The shared handle every layer holds.
pub type SharedClock = Arc<dyn Clock>;

/// The machine's clocks, shared.
pub fn system_clock() -> SharedClock {
    Arc::new(SystemClock)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fake_clock_moves_only_when_told() {
        let c = FakeClock::new(1_700_000_000_000_000);
        let t0 = c.now();
        assert_eq!(c.now(), t0);
        c.advance(Duration::from_millis(1500));
        assert_eq!(c.now() - t0, Duration::from_millis(1500));
        assert_eq!(c.unix_micros(), 1_700_000_001_500_000);
    }
}
