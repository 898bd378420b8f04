//! The Q-network's arithmetic, written out for its one shape: the forward
//! pass that acts and computes bootstrap targets, and the forward and
//! backward passes that training takes a gradient step with.
//!
//! candle-nn's network (`learn::reference_net`, feature `reference`) is
//! the reference: the same names, shapes and files, the same initial
//! weights, and results held to it by tests. This path exists for speed (one gradient step ≈ 36 M
//! multiply-adds at batch 64) and for reproducibility (fixed summation
//! order, no allocation per operation).
//!
//! - [`layout`]: where each parameter lives in one flat vector;
//! - [`weights`]: that vector, its safetensors files, its initial values;
//! - [`tensor_file`]: named f32 tensors in safetensors files;
//! - [`gemm`]: the matrix product of the fully connected layers;
//! - [`kernels`]: a convolution's loops, forwards and backwards;
//! - [`conv`]: a 3×3 convolution's geometry and offset table;
//! - [`norm`]: batch norm with ReLU, forwards and backwards;
//! - [`network`]: the passes, over a reusable workspace.

#[macro_use]
mod dispatch;
pub mod conv;
pub mod gemm;
pub mod kernels;
pub mod layout;
pub mod network;
pub mod norm;
pub mod tensor_file;
pub mod weights;

pub use network::{Network, Workspace};
pub use weights::Weights;
