//! The probe grid: policies tried in every setting a user will fly, one
//! value changed at a time from the trained world (obstacle count, wind,
//! camera half-angle, target speed, road spacing) plus wind 0/2/4 at
//! n = 3 and 7 and the two hardest cells started at the top level; then
//! the cells of a real target and camera (a speed that changes from road
//! to road, noisy reports, false reports, and all three), with the
//! generalization goals checked on the result.

use crate::eval::aggregate::Estimate;
use crate::eval::evaluate::{evaluate, Records};
use crate::policy::Policy;
use crate::world::randomize::Randomization;
use crate::world::settings::{SimConfig, ValidSettings};
use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt::Write as _;

/// One setting of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ProbeCell {
    /// Its name in tables and plots.
    pub label: &'static str,
    /// `world.obstacle_count`.
    pub obstacles: u8,
    /// `wind.strength`.
    pub wind: f32,
    /// `vehicle.fov_half_angle_deg`.
    pub fov_deg: f32,
    /// `roads.target_speed_m`.
    pub target_speed_m: f32,
    /// `roads.spacing_m`.
    pub road_spacing_m: f32,
    /// `run.start_level`: the altitude level the UAV starts at, above the
    /// target.
    pub start_level: u8,
    /// `roads.target_speed_variation`.
    pub speed_variation: f32,
    /// `detector.noise_m`.
    pub report_noise_m: f32,
    /// `detector.false_report_probability`.
    pub false_reports: f32,
}

/// The world the n = 3 specialist was trained in (the paper's defaults).
pub const TRAINED: ProbeCell = ProbeCell {
    label: "as trained (n 3, wind 2, FOV 30°, target 4 m, roads 25 m)",
    obstacles: 3,
    wind: 2.0,
    fov_deg: 30.0,
    target_speed_m: 4.0,
    road_spacing_m: 25.0,
    start_level: 1,
    speed_variation: 0.0,
    report_noise_m: 0.0,
    false_reports: 0.0,
};

/// Every cell, the trained world first.
pub fn grid() -> Vec<ProbeCell> {
    let mut cells = world_grid();
    cells.extend(detector_grid());
    cells
}

/// The cells of a real target and camera: what the clairvoyant bound does
/// not cover (it knows the truth, so a detector changes nothing for it).
pub fn detector_grid() -> Vec<ProbeCell> {
    let t = TRAINED;
    vec![
        ProbeCell {
            speed_variation: 0.3,
            label: "target speed ± 30 % by road",
            ..t
        },
        ProbeCell {
            report_noise_m: 1.0,
            label: "report noise σ 1 m",
            ..t
        },
        ProbeCell {
            false_reports: 0.1,
            label: "10 % false reports",
            ..t
        },
        ProbeCell {
            speed_variation: 0.3,
            report_noise_m: 1.0,
            false_reports: 0.1,
            label: "all three",
            ..t
        },
    ]
}

/// The cells of the world's own settings, which the clairvoyant bound
/// covers.
pub fn world_grid() -> Vec<ProbeCell> {
    let t = TRAINED;
    vec![
        t,
        ProbeCell {
            obstacles: 5,
            label: "n 5",
            ..t
        },
        ProbeCell {
            obstacles: 7,
            label: "n 7",
            ..t
        },
        ProbeCell {
            obstacles: 12,
            label: "n 12",
            ..t
        },
        ProbeCell {
            wind: 0.0,
            label: "wind 0",
            ..t
        },
        ProbeCell {
            wind: 4.0,
            label: "wind 4",
            ..t
        },
        ProbeCell {
            obstacles: 7,
            wind: 0.0,
            label: "n 7, wind 0",
            ..t
        },
        ProbeCell {
            obstacles: 7,
            wind: 4.0,
            label: "n 7, wind 4",
            ..t
        },
        ProbeCell {
            fov_deg: 15.0,
            label: "FOV 15°",
            ..t
        },
        ProbeCell {
            fov_deg: 45.0,
            label: "FOV 45°",
            ..t
        },
        ProbeCell {
            fov_deg: 60.0,
            label: "FOV 60°",
            ..t
        },
        ProbeCell {
            target_speed_m: 2.0,
            label: "target 2 m/step",
            ..t
        },
        ProbeCell {
            target_speed_m: 5.0,
            label: "target 5 m/step",
            ..t
        },
        ProbeCell {
            road_spacing_m: 50.0,
            label: "roads 50 m",
            ..t
        },
        // The two hardest cells again, started at the top level: what is
        // lost at the start, where the footprint is smaller than a target
        // step (15°) or the target as fast as the UAV leaves no step to climb.
        ProbeCell {
            fov_deg: 15.0,
            start_level: 5,
            label: "FOV 15°, start at 30 m",
            ..t
        },
        ProbeCell {
            target_speed_m: 5.0,
            start_level: 5,
            label: "target 5 m/step, start at 30 m",
            ..t
        },
    ]
}

