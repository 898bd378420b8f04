//! The safety filter's own test at scale: the random policy (a uniformly
//! random allowed action, the fallback when none is) over many episodes in
//! crowded, windy worlds. Whatever the policy does, the filter must keep it
//! out of every obstacle; the table counts the steps that did collide and
//! how often the filter had no action to offer.

use crate::policy::{Policy, RandomPolicy};
use crate::world::env::Env;
use crate::world::settings::{SimConfig, ValidSettings};
use anyhow::{Context, Result};
use firmware_core::safety::Command;
use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};

/// One world setting's counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct CellCounts {
    /// Episodes run.
    pub episodes: u64,
    /// Steps flown.
    pub steps: u64,
    /// Steps ending inside an obstacle (no margin: the paper's `C^i`).
    pub collision_steps: u64,
    /// Episodes with at least one such step.
    pub collision_episodes: u64,
    /// Steps where the filter allowed no action.
    pub no_action_steps: u64,
    /// Of those, steps the fallback held.
    pub hold_steps: u64,
    /// Of those, steps the fallback flew an escape move.
    pub escape_steps: u64,
}

impl CellCounts {
    fn add(&mut self, other: &CellCounts) {
        self.episodes += other.episodes;
        self.steps += other.steps;
        self.collision_steps += other.collision_steps;
        self.collision_episodes += other.collision_episodes;
        self.no_action_steps += other.no_action_steps;
        self.hold_steps += other.hold_steps;
        self.escape_steps += other.escape_steps;
    }
}

/// A cell of the table.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    /// Obstacles.
    pub obstacles: u8,
    /// Wind strength.
    pub wind: f32,
    /// The filter's drift bound in that world, metres per step.
    pub drift_bound_m: f32,
    /// The counts.
    pub counts: CellCounts,
}

/// Runs one episode of the random policy and counts.
pub fn episode(settings: &ValidSettings, seed: u64, index: u64) -> Result<CellCounts> {
    let mut env = Env::new(settings, seed, index)
        .with_context(|| format!("world of episode {index}, seed {seed}"))?;
    let mut policy = RandomPolicy::new(settings.core());
    policy.begin_episode(seed, index, env.settings());
    let mut counts = CellCounts {
        episodes: 1,
        ..CellCounts::default()
    };
    while !env.is_done() {
        let percept = env.percept();
        let (command, mask) = policy.choose(&percept);
        if mask.is_empty() {
            counts.no_action_steps += 1;
            match command {
                Command::Hold => counts.hold_steps += 1,
                Command::Move(_) => counts.escape_steps += 1,
            }
        }
        let outcome = env.step(command);
        counts.steps += 1;
        counts.collision_steps += u64::from(outcome.collision);
    }
    counts.collision_episodes = u64::from(counts.collision_steps > 0);
    Ok(counts)
}

/// `episodes` episodes of `settings` from `seed`, split over `threads`;
/// `progress` is called after each episode.
pub fn run_cell(
    settings: &ValidSettings,
    seed: u64,
    episodes: u64,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<CellCounts> {
    let next = AtomicU64::new(0);
    let threads = threads.max(1);
    let results: Vec<Result<CellCounts>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut total = CellCounts::default();
                    loop {
                        let index = next.fetch_add(1, Ordering::Relaxed);
                        if index >= episodes {
                            return Ok(total);
                        }
                        total.add(&episode(settings, seed, index)?);
                        progress();
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a worker panicked")))
            })
            .collect()
    });
    let mut total = CellCounts::default();
    for r in results {
        total.add(&r?);
    }
    Ok(total)
}

/// The settings of one cell: `base` with `obstacles` and `wind`.
pub fn cell_settings(base: &SimConfig, obstacles: u8, wind: f32) -> Result<ValidSettings> {
    let mut config = base.clone();
    config.world.obstacle_count = obstacles;
    config.wind.strength = wind;
    Ok(config.validate()?)
}

/// The markdown table of `cells`.
pub fn markdown(cells: &[Cell], seed: u64) -> String {
    let episodes = cells.first().map_or(0, |c| c.counts.episodes);
    let steps = cells
        .first()
        .map_or(0, |c| c.counts.steps / c.counts.episodes.max(1));
    let mut md = format!(
        "Random policy (uniform among the allowed actions, the fallback when none is), \
         {episodes} episodes of {steps} steps per cell, seed {seed} \
         (`sim-host filter-check`).\n\n\
         | obstacles | wind | drift bound (m/step) | collision steps (episodes) | \
         steps with no action allowed | of which held | of which escaped |\n\
         |---|---|---|---|---|---|---|\n"
    );
    for c in cells {
        let k = &c.counts;
        md.push_str(&format!(
            "| {} | {} | {:.1} | {} ({}) | {} | {} | {} |\n",
            c.obstacles,
            c.wind,
            c.drift_bound_m,
            k.collision_steps,
            k.collision_episodes,
            k.no_action_steps,
            k.hold_steps,
            k.escape_steps
        ));
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_is_the_sum_of_its_episodes_whatever_the_threads() {
        let mut base = SimConfig::default();
        base.episode.max_steps = 60;
        let settings = cell_settings(&base, 7, 4.0).unwrap();
        let one = run_cell(&settings, 3, 6, 1, &|| {}).unwrap();
        let two = run_cell(&settings, 3, 6, 2, &|| {}).unwrap();
        assert_eq!(one, two);
        let mut sum = CellCounts::default();
        for k in 0..6 {
            sum.add(&episode(&settings, 3, k).unwrap());
        }
        assert_eq!(one, sum);
        assert_eq!(one.steps, 360);
        assert_eq!(one.no_action_steps, one.hold_steps + one.escape_steps);
    }
}
