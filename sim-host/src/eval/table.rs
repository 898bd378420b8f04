//! Markdown tables in the paper's layout (Tables 1–4 of its experiments):
//! generalized, success-based, error-based and computation-based metrics.

use crate::eval::aggregate::Summary;
use crate::eval::evaluate::Computation;
use std::fmt::Write as _;

/// One evaluated setting: a model at `n` obstacles and wind `w`.
#[derive(Clone, Debug)]
pub struct Row {
    /// Number of obstacles.
    pub obstacles: u8,
    /// Wind strength.
    pub wind: f32,
    /// Model name.
    pub model: String,
    /// The aggregate.
    pub summary: Summary,
    /// Computation metrics.
    pub computation: Computation,
}

fn setting(row: &Row) -> String {
    format!("{} | {}", row.obstacles, row.wind)
}

/// One markdown table: a heading, column names after `n | wind | Model`,
/// and the cells of each row.
fn section(
    out: &mut String,
    title: &str,
    columns: &[&str],
    rows: &[Row],
    cells: impl Fn(&Row) -> Vec<String>,
) {
    let _ = writeln!(out, "\n### {title}\n");
    let _ = writeln!(out, "| n | wind | Model | {} |", columns.join(" | "));
    let _ = writeln!(out, "|---|---|---|{}", "---|".repeat(columns.len()));
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} |",
            setting(r),
            r.model,
            cells(r).join(" | ")
        );
    }
}

/// All four tables, with a header naming the episode count and seeds.
pub fn markdown(rows: &[Row], caption: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{caption}\n\nValues are mean ± 95% confidence half-width over episodes."
    );
    section(
        &mut s,
        "Generalized metrics",
        &[
            "DIS ↓",
            "TIME ↑",
            "TIME % ↑",
            "REW ↑",
            "collisions/ep",
            "obstructed steps/ep",
        ],
        rows,
        |r| {
            let m = &r.summary;
            vec![
                m.dis.display(1),
                m.time_steps.display(1),
                m.time_pct.display(1),
                m.rew.display(1),
                m.collisions.display(2),
                m.obstructed_steps.display(1),
            ]
        },
    );
    section(
        &mut s,
        "Success-based metrics",
        &["Tracking Time (%) ↑", "Tracking Success (%) ↑"],
        rows,
        |r| {
            vec![
                r.summary.tracking_time_pct.display(1),
                r.summary.tracking_success_pct.display(1),
            ]
        },
    );
    section(
        &mut s,
        "Error-based metrics",
        &["RMSE ↓", "AEE ↓", "AHE ↓", "AGE ↓"],
        rows,
        |r| {
            let m = &r.summary;
            vec![
                m.rmse.display(1),
                m.aee.display(1),
                m.ahe.display(1),
                m.age.display(1),
            ]
        },
    );
    section(
        &mut s,
        "Computation-based metrics",
        &[
            "parameters",
            "t_tr (h)",
            "t_ev (s/episode)",
            "CT = t_tr·t_ev",
        ],
        rows,
        |r| {
            let c = &r.computation;
            vec![
                c.parameters.to_string(),
                c.training_hours.map_or("–".into(), |h| format!("{h:.3}")),
                format!("{:.4}", c.eval_seconds_per_episode),
                c.computation_time.map_or("–".into(), |v| format!("{v:.4}")),
            ]
        },
    );
    s
}
