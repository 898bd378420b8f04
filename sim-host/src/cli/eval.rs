//! `eval` and `render`: policies over episodes and seeds.

use super::*;
use anyhow::{bail, Result};
use sim_host::eval::evaluate::{evaluate, run_episode, Evaluation, Records};
use sim_host::eval::table::{markdown, Row};
use sim_host::output::{write_atomic, write_text};
use sim_host::policy::by_name;
use sim_host::report::render::render_episode;
use std::path::Path;

/// Most evaluation episodes per seed one command runs.
pub(crate) const MAX_EVAL_EPISODES: u64 = 1_000_000;

/// A policy's short name for folders: a model file by its run's folder
/// (`reports/training/ddqn_n3/model.safetensors` → `ddqn_n3`) or its stem
/// (`models/tfddqn.tfdq` → `tfddqn`).
pub(crate) fn short_name(policy: &str) -> String {
    let path = Path::new(policy);
    let named = |p: Option<&std::ffi::OsStr>| p.map(|n| n.to_string_lossy().into_owned());
    if policy.ends_with(".safetensors") {
        named(path.parent().and_then(Path::file_name)).unwrap_or_else(|| policy.into())
    } else if policy.ends_with(".tfdq") {
        named(path.file_stem()).unwrap_or_else(|| policy.into())
    } else {
        policy.into()
    }
}

pub(crate) fn label(policy: &str, s: &Setting, several_fov: bool) -> String {
    let model = short_name(policy);
    if several_fov {
        format!("{model}_fov{}_n{}_w{}", s.fov_deg, s.obstacles, s.wind)
    } else {
        format!("{model}_n{}_w{}", s.obstacles, s.wind)
    }
}

pub(crate) fn write_run(dir: &Path, evaluation: &Evaluation) -> Result<()> {
    write_atomic(&dir.join("episodes.csv"), |w| {
        let mut csv = csv::Writer::from_writer(w);
        for e in &evaluation.episodes {
            csv.serialize(e.metrics)?;
        }
        csv.flush()?;
        Ok(())
    })?;
    for e in &evaluation.episodes {
        let Some(trajectory) = &e.trajectory else {
            continue;
        };
        let path = dir
            .join("trajectories")
            .join(format!("seed{}_ep{}.csv", e.seed, e.episode));
        write_atomic(&path, |w| Ok(trajectory.write_csv(w)?))?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn eval(
    world: &WorldArgs,
    policies: &[String],
    episodes: u64,
    seeds: &[u64],
    out: &Path,
    trajectories: bool,
) -> Result<()> {
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        bail!("--episodes must lie in 1..={MAX_EVAL_EPISODES}");
    }
    if seeds.is_empty() {
        bail!("--seed needs at least one seed");
    }
    // Every cell and policy is checked before anything is written.
    let settings = world.settings()?;
    for s in &settings {
        for p in policies {
            by_name(p, &s.settings)?;
        }
    }
    let several_fov = world.fov_deg.len() > 1;
    let mut folders: Vec<String> = Vec::new();
    for s in &settings {
        for p in policies {
            let name = label(p, s, several_fov);
            if folders.contains(&name) {
                bail!("two policies would write {name}: give their models distinct folder names");
            }
            folders.push(name);
        }
    }
    let records = if trajectories {
        Records::Keep
    } else {
        Records::Drop
    };
    let total = (settings.len() * policies.len()) as u64 * episodes * seeds.len() as u64;
    let bar = progress(total);
    let mut rows = Vec::new();
    let mut json = Vec::new();
    for s in &settings {
        for p in policies {
            let mut policy = by_name(p, &s.settings)?;
            let name = label(p, s, several_fov);
            bar.set_message(name.clone());
            let evaluation = evaluate(
                &s.settings,
                policy.as_mut(),
                seeds,
                episodes,
                records,
                |_| bar.inc(1),
            )?;
            write_run(&out.join(&name), &evaluation)?;
            let model = if several_fov {
                format!("{p} (FOV {}°)", s.fov_deg)
            } else {
                p.clone()
            };
            json.push(serde_json::json!({
                "name": name,
                "model": model,
                "obstacles": s.obstacles,
                "wind": s.wind,
                "fov_half_angle_deg": s.fov_deg,
                "episodes_per_seed": episodes,
                "seeds": seeds,
                "summary": evaluation.summary,
                "computation": evaluation.computation,
            }));
            rows.push(Row {
                obstacles: s.obstacles,
                wind: s.wind,
                model,
                summary: evaluation.summary,
                computation: evaluation.computation,
            });
        }
    }
    bar.finish_and_clear();
    let caption = format!(
        "{} episodes per seed, seeds {:?}, `sim-host eval --policy {} --episodes {episodes}`.",
        episodes,
        seeds,
        policies.join(",")
    );
    let table = markdown(&rows, &caption);
    write_text(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    write_text(&out.join("table.md"), &table)?;
    if let Some(first) = settings.first() {
        write_text(
            &out.join("config.toml"),
            &toml::to_string(first.settings.raw())?,
        )?;
    }
    println!("{table}");
    println!("wrote {}", out.display());
    Ok(())
}

pub(crate) fn render_one(
    world: &WorldArgs,
    policy: &str,
    seed: u64,
    episode: u64,
    out: &Path,
) -> Result<()> {
    check_out_file(out)?;
    let settings = world.settings()?;
    let Some(s) = settings.first() else {
        bail!("no setting to render");
    };
    if settings.len() > 1 {
        bail!("render draws one setting: give one value each to --obstacles, --wind and --fov-deg");
    }
    let mut p = by_name(policy, &s.settings)?;
    let trajectory = run_episode(&s.settings, p.as_mut(), seed, episode)?;
    let metrics =
        sim_host::eval::metrics::episode_metrics(&trajectory, &s.settings.raw().evaluation);
    let title = format!(
        "{policy}: n = {}, wind {}, seed {seed}, episode {episode} (TIME {:.0}%, DIS {:.1} m, collisions {})",
        s.obstacles, s.wind, metrics.time_pct, metrics.dis, metrics.collisions
    );
    render_episode(&trajectory, &s.settings, title, out)?;
    println!("wrote {}", out.display());
    Ok(())
}
