//! Pictures of an episode (PNG, `plotters`): the 2-D map with roads,
//! obstacles, the target's and the UAV's tracks and the camera footprint,
//! and the altitude and distance over time with the steps the target was
//! visible.

use crate::eval::trajectory::Trajectory;
use crate::world::roads::RoadGrid;
use anyhow::{anyhow, Context, Result};
use firmware_core::geometry::FieldOfView;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Steps between two drawn camera footprints.
const FOOTPRINT_EVERY: usize = 25;
/// Points on a drawn circle.
const CIRCLE_POINTS: usize = 48;

const ROAD: RGBColor = RGBColor(200, 200, 200);
const TARGET: RGBColor = RGBColor(30, 90, 200);
const UAV: RGBColor = RGBColor(210, 40, 40);
const TALL: RGBColor = RGBColor(60, 60, 60);
const LOW: RGBColor = RGBColor(240, 160, 40);
const SEEN: RGBColor = RGBColor(40, 170, 80);
/// Noisy tracks (the UAV's) are drawn one pixel wide: plotters joins wider
/// strokes with miters that spike across the picture at sharp reversals
/// (plotters-rs/plotters#549).
const NOISY_TRACK_WIDTH: u32 = 1;

fn circle(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=CIRCLE_POINTS)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / CIRCLE_POINTS as f64;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

/// What the picture needs besides the trajectory.
pub struct Scene<'a> {
    /// The road grid.
    pub grid: &'a RoadGrid,
    /// Side of the square, metres.
    pub side_m: f32,
    /// The UAV's ceiling, metres (obstacles above it are drawn dark).
    pub ceiling_m: f32,
    /// The camera.
    pub fov: &'a FieldOfView,
    /// Title.
    pub title: String,
}

/// Draws `trajectory` flown in `settings`' world, titled `title`, to `path`.
pub fn render_episode(
    trajectory: &Trajectory,
    settings: &crate::world::settings::ValidSettings,
    title: String,
    path: &Path,
) -> Result<()> {
    let raw = settings.raw();
    let grid = *settings.road_grid();
    let scene = Scene {
        grid: &grid,
        side_m: raw.world.side_m,
        ceiling_m: raw.vehicle.h_max_m,
        fov: settings.core().fov(),
        title,
    };
    render(trajectory, &scene, path)
}

/// Draws `trajectory` to the PNG `path` (written whole or not at all).
pub fn render(trajectory: &Trajectory, scene: &Scene<'_>, path: &Path) -> Result<()> {
    let partial = path.with_extension("partial.png");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    draw(trajectory, scene, &partial).map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        anyhow!("cannot draw {}: {e}", path.display())
    })?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot write {}", path.display()))
}

