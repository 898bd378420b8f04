//! `probe`: policies over the probe grid of settings;
//! `bound`: the clairvoyant bound over its world cells.

use super::*;
use anyhow::{bail, Result};
use sim_host::eval::clairvoyant::{self, cell_bounds};
use sim_host::eval::probe::{grid, markdown, run, world_grid, ProbeResult, EVERY_CELL_TIME_PCT};
use sim_host::output::write_text;
use sim_host::policy::{by_name, Policy};
use sim_host::report::figures::render_bars;
use std::path::Path;

/// `label=spec` or a bare spec (its own label).
fn labelled(arg: &str) -> (String, String) {
    match arg.split_once('=') {
        Some((label, spec)) => (label.to_string(), spec.to_string()),
        None => (arg.to_string(), arg.to_string()),
    }
}

pub(crate) fn probe(
    config: Option<&Path>,
    policies: &[String],
    episodes: u64,
    seed: u64,
    out: &Path,
) -> Result<()> {
    if !(1..=1_000_000).contains(&episodes) {
        bail!("--episodes must lie in 1..=1000000");
    }
    if policies.is_empty() {
        bail!("--policy names no policy");
    }
    let base = config_or_default(config)?;
    let cells = grid();
    // Every cell builds, and every policy loads, before the first episode.
    let first = cells
        .first()
        .context("the probe grid is empty")?
        .settings(&base)?;
    for cell in &cells {
        sim_host::world::env::Env::new(&cell.settings(&base)?, seed, 0)
            .with_context(|| format!("probe cell {:?}", cell.label))?;
    }
    let mut labels: Vec<String> = Vec::new();
    for arg in policies {
        let (label, spec) = labelled(arg);
        if labels.contains(&label) {
            bail!("--policy: the label {label:?} is given twice");
        }
        by_name(&spec, &first).with_context(|| format!("--policy {arg}"))?;
        labels.push(label);
    }
    let pursuit = policies
        .iter()
        .map(|a| labelled(a))
        .find(|(_, spec)| spec == "pursuit")
        .map(|(label, _)| label);
    let bar = progress((cells.len() * labels.len()) as u64);
    bar.set_message("cells × policies");
    // One policy a thread, the machine's cores at a time: each evaluation
    // is seeded on its own, so the results are the same as in one thread.
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut by_policy: Vec<Vec<ProbeResult>> = Vec::new();
    for chunk in policies.chunks(threads.max(1)) {
        let done = std::thread::scope(|scope| {
            let handles: Vec<_> = chunk
                .iter()
                .map(|arg| {
                    let (bar, base, cells, first) = (&bar, &base, &cells, &first);
                    scope.spawn(move || -> Result<Vec<ProbeResult>> {
                        let (label, spec) = labelled(arg);
                        let policy: Box<dyn Policy> = by_name(&spec, first)?;
                        let mut one = [(label, policy)];
                        run(base, cells, &mut one, seed, episodes, |r| {
                            bar.set_message(format!(
                                "{}: {} TIME {:.1} %",
                                r.cell.label, r.policy, r.time_pct.mean
                            ));
                            bar.inc(1);
                        })
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .map_err(|_| anyhow::anyhow!("a probe thread panicked"))?
                })
                .collect::<Result<Vec<_>>>()
        })?;
        by_policy.extend(done);
    }
    // Cell by cell, the policies in their order (as one thread gives them).
    let mut results = Vec::new();
    for i in 0..cells.len() {
        for one in &by_policy {
            results.extend(one.get(i).cloned());
        }
    }
    bar.finish_and_clear();
    let command = format!(
        "sim-host probe --policy {} --episodes {episodes} --seed {seed}",
        policies.join(",")
    );
    let md = markdown(
        &results,
        &labels,
        pursuit.as_deref(),
        &command,
        episodes,
        seed,
    );
    write_text(&out.join("probe.md"), &md)?;
    write_text(
        &out.join("probe.json"),
        &serde_json::to_string_pretty(&results)?,
    )?;
    let categories: Vec<String> = cells
        .iter()
        .map(|c| c.label.split(" (").next().unwrap_or(c.label).to_string())
        .collect();
    let series: Vec<(String, Vec<f64>)> = labels
        .iter()
        .map(|label| {
            let values = cells
                .iter()
                .map(|c| {
                    results
                        .iter()
                        .find(|r| &r.policy == label && r.cell.label == c.label)
                        .map_or(0.0, |r| r.time_pct.mean)
                })
                .collect();
            (label.clone(), values)
        })
        .collect();
    render_bars(
        &out.join("probe.png"),
        &format!("TIME % per setting ({episodes} episodes each; dashed: the {EVERY_CELL_TIME_PCT} % goal)"),
        "TIME %",
        &categories,
        &series,
        Some(EVERY_CELL_TIME_PCT),
    )?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}

pub(crate) fn bound(
    config: Option<&Path>,
    episodes: u64,
    seed: u64,
    threads: Option<usize>,
    out: &Path,
) -> Result<()> {
    if !(1..=100_000).contains(&episodes) {
        bail!("--episodes must lie in 1..=100000");
    }
    let threads = match threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let base = config_or_default(config)?;
    let cells = world_grid();
    let bar = progress(cells.len() as u64 * episodes);
    bar.set_message("clairvoyant bound");
    let bounds = cell_bounds(&base, &cells, seed, episodes, threads, || bar.inc(1))?;
    bar.finish_and_clear();
    let command = format!("sim-host bound --episodes {episodes} --seed {seed}");
    let md = clairvoyant::markdown(&bounds, &command, episodes, seed);
    write_text(&out.join("bound.md"), &md)?;
    write_text(
        &out.join("bound.json"),
        &serde_json::to_string_pretty(&bounds)?,
    )?;
    println!("{md}");
    println!("wrote {}", out.display());
    Ok(())
}
