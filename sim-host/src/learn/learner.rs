//! The networks and optimiser of a run, and the loss they minimise: the
//! TF-DQN / TF-DDQN bootstrap target (paper, Eqs. q_learning_target and
//! target_ddqn) under the safety mask, the Huber loss, one Adam step.

use crate::learn::adam::{Adam, AdamParams};
use crate::learn::checkpoint::RunFiles;
use crate::learn::replay::{Batch, ReplayBuffer};
use crate::learn::train::TrainArgs;
use crate::policy::learned::Algorithm;
use crate::policy::qnet::{copy_vars, QNet};
use crate::seeds::{self, Purpose};
use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, D};
use candle_nn::VarMap;
use firmware_core::observe::OBSERVATION_LEN;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Huber loss with threshold 1, averaged.
pub fn huber(error: &Tensor) -> candle_core::Result<Tensor> {
    let abs = error.abs()?;
    let quadratic = abs.clamp(0.0f32, 1.0f32)?;
    let linear = (&abs - &quadratic)?;
    ((quadratic.sqr()? * 0.5)? + linear)?.mean_all()
}

/// Bootstrap targets `y` `(B,)` from the next states' Q-values `(B, 6)` of
/// the online and the target network; `next_mask` holds 0 for allowed
/// actions and `MASKED_Q` for masked ones.
pub fn bootstrap(
    algo: Algorithm,
    q_online_next: &Tensor,
    q_target_next: &Tensor,
    next_mask: &Tensor,
    rewards: &Tensor,
    terminal: &Tensor,
    gamma: f64,
) -> candle_core::Result<Tensor> {
    let q_target = (q_target_next + next_mask)?;
    let next_value = match algo {
        Algorithm::Dqn => q_target.max(D::Minus1)?,
        Algorithm::Ddqn => {
            let best = (q_online_next + next_mask)?.argmax_keepdim(D::Minus1)?;
            q_target.gather(&best, D::Minus1)?.squeeze(D::Minus1)?
        }
    };
    let not_done = terminal.affine(-1.0, 1.0)?;
    Ok((rewards + (next_value * not_done)?.affine(gamma, 0.0)?)?.detach())
}

/// Whether a variable is learned (batch norm's running statistics are not).
fn trainable(name: &str) -> bool {
    !name.contains("running")
}

/// The networks and optimiser of a run.
pub struct Learner {
    /// Online variables.
    pub online_vars: VarMap,
    /// Online network θ.
    pub online: QNet,
    target_vars: VarMap,
    target: QNet,
    optimizer: Adam,
    device: Device,
    batch: Batch,
}

impl Learner {
    /// Fresh networks: θ drawn from the run's weight stream, or the weights
    /// of `init`; θ⁻ = θ; zero Adam moments.
    pub fn new(args: &TrainArgs, init: Option<&Path>) -> Result<Self> {
        let device = Device::Cpu;
        let mut online_vars = VarMap::new();
        let online = QNet::new(&online_vars, &device)?;
        match init {
            Some(path) => online_vars
                .load(path)
                .with_context(|| format!("cannot load weights from {}", path.display()))?,
            None => crate::policy::qnet::initialize(
                &online_vars,
                &mut seeds::stream(args.seed, Purpose::Weights),
            )?,
        }
        let target_vars = VarMap::new();
        let target = QNet::new(&target_vars, &device)?;
        copy_vars(&online_vars, &target_vars)?;
        let optimizer = Adam::new(
            &online_vars,
            trainable,
            AdamParams::with_lr(args.learning_rate),
        )?;
        Ok(Self {
            online_vars,
            online,
            target_vars,
            target,
            optimizer,
            device,
            batch: Batch::default(),
        })
    }

    /// The learner a checkpoint saved after `gradient_steps` steps.
    pub(crate) fn restore(args: &TrainArgs, files: &RunFiles, gradient_steps: u64) -> Result<Self> {
        let mut learner = Self::new(args, Some(&files.model))?;
        learner
            .target_vars
            .load(&files.target)
            .with_context(|| format!("cannot load {}", files.target.display()))?;
        learner.optimizer.load(&files.optimizer, gradient_steps)?;
        Ok(learner)
    }

