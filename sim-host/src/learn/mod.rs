//! TF-DQN / TF-DDQN training, the int8 export, sweeps.
//!
//! - [`replay`]: the replay buffer;
//! - [`adam`]: the optimiser, with a saveable state;
//! - [`checkpoint`]: what a run directory holds between sessions;
//! - [`learner`]: the networks, the bootstrap target, the loss, a step;
//! - `reference`, `reference_net` (feature `reference`): the same step and
//!   network in candle, the reference;
//! - `reference_cases` (tests): the cases held to the reference, and its
//!   recorded answers;
//! - [`train`]: the training loop, from scratch or resumed exactly;
//! - [`rounding`]: adaptive rounding of the int8 weights;
//! - [`fold`]: batch norm folded, the f32 reference network;
//! - [`export`]: the int8 model file;
//! - [`agreement`]: what the export measures against f32;
//! - [`sweep`]: manifests of training cells for any batch engine;
//! - [`slurm`]: a sweep as Slurm job arrays.

pub mod adam;
pub mod agreement;
pub mod checkpoint;
pub mod export;
pub mod fold;
pub mod learner;
#[cfg(feature = "reference")]
pub mod reference;
#[cfg(test)]
pub mod reference_cases;
#[cfg(feature = "reference")]
pub mod reference_net;
pub mod replay;
pub mod rounding;
pub mod slurm;
pub mod sweep;
pub mod train;
