//! The paper's experiments at this machine's scale, in the paper's layout:
//! the metric tables for n = 3, 5, 7 at wind 2 (generalized, success-based,
//! error-based, computation-based), the curriculum table, DIS / TIME / REW
//! against wind strength, 2-D and 3-D trajectories in settings I (every
//! obstacle taller than the UAV's ceiling) and II (some lower), and the
//! exploration probability over the training episodes.
//!
//! Models come from `reports/training/` (the training commands in the
//! README); `episodes` per cell sets the scale.

use crate::eval::evaluate::{evaluate, run_episode, Records};
use crate::eval::metrics::episode_metrics;
use crate::eval::table::{markdown, Row};
use crate::learn::train::{exploration_probability, read_curve};
use crate::output::write_text;
use crate::policy::by_name;
use crate::report::figures::{render_3d, render_lines, Panel, Series};
use crate::report::render::render_episode;
use crate::world::settings::{SimConfig, ValidSettings};
use anyhow::{Context, Result};
use std::path::Path;

/// The int8 export of the n = 3 TF-DDQN run the paper's tables describe
/// (the shipped model, `models/tfddqn.tfdq`, is trained over randomized
/// worlds instead).
pub const SPECIALIST_INT8: &str = "models/specialist-n3.tfdq";

/// Wind strengths of the sweep.
pub const WINDS: [f32; 5] = [0.0, 1.0, 2.0, 3.0, 4.0];
/// Obstacle counts of the tables.
pub const COUNTS: [u8; 3] = [3, 5, 7];

fn settings(base: &SimConfig, n: u8, wind: f32) -> Result<ValidSettings> {
    let mut c = base.clone();
    c.world.obstacle_count = n;
    c.wind.strength = wind;
    // The paper's agent: the network decides every step (the int8 row
    // without the controller's recovery plan, which the paper has not).
    c.roads.recovery = false;
    Ok(c.validate()?)
}

/// The models of setting `n`: name on the table, policy argument.
fn models(root: &Path, n: u8) -> Vec<(String, String)> {
    let mut m = vec![
        ("vision".to_string(), "vision".to_string()),
        ("pursuit".to_string(), "pursuit".to_string()),
    ];
    for (name, dir) in [("TF-DQN", "dqn"), ("TF-DDQN", "ddqn")] {
        let path = root.join(format!("reports/training/{dir}_n{n}/model.safetensors"));
        if path.exists() {
            m.push((name.to_string(), path.display().to_string()));
        }
    }
    let int8 = root.join(SPECIALIST_INT8);
    if n == 3 && int8.exists() {
        m.push(("TF-DDQN int8".to_string(), int8.display().to_string()));
    }
    m
}

/// The training episodes of the learned models, from their checkpoints:
/// "250 training episodes each", or each run's count where they differ.
fn training_budgets(root: &Path) -> String {
    let mut runs = Vec::new();
    for n in COUNTS {
        for dir in ["dqn", "ddqn"] {
            let name = format!("{dir}_n{n}");
            let path = root.join(format!("reports/training/{name}/checkpoint.json"));
            let episodes = std::fs::read_to_string(&path)
                .ok()
                .and_then(|t| serde_json::from_str::<crate::learn::train::Checkpoint>(&t).ok())
                .map(|c| c.episodes_done);
            if let Some(e) = episodes {
                runs.push((name, e));
            }
        }
    }
    match runs.first() {
        Some((_, first)) if runs.iter().all(|(_, e)| e == first) => {
            format!("{first} training episodes each")
        }
        _ => {
            let each: Vec<String> = runs.iter().map(|(n, e)| format!("{n} {e}")).collect();
            format!("training episodes: {}", each.join(", "))
        }
    }
}

fn row(
    settings: &ValidSettings,
    name: &str,
    policy: &str,
    seed: u64,
    episodes: u64,
) -> Result<Row> {
    let mut p = by_name(policy, settings)?;
    let e = evaluate(
        settings,
        p.as_mut(),
        &[seed],
        episodes,
        Records::Drop,
        |_| {},
    )?;
    let raw = settings.raw();
    Ok(Row {
        obstacles: raw.world.obstacle_count,
        wind: raw.wind.strength,
        model: name.to_string(),
        summary: e.summary,
        computation: e.computation,
    })
}

