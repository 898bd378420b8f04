//! Sweeps that any batch engine can run: a manifest of cells (setting ×
//! algorithm × training seed), each cell one deterministic `sim-host train`
//! command writing its own folder.
//!
//! - `sweep plan` writes `manifest.json`: per cell its id, name, group (the
//!   cells that differ only by seed), the command's arguments, and the cells
//!   it starts from (a curriculum cell fine-tunes another cell's model);
//! - `sweep run --jobs N` runs every unfinished cell here, N at a time, in
//!   dependency order; a cell stopped midway continues with `train --resume`
//!   (exact, so the result is the uninterrupted run's);
//! - `sweep run --cell K` runs cell K alone, for a Slurm job array
//!   (`--cell $SLURM_ARRAY_TASK_ID`), GNU parallel or any other engine;
//! - `sweep report` aggregates the finished cells: per group the mean and
//!   95 % CI across training seeds of the cells' evaluation means, and over
//!   all evaluation episodes pooled.
//!
//! A cell is finished when its `eval/summary.json` exists (train writes it
//! last).

use crate::eval::aggregate::Estimate;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Index in the manifest (the `--cell` argument).
    pub id: usize,
    /// Folder name under the sweep's directory.
    pub name: String,
    /// Cells differing only by seed share a group.
    pub group: String,
    /// Training seed.
    pub seed: u64,
    /// Training episodes of the cell.
    pub episodes: u64,
    /// Arguments of `sim-host train`, `--out` excluded.
    pub train_args: Vec<String>,
    /// Cells whose model this one starts from.
    pub after: Vec<usize>,
}

/// A sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// What the sweep is.
    pub description: String,
    /// The cells.
    pub cells: Vec<Cell>,
}

impl Manifest {
    /// Several sweeps as one, for a pooled report's table: the
    /// descriptions joined, the cells one after another.
    pub fn pooled(manifests: &[Manifest]) -> Manifest {
        Manifest {
            description: manifests
                .iter()
                .map(|m| m.description.as_str())
                .collect::<Vec<_>>()
                .join("; and "),
            cells: manifests.iter().flat_map(|m| m.cells.clone()).collect(),
        }
    }
}

/// Where a manifest keeps its cells: beside it.
pub fn cell_dir(manifest_path: &Path, cell: &Cell) -> PathBuf {
    manifest_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&cell.name)
}

/// Whether a cell has finished.
pub fn is_done(manifest_path: &Path, cell: &Cell) -> bool {
    cell_dir(manifest_path, cell)
        .join("eval/summary.json")
        .exists()
}

