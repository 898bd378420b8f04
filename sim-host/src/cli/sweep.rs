//! `sweep plan | run | report`.

use super::*;
use anyhow::{bail, Context, Result};
use sim_host::output::write_text;
use std::path::{Path, PathBuf};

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
            if let Some(path) = config.path() {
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
                config.path(),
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
        SweepAction::Submit {
            manifest,
            partition,
            time,
            cpus_per_task,
            dry_run,
            submit,
        } => {
            let resources = sim_host::learn::slurm::Resources {
                partition,
                time,
                cpus_per_task,
            };
            sweep_submit(&manifest, &resources, dry_run, submit)
        }
        SweepAction::Report {
            manifest,
            also,
            out,
            baseline,
            baseline_label,
        } => {
            let sweeps = std::iter::once(manifest.clone())
                .chain(also)
                .map(|path| Ok((path.clone(), sweep::load(&path)?)))
                .collect::<Result<Vec<(PathBuf, sweep::Manifest)>>>()?;
            let groups = sweep::pooled_report(&sweeps)?;
            let plans: Vec<sweep::Manifest> = sweeps.into_iter().map(|(_, m)| m).collect();
            let md = sweep::markdown(&sweep::Manifest::pooled(&plans), &groups);
            let dir = out
                .as_deref()
                .unwrap_or(manifest.parent().unwrap_or(Path::new(".")));
            if let Some(path) = &baseline {
                let before = sweep::load_report(path)?;
                let comparison = sweep::comparison(&before, &groups, &baseline_label);
                write_text(&dir.join("comparison.md"), &comparison)?;
                println!("{comparison}");
            }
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

/// Runs every unfinished cell, `jobs` at a time on an equal share of the
/// cores, each with its log in its folder; a failed cell stops its
/// dependents, not the others.
pub(crate) fn sweep_all(
    manifest: &Path,
    plan: &sim_host::learn::sweep::Manifest,
    jobs: usize,
) -> Result<()> {
    use sim_host::learn::sweep;
    let exe = std::env::current_exe()?;
    // The machine's cores shared among the cells at a time.
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = (cores / jobs).max(1);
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
                .args(["--threads", &threads.to_string()])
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

/// `sweep submit`: the arrays written (or printed), then submitted in
/// order, each after the one before.
fn sweep_submit(
    manifest: &Path,
    resources: &sim_host::learn::slurm::Resources,
    dry_run: bool,
    submit: bool,
) -> Result<()> {
    use sim_host::learn::{slurm, sweep};
    let word_ok = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_graphic());
    if !word_ok(&resources.time) {
        bail!("--time must be one word, e.g. 04:00:00 or 2-00:00:00");
    }
    if let Some(p) = &resources.partition {
        if !word_ok(p) {
            bail!("--partition must be one word");
        }
    }
    if resources.cpus_per_task == 0 {
        bail!("--cpus-per-task must be at least 1");
    }
    let plan = sweep::load(manifest)?;
    let manifest = std::path::absolute(manifest)
        .with_context(|| format!("cannot resolve {}", manifest.display()))?;
    let exe = std::env::current_exe()?;
    let scripts = slurm::array_scripts(&manifest, &plan, &exe, resources);
    let dir = manifest.parent().unwrap_or(Path::new(".")).join("slurm");
    let path_of = |s: &slurm::ArrayScript| dir.join(format!("level{}.sbatch", s.level));
    let commands: Vec<String> = scripts
        .iter()
        .map(|s| match s.level {
            0 => format!("job0=$(sbatch --parsable {})", path_of(s).display()),
            l => format!(
                "job{l}=$(sbatch --parsable --dependency=afterok:$job{} {})",
                l - 1,
                path_of(s).display()
            ),
        })
        .collect();
    if dry_run {
        for s in &scripts {
            println!("# {} (cells {})\n{}", path_of(s).display(), s.array, s.text);
        }
        println!("{}", commands.join("\n"));
        return Ok(());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for s in &scripts {
        write_text(&path_of(s), &s.text)?;
        println!("wrote {} (cells {})", path_of(s).display(), s.array);
    }
    if !submit {
        println!("submit with:\n{}", commands.join("\n"));
        return Ok(());
    }
    let mut previous: Option<String> = None;
    for s in &scripts {
        let mut sbatch = std::process::Command::new("sbatch");
        sbatch.arg("--parsable");
        if let Some(job) = &previous {
            sbatch.arg(format!("--dependency=afterok:{job}"));
        }
        let output = sbatch
            .arg(path_of(s))
            .output()
            .context("cannot run sbatch: is Slurm installed and on PATH?")?;
        if !output.status.success() {
            bail!(
                "sbatch refused {}: {}",
                path_of(s).display(),
                String::from_utf8_lossy(&output.stderr).trim()
            );
        }
        let stdout = String::from_utf8_lossy(&output.stdout);
        // `--parsable` prints `id` or `id;cluster`.
        let job = stdout.trim().split(';').next().unwrap_or("").to_string();
        if job.is_empty() {
            bail!("sbatch printed no job id for {}", path_of(s).display());
        }
        println!("level {}: job {job} (cells {})", s.level, s.array);
        previous = Some(job);
    }
    Ok(())
}
