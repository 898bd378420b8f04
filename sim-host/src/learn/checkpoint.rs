//! What a run directory holds between sessions: the checkpoint record, the
//! training curve, the run's files, and the process CPU clock.

use crate::learn::train::TrainArgs;
use crate::output::write_atomic;
use anyhow::{Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What the run directory records between sessions: with the files beside
/// it (`model.safetensors`, `target.safetensors`, `optimizer.safetensors`,
/// `replay.zst`, `config.toml`) everything a resumed run needs to continue
/// exactly where an uninterrupted one would be.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The hyperparameters; `episodes` is the run's total.
    pub args: TrainArgs,
    /// Episodes trained so far (the exploration schedule's `k`).
    pub episodes_done: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Gradient steps so far (Adam's `t`).
    pub gradient_steps: u64,
    /// Wall-clock training time so far, seconds.
    pub training_seconds: f64,
    /// Process CPU time of the training so far, seconds (all threads; it
    /// does not grow while the process waits for a core, so runs compare
    /// under varying load). `None` where the platform does not report it.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Weights the run started from, if fine-tuned.
    pub init_from: Option<PathBuf>,
    /// Position of the replay-sampling stream, in 32-bit words (a decimal
    /// string: JSON numbers lose precision beyond 2^53).
    #[serde(default)]
    pub replay_word_pos: String,
    /// The best validation so far (`--validation-episodes`), whose weights
    /// are `best.safetensors`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best: Option<Validation>,
}

impl Checkpoint {
    /// The weights the run in `dir` ships (to its evaluation and to
    /// `export`): the best validated θ when the run was validated, else
    /// the last.
    pub fn shipped_weights(&self, dir: &Path) -> PathBuf {
        let files = RunFiles::in_dir(dir);
        if self.best.is_some() {
            files.best
        } else {
            files.model
        }
    }
}

/// A validation of the greedy policy at a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// Episodes trained when it ran.
    pub episode: u64,
    /// Mean TIME % over the validation episodes.
    pub time_pct: f64,
}

/// One line of the training curve: only what the run computes, no
/// wall-clock figure, so a repeated run writes the same bytes.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Episode index.
    pub episode: u64,
    /// Exploration probability.
    pub epsilon: f64,
    /// Mean per-step reward (REW).
    pub rew: f64,
    /// Steps with the target visible, %.
    pub time_pct: f64,
    /// Collisions.
    pub collisions: u32,
    /// Mean loss of the episode's gradient steps.
    pub loss: f64,
}

/// Progress of one episode: its curve point and how fast it ran.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeReport {
    /// What goes into `curve.csv`.
    pub point: CurvePoint,
    /// Environment steps per second in this episode.
    pub env_steps_per_s: f64,
    /// Gradient steps per second in this episode.
    pub gradient_steps_per_s: f64,
}

/// Files of a run directory.
pub(crate) struct RunFiles {
    pub(crate) model: PathBuf,
    pub(crate) target: PathBuf,
    pub(crate) optimizer: PathBuf,
    pub(crate) replay: PathBuf,
    pub(crate) checkpoint: PathBuf,
    pub(crate) config: PathBuf,
    pub(crate) curve: PathBuf,
    pub(crate) best: PathBuf,
    pub(crate) validation: PathBuf,
}

impl RunFiles {
    pub(crate) fn in_dir(out: &Path) -> Self {
        Self {
            model: out.join("model.safetensors"),
            target: out.join("target.safetensors"),
            optimizer: out.join("optimizer.safetensors"),
            replay: out.join("replay.zst"),
            checkpoint: out.join("checkpoint.json"),
            config: out.join("config.toml"),
            curve: out.join("curve.csv"),
            best: out.join("best.safetensors"),
            validation: out.join("validation.csv"),
        }
    }
}

/// CPU time this process has used, user and system, seconds: fields 14 and
/// 15 of `/proc/self/stat`, in the kernel's `USER_HZ` ticks (100 per second
/// on every Linux architecture). `None` off Linux.
pub fn process_cpu_seconds() -> Option<f64> {
    const USER_HZ: f64 = 100.0;
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let after_name = stat.get(stat.rfind(')')? + 1..)?;
    let mut fields = after_name.split_whitespace().skip(11);
    let user: u64 = fields.next()?.parse().ok()?;
    let system: u64 = fields.next()?.parse().ok()?;
    Some((user + system) as f64 / USER_HZ)
}

/// The rows of the CSV record in `path` (empty when there is none yet);
/// `what` names the record in errors.
fn read_rows<T: DeserializeOwned>(path: &Path, what: &str) -> Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut reader =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    reader
        .deserialize()
        .collect::<Result<_, _>>()
        .with_context(|| format!("malformed {what} {}", path.display()))
}

/// Rewrites the CSV record in `path` as its rows before `rows`' first
/// episode, then `rows`: a run stopped between two saves leaves rows from
/// that episode on, which `rows` replace.
fn extend_rows<T: Serialize + DeserializeOwned + Clone>(
    path: &Path,
    rows: &[T],
    episode: impl Fn(&T) -> u64,
    what: &str,
) -> Result<()> {
    let first = rows.first().map_or(u64::MAX, &episode);
    let mut all: Vec<T> = read_rows(path, what)?
        .into_iter()
        .filter(|row| episode(row) < first)
        .collect();
    all.extend_from_slice(rows);
    write_atomic(path, |w| {
        let mut writer = csv::Writer::from_writer(w);
        for row in &all {
            writer.serialize(row)?;
        }
        writer.flush()?;
        Ok(())
    })
}

/// The training curve recorded in `path` (empty when there is none yet).
/// NaN losses (episodes before learning starts) are written as `NaN`.
pub fn read_curve(path: &Path) -> Result<Vec<CurvePoint>> {
    read_rows(path, "training curve")
}

/// Extends the training curve CSV with `rows`, dropping any line from
/// their first episode on (left by a run stopped between two saves).
pub(crate) fn append_curve(path: &Path, rows: &[CurvePoint]) -> Result<()> {
    extend_rows(path, rows, |p| p.episode, "training curve")
}

/// The validations recorded in `path` (empty when there is none yet).
pub fn read_validations(path: &Path) -> Result<Vec<Validation>> {
    read_rows(path, "validation record")
}

/// Adds `row` to `validation.csv`, dropping any line from its episode on
/// (left by a run stopped between the validation and the checkpoint).
pub(crate) fn append_validation(path: &Path, row: &Validation) -> Result<()> {
    extend_rows(
        path,
        std::slice::from_ref(row),
        |v| v.episode,
        "validation record",
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;
    /// Work shows as processor time. The test spins until 50 ms of it
    /// have shown or 10 s have passed: on a loaded machine 100 ms of wall
    /// time gave a niced test binary less than 50 ms of processor.
    #[test]
    fn cpu_time_grows_with_work() {
        let Some(before) = process_cpu_seconds() else {
            return; // not Linux
        };
        let started = Instant::now();
        let mut after = before;
        let mut x = 0u64;
        while after - before < 0.05 && started.elapsed().as_secs() < 10 {
            for _ in 0..100_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            std::hint::black_box(x);
            after = process_cpu_seconds().unwrap();
        }
        assert!(after - before >= 0.05, "{before} → {after}");
    }
}
