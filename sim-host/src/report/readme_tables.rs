//! The README's comparison tables, composed from the committed evaluation
//! summaries (`summary.json` of `sim-host eval`) and written to
//! `reports/tables/` by `sim-host readme`, which then pastes them into the
//! README's report sections. A test recomposes them from the JSON, so a
//! table cannot fall behind its evaluation.
//!
//! Distances are labelled by kind: DIS is the 3-D distance UAV–target, the
//! checkpoint RMSE the horizontal one.

use crate::learn::sweep::{load_report, total_cpu_hours};
use anyhow::{bail, Context, Result};
use serde_json::Value;
use std::path::Path;

/// Where the tables go, relative to the repository.
pub const TABLE_DIR: &str = "reports/tables";

/// One composed table: its file name under [`TABLE_DIR`] and its text.
pub struct Table {
    /// File name.
    pub name: &'static str,
    /// Markdown.
    pub text: String,
}

/// Every table, composed from the reports under `root`.
pub fn compose_all(root: &Path) -> Result<Vec<Table>> {
    Ok(vec![
        Table {
            name: "baselines.md",
            text: baselines(root)?,
        },
        Table {
            name: "learned.md",
            text: learned(root)?,
        },
        Table {
            name: "curriculum.md",
            text: curriculum(root)?,
        },
        Table {
            name: "ablation.md",
            text: ablation(root)?,
        },
        Table {
            name: "paper-comparison.md",
            text: paper_comparison(root)?,
        },
        Table {
            name: "headline.md",
            text: headline(root)?,
        },
    ])
}

/// Writes every table; returns how many.
pub fn write_all(root: &Path) -> Result<usize> {
    let tables = compose_all(root)?;
    for t in &tables {
        crate::output::write_text(&root.join(TABLE_DIR).join(t.name), &t.text)?;
    }
    Ok(tables.len())
}

fn rows(root: &Path, report: &str) -> Result<Vec<Value>> {
    let path = format!("{report}/summary.json");
    match json(root, &path)? {
        Value::Array(rows) => Ok(rows),
        _ => bail!("{path}: expected a list of rows"),
    }
}

/// `mean ± ci95` of a summary field.
pub(crate) fn estimate(row: &Value, field: &str, digits: usize) -> Result<String> {
    let e = &row["summary"][field];
    let (Some(mean), Some(ci)) = (e["mean"].as_f64(), e["ci95"].as_f64()) else {
        bail!("summary row without {field}: {row}");
    };
    Ok(if ci == 0.0 && mean == 0.0 {
        "0".into()
    } else {
        format!("{mean:.digits$} ± {ci:.digits$}")
    })
}

fn text<'a>(row: &'a Value, field: &str) -> Result<&'a str> {
    row[field]
        .as_str()
        .with_context(|| format!("summary row without {field}"))
}

fn number(row: &Value, key: &str) -> Result<f64> {
    field(row, key, "summary row")
}

/// Episodes and seeds of a report, for its caption.
fn scope(rows: &[Value]) -> Result<String> {
    let first = rows.first().context("an empty evaluation")?;
    Ok(format!(
        "{} episodes, seeds {}",
        number(first, "episodes_per_seed")?,
        first["seeds"]
    ))
}

/// A model's name for a table: the policy, or the training run behind a
/// `.safetensors` path (its algorithm and episodes from `checkpoint.json`).
fn model_label(root: &Path, model: &str) -> String {
    if model.ends_with(".tfdq") {
        return format!("**TF-DDQN int8** (`{model}`, firmware-core's Controller)");
    }
    let Some(run) = Path::new(model).parent() else {
        return model.into();
    };
    let checkpoint: Option<Value> = std::fs::read_to_string(root.join(run).join("checkpoint.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let Some(c) = checkpoint else {
        return model.into();
    };
    let algo = match c["args"]["algo"].as_str() {
        Some("dqn") => "TF-DQN",
        Some("ddqn") => "TF-DDQN",
        _ => "learned",
    };
    let run_name = run
        .file_name()
        .map_or(String::new(), |n| n.to_string_lossy().into());
    let how = match (
        run_name.strip_prefix("curriculum_"),
        c["args"]["ablate"].as_str(),
    ) {
        (Some(c), _) => format!("curriculum {}", c.replace("to", "→")),
        (None, Some(ablated)) if ablated != "none" => ablated.replace('-', " "),
        _ => "f32".into(),
    };
    format!("{algo} ({how}, {} episodes)", c["episodes_done"])
}

/// The row of `rows` whose model path contains `run`.
fn row_of<'a>(rows: &'a [Value], run: &str) -> Result<&'a Value> {
    rows.iter()
        .find(|r| r["model"].as_str().is_some_and(|m| m.contains(run)))
        .with_context(|| format!("no evaluation of {run}"))
}

