//! The training-speed report: the `train_step` bench's figures (the
//! hand-written network against the candle reference, measured in the
//! same run), and, given a training run, what it took and how it learned
//! beside the same command's run on another trainer.
//!
//! ```sh
//! cargo bench -p sim-host --features reference --bench train_step
//! cargo run --release -p sim-host -- training-speed --run RUN --baseline-run OLD --out reports
//! ```

use crate::learn::train::{read_curve, Checkpoint, CurvePoint};
use crate::report::figures::{render_lines, Series};
use crate::report::readme_tables::{estimate, json};
use anyhow::{Context, Result};
use std::fmt::Write;
use std::path::Path;

/// Goal of a gradient step at batch 64 on one thread, ms.
pub const STEP_GOAL_MS: f64 = 3.0;
/// Goal of one acting forward, µs.
pub const ACT_GOAL_US: f64 = 50.0;
/// Goal of the default training run's wall time, minutes.
pub const TRAIN_GOAL_MIN: f64 = 4.0;

/// Criterion's mean of bench `name` under `criterion` (its output
/// directory), in seconds.
pub fn criterion_mean_s(criterion: &Path, name: &str) -> Result<f64> {
    let path = criterion.join(name).join("new/estimates.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {}: run `cargo bench -p sim-host --features reference --bench train_step` first",
            path.display()
        )
    })?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("malformed {}", path.display()))?;
    json["mean"]["point_estimate"]
        .as_f64()
        .map(|ns| ns * 1e-9)
        .with_context(|| format!("{} has no mean", path.display()))
}

fn verdict(met: bool) -> &'static str {
    if met {
        "met"
    } else {
        "**not met**"
    }
}

/// The report's markdown from the bench's output and, if given, a training
/// run's directory.
pub fn markdown(criterion: &Path, run: Option<&Path>, baseline: Option<&Path>) -> Result<String> {
    let step = criterion_mean_s(criterion, "gradient_step_batch64")?;
    let step_ref = criterion_mean_s(criterion, "reference_gradient_step_batch64")?;
    let step_two = criterion_mean_s(criterion, "gradient_step_batch64_threads2")?;
    let act = criterion_mean_s(criterion, "act_forward_batch1")?;
    let act_ref = criterion_mean_s(criterion, "reference_act_forward_batch1")?;
    let mut md = String::new();
    writeln!(
        md,
        "`cargo bench -p sim-host --features reference --bench train_step` (one thread, both paths in the same run):\n"
    )?;
    writeln!(
        md,
        "| | hand-written | candle reference | speed-up | goal |"
    )?;
    writeln!(md, "|---|---:|---:|---:|---|")?;
    writeln!(
        md,
        "| TF-DDQN gradient step, batch 64 | {:.2} ms | {:.2} ms | {:.1}× | ≤ {STEP_GOAL_MS} ms: {} |",
        step * 1e3,
        step_ref * 1e3,
        step_ref / step,
        verdict(step * 1e3 <= STEP_GOAL_MS)
    )?;
    writeln!(
        md,
        "| the same on two threads | {:.2} ms | | {:.1}× | |",
        step_two * 1e3,
        step_ref / step_two,
    )?;
    writeln!(
        md,
        "| acting forward, batch 1 | {:.1} µs | {:.1} µs | {:.1}× | ≤ {ACT_GOAL_US} µs: {} |",
        act * 1e6,
        act_ref * 1e6,
        act_ref / act,
        verdict(act * 1e6 <= ACT_GOAL_US)
    )?;
    if let Some(run) = run {
        let path = run.join("checkpoint.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{} is not a training run", run.display()))?;
        let c: Checkpoint =
            serde_json::from_str(&text).with_context(|| format!("malformed {}", path.display()))?;
        let minutes = c.training_seconds / 60.0;
        writeln!(
            md,
            "\nTraining run `{}` ({} episodes, {} environment steps, {} gradient steps, {}): \
             **{minutes:.1} min** wall ({:.0} environment steps/s, {:.0} gradient steps/s), \
             {} CPU-minutes; goal ≤ {TRAIN_GOAL_MIN} min: {}.",
            run.display(),
            c.episodes_done,
            c.env_steps,
            c.gradient_steps,
            c.args.algo.paper_name(),
            c.env_steps as f64 / c.training_seconds,
            c.gradient_steps as f64 / c.training_seconds,
            c.cpu_seconds
                .map_or("unknown".to_string(), |s| format!("{:.1}", s / 60.0)),
            verdict(minutes <= TRAIN_GOAL_MIN)
        )?;
        if let Some(old) = baseline {
            let (now, before) = (evaluation_time(run)?, evaluation_time(old)?);
            writeln!(
                md,
                "\nWhat it learned, against the same command's run `{}` on the candle \
                 trainer: TIME {} % now, {} % before (100 unseen evaluation episodes, \
                 mean ± 95 % CI); the curves: `training-curves.png`.",
                old.display(),
                now,
                before
            )?;
        }
    }
    Ok(md)
}

/// TIME % of a run's evaluation, `mean ± ci`.
fn evaluation_time(run: &Path) -> Result<String> {
    let summary = json(run, "eval/summary.json")?;
    estimate(&summary, "time_pct", 1)
}

/// Episodes a curve point averages over in the figure.
const SMOOTHING: usize = 10;

/// The mean of the last `SMOOTHING` episodes' `field`, per episode.
fn smoothed(curve: &[CurvePoint], field: impl Fn(&CurvePoint) -> f64) -> Vec<(f64, f64)> {
    (0..curve.len())
        .map(|i| {
            let window = &curve[i.saturating_sub(SMOOTHING - 1)..=i];
            let mean = window.iter().map(&field).sum::<f64>() / window.len() as f64;
            (curve[i].episode as f64, mean)
        })
        .collect()
}

/// TIME and REW per training episode of `run` and `baseline`, side by side.
pub fn curve_figure(run: &Path, baseline: &Path, path: &Path) -> Result<()> {
    let (now, before) = (
        read_curve(&run.join("curve.csv"))?,
        read_curve(&baseline.join("curve.csv"))?,
    );
    let lines = |field: fn(&CurvePoint) -> f64| -> Vec<Series> {
        vec![
            ("candle trainer".to_string(), smoothed(&before, field)),
            ("hand-written network".to_string(), smoothed(&now, field)),
        ]
    };
    render_lines(
        path,
        &format!("Training curves, the same command ({SMOOTHING}-episode means)"),
        "episode",
        &[
            ("TIME %".to_string(), lines(|p| p.time_pct)),
            ("REW".to_string(), lines(|p| p.rew)),
        ],
    )
}