/// The paper's sweep: TF-DQN and TF-DDQN at n = 3, 5, 7 with `episodes`
/// each, the TF-DDQN curriculum 3→5, 5→7, 3→7 (`curriculum_episodes` more,
/// from the same seed's model), and TF-DDQN from scratch at n = 5 and 7
/// with the curriculum's total budget, for every seed in `seeds`.
pub fn paper_plan(
    dir: &Path,
    seeds: &[u64],
    episodes: u64,
    curriculum_episodes: u64,
    eval_episodes: u64,
    config: Option<&Path>,
) -> Manifest {
    let mut cells: Vec<Cell> = Vec::new();
    let mut add = |name: String,
                   group: String,
                   seed: u64,
                   episodes: u64,
                   extra: Vec<String>,
                   after: Vec<usize>| {
        let id = cells.len();
        let mut train_args = vec![
            "--seed".to_string(),
            seed.to_string(),
            "--episodes".into(),
            episodes.to_string(),
            "--eval-episodes".into(),
            eval_episodes.to_string(),
        ];
        if let Some(path) = config {
            train_args.push("--config".into());
            train_args.push(path.to_string_lossy().into_owned());
        }
        train_args.extend(extra);
        cells.push(Cell {
            id,
            name,
            group,
            seed,
            episodes,
            train_args,
            after,
        });
        id
    };
    let strings = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    for &seed in seeds {
        let mut scratch = std::collections::HashMap::new();
        for algo in ["dqn", "ddqn"] {
            for n in [3u8, 5, 7] {
                let group = format!("{algo}_n{n}");
                let id = add(
                    format!("{group}_s{seed}"),
                    group,
                    seed,
                    episodes,
                    strings(&["--algo", algo, "--obstacles", &n.to_string()]),
                    Vec::new(),
                );
                scratch.insert((algo, n), id);
            }
        }
        for (from, to) in [(3u8, 5u8), (5, 7), (3, 7)] {
            let source = scratch[&("ddqn", from)];
            let source_name = format!("ddqn_n{from}_s{seed}");
            let init = dir.join(source_name).join("model.safetensors");
            let group = format!("curriculum_{from}to{to}");
            add(
                format!("{group}_s{seed}"),
                group,
                seed,
                curriculum_episodes,
                vec![
                    "--algo".into(),
                    "ddqn".into(),
                    "--obstacles".into(),
                    to.to_string(),
                    "--init-from".into(),
                    init.to_string_lossy().into_owned(),
                ],
                vec![source],
            );
        }
        for n in [5u8, 7] {
            let total = episodes + curriculum_episodes;
            let group = format!("ddqn_n{n}_{total}ep");
            add(
                format!("{group}_s{seed}"),
                group,
                seed,
                total,
                strings(&["--algo", "ddqn", "--obstacles", &n.to_string()]),
                Vec::new(),
            );
        }
    }
    Manifest {
        description: format!(
            "the paper's cells, seeds {seeds:?}: TF-DQN and TF-DDQN at n = 3, 5, 7 \
             ({episodes} episodes), the TF-DDQN curriculum 3→5, 5→7, 3→7 \
             ({curriculum_episodes} more), TF-DDQN at n = 5, 7 with {} episodes; \
             {eval_episodes} evaluation episodes each (seed + 1000)",
            episodes + curriculum_episodes
        ),
        cells,
    }
}

/// Reads a manifest.
pub fn load(path: &Path) -> Result<Manifest> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let manifest: Manifest =
        serde_json::from_str(&text).with_context(|| format!("malformed {}", path.display()))?;
    for (i, c) in manifest.cells.iter().enumerate() {
        if c.id != i || c.after.iter().any(|a| *a >= i) {
            bail!(
                "{}: cell {i} has id {} or starts from a later cell",
                path.display(),
                c.id
            );
        }
    }
    Ok(manifest)
}

/// The `sim-host train` arguments that run (or continue) `cell`.
pub fn command(manifest_path: &Path, cell: &Cell) -> Vec<String> {
    let dir = cell_dir(manifest_path, cell);
    let out = dir.to_string_lossy().into_owned();
    if dir.join("checkpoint.json").exists() {
        // Exact resume: the saved arguments, up to the cell's episodes.
        vec![
            "train".into(),
            "--resume".into(),
            "--out".into(),
            out,
            "--episodes".into(),
            cell.episodes.to_string(),
        ]
    } else {
        let mut args = vec!["train".to_string(), "--out".into(), out];
        args.extend(cell.train_args.iter().cloned());
        args
    }
}

/// Why `cell` cannot run yet, if it cannot.
pub fn blocked_by(manifest_path: &Path, manifest: &Manifest, cell: &Cell) -> Option<String> {
    let waiting: Vec<String> = cell
        .after
        .iter()
        .filter_map(|&a| manifest.cells.get(a))
        .filter(|a| !is_done(manifest_path, a))
        .map(|a| format!("cell {} ({})", a.id, a.name))
        .collect();
    (!waiting.is_empty()).then(|| format!("waits for {}", waiting.join(", ")))
}

/// One group's aggregate.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GroupResult {
    /// The group.
    pub group: String,
    /// Finished seeds.
    pub seeds: Vec<u64>,
    /// TIME % across seeds (of each seed's evaluation mean).
    pub time_pct_across_seeds: Estimate,
    /// DIS (3-D) across seeds.
    pub dis_across_seeds: Estimate,
    /// REW across seeds.
    pub rew_across_seeds: Estimate,
    /// Tracking success % across seeds (the paper's success-based table).
    pub tracking_success_pct_across_seeds: Estimate,
    /// Checkpoint RMSE (horizontal, m) across seeds (its error-based table).
    pub rmse_across_seeds: Estimate,
    /// TIME % over every evaluation episode of every seed.
    pub time_pct_over_episodes: Estimate,
    /// Process CPU hours of training, across seeds (wall hours where a
    /// run did not record CPU time).
    pub train_cpu_hours: Estimate,
    /// Wall-clock hours of training, across seeds.
    pub train_wall_hours: Estimate,
}

