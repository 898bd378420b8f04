//! The clairvoyant bound: the most TIME any policy could earn in an
//! episode, flying the six actions through the safety filter and knowing
//! the whole future.
//!
//! Neither the target's path nor the wind's drift depends on what the UAV
//! does (each draws from its own stream, one draw per step), so both are
//! rolled out first. Then a dynamic programme runs over the states the UAV
//! can reach at each step, keeping for each the most visible steps of any
//! path there; its best final value is the optimum. No policy, learned or
//! not, can beat it in that episode, so a cell whose bound is under a goal
//! shows the goal unreachable; a bound well above a policy shows the gap is
//! what the policy does not know (the target's turns, the drift), not what
//! the aircraft cannot do.
//!
//! Exact up to one merge: states whose positions round to the same
//! millimetre (at the same level) are kept as one, the one with more
//! visible steps. The commands a policy may issue from a state are the
//! filter's safe actions and the filter's fallback (what a `Hold` becomes),
//! so the bound is for policies under the same filter as every other.

use crate::eval::aggregate::Estimate;
use crate::eval::probe::ProbeCell;
use crate::world::env::{transition, Env, EpisodeError};
use crate::world::reward::classify;
use crate::world::settings::{SimConfig, ValidSettings};
use anyhow::{anyhow, Context, Result};
use firmware_core::action::UavState;
use firmware_core::geometry::{collides_with_any, ObstacleMap, Sighting};
use firmware_core::safety::{Command, SafetyFilter};
use serde::Serialize;
use std::collections::hash_map::DefaultHasher;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::hash::BuildHasherDefault;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Positions are merged on a grid of this many metres.
pub const MERGE_M: f32 = 1e-3;

/// One episode's bound.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeBound {
    /// The most visible steps any path earns.
    pub visible_steps: u32,
    /// Steps in the episode.
    pub steps: u32,
    /// The most states the programme held at one step.
    pub peak_states: usize,
    /// After the first step the target is outside the footprint the UAV
    /// had at the start: a policy that does not guess which way it drives
    /// has lost it at once.
    pub leaves_start_footprint: bool,
}

impl EpisodeBound {
    /// The bound as TIME, %.
    pub fn time_pct(&self) -> f64 {
        100.0 * f64::from(self.visible_steps) / f64::from(self.steps.max(1))
    }
}

/// A state's merge key: its level and its position in millimetres.
type Key = (u8, i64, i64);

/// The states of one step, each with its most visible steps. A fixed hasher,
/// so states are visited (and ties kept) in the same order on every run:
/// `RandomState` made the merged positions, and so the state counts, differ
/// from run to run.
type States = HashMap<Key, (UavState, u32), BuildHasherDefault<DefaultHasher>>;

fn key(state: &UavState) -> Key {
    let p = state.position().horizontal();
    let cell = |v: f32| (f64::from(v) / f64::from(MERGE_M)).round() as i64;
    (state.level(), cell(p.x), cell(p.y))
}

/// The commands a policy can have flown from `state`: each safe action, and
/// the fallback a `Hold` turns into (when it is not one of them).
fn commands(
    filter: &SafetyFilter,
    state: &UavState,
    map: &ObstacleMap,
) -> impl Iterator<Item = Command> {
    let mask = filter.mask(state, map);
    let fallback = filter.fallback(state, map);
    let extra = match fallback {
        Command::Move(action) if mask.iter().any(|a| a == action) => None,
        other => Some(other),
    };
    mask.iter().map(Command::Move).chain(extra)
}

/// The bound for episode `episode` of `seed` in `settings`: the same world
/// (obstacles, target path, drift) a policy meets there.
pub fn episode_bound(
    settings: &ValidSettings,
    seed: u64,
    episode: u64,
) -> Result<EpisodeBound, EpisodeError> {
    let mut env = Env::new(settings, seed, episode)?;
    let obstacles = env.obstacles().clone();
    let core = settings.core();
    let (motion, filter, fov) = (core.motion(), core.safety(), core.fov());
    let steps = settings.raw().episode.max_steps;
    let mut states = States::default();
    states.insert(key(&env.uav()), (env.uav(), 0));
    let mut peak_states = 1;
    let start = env.uav().position();
    let mut leaves_start_footprint = false;
    for step in 0..steps {
        // Env::step's order: the UAV flies, the wind drifts it, the target
        // drives on; both draws are the ones the episode makes.
        let drift = env.draw_drift();
        env.advance_target();
        let target = env.target_position();
        if step == 0 {
            leaves_start_footprint = !Sighting::assess(&start, &target, &obstacles, fov).in_fov;
        }
        let mut next = States::with_capacity_and_hasher(states.len() * 2, Default::default());
        for (uav, seen) in states.values() {
            for command in commands(filter, uav, &obstacles) {
                let after = transition(motion, uav, command, drift);
                let position = after.position();
                let sighting = Sighting::assess(&position, &target, &obstacles, fov);
                let collision = collides_with_any(&position, &obstacles, 0.0);
                let kind = classify(collision, sighting.line_of_sight_clear, sighting.in_fov);
                let value = seen + u32::from(kind.sees_target());
                next.entry(key(&after))
                    .and_modify(|kept| {
                        if value > kept.1 {
                            *kept = (after, value);
                        }
                    })
                    .or_insert((after, value));
            }
        }
        peak_states = peak_states.max(next.len());
        states = next;
    }
    Ok(EpisodeBound {
        visible_steps: states.values().map(|(_, v)| *v).max().unwrap_or(0),
        steps,
        peak_states,
        leaves_start_footprint,
    })
}

