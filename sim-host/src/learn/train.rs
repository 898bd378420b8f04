//! TF-DQN and TF-DDQN training (paper, "Proposed Approach" and Appendices),
//! one readable path in the manner of CleanRL's `dqn.py`.
//!
//! Per episode `k` the exploration probability is
//! `p = (1 − p_sat)·e^{−α k} + p_sat` (Appendix A); search-space
//! exploration acts randomly with `p_SS` once `t_nv` passes the threshold
//! (Appendix C). Every `train_every` environment steps, one Adam step on a
//! replay batch:
//!
//! ```text
//! TF-DQN  (Eq. q_learning_target):  y = r + γ(1 − done)·max_a' Q_θ⁻(s', a')
//! TF-DDQN (Eq. target_ddqn):        a* = argmax_a' Q_θ(s', a')
//!                                   y = r + γ(1 − done)·Q_θ⁻(s', a*)
//! loss = mean Huber_1(Q_θ(s, a) − y)
//! ```
//!
//! `max` and `argmax` run over the actions the safety filter allows at `s'`;
//! the target network `θ⁻` is copied from `θ` every `target_sync` gradient
//! steps. The paper's loss is the squared error (Eq. of L_i); we use Huber,
//! which is the squared error for |error| ≤ 1 and linear beyond, so a
//! collision's −1000 does not swamp the gradient (DQN, Mnih et al. 2015,
//! clips the error the same way).

use crate::eval::metrics::episode_metrics;
use crate::learn::replay::ReplayBuffer;
use crate::output::write_text;
use crate::policy::ablation::Ablation;
use crate::policy::estimate::Estimate;
use crate::policy::learned::LearnedPolicy;
use crate::policy::Policy;
use crate::seeds::{self, Purpose};
use crate::world::env::Env;
use crate::world::settings::ValidSettings;
use anyhow::{bail, Context, Result};
use firmware_core::safety::Command;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

use crate::learn::checkpoint::{append_curve, append_validation, RunFiles, Validation};
pub use crate::learn::checkpoint::{
    process_cpu_seconds, read_curve, Checkpoint, CurvePoint, EpisodeReport,
};
pub use crate::learn::learner::{bootstrap, huber, Learner};
pub use crate::policy::learned::Algorithm;

/// Training hyperparameters (the world's are in the TOML settings).
#[derive(Clone, Debug, Serialize, Deserialize, clap::Args)]
pub struct TrainArgs {
    /// Bootstrap target: dqn (TF-DQN) or ddqn (TF-DDQN).
    #[arg(long, value_enum, default_value = "ddqn")]
    pub algo: Algorithm,
    /// Training episodes of the run, in all (each a new world: obstacles,
    /// target path, wind); with `--resume`, the total to continue to.
    #[arg(long, default_value_t = 250)]
    pub episodes: u64,
    /// Discount γ. The paper's Table 1 gives 0.1, a horizon of about one
    /// step; 0.9 lets the value of keeping the target in view ten steps
    /// ahead shape the policy.
    #[arg(long, default_value_t = 0.9)]
    pub gamma: f64,
    /// Adam learning rate. The paper's 0.01 diverged in our runs at this
    /// reward scale; 1e-3 is Adam's usual default.
    #[arg(long, default_value_t = 1e-3)]
    pub learning_rate: f64,
    /// Replay batch size.
    #[arg(long, default_value_t = 64, hide_short_help = true)]
    pub batch_size: usize,
    /// Replay buffer capacity, transitions.
    #[arg(long, default_value_t = 50_000, hide_short_help = true)]
    pub buffer_size: usize,
    /// Environment steps before the first gradient step.
    #[arg(long, default_value_t = 2_000, hide_short_help = true)]
    pub learning_starts: u64,
    /// Environment steps per gradient step.
    #[arg(long, default_value_t = 4, hide_short_help = true)]
    pub train_every: u64,
    /// Gradient steps between target-network syncs (τ).
    #[arg(long, default_value_t = 500, hide_short_help = true)]
    pub target_sync: u64,
    /// Rewards are multiplied by this before learning (Algorithm 1's values
    /// reach ±1000; Q-values near unit size train better).
    #[arg(long, default_value_t = 0.01, hide_short_help = true)]
    pub reward_scale: f32,
    /// Seed of the run: worlds, exploration, initial weights, sampling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Episodes between checkpoints.
    #[arg(long, default_value_t = 50, hide_short_help = true)]
    pub checkpoint_every: u64,
    /// Episodes of the final evaluation (seed + 1000, unseen worlds).
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: u64,
    /// Greedy validation episodes at every checkpoint, in the worlds of
    /// the seed plus 2000 (unseen in training and in the final evaluation);
    /// the weights of the best mean TIME so far are kept as
    /// `best.safetensors` (DQN's greedy policy can get worse as training
    /// goes on). 0: none.
    #[arg(long, default_value_t = 0, hide_short_help = true)]
    #[serde(default)]
    pub validation_episodes: u64,
    /// Blank part of the observation (ablation study; such a run cannot be
    /// exported).
    #[arg(long, value_enum, default_value = "none", hide_short_help = true)]
    #[serde(default)]
    pub ablate: Ablation,
    /// Where the observation places the target: the last sighting, or the
    /// last sighting dead-reckoned at the track's velocity (the shipped
    /// model's; see `firmware_core::observe`).
    #[arg(
        long,
        value_enum,
        default_value = "last-sighting",
        hide_short_help = true
    )]
    #[serde(default)]
    pub target_estimate: Estimate,
    /// Threads of a gradient step; 0: one per core (Slurm's
    /// `--cpus-per-task` under Slurm). Any number gives the same bytes (the
    /// batch is cut into fixed chunks whose sums are added in order).
    #[arg(long, default_value_t = 0)]
    #[serde(default)]
    pub threads: usize,
}

