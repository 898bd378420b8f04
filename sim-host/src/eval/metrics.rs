//! The paper's target tracking evaluation scheme, per episode ("Target
//! Tracking Evaluation Scheme"), computed from a [`Trajectory`].
//!
//! Read of the paper, with its typos fixed:
//! - **DIS**: mean over the flown steps of the Euclidean distance between
//!   the UAV `(x_D, y_D, z_D)` and the target `(x_T, y_T, 0)`; the horizontal
//!   distance is reported beside it.
//! - **TIME**: steps with the target visible (in the FOV and unobstructed),
//!   also as a percentage of the steps flown.
//! - **REW**: mean per-step reward.
//! - **Dense checkpoints**: `K` instants evenly spaced over the episode,
//!   `t_i = ⌈i·T/K⌉`, `i = 1..K`; checkpoint `i` pairs the target's position
//!   `C_T^i` with the UAV's `C_UAV^i` at `t_i`, compared horizontally.
//!   *Checkpoint Tracking Time %* is the share of them where the UAV is
//!   within the checkpoint radius of the target.
//! - **Sparse checkpoints**: `K_s` points of the target's path at its
//!   extremities (start, end), corners (turns) and junctions passed straight,
//!   in that priority, spread evenly over the episode when there are more
//!   candidates than `K_s`. *Checkpoint Tracking Success %* is the share the
//!   UAV reaches (within the radius) between the target's passing and the
//!   next sparse checkpoint.
//! - **Error metrics** over the `K` dense checkpoints with
//!   `e_i = ‖C_UAV^i − C_T^i‖₂`: RMSE `= √(mean e_i²)`; AEE `= mean e_i` (the
//!   paper writes a 1-norm under the name "Euclidean"; Li & Zhao's AEE uses
//!   the 2-norm); AHE `= K / Σ 1/e_i`; AGE `= (Π e_i)^{1/K}` (the paper's
//!   product runs from 0 to K). When some `e_i = 0`, AHE = AGE = 0, their
//!   limits. These are the harmonic, geometric, arithmetic and quadratic means
//!   of the errors, so AHE ≤ AGE ≤ AEE ≤ RMSE always.

use crate::eval::trajectory::{StepRecord, Trajectory};
use crate::world::settings::EvaluationSettings;
use serde::Serialize;

/// Every per-episode metric.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EpisodeMetrics {
    /// Seed of the run.
    pub seed: u64,
    /// Episode index.
    pub episode: u64,
    /// Steps flown.
    pub steps: u32,
    /// DIS: mean 3-D distance UAV–target, metres.
    pub dis: f64,
    /// Mean horizontal distance UAV–target, metres.
    pub dis_horizontal: f64,
    /// TIME: steps with the target visible.
    pub time_steps: u32,
    /// TIME as a percentage of the steps flown.
    pub time_pct: f64,
    /// REW: mean per-step reward.
    pub rew: f64,
    /// Checkpoint Tracking Time, %.
    pub tracking_time_pct: f64,
    /// Checkpoint Tracking Success, %.
    pub tracking_success_pct: f64,
    /// RMSE over the dense checkpoints, metres.
    pub rmse: f64,
    /// AEE, metres.
    pub aee: f64,
    /// AHE, metres.
    pub ahe: f64,
    /// AGE, metres.
    pub age: f64,
    /// Steps inside an obstacle.
    pub collisions: u32,
    /// Steps with the sight line blocked.
    pub obstructed_steps: u32,
    /// Wall time of the episode, seconds.
    pub eval_seconds: f64,
}

/// Errors of a set of checkpoints: RMSE, AEE, AHE, AGE.
pub fn error_means(errors: &[f64]) -> (f64, f64, f64, f64) {
    if errors.is_empty() {
        return (0.0, 0.0, 0.0, 0.0);
    }
    let k = errors.len() as f64;
    let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / k).sqrt();
    let aee = errors.iter().sum::<f64>() / k;
    let (ahe, age) = if errors.contains(&0.0) {
        (0.0, 0.0)
    } else {
        (
            k / errors.iter().map(|e| 1.0 / e).sum::<f64>(),
            (errors.iter().map(|e| e.ln()).sum::<f64>() / k).exp(),
        )
    };
    (rmse, aee, ahe, age)
}

/// Indices `t_i = ⌈i·T/K⌉`, `i = 1..K`, into the steps `1..=T`.
pub fn dense_checkpoint_steps(flown: u32, count: u32) -> Vec<u32> {
    (1..=count)
        .map(|i| (u64::from(i) * u64::from(flown)).div_ceil(u64::from(count)) as u32)
        .map(|t| t.max(1))
        .collect()
}