#[derive(Deserialize)]
struct EpisodeRow {
    time_pct: f64,
}

fn summary_mean(summary: &serde_json::Value, field: &str) -> Result<f64> {
    summary["summary"][field]["mean"]
        .as_f64()
        .with_context(|| format!("summary without {field}"))
}

/// Aggregates the finished cells of the manifest at `manifest_path`, by
/// group in manifest order.
pub fn report(manifest_path: &Path) -> Result<Vec<GroupResult>> {
    pooled_report(&[(manifest_path.to_path_buf(), load(manifest_path)?)])
}

/// Aggregates the finished cells of several manifests (e.g. a sweep and
/// the same cells' further seeds), pooled by group: groups in the order
/// they first appear, a group's cells in manifest order. A seed may appear
/// in a group once. Each sweep is its manifest's path and the manifest.
pub fn pooled_report(sweeps: &[(PathBuf, Manifest)]) -> Result<Vec<GroupResult>> {
    let mut groups: Vec<String> = Vec::new();
    for (_, manifest) in sweeps {
        for c in &manifest.cells {
            if !groups.contains(&c.group) {
                groups.push(c.group.clone());
            }
        }
    }
    let mut results = Vec::new();
    for group in groups {
        let (mut seeds, mut time, mut dis, mut rew, mut episodes, mut cpu, mut wall) =
            (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
        let (mut success, mut rmse) = (vec![], vec![]);
        let cells = sweeps.iter().flat_map(|(path, manifest)| {
            manifest
                .cells
                .iter()
                .filter(|c| c.group == group)
                .map(move |c| (path.as_path(), c))
        });
        for (manifest_path, c) in cells {
            if !is_done(manifest_path, c) {
                continue;
            }
            if seeds.contains(&c.seed) {
                bail!(
                    "group {group} has seed {} twice (again in {})",
                    c.seed,
                    manifest_path.display()
                );
            }
            let dir = cell_dir(manifest_path, c);
            let path = dir.join("eval/summary.json");
            let summary: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(&path)
                    .with_context(|| format!("cannot read {}", path.display()))?,
            )
            .with_context(|| format!("malformed {}", path.display()))?;
            seeds.push(c.seed);
            time.push(summary_mean(&summary, "time_pct")?);
            dis.push(summary_mean(&summary, "dis")?);
            rew.push(summary_mean(&summary, "rew")?);
            success.push(summary_mean(&summary, "tracking_success_pct")?);
            rmse.push(summary_mean(&summary, "rmse")?);
            let training = &summary["training"];
            let wall_s = training["training_seconds"].as_f64().unwrap_or(f64::NAN);
            wall.push(wall_s / 3600.0);
            cpu.push(training["cpu_seconds"].as_f64().unwrap_or(wall_s) / 3600.0);
            let csv_path = dir.join("eval/episodes.csv");
            let mut reader = csv::Reader::from_path(&csv_path)
                .with_context(|| format!("cannot read {}", csv_path.display()))?;
            for row in reader.deserialize::<EpisodeRow>() {
                episodes.push(
                    row.with_context(|| format!("malformed {}", csv_path.display()))?
                        .time_pct,
                );
            }
        }
        if seeds.is_empty() {
            continue;
        }
        results.push(GroupResult {
            group,
            seeds,
            time_pct_across_seeds: Estimate::of(&time),
            dis_across_seeds: Estimate::of(&dis),
            rew_across_seeds: Estimate::of(&rew),
            tracking_success_pct_across_seeds: Estimate::of(&success),
            rmse_across_seeds: Estimate::of(&rmse),
            time_pct_over_episodes: Estimate::of(&episodes),
            train_cpu_hours: Estimate::of(&cpu),
            train_wall_hours: Estimate::of(&wall),
        });
    }
    Ok(results)
}

