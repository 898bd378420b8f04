//! Observation ablations: parts of firmware-core's network input blanked in
//! training and evaluation, to measure what each part is worth. Only the
//! full observation can be exported: the device computes all of it.

use firmware_core::observe::{NetworkInput, GRID_LEN, GRID_SIZE, OBSERVATION_LEN};
use serde::{Deserialize, Serialize};

/// Which part of the observation is blanked (set to 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Ablation {
    /// The full observation.
    #[default]
    None,
    /// Grid channel 2, the fading mark of the last sighting.
    NoTargetMark,
    /// The 8 scalars (level, seen, offset, velocity, age, `t_nv`).
    NoScalars,
    /// Grid channel 3, the camera footprint at the current altitude (the
    /// only part that shows the camera's half-angle).
    NoFootprint,
}

impl Ablation {
    /// The name on the command line and in tables.
    pub fn label(self) -> &'static str {
        match self {
            Ablation::None => "none",
            Ablation::NoTargetMark => "no-target-mark",
            Ablation::NoScalars => "no-scalars",
            Ablation::NoFootprint => "no-footprint",
        }
    }

    /// Blanks the ablated part of `input`.
    pub fn apply(self, input: &mut NetworkInput) {
        let plane = GRID_SIZE * GRID_SIZE;
        let range = match self {
            Ablation::None => return,
            Ablation::NoTargetMark => 2 * plane..3 * plane,
            Ablation::NoScalars => GRID_LEN..OBSERVATION_LEN,
            Ablation::NoFootprint => 3 * plane..GRID_LEN,
        };
        if let Some(part) = input.get_mut(range) {
            part.fill(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_ablation_blanks_its_part_only() {
        let plane = GRID_SIZE * GRID_SIZE;
        for (ablation, blanked) in [
            (Ablation::None, 0),
            (Ablation::NoTargetMark, plane),
            (Ablation::NoScalars, OBSERVATION_LEN - GRID_LEN),
            (Ablation::NoFootprint, plane),
        ] {
            let mut input = [1.0; OBSERVATION_LEN];
            ablation.apply(&mut input);
            assert_eq!(input.iter().filter(|v| **v == 0.0).count(), blanked);
        }
        let mut input = [1.0; OBSERVATION_LEN];
        Ablation::NoTargetMark.apply(&mut input);
        assert!(input[2 * plane..3 * plane].iter().all(|v| *v == 0.0));
        assert_eq!(input[3 * plane], 1.0);
    }
}
