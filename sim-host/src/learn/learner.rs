//! The networks and optimiser of a run, and the loss they minimise: the
//! TF-DQN / TF-DDQN bootstrap target (paper, Eqs. q_learning_target and
//! target_ddqn) under the safety mask, the Huber loss, one Adam step.
//!
//! The arithmetic is [`crate::net`]'s; `learn::reference` takes the same
//! step in candle, and a test holds the two together (against candle's
//! recorded steps, `learn::reference_cases`).

use crate::learn::adam::{Adam, AdamParams};
use crate::learn::checkpoint::RunFiles;
use crate::learn::replay::{Batch, ReplayBuffer};
use crate::learn::train::TrainArgs;
use crate::net::{Network, Weights, Workspace};
use crate::policy::learned::Algorithm;
use crate::policy::qnet::OUTPUTS;
use crate::seeds::{self, Purpose};
use anyhow::{bail, Context, Result};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Bootstrap targets `y` (one per sample) from the next states' Q-values
/// (`[sample][6]`) of the online and the target network; `next_mask` holds
/// 0 for allowed actions and `MASKED_Q` for masked ones, so `max` and
/// `argmax` run over the actions the safety filter allows at `s'`.
#[allow(clippy::too_many_arguments)]
pub fn bootstrap(
    algo: Algorithm,
    q_online_next: &[f32],
    q_target_next: &[f32],
    next_mask: &[f32],
    rewards: &[f32],
    terminal: &[f32],
    gamma: f64,
    y: &mut [f32],
) {
    let rows = q_target_next
        .chunks_exact(OUTPUTS)
        .zip(q_online_next.chunks_exact(OUTPUTS))
        .zip(next_mask.chunks_exact(OUTPUTS));
    for (i, ((target, online), mask)) in rows.enumerate() {
        let masked = |q: &[f32], a: usize| q[a] + mask[a];
        let next_value = match algo {
            Algorithm::Dqn => (0..OUTPUTS)
                .map(|a| masked(target, a))
                .fold(f32::NEG_INFINITY, f32::max),
            Algorithm::Ddqn => {
                // The first of equal maxima, as candle's argmax picks.
                let best = (0..OUTPUTS).fold(0, |best, a| {
                    if masked(online, a) > masked(online, best) {
                        a
                    } else {
                        best
                    }
                });
                masked(target, best)
            }
        };
        let not_done = 1.0 - terminal[i];
        y[i] = rewards[i] + next_value * not_done * gamma as f32;
    }
}

/// Mean Huber loss (threshold 1) of `Q(s, a) − y` over the batch, and its
/// gradient with respect to every Q-value into `d_q` (zero but at the
/// action taken).
pub fn huber(q: &[f32], actions: &[u32], y: &[f32], d_q: &mut [f32]) -> f32 {
    d_q.fill(0.0);
    let samples = y.len() as f32;
    let mut total = 0.0f64;
    let rows = q.chunks_exact(OUTPUTS).zip(d_q.chunks_exact_mut(OUTPUTS));
    for ((row, d_row), (&action, &y)) in rows.zip(actions.iter().zip(y)) {
        let a = action as usize % OUTPUTS;
        let error = row[a] - y;
        let quadratic = error.abs().min(1.0);
        total += f64::from(0.5 * quadratic * quadratic + (error.abs() - quadratic));
        d_row[a] = error.clamp(-1.0, 1.0) / samples;
    }
    (total / f64::from(samples)) as f32
}

/// The networks and optimiser of a run.
pub struct Learner {
    net: Network,
    online: Weights,
    target: Weights,
    optimizer: Adam,
    grads: Vec<f32>,
    /// The training forward at `s` and its backward.
    learning: Workspace,
    /// The evaluation forwards at `s'`.
    bootstrapping: Workspace,
    q_online_next: Vec<f32>,
    y: Vec<f32>,
    batch: Batch,
    /// The step's threads beyond the caller's (none for one thread).
    pool: Option<rayon::ThreadPool>,
}