impl TrainArgs {
    /// The threads a gradient step takes: `--threads`, or the cores Slurm
    /// gave the job, or one per core.
    pub fn threads(&self) -> usize {
        let slurm = std::env::var("SLURM_CPUS_PER_TASK")
            .ok()
            .and_then(|n| n.parse::<usize>().ok())
            .filter(|&n| n > 0);
        match self.threads {
            0 => {
                slurm.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
            }
            n => n,
        }
    }

    /// Refuses values that would divide by zero, allocate without bound or
    /// make the loss meaningless, with the flag to change.
    pub fn check(&self) -> Result<()> {
        let problems = [
            (
                self.episodes > seeds::MAX_EPISODES,
                "--episodes must be at most 2^38",
            ),
            (
                !(0.0..=1.0).contains(&self.gamma),
                "--gamma must lie in [0, 1]",
            ),
            (
                !(self.learning_rate > 0.0 && self.learning_rate.is_finite()),
                "--learning-rate must be positive and finite",
            ),
            (self.batch_size == 0, "--batch-size must be at least 1"),
            (
                self.validation_episodes > 100_000,
                "--validation-episodes must be at most 100000",
            ),
            (
                self.buffer_size == 0 || self.buffer_size > crate::learn::replay::MAX_CAPACITY,
                "--buffer-size must lie in 1..=1000000",
            ),
            (self.train_every == 0, "--train-every must be at least 1"),
            (self.target_sync == 0, "--target-sync must be at least 1"),
            (
                self.checkpoint_every == 0,
                "--checkpoint-every must be at least 1",
            ),
            (
                !(self.reward_scale > 0.0 && self.reward_scale.is_finite()),
                "--reward-scale must be positive and finite",
            ),
        ];
        match problems.iter().find(|(bad, _)| *bad) {
            Some((_, message)) => bail!("{message}"),
            None => Ok(()),
        }
    }
}

/// Seed offset of the validation worlds (the final evaluation's is 1000).
pub const VALIDATION_SEED_OFFSET: u64 = 2000;

/// The policy of the run's online network, observing as `args` say (the
/// ablation, the target estimate): training and validation see alike.
fn observing_policy(
    name: &str,
    state: &RunState,
    settings: &ValidSettings,
    args: &TrainArgs,
) -> LearnedPolicy {
    let mut policy =
        LearnedPolicy::new(name, state.learner.online().clone(), settings.core(), None);
    policy.ablation = args.ablate;
    policy.target_estimate = args.target_estimate.core();
    policy
}

/// Flies the greedy policy of θ on the validation episodes, appends the
/// result to `validation.csv`, and keeps θ as `best.safetensors` when it
/// beats the best so far.
fn validate(
    settings: &ValidSettings,
    state: &mut RunState,
    args: &TrainArgs,
    files: &RunFiles,
) -> Result<()> {
    let mut policy = observing_policy("validation", state, settings, args);
    let seed = args.seed.wrapping_add(VALIDATION_SEED_OFFSET);
    let evaluation = crate::eval::evaluate::evaluate(
        settings,
        &mut policy,
        &[seed],
        args.validation_episodes,
        crate::eval::evaluate::Records::Drop,
        |_| {},
    )?;
    let result = Validation {
        episode: state.checkpoint.episodes_done,
        time_pct: evaluation.summary.time_pct.mean,
    };
    append_validation(&files.validation, &result)?;
    if state
        .checkpoint
        .best
        .is_none_or(|b| result.time_pct > b.time_pct)
    {
        state.learner.save_online(&files.best)?;
        state.checkpoint.best = Some(result);
    }
    Ok(())
}

