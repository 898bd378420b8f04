//! `sweep plan | run | report`.

use super::*;
use anyhow::{bail, Context, Result};
use sim_host::output::write_text;
use std::path::Path;

pub(crate) fn sweep(action: SweepAction) -> Result<()> {
    use sim_host::learn::sweep;
    match action {
        SweepAction::Plan {
            out,
            seeds,
            episodes,
            curriculum_episodes,
            eval_episodes,
            config,
        } => {
            if let Some(path) = &config {
                config_or_default(Some(path))?.validate()?;
            }
            if seeds.is_empty() || episodes == 0 || curriculum_episodes == 0 {
                bail!("a sweep needs at least one seed and at least one episode per cell");
            }
            let manifest = sweep::paper_plan(
                &out,
                &seeds,
                episodes,
                curriculum_episodes,
                eval_episodes,
                config.as_deref(),
            );
            let path = out.join("manifest.json");
            let text = serde_json::to_string_pretty(&manifest)?;
            if path.exists() && std::fs::read_to_string(&path)? != text {
                bail!(
                    "{} holds another sweep: remove it or choose another --out",
                    path.display()
                );
            }
            write_text(&path, &text)?;
            println!(
                "{}: {} cells ({})",
                path.display(),
                manifest.cells.len(),
                manifest.description
            );
            Ok(())
        }
        SweepAction::Run {
            manifest,
            jobs,
            cell,
        } => {
            let plan = sweep::load(&manifest)?;
            match cell {
                Some(id) => sweep_one(&manifest, &plan, id),
                None => sweep_all(&manifest, &plan, jobs.max(1)),
            }
        }
        SweepAction::Report { manifest } => {
            let plan = sweep::load(&manifest)?;
            let groups = sweep::report(&manifest)?;
            let md = sweep::markdown(&plan, &groups);
            let dir = manifest.parent().unwrap_or(Path::new("."));
            write_text(&dir.join("report.md"), &md)?;
            write_text(
                &dir.join("report.json"),
                &serde_json::to_string_pretty(&groups)?,
            )?;
            println!("{md}");
            Ok(())
        }
    }
}

/// Runs one cell in the foreground.
pub(crate) fn sweep_one(
    manifest: &Path,
    plan: &sim_host::learn::sweep::Manifest,
    id: usize,
) -> Result<()> {
    use sim_host::learn::sweep;
    let Some(cell) = plan.cells.get(id) else {
        bail!("{} has cells 0..{}", manifest.display(), plan.cells.len());
    };
    if sweep::is_done(manifest, cell) {
        println!("cell {id} ({}) is finished", cell.name);
        return Ok(());
    }
    if let Some(why) = sweep::blocked_by(manifest, plan, cell) {
        bail!("cell {id} ({}) {why}", cell.name);
    }
    let status = std::process::Command::new(std::env::current_exe()?)
        .args(sweep::command(manifest, cell))
        .status()
        .context("cannot start sim-host train")?;
    if !status.success() {
        bail!("cell {id} ({}) failed: {status}", cell.name);
    }
    Ok(())
}

/// Runs every unfinished cell, `jobs` at a time, each with its log in its
/// folder; a failed cell stops its dependents, not the others.
pub(crate) fn sweep_all(
    manifest: &Path,
    plan: &sim_host::learn::sweep::Manifest,
    jobs: usize,
) -> Result<()> {
    use sim_host::learn::sweep;
    let exe = std::env::current_exe()?;
    let mut pending: Vec<&sweep::Cell> = plan
        .cells
        .iter()
        .filter(|c| !sweep::is_done(manifest, c))
        .collect();
    let total = pending.len();
    println!(
        "{}: {} of {} cells to run, {jobs} at a time",
        manifest.display(),
        total,
        plan.cells.len()
    );
    let mut running: Vec<(&sweep::Cell, std::process::Child, std::time::Instant)> = Vec::new();
    let mut failed: Vec<usize> = Vec::new();
    let mut finished = 0;
    while !pending.is_empty() || !running.is_empty() {
        // Cells whose sources failed can never run.
        pending.retain(|c| {
            let doomed = c.after.iter().any(|a| failed.contains(a));
            if doomed {
                println!(
                    "cell {} ({}) skipped: a cell it starts from failed",
                    c.id, c.name
                );
                failed.push(c.id);
            }
            !doomed
        });
        while running.len() < jobs {
            let Some(at) = pending
                .iter()
                .position(|c| sweep::blocked_by(manifest, plan, c).is_none())
            else {
                break;
            };
            let cell = pending.remove(at);
            let dir = sweep::cell_dir(manifest, cell);
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join("log.txt"))?;
            let child = std::process::Command::new(&exe)
                .args(sweep::command(manifest, cell))
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .context("cannot start sim-host train")?;
            println!("started cell {} ({})", cell.id, cell.name);
            running.push((cell, child, std::time::Instant::now()));
        }
        if running.is_empty() {
            break; // what is left waits for a cell that never finishes
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
        let mut still = Vec::new();
        for (cell, mut child, started) in running {
            match child.try_wait()? {
                None => still.push((cell, child, started)),
                Some(status) => {
                    finished += 1;
                    let minutes = started.elapsed().as_secs_f64() / 60.0;
                    if status.success() {
                        println!(
                            "finished cell {} ({}) in {minutes:.1} min [{finished}/{total}]",
                            cell.id, cell.name
                        );
                    } else {
                        println!(
                            "cell {} ({}) failed ({status}); its log: {}",
                            cell.id,
                            cell.name,
                            sweep::cell_dir(manifest, cell).join("log.txt").display()
                        );
                        failed.push(cell.id);
                    }
                }
            }
        }
        running = still;
    }
    if !failed.is_empty() {
        bail!("{} cells did not finish: {failed:?}", failed.len());
    }
    Ok(())
}