impl Learner {
    /// Fresh networks: θ drawn from the run's weight stream, or the weights
    /// of `init`; θ⁻ = θ; zero Adam moments.
    pub fn new(args: &TrainArgs, init: Option<&Path>) -> Result<Self> {
        let online = match init {
            Some(path) => Weights::load(path)?,
            None => Weights::initial(&mut seeds::stream(args.seed, Purpose::Weights))?,
        };
        Self::from_weights(online, args.learning_rate, args.threads())
    }

    /// A learner starting at θ = θ⁻ = `online`, taking its steps on
    /// `threads` threads (any number gives the same bits).
    pub fn from_weights(online: Weights, learning_rate: f64, threads: usize) -> Result<Self> {
        let pool = match threads {
            0 | 1 => None,
            n => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .thread_name(|i| format!("learner-{i}"))
                    .build()
                    .context("cannot start the learner's threads")?,
            ),
        };
        let net = Network::new();
        let learned = net.layout().learned;
        Ok(Self {
            target: online.clone(),
            online,
            optimizer: Adam::new(learned, AdamParams::with_lr(learning_rate)),
            grads: vec![0.0; learned],
            net,
            learning: Workspace::default(),
            bootstrapping: Workspace::default(),
            q_online_next: Vec::new(),
            y: Vec::new(),
            batch: Batch::default(),
            pool,
        })
    }

    /// The learner a checkpoint saved after `gradient_steps` steps.
    pub(crate) fn restore(args: &TrainArgs, files: &RunFiles, gradient_steps: u64) -> Result<Self> {
        let mut learner = Self::new(args, Some(&files.model))?;
        learner.target = Weights::load(&files.target)?;
        let parts = learned_parts(&learner.net);
        learner
            .optimizer
            .load(&files.optimizer, gradient_steps, &parts)?;
        Ok(learner)
    }

    /// θ.
    pub fn online(&self) -> &Weights {
        &self.online
    }

    /// One Adam step on a batch from `buffer`; returns the loss.
    pub fn gradient_step(
        &mut self,
        args: &TrainArgs,
        buffer: &ReplayBuffer,
        rng: &mut ChaCha8Rng,
    ) -> Result<f32> {
        let mut batch = std::mem::take(&mut self.batch);
        buffer.sample(args.batch_size, rng, &mut batch);
        let loss = self.step_on(args.algo, args.gamma, &batch);
        self.batch = batch;
        loss
    }

    /// One Adam step on `batch`; returns the loss.
    pub fn step_on(&mut self, algo: Algorithm, gamma: f64, batch: &Batch) -> Result<f32> {
        let samples = batch.actions.len();
        if samples == 0 {
            bail!("a gradient step needs a batch; the replay buffer is empty");
        }
        self.q_online_next.resize(samples * OUTPUTS, 0.0);
        match algo {
            Algorithm::Ddqn => self.q_online_next.copy_from_slice(self.net.forward_eval(
                &self.online,
                &batch.next_observations,
                &mut self.bootstrapping,
                self.pool.as_ref(),
            )),
            // DQN's target does not use the online network at s'.
            Algorithm::Dqn => self.q_online_next.fill(0.0),
        }
        let q_target_next = self.net.forward_eval(
            &self.target,
            &batch.next_observations,
            &mut self.bootstrapping,
            self.pool.as_ref(),
        );
        self.y.resize(samples, 0.0);
        bootstrap(
            algo,
            &self.q_online_next,
            q_target_next,
            &batch.next_mask,
            &batch.rewards,
            &batch.terminal,
            gamma,
            &mut self.y,
        );
        let q = self
            .net
            .forward_train(
                &mut self.online,
                &batch.observations,
                &mut self.learning,
                self.pool.as_ref(),
            )
            .to_vec();
        let loss = huber(&q, &batch.actions, &self.y, self.learning.d_q_mut());
        self.net.backward(
            &self.online,
            &batch.observations,
            &mut self.learning,
            &mut self.grads,
            self.pool.as_ref(),
        );
        let learned = self.net.layout().learned;
        self.optimizer
            .step(&mut self.online.values[..learned], &self.grads);
        Ok(loss)
    }

    /// θ⁻ ← θ.
    pub fn sync_target(&mut self) {
        self.target.values.copy_from_slice(&self.online.values);
    }

    /// Writes θ alone to `path` (the best weights of a validated run).
    pub(crate) fn save_online(&self, path: &Path) -> Result<()> {
        atomically(path, |partial| self.online.save(partial))
    }

    /// Saves θ, θ⁻ and the optimiser's moments, each atomically.
    pub(crate) fn save(&self, files: &RunFiles) -> Result<()> {
        atomically(&files.model, |p| self.online.save(p))?;
        atomically(&files.target, |p| self.target.save(p))?;
        let parts = learned_parts(&self.net);
        atomically(&files.optimizer, |p| self.optimizer.save(p, &parts))
    }
}

