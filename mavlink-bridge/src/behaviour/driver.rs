//! The host's driver of the one flight machine: a link ([`Endpoint`]: the
//! routing table, signatures, the telemetry log) and a clock feeding the
//! no_std [`Companion`] every frame and a poll, and sending what it
//! returns. Nothing here decides anything about the flight: the rules,
//! waits and defaults are the companion's, and the Cortex-M4 image runs
//! the same machine. What the host adds: progress lines for long waits,
//! the flight log with its notices, and errors in words.

use crate::behaviour::companion::{
    Companion, CompanionConfig, CompanionError, FlightEnd, Output, Stage,
};
use crate::behaviour::decision_record::BoundaryKind;
use crate::behaviour::flight_log::{notice, FlightLog, StepLog};
use crate::link::endpoint::Endpoint;
use crate::MavMessage;
use firmware_core::controller::{Controller, Decision, Observation};
use firmware_core::geometry::Geofence;
use std::cell::Cell;
use std::fmt;
use std::io;
use std::time::{Duration, Instant};

/// Longest wait for a frame between two polls, wall.
const MAX_SLICE: Duration = Duration::from_millis(5);
/// A progress line every this long in one stage of the set-up.
const PROGRESS_EVERY: Duration = Duration::from_secs(5);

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

/// Why a flight could not be flown.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    /// The link failed.
    #[error("link: {0}")]
    Io(#[from] io::Error),
    /// The set-up failed; the text says why, in words.
    #[error("{text}")]
    SetUp {
        /// What failed.
        error: CompanionError,
        /// In words, with what was heard.
        text: String,
    },
}

/// The companion machine on a host link.
#[derive(Debug)]
pub struct Driver {
    endpoint: Endpoint,
    companion: Companion,
    t0: Instant,
    progress: Option<Progress>,
    stage: (Stage, Instant),
    /// The controller's answer at the boundary being reported.
    decided: Cell<Option<Decision>>,
    last_kind: Option<BoundaryKind>,
    steps: Vec<StepLog>,
    flight_setpoints: u64,
}

impl Driver {
    /// A flight of `steps` decisions from `altitude_m` above the start, on
    /// `endpoint`, by `config`'s rules.
    pub fn new(
        endpoint: Endpoint,
        config: CompanionConfig,
        steps: u32,
        altitude_m: f32,
        progress: Option<Progress>,
    ) -> Self {
        let t0 = endpoint.clock().now();
        Self {
            companion: Companion::new(config, steps, altitude_m, 0),
            endpoint,
            t0,
            progress,
            stage: (Stage::Connecting, t0),
            decided: Cell::new(None),
            last_kind: None,
            steps: Vec::new(),
            flight_setpoints: 0,
        }
    }

    /// The machine.
    pub fn companion(&self) -> &Companion {
        &self.companion
    }

    /// The machine, to change its shaping between two turns.
    pub fn companion_mut(&mut self) -> &mut Companion {
        &mut self.companion
    }

    /// The link (for its counts and routes).
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// The link, to flush its log.
    pub fn endpoint_mut(&mut self) -> &mut Endpoint {
        &mut self.endpoint
    }

    /// The boundaries reported so far.
    pub fn steps(&self) -> &[StepLog] {
        &self.steps
    }

    /// Whether the vehicle is lost now ([`Companion::heartbeat_lost`]).
    pub fn heartbeat_lost(&self) -> bool {
        self.companion.heartbeat_lost(self.now_ms())
    }

    /// Companion time now, ms since the driver started.
    fn now_ms(&self) -> u64 {
        let elapsed = self
            .endpoint
            .clock()
            .now()
            .saturating_duration_since(self.t0);
        u64::try_from(elapsed.as_millis()).unwrap_or(u64::MAX)
    }

    fn say(&mut self, line: &str) {
        if let Some(p) = &mut self.progress {
            (p.0)(line);
        }
    }

