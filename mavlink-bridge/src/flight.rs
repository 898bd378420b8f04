//! The decision loop: one [`Controller::step`] per period of vehicle time,
//! its setpoint streamed until the next, and supervision:
//!
//! - a decision is taken on the first position report at or after each step
//!   boundary; none within `stale_ms` after the boundary → Hold at the last
//!   known position;
//! - the autopilot's heartbeat lost → stop commanding;
//! - the mode leaves OFFBOARD/GUIDED (pilot, GCS, failsafe) or the vehicle
//!   disarms → yield at once: stop streaming and never switch back.

use crate::session::{Session, SessionError};
use crate::wire::WireStats;
use firmware_core::action::ACTION_COUNT;
use firmware_core::controller::{Controller, HoldReason, Observation};
use firmware_core::safety::Command;
use std::time::{Duration, Instant};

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
    /// A target report older than this is no report.
    pub target_fresh_ms: u64,
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            steps: 500,
            period_ms: 1000,
            stale_ms: 500,
            settle_ms: 100,
            target_fresh_ms: 1000,
        }
    }
}

/// Why the bridge held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hold {
    /// No fresh position report at the boundary.
    StaleTelemetry,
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
    /// The autopilot's heartbeat stopped; the bridge stopped commanding.
    HeartbeatLost,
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
    /// Frames decoded and dropped on the link.
    pub wire: WireStats,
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
    let wall0 = Instant::now();
    let sent0 = session.setpoints_sent();
    let flavour = session
        .vehicle()
        .map(|v| v.flavour)
        .ok_or(SessionError::HeartbeatLost)?;
    session.stream_setpoint(Some(start))?;
    let now_ms = |s: &Session| s.telemetry.clock.now_ms(Instant::now()).unwrap_or(0);
    let settle_until = now_ms(session) + config.settle_ms;
    let mut boundary = None::<u64>;
    let mut used_fix = None::<u64>;
    let mut steps = Vec::with_capacity(config.steps as usize + 1);
    let mut hold_at = start;
    let mut first_ms = None::<u64>;
    let end = loop {
        session.pump(Duration::from_millis(5))?;
        let t = &session.telemetry;
        if session.heartbeat_lost() {
            break FlightEnd::HeartbeatLost;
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
        let clock = now_ms(session);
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
        let entry = if let Some(f) = fresh {
            used_fix = Some(f.time_ms);
            let target = session
                .telemetry
                .target
                .filter(|r| clock.saturating_sub(r.time_ms) <= config.target_fresh_ms)
                .map(|r| [r.enu[0], r.enu[1]]);
            hold_at = f.enu;
            if step == config.steps {
                StepLog {
                    step,
                    time_ms: f.time_ms,
                    uav: f.enu,
                    target,
                    command: None,
                    hold: None,
                    q: [f32::NAN; ACTION_COUNT],
                    target_visible: false,
                }
            } else {
                let d = controller.step(f.time_ms, &Observation { uav: f.enu, target });
                let setpoint = d
                    .setpoint
                    .map_or(f.enu, |p| [p.horizontal().x, p.horizontal().y, p.z()]);
                session.stream_setpoint(Some(setpoint))?;
                StepLog {
                    step,
                    time_ms: f.time_ms,
                    uav: f.enu,
                    target,
                    command: Some(d.command),
                    hold: d.hold_reason.map(Hold::Controller),
                    q: d.q,
                    target_visible: d.target_visible,
                }
            }
        } else if clock >= next + config.stale_ms {
            session.stream_setpoint(Some(hold_at))?;
            StepLog {
                step,
                time_ms: clock,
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
        steps.push(entry);
        boundary = Some(next + config.period_ms);
        if step >= config.steps {
            break FlightEnd::Completed;
        }
    };
    if end != FlightEnd::Completed {
        // Yield: stop commanding at once, do not fight whoever took over.
        session.stream_setpoint(None)?;
    }
    let last_ms = steps.last().map_or(0, |s| s.time_ms);
    Ok(FlightLog {
        steps,
        end,
        setpoints_sent: session.setpoints_sent() - sent0,
        vehicle_ms: last_ms.saturating_sub(first_ms.unwrap_or(last_ms)),
        wall: wall0.elapsed(),
        wire: session.endpoint().stats(),
    })
}