fn learned_parts(net: &Network) -> Vec<crate::net::layout::Part> {
    net.layout()
        .parts()
        .into_iter()
        .filter(|p| p.learned)
        .collect()
}

/// Writes `path` through a partial file renamed into place.
fn atomically(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let partial = path.with_extension("partial.safetensors");
    write(&partial)?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::replay::MASKED_Q;

    /// One step from the same weights on each of several random batches
    /// agrees with candle's (recorded: `learn::reference_cases`). Steps are
    /// compared one at a time: over several, the two sides' rounding-level
    /// differences move the running statistics apart and, through Double
    /// DQN's argmax, can change a bootstrap target outright.
    #[test]
    fn loss_and_adam_steps_agree_with_candle() {
        use crate::learn::reference_cases::{
            assert_step_close, learner_cases, Recording, GAMMA, LEARNING_RATE,
        };
        let recorded = Recording::committed();
        for (name, algo, start, batch) in learner_cases() {
            let mut ours = Learner::from_weights(start, LEARNING_RATE, 1).unwrap();
            let loss = ours.step_on(algo, GAMMA, &batch).unwrap();
            assert_step_close(
                &name,
                loss,
                &ours.online().values,
                recorded.get(&format!("{name}.loss"))[0],
                recorded.get(&format!("{name}.online")),
            );
        }
    }

    #[test]
    fn dqn_and_ddqn_targets_by_hand() {
        // Two transitions. The online network prefers action 1 in the first
        // next state, the target network action 0; action 2 is masked.
        let online = [
            [1.0, 5.0, 9.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 2.0],
        ]
        .concat();
        let target = [
            [4.0, 2.0, 8.0, 0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0, 1.0, 1.0, 3.0],
        ]
        .concat();
        let m = MASKED_Q;
        let mask = [[0.0, 0.0, m, 0.0, 0.0, 0.0], [0.0; 6]].concat();
        let y = |algo| {
            let mut y = [0.0; 2];
            bootstrap(
                algo,
                &online,
                &target,
                &mask,
                &[1.0, 0.5],
                &[0.0, 1.0],
                0.5,
                &mut y,
            );
            y
        };
        // DQN: max over allowed target values = 4 → 1 + 0.5·4; the second is terminal.
        assert_eq!(y(Algorithm::Dqn), [3.0, 0.5]);
        // DDQN: online argmax over allowed = action 1 → target value 2 → 1 + 0.5·2.
        assert_eq!(y(Algorithm::Ddqn), [2.0, 0.5]);
    }

    #[test]
    fn huber_is_quadratic_then_linear_and_so_is_its_gradient() {
        // Q-values of the taken actions 0.5, −2, 3 above targets of 0.
        let mut q = [0.0f32; 18];
        q[0] = 0.5;
        q[6 + 1] = -2.0;
        q[12 + 2] = 3.0;
        let mut d_q = [9.0f32; 18];
        let loss = huber(&q, &[0, 1, 2], &[0.0; 3], &mut d_q);
        assert!((loss - (0.125 + 1.5 + 2.5) / 3.0).abs() < 1e-6);
        let mut want = [0.0f32; 18];
        want[0] = 0.5 / 3.0;
        want[7] = -1.0 / 3.0;
        want[14] = 1.0 / 3.0;
        assert_eq!(d_q, want);
    }
}
