//! The vehicle model identified against a real autopilot.
//!
//! [`record`] flies a real autopilot (PX4 SITL, in practice) through the
//! bridge's own flight machine: after the take-off, one decision per period, each a
//! setpoint computed exactly as the controller computes it (the measured
//! position, the nearest altitude level, one action's step) and streamed as
//! the bridge streams it, the first half position-only and the second half
//! with velocity feed-forward. The actions are a seeded walk that keeps its
//! direction half the time, as a follower does, inside a box around the
//! start. Every decision and every position report goes into a
//! [`Recording`].
//!
//! [`compare`] replays the recorded setpoint stream, at the recorded times,
//! through [`crate::world::dynamics`]'s model from the first decision's
//! position, and compares the distance covered in each decision period:
//! the model's against the autopilot's, per shaping. It also scans the
//! model's one free constant, the airframe's response time.

use crate::seeds::{stream, Purpose};
use crate::world::dynamics::{PositionController, Vehicle};
use crate::world::env::{fly_stream, STEP_MS};
use anyhow::{bail, Result};
use firmware_core::action::{Action, Motion, UavState};
use firmware_core::controller::{Decision, Observation};
use firmware_core::geometry::AltitudeLevels;
use firmware_core::safety::Command;
use mavlink_bridge::behaviour::companion::FlightEnd;
use mavlink_bridge::behaviour::driver::Driver;
use mavlink_bridge::protocol::setpoint::Shaping;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Half-width of the box the walk stays in, around the start, metres.
pub const BOX_HALF_M: f32 = 30.0;
/// The walk has no target: target-loss supervision set beyond any flight, ms.
pub const NO_TARGET_MS: u64 = 1 << 40;
/// The walk's first decision comes this long after the climb, vehicle ms.
pub const SETTLE_MS: u64 = 2000;

/// One decision as flown.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedDecision {
    /// The position report it was taken on: vehicle ms.
    pub time_ms: u64,
    /// The measured position, ENU metres.
    pub from: [f32; 3],
    /// The setpoint the action names.
    pub to: [f32; 3],
    /// The action's index (`Action::index`).
    pub action: u8,
    /// How it was streamed.
    pub shaping: Shaping,
}

/// A flight against a real autopilot, for [`compare`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recording {
    /// What was flown, in words (autopilot, build, model).
    pub autopilot: String,
    /// The walk's seed.
    pub seed: u64,
    /// The decision period, ms.
    pub step_ms: u64,
    /// The decisions, in order.
    pub decisions: Vec<RecordedDecision>,
    /// Every position report: vehicle ms, ENU metres.
    pub fixes: Vec<(u64, [f32; 3])>,
}

/// Flies `steps` decisions (half of them position-only, half with feed-
/// forward) with `driver`, whose machine flies `steps` decisions with
/// target supervision off; then it hands the vehicle over (Hold).
pub fn record(
    driver: &mut Driver,
    levels: &AltitudeLevels,
    step_m: f32,
    steps: u32,
    seed: u64,
    mut progress: impl FnMut(u32),
) -> Result<Recording> {
    let motion = Motion::new(step_m, *levels).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut rng = stream(seed, Purpose::Identify);
    let mut decisions = Vec::with_capacity(steps as usize);
    let mut fixes: Vec<(u64, [f32; 3])> = Vec::new();
    let mut action = Action::North;
    let mut failed = None;
    let mut reported = 0;
    driver.companion_mut().set_shaping(Shaping::PositionOnly);
    while driver.companion().end().is_none() {
        let shaping = driver.companion().config().flight.shaping;
        let start = driver.companion().start();
        let mut pilot = |time_ms: u64, o: &Observation| {
            let level = levels.nearest_level(o.uav[2]);
            let walk = UavState::new(o.uav[0], o.uav[1], level, levels).map(|here| {
                action = next_action(&mut rng, action, &here, &motion, start);
                (here, motion.apply(&here, action))
            });
            let (command, setpoint) = match walk {
                Ok((_, goal)) => (Command::Move(action), Some(goal.position())),
                Err(e) => {
                    failed.get_or_insert(format!("the vehicle's position {:?}: {e:?}", o.uav));
                    (Command::Hold, None)
                }
            };
            if let Some(goal) = setpoint {
                decisions.push(RecordedDecision {
                    time_ms,
                    from: o.uav,
                    to: [goal.horizontal().x, goal.horizontal().y, goal.z()],
                    action: action.index() as u8,
                    shaping,
                });
            }
            Decision::without_inference(command, None, setpoint, decisions.len() as u32)
        };
        driver.turn(&mut pilot)?;
        if let Some(e) = failed.take() {
            bail!("{e}");
        }
        if let Some(fix) = driver.companion().position() {
            if fixes.last().is_none_or(|f| f.0 < fix.time_ms) {
                fixes.push((fix.time_ms, fix.enu));
            }
        }
        let n = decisions.len() as u32;
        if n >= steps / 2 && shaping == Shaping::PositionOnly {
            driver.companion_mut().set_shaping(Shaping::FeedForward);
        }
        if n > reported {
            reported = n;
            progress(n);
        }
    }
    match driver.companion().end() {
        Some(FlightEnd::Completed { .. }) => {}
        end => bail!(
            "the identification flight ended after {} decisions: {end:?}",
            decisions.len()
        ),
    }
    Ok(Recording {
        autopilot: String::new(),
        seed,
        step_ms: STEP_MS,
        decisions,
        fixes,
    })
}

