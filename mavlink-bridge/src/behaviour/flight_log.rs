//! The host's record of a flight, built from what the one flight machine
//! ([`crate::behaviour::companion`]) reports at each step boundary: the boundaries as
//! [`StepLog`]s, how it ended, the link's counts, and one notice line for
//! each change into or out of a hold for the target.

pub use crate::behaviour::companion::FlightEnd;
use crate::behaviour::companion::{Companion, VehicleState};
use crate::behaviour::decision_record::{BoundaryKind, DecisionRecord, OUTSIDE_WORLD_FLAG};
use crate::link::endpoint::LinkStats;
use crate::protocol::autopilot::EndAction;
use crate::protocol::telemetry::TelemetryStats;
use firmware_core::action::{Action, ACTION_COUNT};
use firmware_core::controller::{Decision, HoldReason};
use firmware_core::geometry::Geofence;
use firmware_core::safety::Command;
use std::fmt;
use std::time::Duration;

/// Why the flight held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hold {
    /// No fresh position report at the boundary.
    StaleTelemetry,
    /// No target report for `target_lost_ms`.
    TargetLost,
    /// The controller held.
    Controller(HoldReason),
}

/// One step boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLog {
    /// Step index (0: the start).
    pub step: u32,
    /// Vehicle time, ms.
    pub time_ms: u64,
    /// The vehicle's position (ENU), from its report.
    pub uav: [f32; 3],
    /// The target report passed to the controller.
    pub target: Option<[f32; 2]>,
    /// What was commanded (`None` at the last boundary: nothing more to fly).
    pub command: Option<Command>,
    /// Why it held, when it did.
    pub hold: Option<Hold>,
    /// The controller's Q-values (NaN when none ran).
    pub q: [f32; ACTION_COUNT],
    /// The controller saw the target.
    pub target_visible: bool,
}

impl StepLog {
    /// The boundary `record` reports; `decision` is the controller's answer
    /// at it, when the host has it (a companion's record carries only the
    /// outside-the-world hold among the controller's reasons).
    pub fn of(record: &DecisionRecord, decision: Option<&Decision>) -> Self {
        let hold = match record.kind {
            BoundaryKind::StaleTelemetry => Some(Hold::StaleTelemetry),
            BoundaryKind::TargetLost => Some(Hold::TargetLost),
            BoundaryKind::Decided => match decision {
                Some(d) => d.hold_reason.map(Hold::Controller),
                None if record.flags & OUTSIDE_WORLD_FLAG != 0 => {
                    Some(Hold::Controller(HoldReason::TargetOutsideWorld))
                }
                None => None,
            },
            BoundaryKind::Last => None,
        };
        Self {
            step: record.step,
            time_ms: u64::from(record.time_ms),
            uav: record.observation.uav,
            target: record.observation.target,
            command: record
                .command
                .map(|c| Action::from_index(usize::from(c)).map_or(Command::Hold, Command::Move)),
            hold,
            q: record.q,
            target_visible: record.flags & 1 != 0,
        }
    }
}

/// The record of a flight.
#[derive(Clone, Debug, PartialEq)]
pub struct FlightLog {
    /// One entry per step boundary.
    pub steps: Vec<StepLog>,
    /// How it ended.
    pub end: FlightEnd,
    /// Setpoints sent between the first boundary and the last.
    pub setpoints_sent: u64,
    /// Vehicle time flown, ms.
    pub vehicle_ms: u64,
    /// Wall time flown.
    pub wall: Duration,
    /// Frames decoded, refused and sent on the link.
    pub link: LinkStats,
    /// What telemetry refused.
    pub telemetry: TelemetryStats,
    /// How the vehicle was handed over after a completed flight: the mode,
    /// or why it was not confirmed.
    pub hand_over: Option<Result<&'static str, String>>,
    /// One line per change into or out of a hold for the target.
    pub notices: Vec<String>,
}

impl FlightLog {
    /// Setpoints per second of vehicle time.
    pub fn setpoint_rate_hz(&self) -> f64 {
        if self.vehicle_ms == 0 {
            0.0
        } else {
            self.setpoints_sent as f64 * 1000.0 / self.vehicle_ms as f64
        }
    }
}

/// Progress lines for long waits and the flight's notices.
pub struct Progress(Box<dyn FnMut(&str) + Send>);

impl Progress {
    /// Calls `f` with each line.
    pub fn new(f: impl FnMut(&str) + Send + 'static) -> Self {
        Self(Box::new(f))
    }
}

impl fmt::Debug for Progress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Progress(..)")
    }
}

/// What the host keeps of a flight as it goes: every record, as a step
/// log with the controller's answer where the host has it, the decision
/// loop's setpoints, and the notices (said as progress too).
#[derive(Debug)]
pub struct Recorder {
    progress: Option<Progress>,
    records: Vec<DecisionRecord>,
    steps: Vec<StepLog>,
    flight_setpoints: u64,
    held: Option<Hold>,
    notices: Vec<String>,
}