/// The curriculum runs against TF-DDQN trained from scratch in the same
/// setting, on the same worlds.
pub fn curriculum(root: &Path) -> Result<String> {
    let mut md = String::from(
        "| curriculum | evaluated at | TIME % ↑ | DIS (3-D, m) ↓ | REW ↑ | \
         TF-DDQN from scratch: TIME % |\n|---|---|---|---|---|---|\n",
    );
    for (run, from, to) in [
        ("curriculum_3to5", 3, 5),
        ("curriculum_5to7", 5, 7),
        ("curriculum_3to7", 3, 7),
    ] {
        let rows = rows(root, &format!("reports/learned_n{to}"))?;
        let (c, scratch) = (row_of(&rows, run)?, row_of(&rows, &format!("ddqn_n{to}"))?);
        md.push_str(&format!(
            "| {from} → {to} | n = {to} | {} | {} | {} | {} |\n",
            estimate(c, "time_pct", 1)?,
            estimate(c, "dis", 1)?,
            estimate(c, "rew", 1)?,
            estimate(scratch, "time_pct", 1)?,
        ));
    }
    Ok(md)
}

/// TF-DDQN with parts of the observation blanked, beside the full one.
pub fn ablation(root: &Path) -> Result<String> {
    let rows = rows(root, "reports/ablation/eval")?;
    let mut md = format!(
        "{}, n = 3, wind 2.\n\n\
         | observation | DIS (3-D, m) ↓ | TIME % ↑ | REW ↑ | collisions/ep |\n\
         |---|---|---|---|---|\n",
        scope(&rows)?
    );
    for (run, label) in [
        ("ddqn_n3", "full (4 grid channels + 8 scalars)"),
        (
            "no_target_mark",
            "without the fading target mark (grid channel 2)",
        ),
        ("no_scalars", "without the 8 scalars"),
    ] {
        let r = row_of(&rows, run)?;
        md.push_str(&format!(
            "| {label} | {} | {} | {} | {} |\n",
            estimate(r, "dis", 1)?,
            estimate(r, "time_pct", 1)?,
            estimate(r, "rew", 1)?,
            estimate(r, "collisions", 2)?,
        ));
    }
    Ok(md)
}

/// The vision and pursuit baselines at n = 3, 5, 7.
pub fn baselines(root: &Path) -> Result<String> {
    let rows = rows(root, "reports/baselines")?;
    let mut md = format!(
        "{}, wind 2. Mean ± 95% CI over episodes.\n\n\
         | n | Model | DIS (3-D, m) ↓ | TIME ↑ (steps of 500) | REW ↑ | collisions/ep | \
         Tracking Time % | Tracking Success % | RMSE (horizontal, m) ↓ |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        scope(&rows)?
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            number(r, "obstacles")?,
            text(r, "model")?,
            estimate(r, "dis", 1)?,
            estimate(r, "time_steps", 1)?,
            estimate(r, "rew", 1)?,
            estimate(r, "collisions", 2)?,
            estimate(r, "tracking_time_pct", 1)?,
            estimate(r, "tracking_success_pct", 1)?,
            estimate(r, "rmse", 1)?,
        ));
    }
    Ok(md)
}

/// The learned policies beside the baselines at n = 3, 5, 7.
pub fn learned(root: &Path) -> Result<String> {
    let mut md = String::new();
    for n in [3, 5, 7] {
        let rows = rows(root, &format!("reports/learned_n{n}"))?;
        if n == 3 {
            md.push_str(&format!(
                "{} per setting (unseen in training), wind 2. Mean ± 95% CI over episodes.\n\n\
                 | n | Model | DIS (3-D, m) ↓ | TIME % ↑ | REW ↑ | collisions/ep | \
                 Tracking Success % ↑ |\n|---|---|---|---|---|---|---|\n",
                scope(&rows)?
            ));
        }
        for r in &rows {
            md.push_str(&format!(
                "| {n} | {} | {} | {} | {} | {} | {} |\n",
                model_label(root, text(r, "model")?),
                estimate(r, "dis", 1)?,
                estimate(r, "time_pct", 1)?,
                estimate(r, "rew", 1)?,
                estimate(r, "collisions", 2)?,
                estimate(r, "tracking_success_pct", 1)?,
            ));
        }
    }
    Ok(md)
}

