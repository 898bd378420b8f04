//! Running a policy over episodes and seeds, and the computation metrics.
//!
//! Every episode is a pure function of (settings, seed, episode index, policy
//! state after `begin_episode`), so runs are reproducible and can be split
//! across processes by seed.

use crate::eval::aggregate::Summary;
use crate::eval::metrics::{episode_metrics, EpisodeMetrics};
use crate::eval::trajectory::Trajectory;
use crate::policy::Policy;
use crate::world::env::{Env, EpisodeError};
use crate::world::settings::ValidSettings;
use serde::Serialize;
use std::time::Instant;

/// Flies one episode.
pub fn run_episode(
    settings: &ValidSettings,
    policy: &mut dyn Policy,
    seed: u64,
    episode: u64,
) -> Result<Trajectory, EpisodeError> {
    let started = Instant::now();
    let mut env = Env::new(settings, seed, episode)?;
    policy.begin_episode(seed, episode, env.settings());
    let mut trajectory = Trajectory::start(&env, episode);
    while !env.is_done() {
        let command = policy.act(&env.percept());
        let outcome = env.step(command);
        trajectory.push(&env, command, &outcome);
    }
    trajectory.wall_seconds = started.elapsed().as_secs_f64();
    Ok(trajectory)
}

/// The paper's computation-based metrics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Computation {
    /// Learnable parameters.
    pub parameters: usize,
    /// Training time `t_tr`, hours (`None`: not trained).
    pub training_hours: Option<f64>,
    /// Evaluation time `t_ev`, seconds per episode.
    pub eval_seconds_per_episode: f64,
    /// `CT = t_tr[h] · t_ev[s]^r` with `r = 1` (`None` when not trained, as
    /// in the paper).
    pub computation_time: Option<f64>,
}

/// One episode's result.
#[derive(Clone, Debug)]
pub struct EpisodeResult {
    /// Seed.
    pub seed: u64,
    /// Episode index.
    pub episode: u64,
    /// Its metrics.
    pub metrics: EpisodeMetrics,
    /// Its record, when the evaluation keeps records ([`Records`]).
    pub trajectory: Option<Trajectory>,
}

/// Whether an evaluation keeps every episode's step-by-step record. Without
/// them its memory grows by one [`EpisodeMetrics`] per episode, however long
/// the episodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Records {
    /// Keep them (to write trajectory files).
    Keep,
    /// Drop each once its metrics are computed.
    Drop,
}

/// A policy evaluated over seeds and episodes.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// The policy's name.
    pub policy: String,
    /// Every episode.
    pub episodes: Vec<EpisodeResult>,
    /// The aggregate.
    pub summary: Summary,
    /// Computation metrics.
    pub computation: Computation,
}

/// Evaluates `policy` on `episodes` episodes for each seed, keeping or
/// dropping the step records; `on_episode` is called after each (for
/// progress).
pub fn evaluate(
    settings: &ValidSettings,
    policy: &mut dyn Policy,
    seeds: &[u64],
    episodes: u64,
    records: Records,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<Evaluation, EpisodeError> {
    let mut results = Vec::with_capacity(seeds.len() * episodes as usize);
    for &seed in seeds {
        for episode in 0..episodes {
            let trajectory = run_episode(settings, policy, seed, episode)?;
            let metrics = episode_metrics(&trajectory, &settings.raw().evaluation);
            let result = EpisodeResult {
                seed,
                episode,
                metrics,
                trajectory: (records == Records::Keep).then_some(trajectory),
            };
            on_episode(&result);
            results.push(result);
        }
    }
    let metrics: Vec<EpisodeMetrics> = results.iter().map(|r| r.metrics).collect();
    let summary = Summary::of(&metrics);
    let t_ev = summary.eval_seconds.mean;
    let training_hours = policy.training_hours();
    Ok(Evaluation {
        policy: policy.name(),
        episodes: results,
        summary,
        computation: Computation {
            parameters: policy.parameter_count(),
            training_hours,
            eval_seconds_per_episode: t_ev,
            computation_time: training_hours.map(|h| h * t_ev),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::RandomPolicy;
    use crate::world::settings::SimConfig;

    #[test]
    fn records_are_kept_only_when_asked_and_metrics_do_not_depend_on_it() {
        let mut config = SimConfig::default();
        config.episode.max_steps = 30;
        let settings = config.validate().unwrap();
        let run = |records| {
            let mut policy = RandomPolicy::new(settings.core());
            evaluate(&settings, &mut policy, &[3, 4], 2, records, |_| {}).unwrap()
        };
        let (kept, dropped) = (run(Records::Keep), run(Records::Drop));
        assert!(kept
            .episodes
            .iter()
            .all(|e| e.trajectory.as_ref().is_some_and(|t| t.steps.len() == 31)));
        assert!(dropped.episodes.iter().all(|e| e.trajectory.is_none()));
        let times = |e: &Evaluation| {
            e.episodes
                .iter()
                .map(|r| r.metrics.time_pct)
                .collect::<Vec<_>>()
        };
        assert_eq!(times(&kept), times(&dropped));
    }
}
