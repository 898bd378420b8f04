//! The decision loop: one [`Controller::step`] per period of vehicle time,
//! its setpoint streamed until the next, and supervision:
//!
//! - a decision is taken on the first position report at or after each step
//!   boundary, with a target report as recent as it (waiting up to
//!   `target_wait_ms` for one; an older report is none); no position within `stale_ms` after the
//!   boundary → Hold at the last *reported* position;
//! - no target report for `target_lost_ms` → Hold at the last reported
//!   position until one comes (the search-space exploration runs only
//!   inside that window, as ArduPilot's `FOLL_TIMEOUT` bounds Follow);
//! - a target report outside the geofence → the controller holds at the
//!   edge until one comes back inside ([`HoldReason::TargetOutsideWorld`]);
//! - each change into or out of a hold for the target is a notice: said as
//!   progress and kept in the log;
//! - nothing valid from the vehicle for the heartbeat-loss time → stop
//!   commanding (the autopilot's own failsafe takes over);
//! - the vehicle rebooted (its clock went back, confirmed) → stop;
//! - the mode leaves OFFBOARD/GUIDED (pilot, GCS, failsafe) or the vehicle
//!   disarms → yield at once: stop streaming and never switch back;
//! - all steps flown → hand the vehicle over (`EndAction`), confirmed,
//!   before the stream stops.

use crate::endpoint::LinkStats;
pub use crate::schedule::FlightConfig;
use crate::session::{Session, SessionError};
use crate::setpoint::Stream;
use crate::telemetry::TelemetryStats;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Controller, HoldReason, Observation};
use firmware_core::safety::Command;
use std::fmt;
use std::time::Duration;

/// Why the bridge held.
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

/// How the flight ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlightEnd {
    /// All steps flown.
    Completed,
    /// Someone else changed the mode; the bridge stopped commanding.
    Yielded {
        /// The mode the heartbeat showed.
        custom_mode: u32,
    },
    /// The vehicle disarmed.
    Disarmed,
    /// Nothing valid from the vehicle for the heartbeat-loss time; the
    /// bridge stopped commanding.
    HeartbeatLost,
    /// The vehicle's clock went back (confirmed): it rebooted.
    VehicleRebooted,
}

impl fmt::Display for FlightEnd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Completed => f.write_str("completed: every step flown"),
            Self::Yielded { custom_mode } => write!(
                f,
                "yielded: the mode changed to {custom_mode:#x} (pilot, GCS or failsafe); the bridge stopped commanding"
            ),
            Self::Disarmed => f.write_str("stopped: the vehicle disarmed"),
            Self::HeartbeatLost => f.write_str(
                "stopped: nothing heard from the vehicle for the heartbeat-loss time; its own failsafe applies",
            ),
            Self::VehicleRebooted => f.write_str("stopped: the vehicle rebooted (its clock went back)"),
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
    /// Setpoints sent during the flight.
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

