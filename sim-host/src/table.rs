//! Markdown tables in the paper's layout (Tables 1–4 of its experiments):
//! generalized, success-based, error-based and computation-based metrics.

use crate::aggregate::Summary;
use crate::evaluate::Computation;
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

/// All four tables, with a header naming the episode count and seeds.
pub fn markdown(rows: &[Row], caption: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{caption}\n\nValues are mean ± 95% confidence half-width over episodes.\n"
    );
    let _ = writeln!(s, "### Generalized metrics\n");
    let _ = writeln!(s, "| n | wind | Model | DIS ↓ | TIME ↑ | TIME % ↑ | REW ↑ | collisions/ep | obstructed steps/ep |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let m = &r.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            setting(r),
            r.model,
            m.dis.display(1),
            m.time_steps.display(1),
            m.time_pct.display(1),
            m.rew.display(1),
            m.collisions.display(2),
            m.obstructed_steps.display(1)
        );
    }
    let _ = writeln!(s, "\n### Success-based metrics\n");
    let _ = writeln!(
        s,
        "| n | wind | Model | Tracking Time (%) ↑ | Tracking Success (%) ↑ |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for r in rows {
        let m = &r.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            setting(r),
            r.model,
            m.tracking_time_pct.display(1),
            m.tracking_success_pct.display(1)
        );
    }
    let _ = writeln!(s, "\n### Error-based metrics\n");
    let _ = writeln!(s, "| n | wind | Model | RMSE ↓ | AEE ↓ | AHE ↓ | AGE ↓ |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in rows {
        let m = &r.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            setting(r),
            r.model,
            m.rmse.display(1),
            m.aee.display(1),
            m.ahe.display(1),
            m.age.display(1)
        );
    }
    let _ = writeln!(s, "\n### Computation-based metrics\n");
    let _ = writeln!(
        s,
        "| n | wind | Model | parameters | t_tr (h) | t_ev (s/episode) | CT = t_tr·t_ev |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in rows {
        let c = &r.computation;
        let hours = c.training_hours.map_or("–".into(), |h| format!("{h:.3}"));
        let ct = c.computation_time.map_or("–".into(), |v| format!("{v:.4}"));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.4} | {} |",
            setting(r),
            r.model,
            c.parameters,
            hours,
            c.eval_seconds_per_episode,
            ct
        );
    }
    s
}
