//! The controller: one decision per call, as in the design brief.
//!
//! ```text
//! step(now_ms, observation)
//!   1. validate: finite, in range, clock not going back      else Hold(reason)
//!   2. own state: position, nearest altitude level
//!   3. target report gated by the own visibility check (FOV ∧ line of sight); t_nv
//!   4. encode the observation into the network's arena (observe::encode_into)
//!   5. int8 Q-network → 6 Q-values
//!   6. safety mask; search-space exploration (p_SS, ChaCha8) once t_nv > threshold,
//!      else the allowed action of highest Q (lowest index on ties); if none is
//!      allowed (or a Q-value is not finite), the filter's fallback: Hold where
//!      a drift cannot reach the margin, else its escape move
//!   7. Decision { command, setpoint, q, flags }
//! ```
//!
//! With the target's roads given ([`Controller::set_roads`]), the
//! controller also keeps a [`RoadBelief`] of where the target is (step 3)
//! and, on a step without a sighting, flies the [`recovery`] plan on it in
//! place of steps 4–5 and exploration (the allowed action of highest plan
//! score; the same fallback when none is allowed). The network steers while
//! the camera sees the target; the plan finds it again.
//!
//! [`recovery`]: crate::recovery
//!
//! The controller reads no clock and allocates nothing; its size is fixed
//! (`core::mem::size_of::<Controller>()`). Its [`Workspace`] (the network's
//! arena, or the plan's scratch) is its own or borrowed
//! ([`Controller::with_workspace`]), so firmware can keep the 7.5 KB
//! workspace in a `static` and the controller wherever it likes.

use crate::action::{UavState, ACTION_COUNT};
use crate::belief::{ReportFit, RoadBelief, TargetRoads};
use crate::config::ValidConfig;
use crate::geometry::{ObstacleMap, Sighting, TargetPosition, UavPosition, WorldError};
use crate::model::{Model, ModelError};
use crate::observe::encode_into;
use crate::qnet::QNet;
use crate::recovery::{self, PlanError};
use crate::rng::ChaCha8;
use crate::safety::{ActionMask, Command};
use crate::track::TargetTrack;
use crate::tracker::RoadTracker;
use crate::workspace::Workspace;
use core::borrow::BorrowMut;
use core::mem::MaybeUninit;
use rand_core::{RngCore, SeedableRng};

/// What the controller is told each step, in ENU metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// The UAV's position (east, north, up).
    pub uav: [f32; 3],
    /// The target's reported position (east, north), if a report arrived.
    pub target: Option<[f32; 2]>,
}

/// Why the controller holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HoldReason {
    /// The UAV position is not finite or out of range.
    InvalidPosition(WorldError),
    /// `now_ms` went backwards (this call only; the next is measured from it).
    ClockWentBackwards,
    /// The safety filter allows no action, and holding is safe or no move
    /// is safer.
    NoSafeAction,
    /// A Q-value is NaN or infinite (a parsed model cannot produce one; the
    /// check is the last line of defence, not the first).
    NonFiniteQ,
    /// The target report lies outside the geofence (the world's square
    /// grown by its margin): the UAV cannot follow it there, and the
    /// world's roads and obstacles say nothing about it. The UAV holds at
    /// the edge until a report comes back inside.
    TargetOutsideWorld,
}

/// One decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The action, or Hold.
    pub command: Command,
    /// Why it holds, when it does.
    pub hold_reason: Option<HoldReason>,
    /// Where to fly: the commanded state's position, or the current one on Hold
    /// (`None` when the position itself was invalid).
    pub setpoint: Option<UavPosition>,
    /// Q-values of the six actions (NaN when no inference ran).
    pub q: [f32; ACTION_COUNT],
    /// The target report passed the visibility check.
    pub target_visible: bool,
    /// The action was drawn at random (search-space exploration).
    pub exploring: bool,
    /// The action is the safety filter's escape: nothing was allowed (or
    /// the Q-values were unusable) and holding was not safe.
    pub escaping: bool,
    /// The action is the recovery plan's: the target is not in view, and
    /// the controller knows its roads.
    pub recovering: bool,
    /// The actions the safety filter allowed.
    pub mask: ActionMask,
    /// Decision index, from 0.
    pub step: u32,
}

