//! Policies: what decides the next action from a [`Percept`].
//!
//! The baselines here and the learned TF-DQN / TF-DDQN policies implement
//! the one [`Policy`] trait, so the evaluation scheme treats them alike.

pub mod learned;
pub mod pursuit;
pub mod quantized;
pub mod vision;

use crate::percept::Percept;
use firmware_core::safety::Command;

pub use learned::LearnedPolicy;
pub use pursuit::PursuitBaseline;
pub use quantized::QuantizedPolicy;
pub use vision::VisionBaseline;

/// A controller under evaluation.
pub trait Policy {
    /// A short name for tables and files.
    fn name(&self) -> String;

    /// Called before each episode; randomised policies reseed here so every
    /// episode is reproducible on its own.
    fn begin_episode(&mut self, seed: u64, episode: u64);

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