impl ProbeCell {
    /// `base` (its ranges dropped) with this cell's values, validated.
    pub fn settings(&self, base: &SimConfig) -> Result<ValidSettings> {
        let mut c = base.clone();
        c.randomize = Randomization::default();
        c.world.obstacle_count = self.obstacles;
        c.wind.strength = self.wind;
        c.vehicle.fov_half_angle_deg = self.fov_deg;
        c.roads.target_speed_m = self.target_speed_m;
        c.roads.spacing_m = self.road_spacing_m;
        c.run.start_level = self.start_level;
        c.roads.target_speed_variation = self.speed_variation;
        c.detector.noise_m = self.report_noise_m;
        c.detector.false_report_probability = self.false_reports;
        c.validate()
            .with_context(|| format!("probe cell {:?}", self.label))
    }
}

/// One policy in one cell.
#[derive(Clone, Debug, Serialize)]
pub struct ProbeResult {
    /// The cell.
    pub cell: ProbeCell,
    /// The policy's label.
    pub policy: String,
    /// TIME, %.
    pub time_pct: Estimate,
    /// DIS, metres (3-D).
    pub dis: Estimate,
    /// Collision steps over all episodes.
    pub collisions: u64,
}

/// Evaluates every `(label, policy)` in every cell of `cells`, `episodes`
/// episodes of `seed` each; `progress` after each cell and policy.
pub fn run(
    base: &SimConfig,
    cells: &[ProbeCell],
    policies: &mut [(String, Box<dyn Policy>)],
    seed: u64,
    episodes: u64,
    mut progress: impl FnMut(&ProbeResult),
) -> Result<Vec<ProbeResult>> {
    let mut results = Vec::new();
    for cell in cells {
        let settings = cell.settings(base)?;
        for (label, policy) in policies.iter_mut() {
            let evaluation = evaluate(
                &settings,
                policy.as_mut(),
                &[seed],
                episodes,
                Records::Drop,
                |_| {},
            )
            .with_context(|| format!("{label} in {:?}", cell.label))?;
            let collisions = evaluation
                .episodes
                .iter()
                .map(|e| u64::from(e.metrics.collisions))
                .sum();
            let result = ProbeResult {
                cell: *cell,
                policy: label.clone(),
                time_pct: evaluation.summary.time_pct,
                dis: evaluation.summary.dis,
                collisions,
            };
            progress(&result);
            results.push(result);
        }
    }
    Ok(results)
}

/// TIME at least this in every cell (issue 14).
pub const EVERY_CELL_TIME_PCT: f64 = 80.0;
/// TIME at least this at wind 2 for n = 3, 5, 7.
pub const WIND_2_TIME_PCT: f64 = 90.0;
/// At the trained setting, at most this many points below pursuit.
pub const PURSUIT_GAP_PCT: f64 = 5.0;

fn find<'a>(results: &'a [ProbeResult], policy: &str, label: &str) -> Option<&'a ProbeResult> {
    results
        .iter()
        .find(|r| r.policy == policy && r.cell.label == label)
}

/// The goals for `policy` (the shipped model), each with "met"/"not met"
/// and the figure that decides it.
pub fn goals(results: &[ProbeResult], policy: &str, pursuit: Option<&str>) -> Vec<String> {
    let own: Vec<&ProbeResult> = results.iter().filter(|r| r.policy == policy).collect();
    let verdict = |ok: bool| if ok { "met" } else { "**not met**" };
    let mut lines = Vec::new();
    let wind_2: Vec<&ProbeResult> = own
        .iter()
        .copied()
        .filter(|r| r.cell.wind == 2.0 && [3, 5, 7].contains(&r.cell.obstacles))
        .filter(|r| r.cell.fov_deg == 30.0 && r.cell.target_speed_m == 4.0)
        .filter(|r| r.cell.road_spacing_m == 25.0 && r.cell.start_level == TRAINED.start_level)
        .filter(|r| r.cell.speed_variation == 0.0 && r.cell.report_noise_m == 0.0)
        .filter(|r| r.cell.false_reports == 0.0)
        .collect();
    let low = wind_2
        .iter()
        .map(|r| r.time_pct.mean)
        .fold(f64::INFINITY, f64::min);
    lines.push(format!(
        "TIME ≥ {WIND_2_TIME_PCT} % at wind 2 for n = 3, 5, 7: lowest {low:.1} % — {}",
        verdict(low >= WIND_2_TIME_PCT)
    ));
    let worst = own
        .iter()
        .min_by(|a, b| a.time_pct.mean.total_cmp(&b.time_pct.mean));
    if let Some(w) = worst {
        lines.push(format!(
            "TIME ≥ {EVERY_CELL_TIME_PCT} % in every cell: lowest {:.1} % ({}) — {}",
            w.time_pct.mean,
            w.cell.label,
            verdict(w.time_pct.mean >= EVERY_CELL_TIME_PCT)
        ));
    }
    if let (Some(p), Some(ours)) = (
        pursuit.and_then(|p| find(results, p, TRAINED.label)),
        find(results, policy, TRAINED.label),
    ) {
        let gap = p.time_pct.mean - ours.time_pct.mean;
        lines.push(format!(
            "within {PURSUIT_GAP_PCT} points of pursuit as trained: {:.1} vs {:.1} % — {}",
            ours.time_pct.mean,
            p.time_pct.mean,
            verdict(gap <= PURSUIT_GAP_PCT)
        ));
    }
    let collisions: u64 = own.iter().map(|r| r.collisions).sum();
    lines.push(format!(
        "0 collisions everywhere: {collisions} collision steps — {}",
        verdict(collisions == 0)
    ));
    lines
}