/// `mean ± ci` across seeds, or the mean alone while one seed is done (no
/// interval from a single run).
fn across(e: &Estimate, digits: usize) -> String {
    if e.n < 2 {
        format!("{:.digits$} (one seed)", e.mean)
    } else {
        e.display(digits)
    }
}

/// The markdown table of a report.
pub fn markdown(manifest: &Manifest, groups: &[GroupResult]) -> String {
    let done: usize = groups.iter().map(|g| g.seeds.len()).sum();
    let mut md = format!(
        "Sweep: {} ({done} of {} cells finished; `sim-host sweep report`). Mean ± 95 % CI \
         across training seeds (Student's t on the seeds' evaluation means), and TIME over \
         all evaluation episodes pooled.\n\n\
         | group | seeds | TIME % (across seeds) | DIS (3-D, m) | REW | tracking success % | \
         RMSE (horizontal, m) | TIME % (over episodes) | training CPU h | wall h |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        manifest.description,
        manifest.cells.len()
    );
    for g in groups {
        let seeds: Vec<String> = g.seeds.iter().map(u64::to_string).collect();
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            g.group,
            seeds.join(", "),
            across(&g.time_pct_across_seeds, 1),
            across(&g.dis_across_seeds, 1),
            across(&g.rew_across_seeds, 1),
            across(&g.tracking_success_pct_across_seeds, 1),
            across(&g.rmse_across_seeds, 2),
            g.time_pct_over_episodes.display(1),
            across(&g.train_cpu_hours, 2),
            across(&g.train_wall_hours, 2),
        ));
    }
    md
}

/// The groups a `report.json` of `sim-host sweep report` holds.
pub fn load_report(path: &Path) -> Result<Vec<GroupResult>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not a sweep's report.json", path.display()))
}

/// Process CPU hours of training the cells of `groups`: each group's mean
/// times its seeds.
pub fn total_cpu_hours(groups: &[GroupResult]) -> f64 {
    groups
        .iter()
        .map(|g| g.train_cpu_hours.mean * g.train_cpu_hours.n as f64)
        .sum()
}

/// `after.mean − before.mean` with the half-width of its 95 % interval by
/// Welch's t (unequal variances), each side's standard error recovered
/// from its Student's t interval over `n` seeds; `None` below two seeds a
/// side.
fn welch_difference(before: &Estimate, after: &Estimate) -> Option<Estimate> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let standard_error = |e: &Estimate| -> Option<(f64, f64)> {
        let df = e.n.checked_sub(1).filter(|df| *df > 0)? as f64;
        let t = StudentsT::new(0.0, 1.0, df).ok()?.inverse_cdf(0.975);
        Some((e.ci95 / t, df))
    };
    let (se_b, df_b) = standard_error(before)?;
    let (se_a, df_a) = standard_error(after)?;
    let (vb, va) = (se_b * se_b, se_a * se_a);
    let df = (vb + va).powi(2) / (vb * vb / df_b + va * va / df_a);
    let t = StudentsT::new(0.0, 1.0, df).ok()?.inverse_cdf(0.975);
    Some(Estimate {
        mean: after.mean - before.mean,
        ci95: t * (vb + va).sqrt(),
        n: before.n + after.n,
    })
}