/// `field` of `run` in the learned-policy evaluations at n = 3, 5 and 7,
/// joined by " / ".
fn across_n(learned: &[Vec<Value>; 3], run: &str, field: &str) -> Result<String> {
    let mut parts = Vec::new();
    for (n, rows) in [3, 5, 7].into_iter().zip(learned) {
        let name = if run == "vision" {
            "vision".to_string()
        } else {
            format!("{run}_n{n}")
        };
        let r = row_of(rows, &name)?;
        let e = &r["summary"][field]["mean"];
        parts.push(format!("{:.1}", e.as_f64().context("no mean")?));
    }
    Ok(parts.join(" / "))
}

fn mean(row: &Value, field: &str) -> Result<String> {
    let m = row["summary"][field]["mean"].as_f64().context("no mean")?;
    Ok(format!("{m:.1}"))
}

/// Our results beside the paper's (its Tables 2–4 and the curriculum
/// table; the paper's figures are constants here, ours come from the
/// evaluations). The paper's TIME and REW are totals over its episodes and
/// its REW scale differs, so only orderings compare across the columns.
pub fn paper_comparison(root: &Path) -> Result<String> {
    // The three learned-policy evaluations, each read once.
    let learned = [
        rows(root, "reports/learned_n3")?,
        rows(root, "reports/learned_n5")?,
        rows(root, "reports/learned_n7")?,
    ];
    let n3 = &learned[0];
    let (ddqn, dqn, vision) = (
        row_of(n3, "ddqn_n3")?,
        row_of(n3, "/dqn_n3")?,
        row_of(n3, "vision")?,
    );
    let int8 = row_of(n3, ".tfdq")?;
    let mut md = String::from("| | paper | here |\n|---|---|---|\n");
    md.push_str(&format!(
        "| generalized, n = 3 / 5 / 7 | TF-DDQN DIS 30.5 / 32.4 / 35.8 (distance not stated), \
         best of TF-DDQN, TF-DQN and vision on DIS, TIME and REW at every n | \
         TF-DDQN DIS (3-D) {} m, TIME {} %; TF-DQN {} m, {} %; vision {} m, {} % |\n",
        across_n(&learned, "ddqn", "dis")?,
        across_n(&learned, "ddqn", "time_pct")?,
        across_n(&learned, "/dqn", "dis")?,
        across_n(&learned, "/dqn", "time_pct")?,
        across_n(&learned, "vision", "dis")?,
        across_n(&learned, "vision", "time_pct")?,
    ));
    md.push_str(&format!(
        "| tracking success (n = 3), TF-DDQN / TF-DQN / vision | 93.3 / 86.7 / 40.0 % | \
         {} / {} / {} % (int8: {} %) |\n",
        mean(ddqn, "tracking_success_pct")?,
        mean(dqn, "tracking_success_pct")?,
        mean(vision, "tracking_success_pct")?,
        mean(int8, "tracking_success_pct")?,
    ));
    md.push_str(&format!(
        "| checkpoint RMSE (n = 3), TF-DDQN / TF-DQN / vision | 26.2 / 28.6 / 48.5 m \
         (distance not stated) | {} / {} / {} m (horizontal) |\n",
        mean(ddqn, "rmse")?,
        mean(dqn, "rmse")?,
        mean(vision, "rmse")?,
    ));
    let mut curriculum = Vec::new();
    for (run, to) in [
        ("curriculum_3to5", 5),
        ("curriculum_5to7", 7),
        ("curriculum_3to7", 7),
    ] {
        let rows = rows(root, &format!("reports/learned_n{to}"))?;
        curriculum.push(format!(
            "{} vs {}",
            mean(row_of(&rows, run)?, "time_pct")?,
            mean(row_of(&rows, &format!("ddqn_n{to}"))?, "time_pct")?
        ));
    }
    if let Some(row) = across_seeds(root)? {
        md.push_str(&row);
    }
    md.push_str(&format!(
        "| curriculum 3→5 / 5→7 / 3→7, TF-DDQN TIME fine-tuned vs from scratch | \
         180.8 vs 188.8 / 140.0 vs 143.2 / 126.8 vs 143.2 (steps) | {} (%) |\n",
        curriculum.join(" / ")
    ));
    Ok(md)
}