/// How far a vehicle model's path strays from each decision's straight
/// segment (from where the vehicle was to the step's end), metres: the
/// safety filter checks that segment grown by its margin, so the margin
/// must cover this. `decisions` of the identification's walk from rest at
/// `start`, each decided on the vehicle's position as the controller
/// decides, without wind (the filter's drift bound covers the wind).
pub fn excursions(
    controller: PositionController,
    shaping: Shaping,
    levels: &AltitudeLevels,
    step_m: f32,
    decisions: usize,
    seed: u64,
) -> Result<Vec<f32>> {
    let motion = Motion::new(step_m, *levels).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let start = [0.0, 0.0, levels.height(1)];
    let mut vehicle = Vehicle::at_rest(controller, start);
    let mut rng = stream(seed, Purpose::Identify);
    let mut action = Action::North;
    let mut out = Vec::with_capacity(decisions);
    for k in 0..decisions as u64 {
        let from = vehicle.position();
        let here = UavState::new(from[0], from[1], levels.nearest_level(from[2]), levels)
            .map_err(|e| anyhow::anyhow!("the walk left the world: {e:?}"))?;
        action = next_action(&mut rng, action, &here, &motion, start);
        let end = motion.apply(&here, action).position();
        let to = [end.horizontal().x, end.horizontal().y, end.z()];
        let t = k * STEP_MS;
        let stream = shaping.step(from, to, t, STEP_MS);
        let mut farthest = 0.0f32;
        fly_stream(&mut vehicle, &stream, t, STEP_MS, [0.0; 2], &mut |v| {
            farthest = farthest.max(distance_to_segment(v.position(), from, to));
        });
        out.push(farthest);
    }
    Ok(out)
}