/// The same sweep before and after (`before`: an earlier `report.json`,
/// e.g. of another trainer): TIME across seeds per group, whether the
/// later mean lies inside the earlier 95 % interval, and the training
/// CPU hours.
pub fn comparison(before: &[GroupResult], after: &[GroupResult], label: &str) -> String {
    let mut md = format!(
        "Against {label} (`sweep report --baseline`): TIME % across training seeds, mean ± 95 % CI; \
         the difference of the means with its 95 % CI (Welch's t, from each side's seeds).\n\n\
         | group | TIME % before | TIME % now | now inside the earlier CI | difference now − before | \
         training CPU h before | now |\n\
         |---|---|---|---|---|---|---|\n"
    );
    for a in after {
        let Some(b) = before.iter().find(|b| b.group == a.group) else {
            continue;
        };
        let (tb, ta) = (&b.time_pct_across_seeds, &a.time_pct_across_seeds);
        let inside = if tb.n < 2 {
            "no interval".to_string()
        } else if (ta.mean - tb.mean).abs() <= tb.ci95 {
            "yes".to_string()
        } else {
            "**no**".to_string()
        };
        let difference = match welch_difference(tb, ta) {
            Some(d) if d.ci95.is_finite() => {
                let within = if d.mean.abs() <= d.ci95 {
                    ""
                } else {
                    " (**beyond noise**)"
                };
                format!("{}{within}", d.display(1))
            }
            _ => "no interval".to_string(),
        };
        md.push_str(&format!(
            "| {} | {} | {} | {inside} | {difference} | {:.3} | {:.3} |\n",
            a.group,
            across(tb, 1),
            across(ta, 1),
            b.train_cpu_hours.mean,
            a.train_cpu_hours.mean,
        ));
    }
    // Like for like: the groups both have, the earlier sweep's mean cell
    // as many times as cells have finished now.
    let matched: Vec<(&GroupResult, &GroupResult)> = after
        .iter()
        .filter_map(|a| Some((before.iter().find(|b| b.group == a.group)?, a)))
        .collect();
    let cells: usize = matched.iter().map(|(_, a)| a.train_cpu_hours.n).sum();
    let same_cells: f64 = matched
        .iter()
        .map(|(b, a)| b.train_cpu_hours.mean * a.train_cpu_hours.n as f64)
        .sum();
    let now: f64 = matched
        .iter()
        .map(|(_, a)| a.train_cpu_hours.mean * a.train_cpu_hours.n as f64)
        .sum();
    md.push_str(&format!(
        "\nTraining the {cells} cells finished now: **{same_cells:.2} CPU-hours before, \
         {now:.2} now** ({:.1}× less); the whole earlier sweep took {:.2}.\n",
        same_cells / now.max(f64::MIN_POSITIVE),
        total_cpu_hours(before)
    ));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_comparison_says_whether_each_group_stayed_inside_its_interval() {
        let group = |name: &str, time: &[f64], cpu: &[f64]| GroupResult {
            group: name.into(),
            seeds: (1..=time.len() as u64).collect(),
            time_pct_across_seeds: Estimate::of(time),
            dis_across_seeds: Estimate::of(time),
            rew_across_seeds: Estimate::of(time),
            tracking_success_pct_across_seeds: Estimate::of(time),
            rmse_across_seeds: Estimate::of(time),
            time_pct_over_episodes: Estimate::of(time),
            train_cpu_hours: Estimate::of(cpu),
            train_wall_hours: Estimate::of(cpu),
        };
        let before = [
            group("a", &[80.0, 90.0, 85.0], &[0.2, 0.2, 0.2]),
            group("b", &[80.0, 81.0, 82.0], &[0.4, 0.4, 0.4]),
        ];
        let after = [
            group("a", &[88.0, 89.0, 87.0], &[0.02, 0.02, 0.02]),
            group("b", &[90.0, 91.0, 92.0], &[0.04, 0.04, 0.04]),
        ];
        let md = comparison(&before, &after, "the old trainer");
        assert!(
            md.contains("| a | 85.0 ± 12.4 | 88.0 ± 2.5 | yes |"),
            "{md}"
        );
        assert!(
            md.contains("| b | 81.0 ± 2.5 | 91.0 ± 2.5 | **no** |"),
            "{md}"
        );
        // Welch: a's difference 3 is inside its interval (a wide earlier
        // spread); b's is 10 ± t(4) · √(1/3 + 1/3) = 10 ± 2.3.
        let row_a = md.lines().find(|l| l.starts_with("| a |")).unwrap();
        assert!(
            row_a.contains("| yes | 3.0 ± ") && !row_a.contains("beyond"),
            "{md}"
        );
        assert!(
            md.contains("| **no** | 10.0 ± 2.3 (**beyond noise**) |"),
            "{md}"
        );
        assert!(
            md.contains("**1.80 CPU-hours before, 0.18 now** (10.0× less)"),
            "{md}"
        );
        // A baseline of one group: the hours compare that group's cells.
        let md = comparison(&before[..1], &after, "a's seeds");
        assert!(
            md.contains("Training the 3 cells finished now: **0.60 CPU-hours before, 0.06 now**"),
            "{md}"
        );
    }

    /// Finished cell `id` of `group` and `seed` in the sweep at `dir`: its
    /// evaluation's summary (TIME `time`) and one episode.
    fn finished_cell(dir: &Path, id: usize, group: &str, seed: u64, time: f64) -> Cell {
        let cell = Cell {
            id,
            name: format!("{group}_s{seed}"),
            group: group.into(),
            seed,
            episodes: 1,
            train_args: vec![],
            after: vec![],
        };
        let eval = dir.join(&cell.name).join("eval");
        std::fs::create_dir_all(&eval).unwrap();
        let mean = |v: f64| serde_json::json!({ "mean": v });
        let summary = serde_json::json!({
            "summary": {
                "time_pct": mean(time), "dis": mean(20.0), "rew": mean(500.0),
                "tracking_success_pct": mean(90.0), "rmse": mean(10.0),
            },
            "training": { "training_seconds": 60.0, "cpu_seconds": 50.0 },
        });
        std::fs::write(eval.join("summary.json"), summary.to_string()).unwrap();
        std::fs::write(eval.join("episodes.csv"), format!("time_pct\n{time}\n")).unwrap();
        cell
    }

    #[test]
    fn a_pooled_report_joins_the_seeds_of_several_sweeps_and_refuses_a_seed_twice() {
        let root = std::env::temp_dir().join(format!("sim-host-pool-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let sweep = |name: &str, seeds: &[(u64, f64)]| {
            let dir = root.join(name);
            let cells = seeds
                .iter()
                .enumerate()
                .map(|(id, &(seed, time))| finished_cell(&dir, id, "ddqn_n7", seed, time))
                .collect();
            let manifest = Manifest {
                description: name.into(),
                cells,
            };
            let path = dir.join("manifest.json");
            std::fs::write(&path, serde_json::to_string(&manifest).unwrap()).unwrap();
            path
        };
        let first = sweep("first", &[(1, 80.0), (2, 90.0)]);
        let more = sweep("more", &[(3, 70.0)]);
        let loaded = |path: &PathBuf| (path.clone(), load(path).unwrap());
        let groups = pooled_report(&[loaded(&first), loaded(&more)]).unwrap();
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].seeds, [1, 2, 3]);
        assert!((groups[0].time_pct_across_seeds.mean - 80.0).abs() < 1e-9);
        assert_eq!(groups[0].time_pct_over_episodes.n, 3);
        let again = sweep("again", &[(2, 60.0)]);
        let error = pooled_report(&[loaded(&first), loaded(&again)])
            .unwrap_err()
            .to_string();
        assert!(error.contains("seed 2 twice"), "{error}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn the_paper_plan_orders_dependencies_and_names_every_cell_once() {
        let dir = Path::new("sweeps/paper");
        let m = paper_plan(dir, &[1, 2, 3], 250, 150, 100, None);
        assert_eq!(m.cells.len(), 3 * (6 + 3 + 2));
        let mut names: Vec<&str> = m.cells.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), m.cells.len());
        for c in &m.cells {
            assert!(c.after.iter().all(|a| *a < c.id), "{c:?}");
            if c.group.starts_with("curriculum") {
                let source = &m.cells[c.after[0]];
                assert_eq!(source.seed, c.seed);
                let init = c
                    .train_args
                    .iter()
                    .position(|a| a == "--init-from")
                    .unwrap();
                assert_eq!(
                    PathBuf::from(&c.train_args[init + 1]),
                    dir.join(&source.name).join("model.safetensors")
                );
            }
        }
        let path = dir.join("manifest.json");
        assert_eq!(
            command(&path, &m.cells[0])[..3],
            ["train", "--out", "sweeps/paper/dqn_n3_s1"]
        );
    }
}