fn draw(
    trajectory: &Trajectory,
    scene: &Scene<'_>,
    path: &Path,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (1600, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(&scene.title, ("sans-serif", 26))?;
    let (map_area, right) = root.split_horizontally(800);
    let (altitude_area, distance_area) = right.split_vertically(400);

    draw_map(&map_area, trajectory, scene)?;
    draw_altitude(&altitude_area, trajectory, scene)?;
    draw_distance(&distance_area, trajectory, scene)?;
    root.present()?;
    Ok(())
}

/// The map: roads, obstacles (labelled with their heights), the target's
/// and the UAV's tracks, camera footprints.
fn draw_map(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    trajectory: &Trajectory,
    scene: &Scene<'_>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let lo = -0.15 * f64::from(scene.side_m);
    let hi = 1.15 * f64::from(scene.side_m);
    let mut map = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo..hi, lo..hi)?;
    map.configure_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .disable_mesh()
        .draw()?;

    let extent = f64::from(scene.grid.road(scene.grid.blocks()));
    for k in 0..=scene.grid.blocks() {
        let c = f64::from(scene.grid.road(k));
        map.draw_series(LineSeries::new(
            [(c, 0.0), (c, extent)],
            ROAD.stroke_width(3),
        ))?;
        map.draw_series(LineSeries::new(
            [(0.0, c), (extent, c)],
            ROAD.stroke_width(3),
        ))?;
    }
    for o in &trajectory.obstacles {
        let colour = if o.height() > scene.ceiling_m {
            TALL
        } else {
            LOW
        };
        let outline = circle(
            f64::from(o.centre().x),
            f64::from(o.centre().y),
            f64::from(o.radius()),
        );
        map.draw_series([Polygon::new(outline, colour.mix(0.75).filled())])?;
        map.draw_series([Text::new(
            format!("{:.0} m", o.height()),
            (f64::from(o.centre().x) - 3.0, f64::from(o.centre().y)),
            ("sans-serif", 13).into_font().color(&WHITE),
        )])?;
    }
    for s in trajectory.steps.iter().step_by(FOOTPRINT_EVERY) {
        let r = f64::from(scene.fov.footprint_radius(s.uav_z));
        map.draw_series([PathElement::new(
            circle(f64::from(s.uav_x), f64::from(s.uav_y), r),
            UAV.mix(0.35),
        )])?;
    }
    map.draw_series(LineSeries::new(
        trajectory
            .steps
            .iter()
            .map(|s| (f64::from(s.target_x), f64::from(s.target_y))),
        TARGET.stroke_width(2),
    ))?
    .label("target")
    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], TARGET.stroke_width(2)));
    map.draw_series(LineSeries::new(
        trajectory
            .steps
            .iter()
            .map(|s| (f64::from(s.uav_x), f64::from(s.uav_y))),
        UAV.stroke_width(NOISY_TRACK_WIDTH),
    ))?
    .label("UAV (circles: camera footprint)")
    .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], UAV.stroke_width(2)));
    if let (Some(first), Some(last)) = (trajectory.steps.first(), trajectory.steps.last()) {
        map.draw_series([
            Circle::new(
                (f64::from(first.target_x), f64::from(first.target_y)),
                6,
                TARGET.filled(),
            ),
            Circle::new(
                (f64::from(last.target_x), f64::from(last.target_y)),
                6,
                TARGET,
            ),
            Circle::new((f64::from(last.uav_x), f64::from(last.uav_y)), 6, UAV),
        ])?;
    }
    map.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;

    Ok(())
}

/// Altitude against step, with the steps the target was visible and the
/// collision steps marked.
fn draw_altitude(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    trajectory: &Trajectory,
    scene: &Scene<'_>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let steps = trajectory.steps.len().max(2) as f64;
    let top = f64::from(scene.ceiling_m) * 1.15;
    let mut altitude = ChartBuilder::on(area)
        .margin(15)
        .caption(
            "altitude (green: target visible, black: collision)",
            ("sans-serif", 18),
        )
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..steps, 0.0..top)?;
    altitude
        .configure_mesh()
        .x_desc("step")
        .y_desc("z (m)")
        .draw()?;
    altitude.draw_series(trajectory.steps.iter().filter(|s| s.visible()).map(|s| {
        let t = f64::from(s.t);
        Rectangle::new([(t, 0.0), (t + 1.0, top * 0.04)], SEEN.filled())
    }))?;
    altitude.draw_series(trajectory.steps.iter().filter(|s| s.collision).map(|s| {
        let t = f64::from(s.t);
        Rectangle::new([(t, top * 0.05), (t + 1.0, top * 0.09)], BLACK.filled())
    }))?;
    altitude.draw_series(LineSeries::new(
        trajectory
            .steps
            .iter()
            .map(|s| (f64::from(s.t), f64::from(s.uav_z))),
        UAV.stroke_width(2),
    ))?;

    Ok(())
}