/// The distance from `p` to the segment from `a` to `b` (3-D).
fn distance_to_segment(p: [f32; 3], a: [f32; 3], b: [f32; 3]) -> f32 {
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
    let along = if len2 > 0.0 {
        ((ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let d = [
        ap[0] - ab[0] * along,
        ap[1] - ab[1] * along,
        ap[2] - ab[2] * along,
    ];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The walk: the same action half the time, else any; never out of the
/// box around `start` or the altitude band.
fn next_action(
    rng: &mut impl Rng,
    last: Action,
    here: &UavState,
    motion: &Motion,
    start: [f32; 3],
) -> Action {
    let inside = |a: Action| {
        let p = motion.apply(here, a).position().horizontal();
        !motion.leaves_band(here, a)
            && (p.x - start[0]).abs() <= BOX_HALF_M
            && (p.y - start[1]).abs() <= BOX_HALF_M
    };
    for _ in 0..32 {
        let a = if rng.random_bool(0.5) {
            last
        } else {
            Action::ALL[rng.random_range(0..Action::ALL.len())]
        };
        if inside(a) {
            return a;
        }
    }
    // Towards the start: always inside.
    if here.position().horizontal().x > start[0] {
        Action::West
    } else {
        Action::East
    }
}

/// One decision period's distance along the commanded axis (horizontal
/// for north/south/east/west, vertical for up/down), real and modelled.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Covered {
    /// How it was streamed.
    pub shaping: Shaping,
    /// Up or down: the distance is vertical.
    pub vertical: bool,
    /// The autopilot's distance in the period, metres.
    pub real_m: f32,
    /// The model's.
    pub model_m: f32,
}

/// Replays `recording`'s setpoint stream through `controller`; the distance
/// covered in each decision period but the last.
pub fn replay(recording: &Recording, controller: PositionController) -> Vec<Covered> {
    let Some(first) = recording.decisions.first() else {
        return Vec::new();
    };
    let mut vehicle = Vehicle::at_rest(controller, first.from);
    let mut out = Vec::new();
    for pair in recording.decisions.windows(2) {
        let [d, next] = [pair[0], pair[1]];
        let stream = d.shaping.step(d.from, d.to, d.time_ms, recording.step_ms);
        let before = vehicle.position();
        let period = next.time_ms.saturating_sub(d.time_ms);
        fly_stream(
            &mut vehicle,
            &stream,
            d.time_ms,
            period,
            [0.0; 2],
            &mut |_| {},
        );
        let after = vehicle.position();
        let vertical = matches!(
            Action::from_index(d.action.into()),
            Some(Action::Up | Action::Down)
        );
        let along = |a: [f32; 3], b: [f32; 3]| {
            if vertical {
                (b[2] - a[2]).abs()
            } else {
                horizontal(a, b)
            }
        };
        out.push(Covered {
            shaping: d.shaping,
            vertical,
            real_m: along(d.from, next.from),
            model_m: along(before, after),
        });
    }
    out
}

fn horizontal(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()
}

/// Median, mean, 10th and 90th percentile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub median: f32,
    /// Mean.
    pub mean: f32,
    /// 10th percentile.
    pub p10: f32,
    /// 90th percentile.
    pub p90: f32,
}

impl Spread {
    /// Of `values` (NaN if empty).
    pub fn of(values: &[f32]) -> Self {
        let mut v: Vec<f32> = values.to_vec();
        v.sort_by(f32::total_cmp);
        let at = |q: f32| {
            if v.is_empty() {
                f32::NAN
            } else {
                v[((v.len() - 1) as f32 * q).round() as usize]
            }
        };
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        Self {
            median: at(0.5),
            mean,
            p10: at(0.1),
            p90: at(0.9),
        }
    }

    /// The largest relative difference of `model`'s four figures from
    /// these, in per cent.
    pub fn worst_error_pct(&self, model: &Spread) -> f32 {
        [
            (self.median, model.median),
            (self.mean, model.mean),
            (self.p10, model.p10),
            (self.p90, model.p90),
        ]
        .iter()
        .map(|(r, m)| ((m - r) / r).abs() * 100.0)
        .fold(0.0, f32::max)
    }
}

/// The Kolmogorov–Smirnov distance of two samples: the largest gap between
/// their cumulative distributions (0: the same, 1: disjoint).
pub fn ks_distance(a: &[f32], b: &[f32]) -> f32 {
    let cdf =
        |v: &[f32], x: f32| v.iter().filter(|&&y| y <= x).count() as f32 / v.len().max(1) as f32;
    a.iter()
        .chain(b)
        .map(|&x| (cdf(a, x) - cdf(b, x)).abs())
        .fold(0.0, f32::max)
}

/// The airframe response times scanned, seconds.
pub const RESPONSE_SCAN_S: [f32; 10] = [0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7];

/// The response time in [`RESPONSE_SCAN_S`] whose replay of `recording`
/// is closest, decision by decision (least squared horizontal error), to
/// the autopilot; with that error's RMS, metres.
pub fn best_response(recording: &Recording, base: PositionController) -> (f32, f32) {
    RESPONSE_SCAN_S
        .iter()
        .map(|&s| {
            let covered = replay(
                recording,
                PositionController {
                    response_s: s,
                    ..base
                },
            );
            let sq: f32 = covered.iter().map(|c| (c.model_m - c.real_m).powi(2)).sum();
            (s, (sq / covered.len().max(1) as f32).sqrt())
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((base.response_s, f32::NAN))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording made by the model itself.
    fn recorded_by(controller: PositionController) -> Recording {
        let mut v = Vehicle::at_rest(controller, [0.0, 0.0, 15.0]);
        let mut decisions = Vec::new();
        let mut t = 10_000;
        for k in 0..40u64 {
            let from = v.position();
            let to = [from[0] + if k % 4 < 2 { 5.0 } else { -5.0 }, from[1], 15.0];
            let shaping = if k < 20 {
                Shaping::PositionOnly
            } else {
                Shaping::FeedForward
            };
            decisions.push(RecordedDecision {
                time_ms: t,
                from,
                to,
                action: 0,
                shaping,
            });
            let stream = shaping.step(from, to, t, STEP_MS);
            fly_stream(&mut v, &stream, t, STEP_MS, [0.0; 2], &mut |_| {});
            t += STEP_MS;
        }
        Recording {
            autopilot: "the model".into(),
            seed: 0,
            step_ms: STEP_MS,
            decisions,
            fixes: Vec::new(),
        }
    }

    #[test]
    fn excursions_measure_the_path_against_its_segment() {
        assert_eq!(
            distance_to_segment([1.0, 2.0, 0.0], [0.0; 3], [5.0, 0.0, 0.0]),
            2.0
        );
        assert_eq!(
            distance_to_segment([7.0, 0.0, 0.0], [0.0; 3], [5.0, 0.0, 0.0]),
            2.0
        );
        assert_eq!(
            distance_to_segment([-3.0, 4.0, 0.0], [0.0; 3], [5.0, 0.0, 0.0]),
            5.0
        );
        let levels = AltitudeLevels::new(5.0, 30.0, 6).unwrap();
        let of = |c, shaping| excursions(c, shaping, &levels, 5.0, 400, 1).unwrap();
        let max = |v: Vec<f32>| v.into_iter().fold(0.0f32, f32::max);
        // ArduPilot's acceleration limit carries a feed-forward step's
        // speed past its end and round its corners: metres, where PX4's
        // stiffer loop stays closer.
        let ardupilot_ff = max(of(PositionController::ardupilot(), Shaping::FeedForward));
        let px4_ff = max(of(PositionController::px4(), Shaping::FeedForward));
        assert!(
            ardupilot_ff > 2.0 && px4_ff < ardupilot_ff,
            "{ardupilot_ff} {px4_ff}"
        );
        // The same walk, the same figures.
        assert_eq!(
            of(PositionController::px4(), Shaping::PositionOnly),
            of(PositionController::px4(), Shaping::PositionOnly)
        );
    }

    #[test]
    fn the_model_replays_itself_exactly_and_the_scan_finds_its_response() {
        let truth = PositionController {
            response_s: 0.3,
            ..PositionController::px4()
        };
        let r = recorded_by(truth);
        for c in replay(&r, truth) {
            assert!((c.model_m - c.real_m).abs() < 1e-3, "{c:?}");
        }
        let (best, rms) = best_response(&r, PositionController::px4());
        assert_eq!(best, 0.3);
        assert!(rms < 1e-3);
    }

    #[test]
    fn spreads_and_their_errors() {
        let s = Spread::of(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!((s.median, s.mean), (3.0, 3.0));
        let m = Spread { median: 3.3, ..s };
        assert!((s.worst_error_pct(&m) - 10.0).abs() < 1e-3);
    }

    #[test]
    fn the_walk_stays_in_its_box() {
        let levels = *firmware_core::config::Config::default()
            .validate()
            .unwrap()
            .levels();
        let motion = Motion::new(5.0, levels).unwrap();
        let mut rng = stream(3, Purpose::Identify);
        let mut here = UavState::new(0.0, 0.0, 1, &levels).unwrap();
        let mut a = Action::North;
        for _ in 0..2000 {
            a = next_action(&mut rng, a, &here, &motion, [0.0, 0.0, 15.0]);
            here = motion.apply(&here, a);
            let p = here.position().horizontal();
            assert!(p.x.abs() <= BOX_HALF_M && p.y.abs() <= BOX_HALF_M);
        }
    }
}