/// Runs everything and writes `out/paper.md` and the figures; returns the
/// markdown.
pub fn run(root: &Path, base: &SimConfig, episodes: u64, seed: u64, out: &Path) -> Result<String> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut md = format!(
        "# The paper's evaluation, reproduced at this machine's scale\n\n\
         `sim-host paper --episodes {episodes} --seed {seed}`: {episodes} unseen episodes per cell \
         (the paper does not state its count), seed {seed}; the models of `reports/training/` \
         ({}, where the paper trains longer).\n\n",
        training_budgets(root)
    );
    md += &metric_tables(root, base, episodes, seed)?;
    md += &curriculum(root, base, episodes, seed)?;
    md += &against_wind(root, base, episodes, seed, out)?;
    md += &trajectories(root, base, seed, out)?;
    md += &exploration(root, base, out)?;
    md += &across_seeds(root)?;
    write_text(&out.join("paper.md"), &md)?;
    Ok(md)
}

/// Where the paper's sweep over training seeds lives (`sim-host sweep`).
pub const SWEEP_MANIFEST: &str = "sweeps/paper/manifest.json";

/// The across-seed table of the finished cells of the paper's sweep, when
/// there is a sweep (the tables above are one training run per cell).
fn across_seeds(root: &Path) -> Result<String> {
    let manifest = root.join(SWEEP_MANIFEST);
    if !manifest.exists() {
        return Ok(String::new());
    }
    let plan = crate::learn::sweep::load(&manifest)?;
    let groups = crate::learn::sweep::report(&manifest)?;
    Ok(format!(
        "\n## Across training seeds (`{SWEEP_MANIFEST}`)\n\n{}",
        crate::learn::sweep::markdown(&plan, &groups)
    ))
}

/// The generalized, success, error and computation tables at wind 2 for n = 3, 5, 7.
fn metric_tables(root: &Path, base: &SimConfig, episodes: u64, seed: u64) -> Result<String> {
    let mut md = String::new();
    eprintln!("tables: n = 3, 5, 7 at wind 2");
    let mut rows = Vec::new();
    for n in COUNTS {
        let s = settings(base, n, 2.0)?;
        for (name, policy) in models(root, n) {
            rows.push(row(&s, &name, &policy, seed, episodes)?);
        }
    }
    md += &markdown(
        &rows,
        "## Metrics at wind 2 (the paper's Tables: generalized, success, error, computation)",
    );
    Ok(md)
}

/// The curriculum table (the paper's lifelong learning).
fn curriculum(root: &Path, base: &SimConfig, episodes: u64, seed: u64) -> Result<String> {
    let mut md = String::new();
    eprintln!("curriculum");
    let mut curriculum = Vec::new();
    for (label, dir, n) in [
        ("TF-DDQN 3→5", "curriculum_3to5", 5u8),
        ("TF-DDQN 5→7", "curriculum_5to7", 7),
        ("TF-DDQN 3→7", "curriculum_3to7", 7),
    ] {
        let path = root.join(format!("reports/training/{dir}/model.safetensors"));
        if path.exists() {
            let s = settings(base, n, 2.0)?;
            curriculum.push(row(&s, label, &path.display().to_string(), seed, episodes)?);
        }
    }
    if !curriculum.is_empty() {
        md += "\n";
        md += &markdown(
            &curriculum,
            "## Curriculum (the paper's lifelong-learning table)",
        );
    }
    Ok(md)
}

