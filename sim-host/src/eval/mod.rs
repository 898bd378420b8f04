//! The paper's evaluation scheme.
//!
//! - [`trajectory`]: what an episode records;
//! - [`metrics`]: the paper's metrics of one episode;
//! - [`aggregate`]: means and confidence intervals;
//! - [`evaluate`]: policies over episodes and seeds;
//! - [`table`]: markdown tables in the paper's layout;
//! - [`filter_check`]: the safety filter under the random policy, at scale;
//! - [`probe`]: policies over the probe grid of settings, with the
//!   generalization goals;
//! - [`clairvoyant`]: the most TIME any policy could earn in a probe cell,
//!   knowing the future.

pub mod aggregate;
pub mod clairvoyant;
pub mod evaluate;
pub mod filter_check;
pub mod metrics;
pub mod probe;
pub mod table;
pub mod trajectory;
