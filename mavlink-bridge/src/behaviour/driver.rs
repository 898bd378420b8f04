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
pub use crate::behaviour::flight_log::Progress;
use crate::behaviour::flight_log::{FlightLog, Recorder};
use crate::link::endpoint::Endpoint;
use crate::MavMessage;
use firmware_core::controller::{Controller, Decision, Observation};
use firmware_core::geometry::Geofence;
use std::cell::Cell;
use std::io;
use std::time::{Duration, Instant};

/// Longest wait for a frame between two polls, wall.
const MAX_SLICE: Duration = Duration::from_millis(5);
/// A progress line every this long in one stage of the set-up.
const PROGRESS_EVERY: Duration = Duration::from_secs(5);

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
    stage: (Stage, Instant),
    /// The controller's answer at the boundary being reported.
    decided: Cell<Option<Decision>>,
    recorder: Recorder,
    /// The world's extent, for the notices.
    fence: Option<Geofence>,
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
            stage: (Stage::Connecting, t0),
            decided: Cell::new(None),
            recorder: Recorder::new(progress),
            fence: None,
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

    /// What the flight has recorded so far.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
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
        let (endpoint, recorder) = (&mut self.endpoint, &mut self.recorder);
        let config = self.companion.config();
        let (vehicle, lost_ms) = (config.vehicle, config.flight.target_lost_ms);
        let fence = self.fence.as_ref();
        let mut failed = None;
        self.companion.poll(now, &mut pilot, &mut |o| {
            let sent = match o {
                Output::Record(r) => return recorder.record(r, decided.take(), fence, lost_ms),
                // Our heartbeat: for the vehicle and any ground station.
                Output::Send(m @ MavMessage::HEARTBEAT(_)) => endpoint
                    .send_where(m, |r| {
                        (r.system, r.component) == (vehicle.system, vehicle.component) || r.gcs
                    })
                    .map(|_| ()),
                Output::Send(m) => {
                    if matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)) {
                        recorder.setpoint_sent();
                    }
                    endpoint
                        .send_to(vehicle.system, vehicle.component, m)
                        .map(|_| ())
                }
            };
            if let Err(e) = sent {
                failed.get_or_insert(e);
            }
        });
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
        self.recorder.say(&format!("still {stage} ({total} s)"));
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
        self.fence = fence.copied();
        let end = loop {
            if let Err(e) = self.turn(pilot) {
                let counters = self.endpoint.counters();
                return Err(io::Error::new(e.kind(), format!("{e}{counters}")).into());
            }
            if let Some(end) = self.companion.end() {
                break end;
            }
        };
        if let FlightEnd::Failed(error) = end {
            return Err(self.set_up_error(error));
        }
        let wall = self.endpoint.clock().now().saturating_duration_since(wall0);
        Ok(self
            .recorder
            .finish(&self.companion, self.endpoint.stats(), wall))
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
        text.push_str(&self.endpoint.counters());
        FlightError::SetUp { error, text }
    }
}