impl Decision {
    /// A decision no network took (a hold, or a test pattern flown through
    /// the bridge): Q-values NaN, nothing allowed or seen. Out of line:
    /// each of the step's holds built its own copy (68 bytes of flash).
    #[inline(never)]
    pub const fn without_inference(
        command: Command,
        hold_reason: Option<HoldReason>,
        setpoint: Option<UavPosition>,
        step: u32,
    ) -> Self {
        Self {
            command,
            hold_reason,
            setpoint,
            q: [f32::NAN; ACTION_COUNT],
            target_visible: false,
            exploring: false,
            escaping: false,
            recovering: false,
            mask: ActionMask::NONE,
            step,
        }
    }
}

/// The TF-DDQN controller over a model in `&'a [u8]`, with its workspace
/// `W` (owned by default, or `&mut Workspace`).
#[derive(Clone, Debug)]
pub struct Controller<'a, W: BorrowMut<Workspace> = Workspace> {
    config: ValidConfig,
    net: QNet<'a>,
    workspace: W,
    obstacles: ObstacleMap,
    track: TargetTrack,
    roads: Option<TargetRoads>,
    tracker: RoadTracker,
    rng: ChaCha8,
    step: u32,
    last_ms: Option<u64>,
}

/// `p` as a threshold on a uniform `u32`.
fn threshold(p: f32) -> u64 {
    // × 2^32 is exact in f32: no double-precision (soft-float) code.
    (p.clamp(0.0, 1.0) * 4_294_967_296.0) as u64
}

/// What step 6 decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Choice {
    command: Command,
    exploring: bool,
    escaping: bool,
    hold_reason: Option<HoldReason>,
}

/// Step 6: the command for Q-values `q` under `mask`, exploring with
/// probability `p_explore`. When nothing is allowed, or a Q-value is NaN or
/// infinite (no argmax over NaN, and no random move either: a broken network
/// is not a reason to explore), the safety filter's `fallback`.
fn choose(
    q: &[f32; ACTION_COUNT],
    mask: ActionMask,
    p_explore: f32,
    rng: &mut ChaCha8,
    fallback: impl FnOnce() -> Command,
) -> Choice {
    let finite = q.iter().all(|v| v.is_finite());
    if !finite || mask.is_empty() {
        let command = fallback();
        let reason = if finite {
            HoldReason::NoSafeAction
        } else {
            HoldReason::NonFiniteQ
        };
        return Choice {
            command,
            exploring: false,
            escaping: command != Command::Hold,
            hold_reason: (command == Command::Hold).then_some(reason),
        };
    }
    let exploring = p_explore > 0.0 && u64::from(rng.next_u32()) < threshold(p_explore);
    let command = if exploring {
        let pick = (u64::from(rng.next_u32()) * u64::from(mask.count())) >> 32;
        mask.iter()
            .nth(pick as usize)
            .map_or(Command::Hold, Command::Move)
    } else {
        mask.best_by(|a| q.get(a.index()).copied().unwrap_or(f32::NAN))
    };
    Choice {
        command,
        exploring,
        escaping: false,
        hold_reason: (command == Command::Hold).then_some(HoldReason::NoSafeAction),
    }
}

impl<'a> Controller<'a> {
    /// Parses and self-tests the model; the obstacle map is the one the
    /// controller plans against. The controller owns its workspace.
    pub fn new(
        model_bytes: &'a [u8],
        config: &ValidConfig,
        obstacles: ObstacleMap,
    ) -> Result<Self, ModelError> {
        Self::with_workspace(model_bytes, config, obstacles, Workspace::new())
    }
}

