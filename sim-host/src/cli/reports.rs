//! `filter-check` and `device-report`.

use super::*;
use anyhow::{bail, Context, Result};
use sim_host::output::write_text;
use std::path::Path;

pub(crate) fn filter_check(
    config: Option<&Path>,
    obstacles: &[u8],
    wind: &[f32],
    episodes: u64,
    seed: u64,
    threads: usize,
    out: &Path,
) -> Result<()> {
    use sim_host::eval::filter_check::{cell_settings, markdown, run_cell, Cell};
    if !(1..=10_000_000).contains(&episodes) {
        bail!("--episodes must lie in 1..=10000000");
    }
    let base = config_or_default(config)?;
    // Every cell is validated before the first runs.
    let mut cells = Vec::new();
    for &n in obstacles {
        for &w in wind {
            let settings =
                cell_settings(&base, n, w).with_context(|| format!("{n} obstacles, wind {w}"))?;
            sim_host::world::env::Env::new(&settings, seed, 0)
                .with_context(|| format!("{n} obstacles, wind {w}"))?;
            cells.push((n, w, settings));
        }
    }
    let mut rows = Vec::new();
    for (n, w, settings) in &cells {
        let bar = progress(episodes);
        bar.set_message(format!("{n} obstacles, wind {w}"));
        let counts = run_cell(settings, seed, episodes, threads, &|| bar.inc(1))?;
        bar.finish_and_clear();
        println!(
            "{n} obstacles, wind {w}: {} collision steps, {} steps with no action allowed",
            counts.collision_steps, counts.no_action_steps
        );
        rows.push(Cell {
            obstacles: *n,
            wind: *w,
            drift_bound_m: settings.core().safety().drift_m(),
            counts,
        });
    }
    let md = markdown(&rows, seed);
    write_text(&out.join("filter-check.md"), &md)?;
    write_text(
        &out.join("filter-check.json"),
        &serde_json::to_string_pretty(&rows)?,
    )?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}

pub(crate) fn device_report(out: &Path) -> Result<()> {
    use sim_host::report::device_report::{
        build_and_run, host_step_us, latency_report, markdown, parse_output, signature_report,
        size_report, summary,
    };
    let root = std::env::current_dir()?;
    if !root.join("firmware-m4/Cargo.toml").exists() {
        bail!("run device-report from the repository's root");
    }
    let (elf, output) = build_and_run(&root)?;
    let kv = parse_output(&output);
    let model = std::fs::read(root.join("models/tfddqn.tfdq")).context("models/tfddqn.tfdq")?;
    let size = size_report(&elf, &kv, model.len() as u64)?;
    let latency = latency_report(&kv, host_step_us(&model)?)?;
    let signature = signature_report(&root, size.flash_bytes)?;
    let (size_md, latency_md) = markdown(&size, &latency, &signature);
    write_text(&out.join("size.md"), &size_md)?;
    write_text(
        &out.join("size.json"),
        &serde_json::to_string_pretty(&size)?,
    )?;
    write_text(&out.join("latency.md"), &latency_md)?;
    write_text(
        &out.join("device.md"),
        &summary(&size, &latency, &signature),
    )?;
    write_text(
        &out.join("signature.json"),
        &serde_json::to_string_pretty(&signature)?,
    )?;
    write_text(
        &out.join("latency.json"),
        &serde_json::to_string_pretty(&latency)?,
    )?;
    println!("{size_md}\n{latency_md}");
    println!("wrote {}", out.display());
    Ok(())
}

/// `readme`: the comparison tables from the evaluations, then every report
/// section of README.md and of the pages in docs/.
pub(crate) fn readme() -> Result<()> {
    let tables = sim_host::report::readme_tables::write_all(Path::new("."))?;
    println!(
        "{}: {tables} tables from the evaluations",
        sim_host::report::readme_tables::TABLE_DIR
    );
    for page in sim_host::report::readme::pages(Path::new("."))? {
        let n = sim_host::report::readme::sync(&page, Path::new("."))?;
        println!("{}: {n} sections from the reports", page.display());
    }
    Ok(())
}

/// `paper`: the paper's whole evaluation into `out`.
pub(crate) fn paper(config: Option<&Path>, episodes: u64, seed: u64, out: &Path) -> Result<()> {
    let base = config_or_default(config)?;
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let md = sim_host::report::paper::run(&std::env::current_dir()?, &base, episodes, seed, out)?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}
