//! `train`: a run, its curve and its evaluation.

use super::eval::write_run;
use super::*;
use anyhow::{bail, Result};
use sim_host::eval::evaluate::{evaluate, Records};
use sim_host::eval::table::{markdown, Row};
use sim_host::learn::train::{train, TrainArgs};
use sim_host::output::write_text;
use sim_host::policy::LearnedPolicy;
use sim_host::world::settings::SimConfig;
use std::path::Path;

pub(crate) fn train_run(
    world: &WorldArgs,
    args: &TrainArgs,
    out: &Path,
    resume: Option<&[String]>,
    init_from: Option<&Path>,
) -> Result<()> {
    let bar = progress(args.episodes);
    let report = |r: &sim_host::learn::train::EpisodeReport| {
        let p = &r.point;
        bar.set_message(format!(
            "eps {:.2} REW {:.0} TIME {:.0}% loss {:.3} {:.0} env steps/s {:.0} grad steps/s",
            p.epsilon, p.rew, p.time_pct, p.loss, r.env_steps_per_s, r.gradient_steps_per_s
        ));
        bar.inc(1);
    };
    let (checkpoint, _) = match resume {
        Some(explicit) => {
            if !explicit.is_empty() {
                bail!(
                    "--resume continues {} with the arguments and world it saved; drop {}",
                    out.display(),
                    explicit.join(", ")
                );
            }
            sim_host::learn::train::resume(out, args.episodes, args.threads, report)?
        }
        None => {
            let settings = world.settings()?;
            let [s] = settings.as_slice() else {
                bail!("train runs one setting: give one value each to --obstacles, --wind and --fov-deg");
            };
            train(&s.settings, args, out, init_from, report)?
        }
    };
    bar.finish_and_clear();
    let settings = SimConfig::load(&out.join("config.toml"))?;
    let eval_episodes = args.eval_episodes;
    let args = &checkpoint.args;
    let all = sim_host::learn::train::read_curve(&out.join("curve.csv"))?;
    let (obstacles, wind) = (
        settings.raw().world.obstacle_count,
        settings.raw().wind.strength,
    );
    let name = args.algo.paper_name();
    // A randomized run's n and wind are only the base its ranges replace.
    let randomized = !settings.raw().randomize.is_none();
    let world = if randomized {
        "randomized worlds".to_string()
    } else {
        format!("n = {obstacles}, wind {wind}")
    };
    sim_host::report::render::render_curve(
        &all,
        &format!("{name}: {world}, seed {}", args.seed),
        &out.join("curve.png"),
    )?;
    let cpu = checkpoint
        .cpu_seconds
        .map_or(String::new(), |s| format!(", {:.1} min of CPU", s / 60.0));
    println!(
        "trained {} episodes ({} env steps, {} gradient steps) in {:.1} min{cpu}",
        checkpoint.episodes_done,
        checkpoint.env_steps,
        checkpoint.gradient_steps,
        checkpoint.training_seconds / 60.0
    );
    // A validated run is evaluated (and exported) with its best weights.
    if let Some(best) = checkpoint.best {
        println!(
            "best validation: {:.1} % TIME after {} episodes (best.safetensors)",
            best.time_pct, best.episode
        );
    }
    let weights = checkpoint.shipped_weights(out);
    let mut policy = LearnedPolicy::load(&weights, &settings)?;
    let eval_seed = args.seed + 1000;
    let bar = progress(eval_episodes);
    let evaluation = evaluate(
        &settings,
        &mut policy,
        &[eval_seed],
        eval_episodes,
        Records::Drop,
        |_| bar.inc(1),
    )?;
    bar.finish_and_clear();
    let eval_dir = out.join("eval");
    write_run(&eval_dir, &evaluation)?;
    let rows = [Row {
        obstacles,
        wind,
        model: name.to_string(),
        summary: evaluation.summary,
        computation: evaluation.computation,
    }];
    let table = markdown(
        &rows,
        &format!(
            "{eval_episodes} evaluation episodes, seed {eval_seed} (unseen in training){}.",
            if randomized {
                ", each in a world drawn from config.toml's [randomize] ranges \
                 (the n and wind columns are the base values they replace)"
            } else {
                ""
            }
        ),
    );
    write_text(&eval_dir.join("table.md"), &table)?;
    write_text(
        &eval_dir.join("summary.json"),
        &serde_json::to_string_pretty(&serde_json::json!({
            "model": name,
            "obstacles": obstacles,
            "wind": wind,
            "randomize": settings.raw().randomize,
            "seed": eval_seed,
            "episodes": eval_episodes,
            "summary": evaluation.summary,
            "computation": evaluation.computation,
            "training": checkpoint,
        }))?,
    )?;
    println!("{table}");
    Ok(())
}