/// Flies `config.steps` steps from `start` (the position `take_control`
/// returned) with `controller`.
pub fn fly(
    session: &mut Session,
    controller: &mut Controller<'_>,
    start: [f32; 3],
    config: FlightConfig,
) -> Result<FlightLog, SessionError> {
    let clock = session.clock().clone();
    let wall0 = clock.now();
    let sent0 = session.setpoints_sent();
    let reboots0 = session.telemetry.stats.reboots;
    let flavour = session
        .vehicle()
        .map(|v| v.flavour)
        .ok_or(SessionError::HeartbeatLost)?;
    session.stream_setpoint(Some(Stream::Hold(start)))?;
    let settle_until = session.vehicle_now_ms() + config.settle_ms;
    let mut boundary = None::<u64>;
    let mut used_fix = None::<u64>;
    let mut steps = Vec::with_capacity(config.steps as usize + 1);
    let mut first_ms = None::<u64>;
    let mut lost_hold = None::<[f32; 3]>;
    let mut notices = Vec::new();
    let mut target_hold = None::<Hold>;
    let end = loop {
        session.pump(Duration::from_millis(5))?;
        if session.heartbeat_lost() {
            break FlightEnd::HeartbeatLost;
        }
        let t = &session.telemetry;
        if t.stats.reboots > reboots0 {
            break FlightEnd::VehicleRebooted;
        }
        if let Some(v) = t.vehicle {
            if !flavour.is_guided(v.custom_mode) {
                break FlightEnd::Yielded {
                    custom_mode: v.custom_mode,
                };
            }
            if !v.armed {
                break FlightEnd::Disarmed;
            }
        }
        let fix = t.position;
        let clock_ms = session.vehicle_now_ms();
        let next = match boundary {
            Some(b) => b,
            None => match fix {
                Some(f) if f.time_ms >= settle_until => {
                    boundary = Some(f.time_ms);
                    first_ms = Some(f.time_ms);
                    f.time_ms
                }
                _ => continue,
            },
        };
        let step = steps.len() as u32;
        let fresh = fix.filter(|f| f.time_ms >= next && used_fix != Some(f.time_ms));
        let last_report = session.telemetry.position.map(|p| p.enu);
        if let Some(f) = fresh {
            // A target report from before the fix's own report period shows
            // the target a step ago (its newer reports were lost or are
            // late): wait a little for a newer one, then decide with what
            // there is.
            let behind = session
                .telemetry
                .target
                .is_some_and(|r| config.is_behind(r.time_ms, f.time_ms));
            if behind && clock_ms < next + config.target_wait_ms {
                continue;
            }
        }
        let entry = if let Some(f) = fresh {
            used_fix = Some(f.time_ms);
            let target_report = session.telemetry.target;
            let target = target_report
                .filter(|r| !config.is_behind(r.time_ms, f.time_ms))
                .map(|r| [r.enu[0], r.enu[1]]);
            let lost = target_report
                .is_none_or(|r| clock_ms.saturating_sub(r.time_ms) > config.target_lost_ms)
                && f.time_ms >= first_ms.unwrap_or(0) + config.target_lost_ms;
            let mut log = StepLog {
                step,
                time_ms: f.time_ms,
                uav: f.enu,
                target,
                command: None,
                hold: None,
                q: [f32::NAN; ACTION_COUNT],
                target_visible: false,
            };
            if step == config.steps {
                // The last boundary: nothing more to fly.
            } else if lost {
                // One hold point for the whole loss: re-planting it at each
                // new report would let wind walk the vehicle away.
                let at = *lost_hold.get_or_insert(f.enu);
                session.stream_setpoint(Some(Stream::Hold(at)))?;
                log.command = Some(Command::Hold);
                log.hold = Some(Hold::TargetLost);
            } else {
                lost_hold = None;
                let d = controller.step(f.time_ms, &Observation { uav: f.enu, target });
                let setpoint = d
                    .setpoint
                    .map_or(f.enu, |p| [p.horizontal().x, p.horizontal().y, p.z()]);
                let step = config
                    .shaping
                    .step(f.enu, setpoint, f.time_ms, config.period_ms);
                session.stream_setpoint(Some(step))?;
                log.command = Some(d.command);
                log.hold = d.hold_reason.map(Hold::Controller);
                log.q = d.q;
                log.target_visible = d.target_visible;
            }
            log
        } else if clock_ms >= next + config.stale_ms {
            // Hold where the vehicle last said it was, not where the last
            // decision was taken.
            let hold_at = last_report.unwrap_or(start);
            session.stream_setpoint(Some(Stream::Hold(hold_at)))?;
            StepLog {
                step,
                time_ms: clock_ms,
                uav: hold_at,
                target: None,
                command: (step < config.steps).then_some(Command::Hold),
                hold: Some(Hold::StaleTelemetry),
                q: [f32::NAN; ACTION_COUNT],
                target_visible: false,
            }
        } else {
            continue;
        };
        if let Some(line) = notice(&entry, &mut target_hold, controller, &config) {
            session.say(&line);
            notices.push(line);
        }
        steps.push(entry);
        boundary = Some(next + config.period_ms);
        if step >= config.steps {
            break FlightEnd::Completed;
        }
    };
    let hand_over = if end == FlightEnd::Completed {
        Some(session.hand_over(config.on_end).map_err(|e| e.to_string()))
    } else {
        // Yield or loss: stop commanding at once, do not fight whoever
        // (or whatever failsafe) took over.
        session.stream_setpoint(None)?;
        None
    };
    let last_ms = steps.last().map_or(0, |s| s.time_ms);
    Ok(FlightLog {
        steps,
        end,
        setpoints_sent: session.setpoints_sent() - sent0,
        vehicle_ms: last_ms.saturating_sub(first_ms.unwrap_or(last_ms)),
        wall: clock.now().saturating_duration_since(wall0),
        link: session.endpoint().stats(),
        telemetry: session.telemetry.stats,
        hand_over,
        notices,
    })
}

/// The notice for `entry` when it changes whether the flight holds for the
/// target (`held`: the hold it was in).
fn notice(
    entry: &StepLog,
    held: &mut Option<Hold>,
    controller: &Controller<'_>,
    config: &FlightConfig,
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
            config.target_lost_ms as f64 / 1000.0
        ),
        Some(_) => {
            let fence = controller.geofence();
            let (lo, hi) = (fence.min(), fence.max());
            let [tx, ty] = entry.target.unwrap_or([f32::NAN; 2]);
            format!(
                "step {step}: the target ({tx:.1}, {ty:.1}) is outside the world's extent \
                 [{:.0}, {:.0}] × [{:.0}, {:.0}] m; holding at ({x:.1}, {y:.1}, {z:.1}) until it comes back",
                lo.x, hi.x, lo.y, hi.y
            )
        }
        None => format!("step {step}: the target is back; following it"),
    })
}
