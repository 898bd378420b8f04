//! The decision loop's timing, in vehicle time: one decision per period,
//! and how long to wait for telemetry at each boundary. Shared by the
//! host's flight loop and the companion's.

use crate::protocol::autopilot::EndAction;
use crate::protocol::setpoint::Shaping;

/// The loop's timing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlightConfig {
    /// Steps to fly (the simulator's episode length).
    pub steps: u32,
    /// Vehicle ms per step (the simulator's step: `step_m` at this period is
    /// the UAV's speed).
    pub period_ms: u64,
    /// A boundary without telemetry for this long → Hold.
    pub stale_ms: u64,
    /// Vehicle ms to wait at the start position before the first decision.
    pub settle_ms: u64,
    /// No target report for this long → Hold (vehicle ms).
    pub target_lost_ms: u64,
    /// A target report more than this older than the position fix is from
    /// an earlier report period (vehicle ms), and the step decides without
    /// a report: the target of a step ago given as now's would show the
    /// track a wrong velocity, which the dead-reckoned estimate follows.
    pub target_align_ms: u64,
    /// How long after the boundary to wait for a target report as recent as
    /// the fix before deciding without one (vehicle ms).
    pub target_wait_ms: u64,
    /// What to do with the vehicle when all steps are flown.
    pub on_end: EndAction,
    /// How each decision's step is streamed to the position controller.
    pub shaping: Shaping,
}

impl FlightConfig {
    /// A target report stamped `report_ms` is from an earlier report period
    /// than the position fix stamped `fix_ms` (more than `target_align_ms`
    /// older): the bridge waits for a newer one, then decides without it.
    pub fn is_behind(&self, report_ms: u64, fix_ms: u64) -> bool {
        report_ms.saturating_add(self.target_align_ms) < fix_ms
    }
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            steps: 500,
            period_ms: 1000,
            stale_ms: 500,
            settle_ms: 100,
            target_lost_ms: 10_000,
            // One report period at 20 Hz; three more periods to wait.
            target_align_ms: 50,
            target_wait_ms: 150,
            on_end: EndAction::Hold,
            shaping: Shaping::PositionOnly,
        }
    }
}