/// Exploration probability of episode `k` (Appendix A).
pub fn exploration_probability(k: u64, alpha: f64, p_sat: f64) -> f64 {
    (1.0 - p_sat) * (-alpha * k as f64).exp() + p_sat
}

/// Everything a run carries from one episode to the next.
struct RunState {
    checkpoint: Checkpoint,
    learner: Learner,
    buffer: ReplayBuffer,
    replay_rng: ChaCha8Rng,
}

/// Starts a run in `out` (which must not hold one) and trains it for
/// `args.episodes` episodes in `settings`; `init` starts from other weights
/// (lifelong learning / curriculum). Every random stream comes from
/// `args.seed` (module [`crate::seeds`]), so the same call writes the same
/// `model.safetensors` and `curve.csv`. `on_episode` reports progress.
pub fn train(
    settings: &ValidSettings,
    args: &TrainArgs,
    out: &Path,
    init: Option<&Path>,
    on_episode: impl FnMut(&EpisodeReport),
) -> Result<(Checkpoint, Vec<CurvePoint>)> {
    args.check()?;
    let files = RunFiles::in_dir(out);
    if files.checkpoint.exists() {
        bail!(
            "{} holds a run already: resume it, or choose another directory",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_text(&files.config, &toml::to_string(settings.raw())?)?;
    let state = RunState {
        checkpoint: Checkpoint {
            args: args.clone(),
            episodes_done: 0,
            env_steps: 0,
            gradient_steps: 0,
            training_seconds: 0.0,
            cpu_seconds: process_cpu_seconds().map(|_| 0.0),
            init_from: init.map(Path::to_path_buf),
            replay_word_pos: String::new(),
            best: None,
        },
        learner: Learner::new(args, init)?,
        buffer: ReplayBuffer::new(args.buffer_size),
        replay_rng: seeds::stream(args.seed, Purpose::Replay),
    };
    run(settings, state, &files, on_episode)
}

/// Continues the run in `out` up to `episodes` episodes in all, with the
/// arguments, world, weights, optimiser state, replay buffer and sampling
/// stream its last checkpoint saved, on `threads` threads (0: one per
/// core; the count changes no byte): the result is the run that `train`
/// with `episodes` would have written in one go.
pub fn resume(
    out: &Path,
    episodes: u64,
    threads: usize,
    on_episode: impl FnMut(&EpisodeReport),
) -> Result<(Checkpoint, Vec<CurvePoint>)> {
    let files = RunFiles::in_dir(out);
    let text = std::fs::read_to_string(&files.checkpoint)
        .with_context(|| format!("no run to resume in {}", out.display()))?;
    let mut checkpoint: Checkpoint = serde_json::from_str(&text)
        .with_context(|| format!("malformed {}", files.checkpoint.display()))?;
    if episodes < checkpoint.episodes_done {
        bail!(
            "{} has trained {} episodes already; ask for at least that many",
            out.display(),
            checkpoint.episodes_done
        );
    }
    let word_pos: u128 = checkpoint.replay_word_pos.parse().with_context(|| {
        format!(
            "{} was written before exact resume (no replay_word_pos): retrain it",
            files.checkpoint.display()
        )
    })?;
    let settings = crate::world::settings::SimConfig::load(&files.config)?;
    checkpoint.args.episodes = episodes;
    checkpoint.args.threads = threads;
    let args = &checkpoint.args;
    let mut replay_rng = seeds::stream(args.seed, Purpose::Replay);
    replay_rng.set_word_pos(word_pos);
    let state = RunState {
        learner: Learner::restore(args, &files, checkpoint.gradient_steps)?,
        buffer: ReplayBuffer::load(&files.replay)?,
        replay_rng,
        checkpoint,
    };
    run(&settings, state, &files, on_episode)
}

/// The training loop, from `state.checkpoint.episodes_done` to
/// `state.checkpoint.args.episodes`.
fn run(
    settings: &ValidSettings,
    mut state: RunState,
    files: &RunFiles,
    mut on_episode: impl FnMut(&EpisodeReport),
) -> Result<(Checkpoint, Vec<CurvePoint>)> {
    let args = state.checkpoint.args.clone();
    args.check()?;
    let core = settings.core();
    let exploration = &core.config().exploration;
    let mut policy = observing_policy("training", &state, settings, &args);
    let mut curve = Vec::new();
    let first = state.checkpoint.episodes_done;
    let mut unsaved = 0;
    for k in first..args.episodes {
        let started = Instant::now();
        let cpu_started = process_cpu_seconds();
        let checkpoint = &mut state.checkpoint;
        let epsilon = exploration_probability(
            k,
            f64::from(exploration.alpha),
            f64::from(exploration.p_sat),
        );
        policy.epsilon = epsilon;
        let mut env = Env::new(settings, args.seed, k)?;
        policy.begin_episode(args.seed, k, env.settings());
        let mut situation = policy.observe(&env.percept());
        let (mut loss_sum, mut losses) = (0.0f64, 0u64);
        let grads_before = checkpoint.gradient_steps;
        let mut trajectory = crate::eval::trajectory::Trajectory::start(&env, k);
        let steps_before = checkpoint.env_steps;
        while !env.is_done() {
            let command = policy.choose(&situation);
            let outcome = env.step(command);
            trajectory.push(&env, command, &outcome);
            let next = policy.observe(&env.percept());
            if let Command::Move(action) = command {
                let terminal = outcome.done && outcome.collision || next.mask.is_empty();
                state.buffer.push(
                    &situation.input,
                    action.index(),
                    outcome.reward * args.reward_scale,
                    &next.input,
                    next.mask,
                    terminal,
                );
            }
            situation = next;
            checkpoint.env_steps += 1;
            if checkpoint.env_steps >= args.learning_starts
                && checkpoint.env_steps.is_multiple_of(args.train_every)
            {
                let loss =
                    state
                        .learner
                        .gradient_step(&args, &state.buffer, &mut state.replay_rng)?;
                loss_sum += f64::from(loss);
                losses += 1;
                checkpoint.gradient_steps += 1;
                if checkpoint.gradient_steps.is_multiple_of(args.target_sync) {
                    state.learner.sync_target();
                }
                policy.set_weights(state.learner.online());
            }
        }
        let seconds = started.elapsed().as_secs_f64();
        checkpoint.training_seconds += seconds;
        checkpoint.cpu_seconds = match (checkpoint.cpu_seconds, cpu_started, process_cpu_seconds())
        {
            (Some(total), Some(from), Some(to)) => Some(total + (to - from)),
            _ => None,
        };
        checkpoint.episodes_done = k + 1;
        let metrics = episode_metrics(&trajectory, &settings.raw().evaluation);
        let point = CurvePoint {
            episode: k,
            epsilon,
            rew: metrics.rew,
            time_pct: metrics.time_pct,
            collisions: metrics.collisions,
            loss: if losses > 0 {
                loss_sum / losses as f64
            } else {
                f64::NAN
            },
        };
        on_episode(&EpisodeReport {
            point,
            env_steps_per_s: (checkpoint.env_steps - steps_before) as f64 / seconds,
            gradient_steps_per_s: (checkpoint.gradient_steps - grads_before) as f64 / seconds,
        });
        curve.push(point);
        unsaved += 1;
        let last = k + 1 == args.episodes;
        if (k + 1).is_multiple_of(args.checkpoint_every) || last {
            // The curve, the weights, the buffer and the counters describe
            // the same episode; checkpoint.json goes last, so a crash in
            // between leaves the previous checkpoint's counters.
            append_curve(&files.curve, &curve[curve.len() - unsaved..])?;
            unsaved = 0;
            state.learner.save(files)?;
            if args.validation_episodes > 0 {
                validate(settings, &mut state, &args, files)?;
            }
            let checkpoint = &mut state.checkpoint;
            state.buffer.save(&files.replay)?;
            checkpoint.replay_word_pos = state.replay_rng.get_word_pos().to_string();
            write_text(
                &files.checkpoint,
                &serde_json::to_string_pretty(&checkpoint)?,
            )?;
        }
    }
    Ok((state.checkpoint, curve))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exploration_schedule_values() {
        assert_eq!(exploration_probability(0, 2.5, 0.1), 1.0);
        let p1 = exploration_probability(1, 2.5, 0.1);
        assert!((p1 - (0.9 * (-2.5f64).exp() + 0.1)).abs() < 1e-12);
        assert!((exploration_probability(1000, 2.5, 0.1) - 0.1).abs() < 1e-12);
        assert!(exploration_probability(3, 0.1, 0.2) > exploration_probability(4, 0.1, 0.2));
    }
}