/// The sparse checkpoints: `(step, x, y)` of the target's extremities,
/// corners, then junctions, at most `count`, in time order.
pub fn sparse_checkpoints(steps: &[StepRecord], count: usize) -> Vec<(u32, f32, f32)> {
    let (Some(first), Some(last)) = (steps.first(), steps.last()) else {
        return Vec::new();
    };
    let at = |s: &StepRecord| (s.t, s.target_x, s.target_y);
    let turns: Vec<_> = steps
        .iter()
        .filter(|s| s.junction == "turn")
        .map(at)
        .collect();
    let straights: Vec<_> = steps
        .iter()
        .filter(|s| s.junction == "straight")
        .map(at)
        .collect();
    let mut chosen = vec![at(first)];
    if last.t != first.t && count > 1 {
        chosen.push(at(last));
    }
    for pool in [turns, straights] {
        let room = count.saturating_sub(chosen.len());
        chosen.extend(spread(&pool, room));
    }
    chosen.sort_by_key(|c| c.0);
    chosen.dedup_by_key(|c| c.0);
    chosen.truncate(count);
    chosen
}

/// At most `n` items of `pool`, evenly spread over it.
fn spread<T: Copy>(pool: &[T], n: usize) -> Vec<T> {
    if n >= pool.len() {
        return pool.to_vec();
    }
    (0..n)
        .filter_map(|i| pool.get((i * pool.len() + pool.len() / 2) / n.max(1)))
        .copied()
        .collect()
}