/// The table: one row per cell, `TIME % (DIS m)` per policy, then the
/// collision steps and the goals for the first policy.
pub fn markdown(
    results: &[ProbeResult],
    policies: &[String],
    pursuit: Option<&str>,
    command: &str,
    episodes: u64,
    seed: u64,
) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "`{command}`: {episodes} episodes per cell on seed {seed} (used nowhere else), \
         each cell one change from the trained world (the two started at 30 m: two changes; \
         \"all three\": the three of a real target and camera). The controller measures the \
         target's speed from its reports; none is given it. TIME % ± 95 % CI, DIS m (3-D) in brackets.\n"
    );
    let _ = writeln!(out, "| setting | {} |", policies.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(policies.len()));
    let mut labels: Vec<&str> = Vec::new();
    for r in results {
        if !labels.contains(&r.cell.label) {
            labels.push(r.cell.label);
        }
    }
    for label in labels {
        let cells: Vec<String> = policies
            .iter()
            .map(|p| {
                find(results, p, label).map_or("–".to_string(), |r| {
                    format!("{} ({:.1})", r.time_pct.display(1), r.dis.mean)
                })
            })
            .collect();
        let _ = writeln!(out, "| {label} | {} |", cells.join(" | "));
    }
    let collisions: Vec<String> = policies
        .iter()
        .map(|p| {
            let n: u64 = results
                .iter()
                .filter(|r| &r.policy == p)
                .map(|r| r.collisions)
                .sum();
            n.to_string()
        })
        .collect();
    let _ = writeln!(
        out,
        "| collision steps, all cells | {} |",
        collisions.join(" | ")
    );
    if let Some(first) = policies.first() {
        let _ = writeln!(out, "\nGoals for {first}:\n");
        for line in goals(results, first, pursuit) {
            let _ = writeln!(out, "- {line}");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PursuitBaseline;

    #[test]
    fn every_cell_validates_and_builds_a_world() {
        let base = SimConfig::default();
        for cell in grid() {
            let settings = cell.settings(&base).unwrap();
            crate::world::env::Env::new(&settings, 0, 0).unwrap();
        }
        let labels: std::collections::BTreeSet<_> = grid().iter().map(|c| c.label).collect();
        assert_eq!(labels.len(), grid().len());
    }

    #[test]
    fn goals_are_judged_on_the_figures() {
        let base = SimConfig::default();
        let settings = TRAINED.settings(&base).unwrap();
        let pursuit =
            || -> Box<dyn Policy> { Box::new(PursuitBaseline::new(settings.core(), 100.0, 4.0)) };
        let mut policies = vec![
            ("a".to_string(), pursuit()),
            ("pursuit".to_string(), pursuit()),
        ];
        let cells = [
            TRAINED,
            ProbeCell {
                label: "n 5",
                obstacles: 5,
                ..TRAINED
            },
        ];
        let mut short = base.clone();
        short.episode.max_steps = 40;
        let results = run(&short, &cells, &mut policies, 5, 3, |_| {}).unwrap();
        assert_eq!(results.len(), 4);
        let lines = goals(&results, "a", Some("pursuit"));
        // The same policy twice: no gap to pursuit.
        assert!(lines[2].ends_with("— met"), "{lines:?}");
        let mut worse = results.clone();
        for r in worse.iter_mut().filter(|r| r.policy == "a") {
            r.time_pct.mean = 50.0;
            r.collisions = 1;
        }
        let lines = goals(&worse, "a", Some("pursuit"));
        assert!(
            lines.iter().all(|l| l.ends_with("**not met**")),
            "{lines:?}"
        );
        let table = markdown(
            &results,
            &["a".into(), "pursuit".into()],
            Some("pursuit"),
            "x",
            3,
            5,
        );
        assert!(
            table.contains("| n 5 |") && table.contains("Goals for a"),
            "{table}"
        );
    }
}
