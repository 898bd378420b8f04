//! Policies: what decides the next action from a [`Percept`].
//!
//! The baselines here and the learned TF-DQN / TF-DDQN policies implement
//! the one [`Policy`] trait, so the evaluation scheme treats them alike.
//! [`qnet`] is the f32 Q-network the learned policy runs (and training
//! fits), [`ablation`] the observation parts an ablation blanks,
//! [`estimate`] where the observation places the target,
//! [`belief`] firmware-core's recovery plan flown every step,
//! [`model_bytes`] the aligned bytes of an int8 model file.

pub mod ablation;
pub mod belief;
pub mod estimate;
pub mod learned;
pub mod model_bytes;
pub mod model_keys;
pub mod pursuit;
pub mod qnet;
pub mod quantized;
pub mod random;
pub mod vision;

use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use anyhow::{bail, Result};
use firmware_core::safety::{ActionMask, Command};
use rand::Rng;
use std::path::Path;

pub use belief::BeliefTracker;
pub use learned::LearnedPolicy;
pub use pursuit::PursuitBaseline;
pub use quantized::QuantizedPolicy;
pub use random::RandomPolicy;
pub use vision::VisionBaseline;

/// A controller under evaluation.
pub trait Policy {
    /// A short name for tables and files.
    fn name(&self) -> String;

    /// Called before each episode with its world ([`Env::settings`]:
    /// camera, altitude band, target speed may change from one episode to
    /// the next); randomised policies reseed here so every episode is
    /// reproducible on its own.
    ///
    /// [`Env::settings`]: crate::world::env::Env::settings
    fn begin_episode(&mut self, seed: u64, episode: u64, world: &ValidSettings);

    /// The command for this step.
    fn act(&mut self, percept: &Percept<'_>) -> Command;

    /// Learnable parameters (the paper's "computation parameters").
    fn parameter_count(&self) -> usize {
        0
    }

    /// Training time in hours, for the computation-time metric; `None` for
    /// policies that are not trained.
    fn training_hours(&self) -> Option<f64> {
        None
    }
}

/// A uniformly random allowed action, or `Hold` when none is.
pub(crate) fn random_allowed(mask: ActionMask, rng: &mut impl Rng) -> Command {
    let count = mask.count() as usize;
    if count == 0 {
        return Command::Hold;
    }
    let pick = rng.random_range(0..count);
    mask.iter().nth(pick).map_or(Command::Hold, Command::Move)
}

/// The policy a command line names: `random`, `vision`, `pursuit`,
/// `belief`, a
/// trained network's `.safetensors` file or an int8 `.tfdq` model.
pub fn by_name(name: &str, settings: &ValidSettings) -> Result<Box<dyn Policy>> {
    let raw = settings.raw();
    Ok(match name {
        "random" => Box::new(RandomPolicy::new(settings.core())),
        "vision" => Box::new(VisionBaseline::new(settings.core())),
        "pursuit" => Box::new(PursuitBaseline::new(
            settings.core(),
            raw.world.side_m,
            raw.roads.target_speed_m,
        )),
        "belief" => Box::new(BeliefTracker::new(settings)?),
        path if path.ends_with(".safetensors") => Box::new(LearnedPolicy::load(Path::new(path), settings)?),
        path if path.ends_with(".tfdq") => {
            let bytes = model_bytes::read_model(Path::new(path), "--policy")?;
            Box::new(
                QuantizedPolicy::new("TF-DDQN int8", bytes, settings.core(), None)
                    .map_err(|e| anyhow::anyhow!("{path}: invalid model: {e}"))?,
            )
        }
        other => bail!(
            "unknown policy {other:?}: expected random, vision, pursuit, belief, a .safetensors or a .tfdq file"
        ),
    })
}
