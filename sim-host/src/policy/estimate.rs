//! Where a learned policy's observation places the target
//! ([`firmware_core::observe::TargetEstimate`]), as `train` takes it on the
//! command line and records it in the run's `checkpoint.json`; the export
//! writes it into the model file, so the device encodes what the network
//! was trained on.

use firmware_core::observe::TargetEstimate;
use serde::{Deserialize, Serialize};

/// The target estimate of a training run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Estimate {
    /// The last sighting (every run before this option existed).
    #[default]
    LastSighting,
    /// The last sighting dead-reckoned at the track's velocity for its age.
    DeadReckoned,
}

impl Estimate {
    /// firmware-core's encoding.
    pub fn core(self) -> TargetEstimate {
        match self {
            Estimate::LastSighting => TargetEstimate::LastSighting,
            Estimate::DeadReckoned => TargetEstimate::DeadReckoned,
        }
    }
}