    /// One Adam step on a batch from `buffer`; returns the loss.
    pub fn gradient_step(
        &mut self,
        args: &TrainArgs,
        buffer: &ReplayBuffer,
        rng: &mut ChaCha8Rng,
    ) -> Result<f32> {
        buffer.sample(args.batch_size, rng, &mut self.batch);
        let b = self.batch.actions.len();
        let d = &self.device;
        let obs = Tensor::from_slice(&self.batch.observations, (b, OBSERVATION_LEN), d)?;
        let next = Tensor::from_slice(&self.batch.next_observations, (b, OBSERVATION_LEN), d)?;
        let mask = Tensor::from_slice(&self.batch.next_mask, (b, crate::policy::qnet::OUTPUTS), d)?;
        let rewards = Tensor::from_slice(&self.batch.rewards, b, d)?;
        let terminal = Tensor::from_slice(&self.batch.terminal, b, d)?;
        let actions = Tensor::from_slice(&self.batch.actions, (b, 1), d)?;
        let q_online_next = match args.algo {
            Algorithm::Ddqn => self.online.forward_t(&next, false)?,
            // DQN's target does not use the online network at s'.
            Algorithm::Dqn => Tensor::zeros((b, crate::policy::qnet::OUTPUTS), DType::F32, d)?,
        };
        let q_target_next = self.target.forward_t(&next, false)?;
        let y = bootstrap(
            args.algo,
            &q_online_next,
            &q_target_next,
            &mask,
            &rewards,
            &terminal,
            args.gamma,
        )?;
        let q = self.online.forward_t(&obs, true)?;
        let q_taken = q.gather(&actions, D::Minus1)?.squeeze(D::Minus1)?;
        let loss = huber(&(q_taken - y)?)?;
        self.optimizer.backward_step(&loss)?;
        Ok(loss.to_dtype(DType::F32)?.to_scalar::<f32>()?)
    }

    /// θ⁻ ← θ.
    pub fn sync_target(&self) -> Result<()> {
        Ok(copy_vars(&self.online_vars, &self.target_vars)?)
    }

    /// Saves θ, θ⁻ and the optimiser's moments, each atomically.
    /// Writes θ alone to `path` (the best weights of a validated run).
    pub(crate) fn save_online(&self, path: &Path) -> Result<()> {
        save_vars(&self.online_vars, path)
    }

    pub(crate) fn save(&self, files: &RunFiles) -> Result<()> {
        save_vars(&self.online_vars, &files.model)?;
        save_vars(&self.target_vars, &files.target)?;
        let partial = files.optimizer.with_extension("partial.safetensors");
        self.optimizer.save(&partial)?;
        rename(&partial, &files.optimizer)
    }
}

fn save_vars(vars: &VarMap, path: &Path) -> Result<()> {
    let partial = path.with_extension("partial.safetensors");
    vars.save(&partial)?;
    rename(&partial, path)
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to).with_context(|| format!("cannot write {}", to.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    fn t(rows: &[[f32; 6]; 2]) -> Tensor {
        Tensor::new(rows, &Device::Cpu).unwrap()
    }

    #[test]
    fn dqn_and_ddqn_targets_by_hand() {
        // Two transitions. The online network prefers action 1 in the first
        // next state, the target network action 0; action 2 is masked.
        let online = t(&[
            [1.0, 5.0, 9.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 2.0],
        ]);
        let target = t(&[
            [4.0, 2.0, 8.0, 0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0, 1.0, 1.0, 3.0],
        ]);
        let m = crate::learn::replay::MASKED_Q;
        let mask = t(&[[0.0, 0.0, m, 0.0, 0.0, 0.0], [0.0; 6]]);
        let rewards = Tensor::new(&[1.0f32, 0.5], &Device::Cpu).unwrap();
        let terminal = Tensor::new(&[0.0f32, 1.0], &Device::Cpu).unwrap();
        let y = |algo| {
            bootstrap(algo, &online, &target, &mask, &rewards, &terminal, 0.5)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        // DQN: max over allowed target values = 4 → 1 + 0.5·4; the second is terminal.
        assert_eq!(y(Algorithm::Dqn), vec![3.0, 0.5]);
        // DDQN: online argmax over allowed = action 1 → target value 2 → 1 + 0.5·2.
        assert_eq!(y(Algorithm::Ddqn), vec![2.0, 0.5]);
    }

    #[test]
    fn huber_is_quadratic_then_linear() {
        let e = Tensor::new(&[0.5f32, -2.0, 3.0], &Device::Cpu).unwrap();
        let l = huber(&e).unwrap().to_scalar::<f32>().unwrap();
        assert!((l - (0.125 + 1.5 + 2.5) / 3.0).abs() < 1e-6);
    }
}
