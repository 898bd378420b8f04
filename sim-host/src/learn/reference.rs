//! The gradient step in candle: candle-nn's network and `AdamW` (weight
//! decay 0), autodiff through tensors. It is the reference the
//! hand-written [`crate::learn::learner::Learner`] is held to (a test here)
//! and measured against (`cargo bench -p sim-host --bench train_step`).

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::learner::Learner;
    use crate::learn::replay::MASKED_Q;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A batch of random transitions, a third of the next actions masked,
    /// a tenth terminal.
    fn batch(samples: usize, rng: &mut ChaCha8Rng) -> Batch {
        let obs = |rng: &mut ChaCha8Rng| -> Vec<f32> {
            (0..samples * OBSERVATION_LEN)
                .map(|_| rng.random_range(0.0..1.0))
                .collect()
        };
        Batch {
            observations: obs(rng),
            next_observations: obs(rng),
            actions: (0..samples).map(|_| rng.random_range(0..6)).collect(),
            rewards: (0..samples).map(|_| rng.random_range(-2.0..2.0)).collect(),
            next_mask: (0..samples * OUTPUTS)
                .map(|_| if rng.random_bool(0.3) { MASKED_Q } else { 0.0 })
                .collect(),
            terminal: (0..samples)
                .map(|_| f32::from(rng.random_bool(0.1)))
                .collect(),
        }
    }

    /// One step from the same weights on each of several random batches.
    /// Steps are compared one at a time: over several, the two sides'
    /// rounding-level differences (below) move the running statistics
    /// apart and, through Double DQN's argmax, can change a bootstrap
    /// target outright.
    #[test]
    fn loss_and_adam_steps_agree_with_candle() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let lr = 1e-3;
        for algo in [Algorithm::Ddqn, Algorithm::Dqn] {
            for _ in 0..4 {
                let start = Weights::initial(&mut rng).unwrap();
                let mut ours = Learner::from_weights(start.clone(), lr, 1).unwrap();
                let mut theirs = ReferenceLearner::new(&start, &start, lr).unwrap();
                let b = batch(32, &mut rng);
                let a = ours.step_on(algo, 0.9, &b).unwrap();
                let r = theirs.step_on(algo, 0.9, &b).unwrap();
                assert!(
                    (a - r).abs() <= 1e-5 * r.abs().max(1.0),
                    "{algo:?}: loss {a} vs {r}"
                );
                // Adam's first step moves each parameter by lr along its
                // gradient's sign. Where a gradient is rounding noise (the
                // convolutions' biases, which batch norm cancels, and a few
                // near-zero others) the two sides may step apart: every
                // parameter stays within two steps of the reference's, and
                // all but 1 % within a hundredth of one.
                let (a, r) = (ours.online(), theirs.online().unwrap());
                let mut close = 0;
                for (i, (x, y)) in a.values.iter().zip(&r.values).enumerate() {
                    assert!(
                        (x - y).abs() <= 2.1 * lr as f32,
                        "{algo:?} parameter {i}: {x} vs {y}"
                    );
                    close += usize::from((x - y).abs() <= 1e-5);
                }
                let share = close as f64 / a.values.len() as f64;
                assert!(share >= 0.99, "{algo:?}: {share:.4} within 1e-5");
            }
        }
    }
}
