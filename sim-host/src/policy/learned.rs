//! The learned TF-DQN / TF-DDQN policy (paper, Appendices A and C) around
//! the f32 Q-network (its forward pass is [`crate::net`]'s).
//!
//! Each decision: firmware-core encodes the percept (its target track
//! included) and computes the safety mask; then
//! - with probability `epsilon` (training's exploration schedule), or with
//!   `p_SS` once `t_nv > t_nv^threshold` (search-space exploration), a
//!   uniformly random allowed action;
//! - otherwise the allowed action of highest Q-value, lowest index on ties;
//! - the safety filter's fallback when it allows nothing.

use super::Policy;
use crate::net::{Network, Weights, Workspace};
use crate::policy::ablation::Ablation;
use crate::policy::estimate::Estimate;
use crate::seeds::{stream, Purpose};
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use anyhow::Result;
use firmware_core::config::ValidConfig;
use firmware_core::observe::{encode, NetworkInput, TargetEstimate};
use firmware_core::safety::{ActionMask, Command};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which bootstrap target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// TF-DQN: the target network picks and evaluates `max_a'`.
    Dqn,
    /// TF-DDQN: the online network picks `argmax_a'`, the target network evaluates it.
    Ddqn,
}

impl Algorithm {
    /// The paper's name.
    pub fn paper_name(self) -> &'static str {
        match self {
            Algorithm::Dqn => "TF-DQN",
            Algorithm::Ddqn => "TF-DDQN",
        }
    }
}

/// What [`LearnedPolicy::load`] reads of a training run's
/// `checkpoint.json` (the trainer writes more).
#[derive(Deserialize)]
struct RunRecord {
    args: RunArgs,
    training_seconds: f64,
    #[serde(default)]
    cpu_seconds: Option<f64>,
}

#[derive(Deserialize)]
struct RunArgs {
    algo: Algorithm,
    #[serde(default)]
    ablate: Ablation,
    #[serde(default)]
    target_estimate: Estimate,
}

/// What a decision is made from: the network input, the safety mask and
/// `t_nv` (for search-space exploration).
#[derive(Clone, Copy, Debug)]
pub struct Situation {
    /// The encoded observation.
    pub input: NetworkInput,
    /// The actions the safety filter allows.
    pub mask: ActionMask,
    /// Consecutive steps without a sighting.
    pub steps_not_visible: u32,
    /// The safety filter's fallback, flown when the mask is empty.
    pub fallback: Command,
}

/// The learned policy.
#[derive(Debug)]
pub struct LearnedPolicy {
    name: String,
    weights: Weights,
    net: Network,
    workspace: Workspace,
    config: ValidConfig,
    rng: ChaCha8Rng,
    /// Probability of a random action (training only; 0 in evaluation).
    pub epsilon: f64,
    /// The part of the observation blanked (ablation studies).
    pub ablation: Ablation,
    /// Where the observation places the target (the network's training).
    pub target_estimate: TargetEstimate,
    training_hours: Option<f64>,
}

impl LearnedPolicy {
    /// The trained network in `path` (safetensors), named and timed from
    /// its run's `checkpoint.json` when there is one beside it.
    pub fn load(path: &Path, settings: &ValidSettings) -> Result<Self> {
        let weights = Weights::load(path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let run: Option<RunRecord> = std::fs::read_to_string(dir.join("checkpoint.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let name = run.as_ref().map_or("learned".to_string(), |r| {
            let algo = r.args.algo.paper_name();
            match r.args.ablate {
                Ablation::None => algo.to_string(),
                a => format!("{algo} ({})", a.label()),
            }
        });
        let ablation = run.as_ref().map_or(Ablation::None, |r| r.args.ablate);
        let estimate = run
            .as_ref()
            .map_or(Estimate::LastSighting, |r| r.args.target_estimate);
        let hours = run.map(|r| r.cpu_seconds.unwrap_or(r.training_seconds) / 3600.0);
        let mut policy = Self::new(&name, weights, settings.core(), hours);
        policy.ablation = ablation;
        policy.target_estimate = estimate.core();
        Ok(policy)
    }

    /// A policy around `weights`.
    pub fn new(
        name: &str,
        weights: Weights,
        config: &ValidConfig,
        training_hours: Option<f64>,
    ) -> Self {
        Self {
            name: name.into(),
            weights,
            net: Network::new(),
            workspace: Workspace::default(),
            config: *config,
            rng: ChaCha8Rng::seed_from_u64(0),
            epsilon: 0.0,
            ablation: Ablation::None,
            target_estimate: TargetEstimate::LastSighting,
            training_hours,
        }
    }

    /// The network's weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// Acts with `weights` from now on (training copies θ in after every
    /// gradient step).
    pub fn set_weights(&mut self, weights: &Weights) {
        self.weights.values.copy_from_slice(&weights.values);
    }

    /// Q-values of one observation.
    pub fn q_values(&mut self, input: &NetworkInput) -> [f32; crate::policy::qnet::OUTPUTS] {
        let q = self
            .net
            .forward_eval(&self.weights, input, &mut self.workspace, None);
        std::array::from_fn(|a| q.get(a).copied().unwrap_or(f32::NAN))
    }

    /// The situation of `percept`: firmware-core's encoding of it (less the
    /// ablated part) and the safety mask.
    pub fn observe(&self, percept: &Percept<'_>) -> Situation {
        let mut input = encode(
            &self.config,
            &percept.uav,
            percept.obstacles,
            &percept.track,
            percept.step,
            self.target_estimate,
        );
        self.ablation.apply(&mut input);
        let safety = self.config.safety();
        let mask = safety.mask(&percept.uav, percept.obstacles);
        Situation {
            input,
            mask,
            steps_not_visible: percept.track.steps_not_visible(),
            fallback: if mask.is_empty() {
                safety.fallback(&percept.uav, percept.obstacles)
            } else {
                Command::Hold
            },
        }
    }

    /// The decision in `situation`.
    pub fn choose(&mut self, situation: &Situation) -> Command {
        let mask = situation.mask;
        let e = &self.config.config().exploration;
        let lost = situation.steps_not_visible > u32::from(e.search_space_threshold_steps);
        let explore = self.rng.random_bool(self.epsilon.clamp(0.0, 1.0))
            || lost && self.rng.random_bool(f64::from(e.p_search_space));
        if mask.is_empty() {
            return situation.fallback;
        }
        if explore {
            let pick = self.rng.random_range(0..mask.count() as usize);
            if let Some(action) = mask.iter().nth(pick) {
                return Command::Move(action);
            }
        }
        let q = self.q_values(&situation.input);
        mask.best_by(|a| q[a.index()])
    }
}

impl Policy for LearnedPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64, world: &ValidSettings) {
        self.config = *world.core();
        self.rng = stream(seed, Purpose::Learned { episode });
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let situation = self.observe(percept);
        self.choose(&situation)
    }

    fn parameter_count(&self) -> usize {
        crate::policy::qnet::parameter_count()
    }

    fn training_hours(&self) -> Option<f64> {
        self.training_hours
    }
}