/// The budget both the controller's code and its RAM are held to, bytes.
const DEVICE_BUDGET_BYTES: f64 = 16.0 * 1024.0;

/// A committed JSON report.
pub(crate) fn json(root: &Path, report: &str) -> Result<Value> {
    let path = root.join(report);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("malformed {}", path.display()))
}

/// `value[key]` as a number, or an error naming the report.
fn field(value: &Value, key: &str, report: &str) -> Result<f64> {
    value[key]
        .as_f64()
        .with_context(|| format!("{report}: no {key}"))
}

/// "met" or "**not met**".
fn verdict(met: bool) -> &'static str {
    if met {
        "met"
    } else {
        "**not met**"
    }
}

/// The README's headline table: one line per result a reader looks for
/// first, each composed from the committed report it names.
pub fn headline(root: &Path) -> Result<String> {
    let n3 = rows(root, "reports/learned_n3")?;
    let time = |run: &str| -> Result<String> { estimate(row_of(&n3, run)?, "time_pct", 1) };
    let mut md = String::from("| result | measured | from |\n|---|---|---|\n");
    md.push_str(&format!(
        "| TIME at n = 3, wind 2 ({}): TF-DDQN / TF-DQN / int8 specialist / vision / pursuit | \
         {} / {} / {} / {} / {} % | `reports/learned_n3` |\n",
        scope(&n3)?,
        time("ddqn_n3")?,
        time("/dqn_n3")?,
        time(".tfdq")?,
        time("vision")?,
        time("pursuit")?,
    ));
    let model = json(root, "models/tfddqn.json")?;
    let agreement = &model["agreement"];
    md.push_str(&format!(
        "| shipped int8 model: the f32 network's action on unseen states | {:.2} % of {} | \
         `models/tfddqn.json` |\n",
        field(agreement, "int8_vs_f32_argmax_pct", "models/tfddqn.json")?,
        field(agreement, "states", "models/tfddqn.json")?,
    ));
    let latency = json(root, "reports/latency.json")?;
    md.push_str(&format!(
        "| Cortex-M4 Q-network forward (QEMU `-icount`) | {:.2} instructions per multiply-accumulate \
         ({:.0} per forward) | `reports/latency.json` |\n",
        field(&latency, "instructions_per_mac", "reports/latency.json")?,
        field(&latency, "instructions_per_forward", "reports/latency.json")?,
    ));
    let size = json(root, "reports/size.json")?;
    let (code, ram) = (
        field(&size, "controller_code", "reports/size.json")?,
        field(&size, "ram_bytes", "reports/size.json")?,
    );
    md.push_str(&format!(
        "| Cortex-M4 controller code / RAM, each ≤ 16 KiB | {code:.0} B ({}) / {ram:.0} B ({}) | \
         `reports/size.json` |\n",
        verdict(code <= DEVICE_BUDGET_BYTES),
        verdict(ram <= DEVICE_BUDGET_BYTES),
    ));
    let pil = json(root, "reports/pil/pil.json")?;
    md.push_str(&format!(
        "| processor in the loop: the M4 image's decisions replayed on the host | \
         {:.0} of {:.0} identical | `reports/pil/pil.json` |\n",
        field(&pil["replay"], "identical", "reports/pil/pil.json")?,
        field(&pil["replay"], "compared", "reports/pil/pil.json")?,
    ));
    let faults = json(root, "reports/link-faults/link-faults.json")?;
    let list = |key: &str| -> Result<Vec<Value>> {
        faults[key]
            .as_array()
            .cloned()
            .with_context(|| format!("reports/link-faults/link-faults.json: no {key}"))
    };
    let (table, sweep) = (list("table")?, list("sweep")?);
    let completed = |rows: &[Value]| rows.iter().filter(|r| r["end"] == "completed").count();
    // The flights that ended otherwise, and how.
    let others: Vec<String> = table
        .iter()
        .filter(|r| r["end"] != "completed")
        .map(|r| {
            let (scenario, end) = (r["scenario"].as_str(), r["end"].as_str());
            format!("{}: {}", scenario.unwrap_or("?"), end.unwrap_or("?"))
        })
        .collect();
    let worst = sweep
        .iter()
        .filter_map(|r| r["time_pct"].as_f64())
        .fold(f64::INFINITY, f64::min);
    let scenario = sweep
        .first()
        .and_then(|r| r["scenario"].as_str())
        .unwrap_or("the sweep");
    md.push_str(&format!(
        "| link faults through the impairment relay | {} of {} scenarios completed{}; \
         {scenario} over {} seeds: {} completed, the worst TIME {worst:.1} % | \
         `reports/link-faults` |\n",
        completed(&table),
        table.len(),
        if others.is_empty() {
            String::new()
        } else {
            format!(" ({})", others.join(", "))
        },
        sweep.len(),
        completed(&sweep),
    ));
    let run_dir = "reports/training/ddqn_n3_fast";
    let run = json(root, &format!("{run_dir}/checkpoint.json"))?;
    let eval = json(root, &format!("{run_dir}/eval/summary.json"))?;
    md.push_str(&format!(
        "| the default training run ({}, n = {}, {:.0} episodes) | {:.1} min of training; \
         TIME {} % on {} unseen episodes | `{run_dir}` |\n",
        text(&eval, "model")?,
        number(&eval, "obstacles")?,
        field(&run, "episodes_done", "checkpoint.json")?,
        field(&run, "training_seconds", "checkpoint.json")? / 60.0,
        estimate(&eval, "time_pct", 1)?,
        number(&eval, "episodes")?,
    ));
    let (now, before) = (
        load_report(&root.join("sweeps/paper/report.json"))?,
        load_report(&root.join("sweeps/paper-candle/report.json"))?,
    );
    let cells: usize = now.iter().map(|g| g.train_cpu_hours.n).sum();
    md.push_str(&format!(
        "| the paper's sweep ({cells} cells in {} groups) | {:.2} CPU-hours of training \
         (the candle trainer: {:.2}) | `sweeps/paper/report.json` |\n",
        now.len(),
        total_cpu_hours(&now),
        total_cpu_hours(&before),
    ));
    Ok(md)
}

