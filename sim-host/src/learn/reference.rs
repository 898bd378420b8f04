//! The gradient step in candle: candle-nn's network and `AdamW` (weight
//! decay 0), autodiff through tensors. It is the reference the
//! hand-written [`crate::learn::learner::Learner`] is held to (a test here)
//! and measured against (`cargo bench -p sim-host --features reference --bench train_step`).

use crate::learn::reference_net::{read_weights, write_weights, QNet};
use crate::learn::replay::Batch;
use crate::net::Weights;
use crate::policy::learned::Algorithm;
use crate::policy::qnet::OUTPUTS;
use anyhow::Result;
use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use firmware_core::observe::OBSERVATION_LEN;

/// Mean Huber loss with threshold 1.
pub fn huber(error: &Tensor) -> candle_core::Result<Tensor> {
    let abs = error.abs()?;
    let quadratic = abs.clamp(0.0f32, 1.0f32)?;
    let linear = (&abs - &quadratic)?;
    ((quadratic.sqr()? * 0.5)? + linear)?.mean_all()
}

/// [`crate::learn::learner::bootstrap`] on tensors.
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

/// The online and target networks in candle, and the optimiser.
pub struct ReferenceLearner {
    online_vars: VarMap,
    online: QNet,
    target: QNet,
    optimizer: AdamW,
}

impl ReferenceLearner {
    /// θ = `online`, θ⁻ = `target`, zero moments.
    pub fn new(online: &Weights, target: &Weights, learning_rate: f64) -> Result<Self> {
        let device = Device::Cpu;
        let online_vars = VarMap::new();
        let online_net = QNet::new(&online_vars, &device)?;
        write_weights(online, &online_vars)?;
        let target_vars = VarMap::new();
        let target_net = QNet::new(&target_vars, &device)?;
        write_weights(target, &target_vars)?;
        let learned: Vec<_> = {
            let data = online_vars
                .data()
                .lock()
                .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
            let mut names: Vec<&String> = data.keys().filter(|n| !n.contains("running")).collect();
            names.sort();
            names.into_iter().map(|n| data[n].clone()).collect()
        };
        let optimizer = AdamW::new(
            learned,
            ParamsAdamW {
                lr: learning_rate,
                weight_decay: 0.0,
                ..Default::default()
            },
        )?;
        Ok(Self {
            online_vars,
            online: online_net,
            target: target_net,
            optimizer,
        })
    }

    /// θ.
    pub fn online(&self) -> Result<Weights> {
        read_weights(&self.online_vars)
    }

    /// One Adam step on `batch`; returns the loss.
    pub fn step_on(&mut self, algo: Algorithm, gamma: f64, batch: &Batch) -> Result<f32> {
        let b = batch.actions.len();
        let d = &Device::Cpu;
        let obs = Tensor::from_slice(&batch.observations, (b, OBSERVATION_LEN), d)?;
        let next = Tensor::from_slice(&batch.next_observations, (b, OBSERVATION_LEN), d)?;
        let mask = Tensor::from_slice(&batch.next_mask, (b, OUTPUTS), d)?;
        let rewards = Tensor::from_slice(&batch.rewards, b, d)?;
        let terminal = Tensor::from_slice(&batch.terminal, b, d)?;
        let actions = Tensor::from_slice(&batch.actions, (b, 1), d)?;
        let q_online_next = match algo {
            Algorithm::Ddqn => self.online.forward_t(&next, false)?,
            Algorithm::Dqn => Tensor::zeros((b, OUTPUTS), DType::F32, d)?,
        };
        let q_target_next = self.target.forward_t(&next, false)?;
        let y = bootstrap(
            algo,
            &q_online_next,
            &q_target_next,
            &mask,
            &rewards,
            &terminal,
            gamma,
        )?;
        let q = self.online.forward_t(&obs, true)?;
        let q_taken = q.gather(&actions, D::Minus1)?.squeeze(D::Minus1)?;
        let loss = huber(&(q_taken - y)?)?;
        self.optimizer.backward_step(&loss)?;
        Ok(loss.to_scalar::<f32>()?)
    }
}
