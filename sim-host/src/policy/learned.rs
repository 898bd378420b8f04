//! The learned TF-DQN / TF-DDQN policy (paper, Appendices A and C) around
//! the f32 Q-network.
//!
//! Each decision: firmware-core encodes the percept (its target track
//! included) and computes the safety mask; then
//! - with probability `epsilon` (training's exploration schedule), or with
//!   `p_SS` once `t_nv > t_nv^threshold` (search-space exploration), a
//!   uniformly random allowed action;
//! - otherwise the allowed action of highest Q-value, lowest index on ties;
//! - the safety filter's fallback when it allows nothing.

use super::Policy;
use crate::ablation::Ablation;
use crate::percept::Percept;
use crate::qnet::QNet;
use crate::seeds::{stream, Purpose};
use candle_core::Device;
use firmware_core::config::ValidConfig;
use firmware_core::observe::{encode, NetworkInput};
use firmware_core::safety::{ActionMask, Command};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
    net: QNet,
    device: Device,
    config: ValidConfig,
    rng: ChaCha8Rng,
    /// Probability of a random action (training only; 0 in evaluation).
    pub epsilon: f64,
    /// The part of the observation blanked (ablation studies).
    pub ablation: Ablation,
    training_hours: Option<f64>,
}

impl LearnedPolicy {
    /// A policy around `net`.
    pub fn new(name: &str, net: QNet, config: &ValidConfig, training_hours: Option<f64>) -> Self {
        Self {
            name: name.into(),
            net,
            device: Device::Cpu,
            config: *config,
            rng: ChaCha8Rng::seed_from_u64(0),
            epsilon: 0.0,
            ablation: Ablation::None,
            training_hours,
        }
    }

    /// The network.
    pub fn net(&self) -> &QNet {
        &self.net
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
        let q = self
            .net
            .q_values(&situation.input, &self.device)
            .unwrap_or([f32::NAN; crate::qnet::OUTPUTS]);
        mask.best_by(|a| q[a.index()])
    }
}

impl Policy for LearnedPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64) {
        self.rng = stream(seed, Purpose::Learned { episode });
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let situation = self.observe(percept);
        self.choose(&situation)
    }

    fn parameter_count(&self) -> usize {
        crate::qnet::parameter_count()
    }

    fn training_hours(&self) -> Option<f64> {
        self.training_hours
    }
}