/// The sweep's TF-DDQN against TF-DQN across training seeds, when the
/// sweep has a report (`sim-host sweep report`).
fn across_seeds(root: &Path) -> Result<Option<String>> {
    let path = root
        .join(crate::report::paper::SWEEP_MANIFEST)
        .with_file_name("report.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let groups: Vec<Value> =
        serde_json::from_str(&text).with_context(|| format!("malformed {}", path.display()))?;
    let time = |group: &str| -> Result<String> {
        let g = groups
            .iter()
            .find(|g| g["group"] == group)
            .with_context(|| format!("{}: no group {group}", path.display()))?;
        let e = &g["time_pct_across_seeds"];
        let mean = e["mean"]
            .as_f64()
            .with_context(|| format!("{group}: no mean"))?;
        let seeds = e["n"].as_u64().unwrap_or(0);
        Ok(match e["ci95"].as_f64() {
            Some(ci) if seeds > 1 => format!("{mean:.1} ± {ci:.1}"),
            _ => format!("{mean:.1} (one seed)"),
        })
    };
    let mut cells = Vec::new();
    for n in [3, 5, 7] {
        cells.push(format!(
            "{} vs {}",
            time(&format!("ddqn_n{n}"))?,
            time(&format!("dqn_n{n}"))?
        ));
    }
    Ok(Some(format!(
        "| TF-DDQN vs TF-DQN TIME across training seeds, n = 3 / 5 / 7 | TF-DDQN ahead at every n | \
         {} (%; mean ± 95 % CI over the sweep's seeds, `sweeps/paper/report.md`) |\n",
        cells.join(" / ")
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_prints_mean_and_half_width_or_a_plain_zero() {
        let row: Value = serde_json::from_str(
            r#"{"summary": {"dis": {"mean": 23.64, "ci95": 1.41}, "collisions": {"mean": 0.0, "ci95": 0.0}}}"#,
        )
        .unwrap();
        assert_eq!(estimate(&row, "dis", 1).unwrap(), "23.6 ± 1.4");
        assert_eq!(estimate(&row, "collisions", 2).unwrap(), "0");
        assert!(estimate(&row, "rew", 1).is_err());
    }
}
