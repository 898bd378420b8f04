//! TF-DQN / TF-DDQN training, the int8 export, sweeps.
//!
//! - [`replay`]: the replay buffer;
//! - [`adam`]: the optimiser, with a saveable state;
//! - [`train`]: training, checkpoints, exact resume;
//! - [`rounding`]: adaptive rounding of the int8 weights;
//! - [`export`]: the int8 model file and its metadata;
//! - [`sweep`]: manifests of training cells for any batch engine.

pub mod adam;
pub mod export;
pub mod replay;
pub mod rounding;
pub mod sweep;
pub mod train;