/// DIS, TIME and REW against wind strength at n = 3, as `wind.png`.
fn against_wind(
    root: &Path,
    base: &SimConfig,
    episodes: u64,
    seed: u64,
    out: &Path,
) -> Result<String> {
    let mut md = String::new();
    eprintln!("wind sweep: n = 3, wind {WINDS:?}");
    let mut dis: Vec<Series> = Vec::new();
    let mut time: Vec<Series> = Vec::new();
    let mut rew: Vec<Series> = Vec::new();
    for (name, policy) in models(root, 3) {
        let (mut d, mut t, mut r) = (Vec::new(), Vec::new(), Vec::new());
        for wind in WINDS {
            let s = settings(base, 3, wind)?;
            let x = row(&s, &name, &policy, seed, episodes)?;
            d.push((f64::from(wind), x.summary.dis.mean));
            t.push((f64::from(wind), x.summary.time_pct.mean));
            r.push((f64::from(wind), x.summary.rew.mean));
        }
        dis.push((name.clone(), d));
        time.push((name.clone(), t));
        rew.push((name, r));
    }
    let panels: Vec<Panel> = vec![
        ("DIS (m) ↓".into(), dis),
        ("TIME (%) ↑".into(), time),
        ("REW ↑".into(), rew),
    ];
    render_lines(
        &out.join("wind.png"),
        &format!("n = 3: metrics against wind strength ({episodes} episodes per point)"),
        "wind strength",
        &panels,
    )?;
    md += "\n## Against wind strength (n = 3)\n\n![DIS, TIME and REW against wind](wind.png)\n";
    Ok(md)
}

/// Settings I and II of the paper flown by the int8 model, in 2-D and 3-D.
fn trajectories(root: &Path, base: &SimConfig, seed: u64, out: &Path) -> Result<String> {
    let mut md = String::new();
    eprintln!("trajectories: settings I and II");
    md += "\n## Trajectories (TF-DDQN int8, n = 5, wind 2, episode 0)\n\n";
    let int8 = root.join(SPECIALIST_INT8).display().to_string();
    for (label, file, all_tall) in [
        (
            "I: every obstacle taller than the ceiling",
            "setting_1",
            true,
        ),
        ("II: some obstacles lower than the UAV", "setting_2", false),
    ] {
        let mut c = base.clone();
        c.world.obstacle_count = 5;
        c.wind.strength = 2.0;
        if all_tall {
            c.world.obstacle_height_min_m = c.vehicle.h_max_m + 5.0;
            c.world.obstacle_height_max_m = c
                .world
                .obstacle_height_min_m
                .max(c.world.obstacle_height_max_m);
        } else {
            c.world.obstacle_height_min_m = c.vehicle.h_min_m;
        }
        c.roads.recovery = false;
        let s = c.validate()?;
        let mut p = by_name(&int8, &s)?;
        let t = run_episode(&s, p.as_mut(), seed, 0)?;
        let m = episode_metrics(&t, &s.raw().evaluation);
        let raw = s.raw();
        let title = format!(
            "Setting {label} (TIME {:.0}%, DIS {:.1} m, collisions {})",
            m.time_pct, m.dis, m.collisions
        );
        render_episode(&t, &s, title.clone(), &out.join(format!("{file}_2d.png")))?;
        render_3d(
            &t,
            raw.world.side_m,
            raw.vehicle.h_max_m,
            &title,
            &out.join(format!("{file}_3d.png")),
        )?;
        md += &format!("Setting {label}:\n\n![2-D]({file}_2d.png)\n![3-D]({file}_3d.png)\n\n");
    }
    Ok(md)
}

/// The exploration schedule beside the one recorded in training.
fn exploration(root: &Path, base: &SimConfig, out: &Path) -> Result<String> {
    let mut md = String::new();
    eprintln!("exploration probability");
    let e = base.exploration;
    let curve = read_curve(&root.join("reports/training/ddqn_n3/curve.csv"))?;
    let episodes_trained = curve.len().max(250) as u64;
    let schedule: Vec<(f64, f64)> = (0..episodes_trained)
        .map(|k| {
            (
                k as f64,
                exploration_probability(k, f64::from(e.alpha), f64::from(e.p_sat)),
            )
        })
        .collect();
    let recorded: Vec<(f64, f64)> = curve
        .iter()
        .map(|p| (p.episode as f64, p.epsilon))
        .collect();
    render_lines(
        &out.join("exploration.png"),
        &format!(
            "exploration probability (1 − p_sat)·e^(−αk) + p_sat, α = {}, p_sat = {}",
            e.alpha, e.p_sat
        ),
        "training episode k",
        &[(
            "p".into(),
            vec![
                ("schedule".into(), schedule),
                ("recorded (TF-DDQN n = 3)".into(), recorded),
            ],
        )],
    )?;
    md += "\n## Exploration probability over episodes\n\n![exploration](exploration.png)\n";
    Ok(md)
}