/// The bound over one probe cell's episodes.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct CellBound {
    /// The cell.
    pub cell: ProbeCell,
    /// The bound as TIME, %, over the episodes.
    pub time_pct: Estimate,
    /// The most states the programme held at one step, over the episodes.
    pub peak_states: usize,
    /// Episodes whose target leaves the start footprint in the first step.
    pub leaves_start_footprint: usize,
}

/// The bound in every cell of `cells`, episodes `0..episodes` of `seed`
/// (the worlds the probe's policies meet there), on `threads` threads;
/// `progress` after each episode. The result does not depend on `threads`.
pub fn cell_bounds(
    base: &SimConfig,
    cells: &[ProbeCell],
    seed: u64,
    episodes: u64,
    threads: usize,
    progress: impl Fn() + Sync,
) -> Result<Vec<CellBound>> {
    let mut out = Vec::with_capacity(cells.len());
    for cell in cells {
        let settings = cell.settings(base)?;
        let next = AtomicU64::new(0);
        let found: Mutex<Vec<Option<EpisodeBound>>> = Mutex::new(vec![None; episodes as usize]);
        let failure: Mutex<Option<EpisodeError>> = Mutex::new(None);
        std::thread::scope(|scope| {
            for _ in 0..threads.max(1) {
                scope.spawn(|| loop {
                    let episode = next.fetch_add(1, Ordering::Relaxed);
                    if episode >= episodes {
                        break;
                    }
                    match episode_bound(&settings, seed, episode) {
                        Ok(bound) => {
                            if let Ok(mut found) = found.lock() {
                                found[episode as usize] = Some(bound);
                            }
                            progress();
                        }
                        Err(error) => {
                            if let Ok(mut failure) = failure.lock() {
                                failure.get_or_insert(error);
                            }
                            next.store(episodes, Ordering::Relaxed);
                        }
                    }
                });
            }
        });
        if let Some(error) = failure.into_inner().ok().flatten() {
            return Err(error).with_context(|| format!("probe cell {:?}", cell.label));
        }
        let bounds: Vec<EpisodeBound> = found
            .into_inner()
            .map_err(|_| anyhow!("a bound thread panicked"))?
            .into_iter()
            .collect::<Option<_>>()
            .context("an episode's bound is missing")?;
        let values: Vec<f64> = bounds.iter().map(EpisodeBound::time_pct).collect();
        out.push(CellBound {
            cell: *cell,
            time_pct: Estimate::of(&values),
            peak_states: bounds.iter().map(|b| b.peak_states).max().unwrap_or(0),
            leaves_start_footprint: bounds.iter().filter(|b| b.leaves_start_footprint).count(),
        });
    }
    Ok(out)
}

/// The table: one row per cell, the bound's TIME ± 95 % CI.
pub fn markdown(bounds: &[CellBound], command: &str, episodes: u64, seed: u64) -> String {
    let mut md = format!(
        "`{command}`: episodes 0–{} of seed {seed}, the first {episodes} worlds of the probe's cells. \
         The most TIME any policy flying the six actions through the safety filter could earn, \
         knowing the target's whole path and every drift. TIME % ± 95 % CI; \
         beside it, the episodes whose target is outside the start's footprint after one step \
         (the UAV starts above it), and the programme's most states at one step.\n\n\
         | setting | clairvoyant bound | target outside the start footprint after step 1 | states |\n\
         |---|---|---|---|\n",
        episodes.saturating_sub(1)
    );
    for b in bounds {
        let _ = writeln!(
            md,
            "| {} | {} | {} of {} | {} |",
            b.cell.label,
            b.time_pct.display(1),
            b.leaves_start_footprint,
            b.time_pct.n,
            b.peak_states
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::evaluate::run_episode;
    use crate::policy::by_name;
    use crate::world::settings::SimConfig;

    fn short(fov_deg: f32) -> ValidSettings {
        let mut c = SimConfig::default();
        c.episode.max_steps = 60;
        c.vehicle.fov_half_angle_deg = fov_deg;
        c.validate().unwrap()
    }

    #[test]
    fn no_policy_beats_the_bound() {
        for fov in [15.0, 30.0] {
            let settings = short(fov);
            for name in ["pursuit", "random", "vision", "belief"] {
                let mut policy = by_name(name, &settings).unwrap();
                for episode in 0..3 {
                    let bound = episode_bound(&settings, 11, episode).unwrap();
                    let flown = run_episode(&settings, policy.as_mut(), 11, episode).unwrap();
                    let seen = flown.steps[1..].iter().filter(|s| s.visible()).count();
                    assert!(
                        seen as u32 <= bound.visible_steps,
                        "{name} at {fov}°, episode {episode}: {seen} > {bound:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_same_episode_gives_the_same_bound_every_time() {
        let settings = short(15.0);
        let first = episode_bound(&settings, 7, 2).unwrap();
        for _ in 0..3 {
            assert_eq!(episode_bound(&settings, 7, 2).unwrap(), first);
        }
    }

    #[test]
    fn a_wide_camera_over_a_slow_target_is_seen_every_step() {
        let mut c = SimConfig::default();
        c.episode.max_steps = 40;
        c.vehicle.fov_half_angle_deg = 60.0;
        c.roads.target_speed_m = 2.0;
        c.wind.strength = 0.0;
        let settings = c.validate().unwrap();
        let bound = episode_bound(&settings, 3, 0).unwrap();
        assert_eq!(bound.visible_steps, 40, "{bound:?}");
    }
}