impl<'a, W: BorrowMut<Workspace>> Controller<'a, W> {
    /// As [`Controller::new`], with the workspace given (e.g. a `&'static
    /// mut Workspace` in a firmware's statics).
    pub fn with_workspace(
        model_bytes: &'a [u8],
        config: &ValidConfig,
        obstacles: ObstacleMap,
        workspace: W,
    ) -> Result<Self, ModelError> {
        let net = QNet::new(Model::parse(model_bytes)?);
        let mut controller = Self::fresh(net, config, obstacles, workspace);
        controller.self_test()?;
        Ok(controller)
    }

    /// As [`Controller::with_workspace`], built in `slot` (e.g. a
    /// firmware's static): a device builds no 2.6 KB controller on its
    /// stack to copy it there. On an error the slot holds a controller
    /// whose model failed: use only the one `Ok` returns.
    #[inline(never)]
    pub fn init_in<'s>(
        slot: &'s mut MaybeUninit<Self>,
        model_bytes: &'a [u8],
        config: &ValidConfig,
        obstacles: ObstacleMap,
        workspace: W,
    ) -> Result<&'s mut Self, ModelError> {
        let net = QNet::new(Model::parse(model_bytes)?);
        let controller = slot.write(Self::fresh(net, config, obstacles, workspace));
        controller.self_test()?;
        Ok(controller)
    }

    /// A controller of `net` that has decided nothing yet.
    #[inline(always)]
    fn fresh(net: QNet<'a>, config: &ValidConfig, obstacles: ObstacleMap, workspace: W) -> Self {
        Self {
            config: *config,
            net,
            workspace,
            obstacles,
            track: TargetTrack::new(),
            roads: None,
            tracker: RoadTracker::new(),
            rng: ChaCha8::seed_from_u64(config.config().exploration.seed),
            step: 0,
            last_ms: None,
        }
    }

    /// The model's digests and self-tests, run in the controller's own
    /// workspace: no second arena on the stack of a small device.
    #[inline(never)]
    fn self_test(&mut self) -> Result<(), ModelError> {
        let model = self.net.model();
        if model.header_digest() != model.expected_header_digest() {
            return Err(ModelError::HeaderDigestMismatch);
        }
        let digests = self.net.layer_digests();
        for (n, (got, expected)) in digests.iter().zip(&model.layer_digests).enumerate() {
            if got != expected {
                return Err(ModelError::LayerDigestMismatch(n as u8));
            }
        }
        for n in 0..model.self_test_count() {
            let failed = ModelError::SelfTestFailed(n as u8);
            let arena = self.workspace.borrow_mut().network().ok_or(failed)?;
            let expected = model.self_test(n, arena.input_mut()).ok_or(failed)?;
            let (_, got) = self.net.run_digest(arena);
            if got != expected {
                return Err(failed);
            }
        }
        Ok(())
    }

    /// The network.
    pub fn net(&self) -> &QNet<'a> {
        &self.net
    }

    /// The network and the workspace it runs in (to run it, or a plan,
    /// outside `step`, as the Cortex-M4 report does to time them).
    pub fn net_and_workspace(&mut self) -> (&QNet<'a>, &mut Workspace) {
        (&self.net, self.workspace.borrow_mut())
    }

    /// The recovery plan's scores from `state` on the belief as it stands
    /// (what a step without a sighting flies), worked out in the
    /// controller's workspace; `None` without roads or with an empty
    /// belief.
    pub fn plan_scores(
        &mut self,
        state: &UavState,
    ) -> Option<Result<[f32; ACTION_COUNT], PlanError>> {
        let roads = self.roads.as_ref()?;
        let belief = self.tracker.belief();
        if belief.is_empty() {
            return None;
        }
        let scratch = self.workspace.borrow_mut().plan()?;
        Some(recovery::scores(
            &self.config,
            roads,
            &self.tracker.motion(roads),
            belief,
            state,
            &self.obstacles,
            scratch,
        ))
    }

    /// Replaces the configuration (a new mission's camera, altitude band,
    /// wind bound); the model and its self-tests stay.
    pub fn set_config(&mut self, config: &ValidConfig) {
        self.config = *config;
    }

    /// Replaces the obstacle map.
    pub fn set_obstacles(&mut self, obstacles: ObstacleMap) {
        self.obstacles = obstacles;
    }

    /// The target's roads, for finding it again when it is lost (`None`:
    /// the network decides every step, as the paper's agent does).
    pub fn set_roads(&mut self, roads: Option<TargetRoads>) {
        self.roads = roads;
        self.tracker.interrupt();
    }

    /// Where the controller believes the target is (empty without roads).
    pub fn belief(&self) -> &RoadBelief {
        self.tracker.belief()
    }

    /// The belief and the target's speed measured so far.
    pub fn tracker(&self) -> &RoadTracker {
        &self.tracker
    }

    /// Starts a new episode: forgets the target and reseeds exploration.
    pub fn reset(&mut self, seed: u64) {
        self.track = TargetTrack::new();
        self.tracker = RoadTracker::new();
        self.rng = ChaCha8::seed_from_u64(seed);
        self.step = 0;
        self.last_ms = None;
    }

    fn hold(&self, reason: HoldReason, setpoint: Option<UavPosition>) -> Decision {
        Decision::without_inference(Command::Hold, Some(reason), setpoint, self.step)
    }

    /// The geofence the UAV flies in, and the world's extent for a target
    /// report (see [`HoldReason::TargetOutsideWorld`]).
    pub fn geofence(&self) -> &crate::geometry::Geofence {
        self.config.geofence()
    }

    /// One decision at time `now_ms`.
    #[inline(never)]
    pub fn step(&mut self, now_ms: u64, observation: &Observation) -> Decision {
        if self.last_ms.is_some_and(|last| now_ms < last) {
            // Hold for this call only: the next call is measured from here,
            // so one bad stamp (a far-future time) cannot latch the hold.
            self.last_ms = Some(now_ms);
            self.tracker.interrupt();
            return self.hold(HoldReason::ClockWentBackwards, None);
        }
        let [x, y, z] = observation.uav;
        let position = match UavPosition::new(x, y, z) {
            Ok(p) => p,
            Err(e) => {
                self.tracker.interrupt();
                return self.hold(HoldReason::InvalidPosition(e), None);
            }
        };
        self.last_ms = Some(now_ms);
        let levels = self.config.levels();
        let level = levels.nearest_level(position.z());
        let state = match UavState::new(x, y, level, levels) {
            Ok(s) => s,
            Err(e) => {
                self.tracker.interrupt();
                return self.hold(HoldReason::InvalidPosition(e), None);
            }
        };
        let report = observation
            .target
            .and_then(|[tx, ty]| TargetPosition::new(tx, ty).ok());
        if report.is_some_and(|t| !self.config.geofence().contains(t.horizontal())) {
            return self.hold_outside_world(&state);
        }
        let mut seen = report.filter(|t| {
            Sighting::assess(&position, t, &self.obstacles, self.config.fov()).visible()
        });
        let mask = self.config.safety().mask(&state, &self.obstacles);
        if let Some(roads) = self.roads {
            let fov = self.config.fov();
            let fit = self.tracker.update(
                self.step,
                &roads,
                seen.as_ref(),
                &position,
                &self.obstacles,
                fov,
            );
            // A report the belief takes for a false one is no sighting for
            // the network either.
            if fit == ReportFit::Unexplained {
                seen = None;
            }
        }
        self.track.update(self.step, seen);
        if seen.is_none() {
            if let Some(Ok(scores)) = self.plan_scores(&state) {
                // As `SafetyFilter::decide`, on the mask already made.
                let best = mask.best_by(|a| scores.get(a.index()).copied().unwrap_or(f32::NAN));
                let command = match best {
                    Command::Hold => self.config.safety().fallback(&state, &self.obstacles),
                    moving => moving,
                };
                let choice = Choice {
                    command,
                    exploring: false,
                    escaping: mask.is_empty() && command != Command::Hold,
                    hold_reason: (command == Command::Hold).then_some(HoldReason::NoSafeAction),
                };
                return self.decide(&state, choice, [f32::NAN; ACTION_COUNT], mask, false, true);
            }
        }
        // No arena (never: see `Workspace`) is the broken network's case.
        let q = match self.workspace.borrow_mut().network() {
            Some(arena) => {
                encode_into(
                    arena.input_mut(),
                    &self.config,
                    &state,
                    &self.obstacles,
                    &self.track,
                    self.step,
                    self.net.model().target_estimate,
                );
                self.net.run(arena)
            }
            None => [f32::NAN; ACTION_COUNT],
        };
        let e = &self.config.config().exploration;
        let lost = self.track.steps_not_visible() > u32::from(e.search_space_threshold_steps);
        let p_explore = if lost { e.p_search_space } else { 0.0 };
        let safety = self.config.safety();
        let obstacles = &self.obstacles;
        let choice = choose(&q, mask, p_explore, &mut self.rng, || {
            safety.fallback(&state, obstacles)
        });
        self.decide(&state, choice, q, mask, seen.is_some(), false)
    }

    /// The target is outside the world: no sighting for the track or the
    /// belief, and the safety filter's fallback (Hold, or its escape move
    /// where a drift could reach an obstacle's margin).
    fn hold_outside_world(&mut self, state: &UavState) -> Decision {
        self.track.update(self.step, None);
        self.tracker.interrupt();
        let mask = self.config.safety().mask(state, &self.obstacles);
        let command = self.config.safety().fallback(state, &self.obstacles);
        let choice = Choice {
            command,
            exploring: false,
            escaping: command != Command::Hold,
            hold_reason: (command == Command::Hold).then_some(HoldReason::TargetOutsideWorld),
        };
        self.decide(state, choice, [f32::NAN; ACTION_COUNT], mask, false, false)
    }

    /// Step 7: the decision for `choice`, and the next step's index.
    fn decide(
        &mut self,
        state: &UavState,
        choice: Choice,
        q: [f32; ACTION_COUNT],
        mask: ActionMask,
        target_visible: bool,
        recovering: bool,
    ) -> Decision {
        let command = choice.command;
        let setpoint = match command {
            Command::Move(a) => self.config.motion().apply(state, a).position(),
            Command::Hold => state.position(),
        };
        let decision = Decision {
            command,
            hold_reason: choice.hold_reason,
            setpoint: Some(setpoint),
            q,
            target_visible,
            exploring: choice.exploring,
            escaping: choice.escaping,
            recovering,
            mask,
            step: self.step,
        };
        self.step = self.step.saturating_add(1);
        decision
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::Action;

    fn choice(command: Command, escaping: bool, hold: Option<HoldReason>) -> Choice {
        Choice {
            command,
            exploring: false,
            escaping,
            hold_reason: hold,
        }
    }

    #[test]
    fn non_finite_q_values_and_empty_masks_take_the_fallback() {
        let mut rng = ChaCha8::seed_from_u64(1);
        let finite = [0.0, 2.0, 1.0, 0.0, 0.0, 0.0];
        let hold = || Command::Hold;
        let escape = || Command::Move(Action::Up);
        assert_eq!(
            choose(&finite, ActionMask::ALL, 0.0, &mut rng, hold),
            choice(Command::Move(Action::South), false, None)
        );
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut q = finite;
            q[4] = bad;
            for p in [0.0, 1.0] {
                assert_eq!(
                    choose(&q, ActionMask::ALL, p, &mut rng, hold),
                    choice(Command::Hold, false, Some(HoldReason::NonFiniteQ))
                );
                assert_eq!(
                    choose(&q, ActionMask::ALL, p, &mut rng, escape),
                    choice(Command::Move(Action::Up), true, None)
                );
            }
        }
        assert_eq!(
            choose(&finite, ActionMask::NONE, 1.0, &mut rng, hold),
            choice(Command::Hold, false, Some(HoldReason::NoSafeAction))
        );
        assert_eq!(
            choose(&finite, ActionMask::NONE, 1.0, &mut rng, escape),
            choice(Command::Move(Action::Up), true, None)
        );
    }
}