/// All metrics of one episode.
pub fn episode_metrics(trajectory: &Trajectory, evaluation: &EvaluationSettings) -> EpisodeMetrics {
    let flown: Vec<&StepRecord> = trajectory.steps.iter().filter(|s| s.t > 0).collect();
    let n = flown.len().max(1) as f64;
    let mean = |f: &dyn Fn(&StepRecord) -> f64| flown.iter().map(|s| f(s)).sum::<f64>() / n;
    // Distances only where the target is known (NaN when it never is).
    let known: Vec<&&StepRecord> = flown.iter().filter(|s| s.target_known).collect();
    let known_mean = |f: &dyn Fn(&StepRecord) -> f64| {
        known.iter().map(|s| f(s)).sum::<f64>() / known.len() as f64
    };
    let time_steps = flown.iter().filter(|s| s.visible()).count() as u32;
    let radius = f64::from(evaluation.checkpoint_radius_m);

    // Steps are in time order: checkpoints are found by binary search, so
    // the metrics stay O(steps + checkpoints · log steps).
    let steps = &trajectory.steps;
    let by_step = |t: u32| {
        steps
            .binary_search_by_key(&t, |s| s.t)
            .ok()
            .and_then(|i| steps.get(i))
    };
    let errors: Vec<f64> = dense_checkpoint_steps(flown.len() as u32, evaluation.dense_checkpoints)
        .into_iter()
        .filter_map(by_step)
        .map(|s| f64::from(s.horizontal_distance()))
        .collect();
    // A checkpoint whose target is unknown is not tracked, and has no error.
    let tracked = errors.iter().filter(|e| **e <= radius).count();
    let known_errors: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite()).collect();
    let (rmse, aee, ahe, age) = error_means(&known_errors);

    let sparse = sparse_checkpoints(&trajectory.steps, evaluation.sparse_checkpoints as usize);
    let reached = sparse
        .iter()
        .enumerate()
        .filter(|(i, (t, x, y))| {
            let until = sparse
                .get(i + 1)
                .map_or(u32::MAX, |next| next.0.saturating_sub(1));
            let from = steps.partition_point(|s| s.t < *t);
            steps
                .get(from..)
                .unwrap_or_default()
                .iter()
                .take_while(|s| s.t <= until.max(*t))
                .any(|s| f64::from((s.uav_x - x).hypot(s.uav_y - y)) <= radius)
        })
        .count();

    EpisodeMetrics {
        seed: trajectory.seed,
        episode: trajectory.episode,
        steps: flown.len() as u32,
        dis: known_mean(&|s| f64::from(s.distance())),
        dis_horizontal: known_mean(&|s| f64::from(s.horizontal_distance())),
        time_steps,
        time_pct: 100.0 * f64::from(time_steps) / n,
        rew: mean(&|s| f64::from(s.reward)),
        tracking_time_pct: 100.0 * tracked as f64 / errors.len().max(1) as f64,
        tracking_success_pct: 100.0 * reached as f64 / sparse.len().max(1) as f64,
        rmse,
        aee,
        ahe,
        age,
        collisions: flown.iter().filter(|s| s.collision).count() as u32,
        obstructed_steps: flown.iter().filter(|s| !s.line_of_sight_clear).count() as u32,
        eval_seconds: trajectory.wall_seconds,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::reward::RewardKind;
    use proptest::prelude::*;

    fn step(t: u32, uav: (f32, f32, f32), target: (f32, f32), visible: bool) -> StepRecord {
        StepRecord {
            t,
            uav_x: uav.0,
            uav_y: uav.1,
            uav_z: uav.2,
            level: 0,
            target_x: target.0,
            target_y: target.1,
            action: 0,
            reward: if visible { 10.0 } else { -2.0 },
            kind: if visible {
                RewardKind::Visible
            } else {
                RewardKind::NotVisible
            },
            in_fov: visible,
            line_of_sight_clear: true,
            collision: false,
            junction: "",
            target_known: true,
        }
    }

    fn trajectory(steps: Vec<StepRecord>) -> Trajectory {
        Trajectory {
            seed: 0,
            episode: 0,
            obstacles: vec![],
            steps,
            wall_seconds: 0.5,
        }
    }

    #[test]
    fn hand_computed_episode() {
        // Four steps; the UAV at 3-4-5 triangles from the target at 12 m up.
        let steps = vec![
            step(0, (0.0, 0.0, 12.0), (0.0, 0.0), true),
            step(1, (3.0, 4.0, 12.0), (0.0, 0.0), true),
            step(2, (0.0, 0.0, 12.0), (0.0, 0.0), true),
            step(3, (6.0, 8.0, 12.0), (0.0, 0.0), false),
            step(4, (0.0, 20.0, 12.0), (0.0, 0.0), false),
        ];
        let eval = EvaluationSettings {
            checkpoint_radius_m: 10.0,
            dense_checkpoints: 4,
            sparse_checkpoints: 2,
        };
        let m = episode_metrics(&trajectory(steps), &eval);
        assert_eq!(m.steps, 4);
        // 3-D distances: 13, 12, √(100+144), √(400+144).
        let dis = (13.0 + 12.0 + 244f64.sqrt() + 544f64.sqrt()) / 4.0;
        assert!((m.dis - dis).abs() < 1e-5, "{}", m.dis);
        assert!((m.dis_horizontal - (5.0 + 0.0 + 10.0 + 20.0) / 4.0).abs() < 1e-6);
        assert_eq!(m.time_steps, 2);
        assert_eq!(m.time_pct, 50.0);
        assert_eq!(m.rew, (10.0 + 10.0 - 2.0 - 2.0) / 4.0);
        // Dense checkpoints at steps 1..4: errors 5, 0, 10, 20; 3 within 10 m.
        assert_eq!(m.tracking_time_pct, 75.0);
        assert!((m.rmse - (525.0f64 / 4.0).sqrt()).abs() < 1e-9);
        assert_eq!(m.aee, 35.0 / 4.0);
        assert_eq!((m.ahe, m.age), (0.0, 0.0), "a zero error");
        // Sparse: start (step 0, reached at once) and end (step 4, the UAV is
        // 20 m away).
        assert_eq!(m.tracking_success_pct, 50.0);
        assert_eq!(m.eval_seconds, 0.5);
    }

    #[test]
    fn error_means_by_hand() {
        let (rmse, aee, ahe, age) = error_means(&[1.0, 2.0, 4.0]);
        assert!((rmse - 7f64.sqrt()).abs() < 1e-12);
        assert!((aee - 7.0 / 3.0).abs() < 1e-12);
        assert!((ahe - 3.0 / 1.75).abs() < 1e-12);
        assert!((age - 2.0).abs() < 1e-12);
    }

    #[test]
    fn dense_checkpoints_spread_over_the_episode() {
        let t = dense_checkpoint_steps(500, 15);
        assert_eq!(t.len(), 15);
        assert_eq!((t[0], t[14]), (34, 500));
        assert!(t.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn sparse_checkpoints_prefer_extremities_then_corners() {
        let mut steps: Vec<StepRecord> = (0..=100)
            .map(|t| step(t, (0.0, 0.0, 10.0), (t as f32, 0.0), true))
            .collect();
        for t in [10, 30, 50, 70, 90] {
            steps[t].junction = "turn";
        }
        for t in [20, 40, 60, 80] {
            steps[t].junction = "straight";
        }
        let chosen: Vec<u32> = sparse_checkpoints(&steps, 5).iter().map(|c| c.0).collect();
        assert_eq!(chosen.len(), 5);
        assert_eq!((chosen[0], chosen[4]), (0, 100));
        assert!(
            chosen[1..4]
                .iter()
                .all(|t| [10, 30, 50, 70, 90].contains(t)),
            "{chosen:?}"
        );
        let all: Vec<u32> = sparse_checkpoints(&steps, 10).iter().map(|c| c.0).collect();
        assert_eq!(all.len(), 10);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2048))]

        #[test]
        fn error_means_are_ordered(errors in proptest::collection::vec(0.0f64..100.0, 1..40)) {
            let (rmse, aee, ahe, age) = error_means(&errors);
            // Equal errors make the means equal; rounding may then put them
            // a few ulps apart in either order.
            let slack = 1e-12 * rmse;
            prop_assert!(
                ahe <= age + slack && age <= aee + slack && aee <= rmse + slack,
                "{ahe} {age} {aee} {rmse}"
            );
        }
    }
}