/// Horizontal distance UAV–target and the footprint radius against step.
fn draw_distance(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    trajectory: &Trajectory,
    scene: &Scene<'_>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let steps = trajectory.steps.len().max(2) as f64;
    let far = trajectory
        .steps
        .iter()
        .map(|s| f64::from(s.horizontal_distance()))
        .fold(10.0, f64::max);
    let mut distance = ChartBuilder::on(area)
        .margin(15)
        .caption(
            "horizontal distance UAV-target and footprint radius",
            ("sans-serif", 18),
        )
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..steps, 0.0..far * 1.05)?;
    distance
        .configure_mesh()
        .x_desc("step")
        .y_desc("m")
        .draw()?;
    distance
        .draw_series(LineSeries::new(
            trajectory
                .steps
                .iter()
                .map(|s| (f64::from(s.t), f64::from(s.horizontal_distance()))),
            TARGET.stroke_width(NOISY_TRACK_WIDTH),
        ))?
        .label("distance")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], TARGET.stroke_width(2)));
    distance
        .draw_series(LineSeries::new(
            trajectory.steps.iter().map(|s| {
                (
                    f64::from(s.t),
                    f64::from(scene.fov.footprint_radius(s.uav_z)),
                )
            }),
            UAV.mix(0.6).stroke_width(1),
        ))?
        .label("footprint radius")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], UAV.mix(0.6)));
    distance
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Draws the training curve (REW, TIME % and exploration per episode) to
/// the PNG `path`.
pub fn render_curve(
    curve: &[crate::learn::train::CurvePoint],
    title: &str,
    path: &Path,
) -> Result<()> {
    let partial = path.with_extension("partial.png");
    draw_curve(curve, title, &partial).map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        anyhow!("cannot draw {}: {e}", path.display())
    })?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot write {}", path.display()))
}

/// Episodes averaged in the smoothed curves.
const CURVE_WINDOW: usize = 10;

fn smoothed(values: &[f64]) -> Vec<f64> {
    (0..values.len())
        .map(|i| {
            let from = i.saturating_sub(CURVE_WINDOW - 1);
            let window = &values[from..=i];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect()
}

fn draw_curve(
    curve: &[crate::learn::train::CurvePoint],
    title: &str,
    path: &Path,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 24))?;
    let (top, bottom) = root.split_vertically(400);
    let n = curve.len().max(2) as f64;
    let episodes: Vec<f64> = curve.iter().map(|p| p.episode as f64).collect();
    let first = episodes.first().copied().unwrap_or(0.0);
    let rew: Vec<f64> = curve.iter().map(|p| p.rew).collect();
    let time: Vec<f64> = curve.iter().map(|p| p.time_pct).collect();
    let (lo, hi) = rew
        .iter()
        .fold((0.0f64, 1.0f64), |(l, h), v| (l.min(*v), h.max(*v)));
    let mut reward = ChartBuilder::on(&top)
        .margin(15)
        .caption(
            format!("REW per episode (thin) and {CURVE_WINDOW}-episode mean"),
            ("sans-serif", 18),
        )
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(first..first + n, lo..hi * 1.05)?;
    reward
        .configure_mesh()
        .x_desc("episode")
        .y_desc("mean reward per step")
        .draw()?;
    reward.draw_series(LineSeries::new(
        episodes.iter().copied().zip(rew.iter().copied()),
        TARGET.mix(0.3),
    ))?;
    reward.draw_series(LineSeries::new(
        episodes.iter().copied().zip(smoothed(&rew)),
        TARGET.stroke_width(NOISY_TRACK_WIDTH + 1),
    ))?;
    let mut share = ChartBuilder::on(&bottom)
        .margin(15)
        .caption(
            "TIME % (target visible) and exploration probability",
            ("sans-serif", 18),
        )
        .x_label_area_size(30)
        .y_label_area_size(55)
        .build_cartesian_2d(first..first + n, 0.0..100.0)?;
    share
        .configure_mesh()
        .x_desc("episode")
        .y_desc("%")
        .draw()?;
    share.draw_series(LineSeries::new(
        episodes.iter().copied().zip(time.iter().copied()),
        SEEN.mix(0.3),
    ))?;
    share
        .draw_series(LineSeries::new(
            episodes.iter().copied().zip(smoothed(&time)),
            SEEN.stroke_width(NOISY_TRACK_WIDTH + 1),
        ))?
        .label("TIME %")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], SEEN.stroke_width(2)));
    share
        .draw_series(LineSeries::new(
            curve.iter().map(|p| (p.episode as f64, 100.0 * p.epsilon)),
            UAV.stroke_width(1),
        ))?
        .label("exploration probability × 100")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], UAV));
    share
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