    /// One look: a frame in (waiting at most a slice), then a poll, its
    /// messages sent; `pilot` decides at a boundary.
    pub fn turn(
        &mut self,
        pilot: &mut impl FnMut(u64, &Observation) -> Decision,
    ) -> io::Result<()> {
        let now = self.now_ms();
        let until_due = Duration::from_millis(self.companion.next_due(now).saturating_sub(now));
        if let Some(frame) = self.endpoint.recv(until_due.min(MAX_SLICE))? {
            self.companion.on_frame(&frame, self.now_ms());
        }
        let now = self.now_ms();
        let decided = &self.decided;
        let mut pilot = |t: u64, o: &Observation| {
            let d = pilot(t, o);
            decided.set(Some(d));
            (d, 0)
        };
        let (endpoint, steps, last_kind) =
            (&mut self.endpoint, &mut self.steps, &mut self.last_kind);
        let vehicle = self.companion.config().vehicle;
        let (mut setpoints, mut failed) = (0, None);
        self.companion.poll(now, &mut pilot, &mut |o| {
            let sent = match o {
                Output::Record(r) => {
                    let decision = (r.kind == BoundaryKind::Decided).then(|| decided.take());
                    steps.push(StepLog::of(r, decision.flatten().as_ref()));
                    *last_kind = Some(r.kind);
                    return;
                }
                // Our heartbeat: for the vehicle and any ground station.
                Output::Send(m @ MavMessage::HEARTBEAT(_)) => endpoint
                    .send_where(m, |r| {
                        (r.system, r.component) == (vehicle.system, vehicle.component) || r.gcs
                    })
                    .map(|_| ()),
                Output::Send(m) => {
                    // The decision loop's stream: from the first boundary to the last.
                    let setpoint = matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_));
                    let flying = last_kind.is_some_and(|k| k != BoundaryKind::Last);
                    setpoints += u64::from(setpoint && flying);
                    endpoint
                        .send_to(vehicle.system, vehicle.component, m)
                        .map(|_| ())
                }
            };
            if let Err(e) = sent {
                failed.get_or_insert(e);
            }
        });
        self.flight_setpoints += setpoints;
        self.report_waits();
        failed.map_or(Ok(()), Err)
    }

    /// A line every [`PROGRESS_EVERY`] the set-up spends in one stage.
    fn report_waits(&mut self) {
        let now = self.endpoint.clock().now();
        let stage = self.companion.stage();
        if stage != self.stage.0 {
            self.stage = (stage, now);
            return;
        }
        let waited = now.saturating_duration_since(self.stage.1);
        if waited < PROGRESS_EVERY || matches!(stage, Stage::Flying | Stage::Finished) {
            return;
        }
        self.stage.1 = now;
        let total = waited.as_secs() / PROGRESS_EVERY.as_secs() * PROGRESS_EVERY.as_secs();
        self.say(&format!("still {stage} ({total} s)"));
    }

    /// Flies the whole flight with `controller`: set-up, decisions,
    /// hand-over.
    pub fn fly(&mut self, controller: &mut Controller<'_>) -> Result<FlightLog, FlightError> {
        let fence = *controller.geofence();
        self.fly_with(&mut |t, o| controller.step(t, o), Some(&fence))
    }

    /// As [`Driver::fly`], with any `pilot`; `fence` is the world's extent
    /// the notices name.
    pub fn fly_with(
        &mut self,
        pilot: &mut impl FnMut(u64, &Observation) -> Decision,
        fence: Option<&Geofence>,
    ) -> Result<FlightLog, FlightError> {
        let wall0 = self.endpoint.clock().now();
        let (mut held, mut notices, mut noticed) = (None, Vec::new(), 0);
        let end = loop {
            self.turn(pilot)?;
            let target_lost_ms = self.companion.config().flight.target_lost_ms;
            while let Some(step) = self.steps.get(noticed) {
                noticed += 1;
                if let Some(line) = notice(step, &mut held, fence, target_lost_ms) {
                    self.say(&line);
                    notices.push(line);
                }
            }
            if let Some(end) = self.companion.end() {
                break end;
            }
        };
        let hand_over = match end {
            FlightEnd::Failed(error) => return Err(self.set_up_error(error)),
            FlightEnd::Completed { handed_over } => Some(self.hand_over(handed_over)),
            _ => None,
        };
        let first = self.steps.first().map_or(0, |s| s.time_ms);
        Ok(FlightLog {
            vehicle_ms: self
                .steps
                .last()
                .map_or(0, |s| s.time_ms.saturating_sub(first)),
            steps: std::mem::take(&mut self.steps),
            end,
            setpoints_sent: self.flight_setpoints,
            wall: self.endpoint.clock().now().saturating_duration_since(wall0),
            link: self.endpoint.stats(),
            telemetry: self.companion.stats(),
            hand_over,
            notices,
        })
    }

    /// The hand-over's mode in words, or why it was not confirmed.
    fn hand_over(&self, confirmed: bool) -> Result<&'static str, String> {
        let c = &self.companion;
        let vehicle = c.vehicle();
        let action = c.config().flight.on_end;
        let name = vehicle.map_or(action.words(), |v| v.flavour.end_words(action));
        if confirmed {
            return Ok(name);
        }
        let mode = vehicle.map_or(0, |v| v.custom_mode);
        Err(format!(
            "{name} not confirmed by the heartbeat (custom_mode {mode:#x})"
        ))
    }

    /// `error` in words, with what the link heard.
    fn set_up_error(&self, error: CompanionError) -> FlightError {
        let mut text = error
            .in_words(
                self.companion.config(),
                self.companion.vehicle().map(|v| v.flavour),
            )
            .to_string();
        if error == CompanionError::NoHeartbeat {
            text.push_str(&self.endpoint.heard());
        }
        FlightError::SetUp { error, text }
    }
}
