//! The controller parity trace: a closed-loop flight of the shipped model,
//! replayed on the host (in `build.rs`) and on the Cortex-M4.
//!
//! `build.rs` flies [`TRACE_STEPS`] decisions: the UAV reaches each setpoint
//! with a small scripted drift while the target drives east along the road
//! y = 50 m, and every seventh report is missing. From step
//! [`ROADS_FROM_STEP`] the controller knows the target's roads, so the
//! second half also covers the belief and the recovery plan. It records
//! each observation and the decision's words; the image feeds the same
//! observations to its own controller and compares the words bit for bit.

use firmware_core::belief::{TargetAssumptions, TargetRoads};
use firmware_core::config::{Config, ValidConfig};
use firmware_core::controller::{Controller, Decision, Observation};
use firmware_core::geometry::{Obstacle, ObstacleMap};
use firmware_core::roads::RoadGrid;
use firmware_core::safety::Command;

/// Decisions in the trace.
pub const TRACE_STEPS: usize = 240;
/// Words of a decision: six Q-value bits, the command (action index, 6 for
/// Hold), flags (bit 0 target visible, bit 1 exploring, bit 2 escaping, bit 3
/// recovering), the
/// mask.
pub const DECISION_WORDS: usize = 9;
/// Milliseconds between decisions.
pub const STEP_MS: u64 = 1000;
/// The first decision taken with the target's roads known.
pub const ROADS_FROM_STEP: usize = TRACE_STEPS / 2;

/// The trace's configuration: the defaults.
pub fn config() -> Option<ValidConfig> {
    Config::default().validate().ok()
}

/// The trace's obstacles: one tall, one low, one beside the road.
pub fn obstacles() -> ObstacleMap {
    let mut map = ObstacleMap::new();
    for (x, y, r, h) in [
        (37.5, 62.5, 6.0, 40.0),
        (62.5, 37.5, 8.0, 12.0),
        (87.5, 62.5, 4.0, 25.0),
    ] {
        if let Ok(o) = Obstacle::new(x, y, r, h) {
            let _ = map.push(o);
        }
    }
    map
}

/// The target's roads from [`ROADS_FROM_STEP`] on: the paper's grid and
/// the default assumptions (the trace's target drives along y = 50 m, 4 m
/// a step, which the tracker measures from its reports).
pub fn roads() -> Option<TargetRoads> {
    let grid = RoadGrid::new(100.0, 25.0).ok()?;
    TargetRoads::new(grid, TargetAssumptions::DEFAULT).ok()
}

/// A decision as words.
pub fn words(d: &Decision) -> [u32; DECISION_WORDS] {
    let mut w = [0u32; DECISION_WORDS];
    for (slot, q) in w.iter_mut().zip(d.q) {
        *slot = q.to_bits();
    }
    w[6] = match d.command {
        Command::Move(a) => a.index() as u32,
        Command::Hold => 6,
    };
    w[7] = u32::from(d.target_visible)
        | u32::from(d.exploring) << 1
        | u32::from(d.escaping) << 2
        | u32::from(d.recovering) << 3;
    w[8] = u32::from(d.mask.bits());
    w
}

/// Observation words: UAV x, y, z bits, target present, target x, y bits.
pub type ObservationWords = [u32; 6];

/// The observation of a set of words.
pub fn observation(w: &ObservationWords) -> Observation {
    Observation {
        uav: [
            f32::from_bits(w[0]),
            f32::from_bits(w[1]),
            f32::from_bits(w[2]),
        ],
        target: (w[3] != 0).then(|| [f32::from_bits(w[4]), f32::from_bits(w[5])]),
    }
}

/// Replays the trace on `controller` (roads unknown until
/// [`ROADS_FROM_STEP`]), calling `check` with each decision's words.
pub fn replay<W: core::borrow::BorrowMut<firmware_core::workspace::Workspace>>(
    controller: &mut Controller<'_, W>,
    observations: &[ObservationWords],
    mut check: impl FnMut(usize, [u32; DECISION_WORDS]),
) {
    for (i, o) in observations.iter().enumerate() {
        if i == 0 || i == ROADS_FROM_STEP {
            controller.set_roads(if i == 0 { None } else { roads() });
        }
        let d = controller.step(i as u64 * STEP_MS, &observation(o));
        check(i, words(&d));
    }
}
