//! The paper's figures that are not one episode's map: metrics against a
//! swept value (one panel per metric, one line per model), and a 3-D view
//! of an episode (`plotters`, PNG, written whole or not at all).

use crate::eval::trajectory::Trajectory;
use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;
use std::path::Path;

/// One line of a panel: its name and its points.
pub type Series = (String, Vec<(f64, f64)>);

/// One panel: the y-axis label and its lines.
pub type Panel = (String, Vec<Series>);

const COLOURS: [RGBColor; 6] = [
    RGBColor(120, 120, 120),
    RGBColor(40, 170, 80),
    RGBColor(30, 90, 200),
    RGBColor(210, 40, 40),
    RGBColor(240, 160, 40),
    RGBColor(140, 60, 170),
];

fn atomically(
    path: &Path,
    draw: impl FnOnce(&Path) -> std::result::Result<(), Box<dyn std::error::Error>>,
) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let partial = path.with_extension("partial.png");
    draw(&partial).map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        anyhow!("cannot draw {}: {e}", path.display())
    })?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot write {}", path.display()))
}

/// Panels side by side, each with one line per series, sharing `x_label`.
pub fn render_lines(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<()> {
    atomically(path, |p| {
        let width = 520 * panels.len().max(1) as u32;
        let root = BitMapBackend::new(p, (width, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 22))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, (y_label, series)) in areas.iter().zip(panels) {
            let points = series.iter().flat_map(|(_, s)| s.iter());
            let (x0, x1, y0, y1) = points.fold(
                (f64::MAX, f64::MIN, f64::MAX, f64::MIN),
                |(a, b, c, d), (x, y)| (a.min(*x), b.max(*x), c.min(*y), d.max(*y)),
            );
            let (x0, x1) = if x0 < x1 { (x0, x1) } else { (0.0, 1.0) };
            let pad = ((y1 - y0) * 0.08).max(1e-6);
            let (y0, y1) = if y0 <= y1 {
                (y0 - pad, y1 + pad)
            } else {
                (0.0, 1.0)
            };
            let mut chart = ChartBuilder::on(area)
                .margin(12)
                .x_label_area_size(35)
                .y_label_area_size(55)
                .build_cartesian_2d(x0..x1, y0..y1)?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label.as_str())
                .draw()?;
            for (i, (name, s)) in series.iter().enumerate() {
                let colour = COLOURS[i % COLOURS.len()];
                chart
                    .draw_series(LineSeries::new(s.iter().copied(), colour.stroke_width(2)))?
                    .label(name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
                chart.draw_series(
                    s.iter()
                        .map(|&(x, y)| Circle::new((x, y), 3, colour.filled())),
                )?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
        Ok(())
    })
}

/// Grouped bars: one group per category, one bar per series, with a dashed
/// horizontal goal line at `goal` when given.
pub fn render_bars(
    path: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    series: &[(String, Vec<f64>)],
    goal: Option<f64>,
) -> Result<()> {
    atomically(path, |p| {
        let width = (110 * categories.len().max(1) as u32).max(640);
        let root = BitMapBackend::new(p, (width, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 22))?;
        let top = series
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .fold(goal.unwrap_or(0.0), f64::max)
            * 1.25;
        let n = categories.len() as f64;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(60)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..n, 0.0..top.max(1e-6))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(categories.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor();
                let centred = (x - i - 0.5).abs() < 1e-6;
                match categories.get(i as usize) {
                    Some(name) if centred => name.clone(),
                    _ => String::new(),
                }
            })
            .y_desc(y_label)
            .draw()?;
        let width = 0.8 / series.len().max(1) as f64;
        for (k, (name, values)) in series.iter().enumerate() {
            let colour = COLOURS[(k + 1) % COLOURS.len()];
            chart
                .draw_series(values.iter().enumerate().map(|(i, &v)| {
                    let x0 = i as f64 + 0.1 + k as f64 * width;
                    Rectangle::new([(x0, 0.0), (x0 + width * 0.9, v)], colour.filled())
                }))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled())
                });
        }
        if let Some(goal) = goal {
            chart.draw_series(DashedLineSeries::new(
                [(0.0, goal), (n, goal)],
                6,
                4,
                BLACK.stroke_width(1),
            ))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    })
}

/// An episode in 3-D: obstacles as cylinders (wire), the target's track on
/// the ground and the UAV's in the air.
pub fn render_3d(
    trajectory: &Trajectory,
    side_m: f32,
    ceiling_m: f32,
    title: &str,
    path: &Path,
) -> Result<()> {
    atomically(path, |p| {
        let root = BitMapBackend::new(p, (1000, 800)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 22))?;
        let side = f64::from(side_m);
        let top = f64::from(
            ceiling_m.max(
                trajectory
                    .obstacles
                    .iter()
                    .map(|o| o.height())
                    .fold(0.0, f32::max),
            ),
        );
        let mut chart = ChartBuilder::on(&root).margin(20).build_cartesian_3d(
            0.0..side,
            0.0..top * 1.05,
            0.0..side,
        )?;
        chart.with_projection(|mut p| {
            p.pitch = 0.45;
            p.yaw = 0.6;
            p.scale = 0.85;
            p.into_matrix()
        });
        chart.configure_axes().draw()?;
        for o in &trajectory.obstacles {
            let (cx, cy, r, h) = (
                f64::from(o.centre().x),
                f64::from(o.centre().y),
                f64::from(o.radius()),
                f64::from(o.height()),
            );
            let colour = if h > f64::from(ceiling_m) {
                RGBColor(60, 60, 60)
            } else {
                RGBColor(240, 160, 40)
            };
            for level in [0.0, h] {
                let ring = (0..=32).map(|i| {
                    let a = std::f64::consts::TAU * f64::from(i) / 32.0;
                    (cx + r * a.cos(), level, cy + r * a.sin())
                });
                chart.draw_series(LineSeries::new(ring, colour))?;
            }
            for i in 0..8 {
                let a = std::f64::consts::TAU * f64::from(i) / 8.0;
                let (x, z) = (cx + r * a.cos(), cy + r * a.sin());
                chart.draw_series(LineSeries::new([(x, 0.0, z), (x, h, z)], colour))?;
            }
        }
        let target = trajectory
            .steps
            .iter()
            .map(|s| (f64::from(s.target_x), 0.0, f64::from(s.target_y)));
        chart
            .draw_series(LineSeries::new(
                target,
                RGBColor(30, 90, 200).stroke_width(2),
            ))?
            .label("target")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RGBColor(30, 90, 200)));
        let uav = trajectory
            .steps
            .iter()
            .map(|s| (f64::from(s.uav_x), f64::from(s.uav_z), f64::from(s.uav_y)));
        chart
            .draw_series(LineSeries::new(uav, RGBColor(210, 40, 40)))?
            .label("UAV")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RGBColor(210, 40, 40)));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
        Ok(())
    })
}