impl Recorder {
    /// Nothing recorded yet; lines go to `progress`.
    pub fn new(progress: Option<Progress>) -> Self {
        Self {
            progress,
            records: Vec::new(),
            steps: Vec::new(),
            flight_setpoints: 0,
            held: None,
            notices: Vec::new(),
        }
    }

    /// One progress line (nothing without a sink).
    pub fn say(&mut self, line: &str) {
        if let Some(p) = &mut self.progress {
            (p.0)(line);
        }
    }

    /// The boundary `record` reports; `decision` is the controller's answer
    /// at it, when it decided. A change of hold for the target is a notice.
    pub fn record(
        &mut self,
        record: &DecisionRecord,
        decision: Option<Decision>,
        fence: Option<&Geofence>,
        target_lost_ms: u64,
    ) {
        let decision = decision.filter(|_| record.kind == BoundaryKind::Decided);
        let step = StepLog::of(record, decision.as_ref());
        self.records.push(*record);
        self.steps.push(step);
        if let Some(line) = notice(&step, &mut self.held, fence, target_lost_ms) {
            self.say(&line);
            self.notices.push(line);
        }
    }

    /// A setpoint went out; it counts if the decision loop is running
    /// (from the first boundary to the last).
    pub fn setpoint_sent(&mut self) {
        self.flight_setpoints += u64::from(in_flight(&self.records));
    }

    /// The records so far.
    pub fn records(&self) -> &[DecisionRecord] {
        &self.records
    }

    /// The boundaries so far.
    pub fn steps(&self) -> &[StepLog] {
        &self.steps
    }

    /// The log of a flight `companion` ended, over `link`, in `wall`.
    pub fn finish(&mut self, companion: &Companion, link: LinkStats, wall: Duration) -> FlightLog {
        let end = companion.end().unwrap_or(FlightEnd::HeartbeatLost);
        let hand_over = match end {
            FlightEnd::Completed { handed_over } => Some(hand_over_words(
                companion.vehicle(),
                companion.config().flight.on_end,
                handed_over,
            )),
            _ => None,
        };
        let first = self.steps.first().map_or(0, |s| s.time_ms);
        FlightLog {
            vehicle_ms: self
                .steps
                .last()
                .map_or(0, |s| s.time_ms.saturating_sub(first)),
            steps: std::mem::take(&mut self.steps),
            end,
            setpoints_sent: self.flight_setpoints,
            wall,
            link,
            telemetry: companion.stats(),
            hand_over,
            notices: std::mem::take(&mut self.notices),
        }
    }
}

/// Whether a setpoint sent after `records` belongs to the decision loop's
/// stream (from the first boundary to the last).
pub fn in_flight(records: &[DecisionRecord]) -> bool {
    records.last().is_some_and(|r| r.kind != BoundaryKind::Last)
}

/// The hand-over's mode in words, or why it was not confirmed.
fn hand_over_words(
    vehicle: Option<VehicleState>,
    action: EndAction,
    confirmed: bool,
) -> Result<&'static str, String> {
    let name = vehicle.map_or(action.words(), |v| v.flavour.end_words(action));
    if confirmed {
        return Ok(name);
    }
    let mode = vehicle.map_or(0, |v| v.custom_mode);
    Err(format!(
        "{name} not confirmed by the heartbeat (custom_mode {mode:#x})"
    ))
}

/// The notice for `entry` when it changes whether the flight holds for the
/// target (`held`: the hold it was in); `fence` is the world's extent.
fn notice(
    entry: &StepLog,
    held: &mut Option<Hold>,
    fence: Option<&Geofence>,
    target_lost_ms: u64,
) -> Option<String> {
    let now = match entry.hold {
        Some(h @ (Hold::TargetLost | Hold::Controller(HoldReason::TargetOutsideWorld))) => Some(h),
        // A decision: the target is followed again. Other holds (stale
        // telemetry, a masked step) say nothing of the target.
        None if entry.command.is_some() => None,
        _ => return None,
    };
    if now == *held {
        return None;
    }
    *held = now;
    let [x, y, z] = entry.uav;
    let step = entry.step;
    Some(match now {
        Some(Hold::TargetLost) => format!(
            "step {step}: no target report for {:.1} s; holding at ({x:.1}, {y:.1}, {z:.1}) until one comes",
            target_lost_ms as f64 / 1000.0
        ),
        Some(_) => {
            let [tx, ty] = entry.target.unwrap_or([f32::NAN; 2]);
            let extent = fence.map_or(String::new(), |f| {
                let (lo, hi) = (f.min(), f.max());
                format!(" [{:.0}, {:.0}] × [{:.0}, {:.0}] m", lo.x, hi.x, lo.y, hi.y)
            });
            format!(
                "step {step}: the target ({tx:.1}, {ty:.1}) is outside the world's extent{extent}; \
                 holding at ({x:.1}, {y:.1}, {z:.1}) until it comes back"
            )
        }
        None => format!("step {step}: the target is back; following it"),
    })
}
