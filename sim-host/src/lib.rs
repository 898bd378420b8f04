//! # sim-host
//!
//! The urban target-tracking simulator of the TF-DDQN paper, its evaluation
//! scheme, the baselines, and (in later issues) training, export and reports.
//! Geometry, motion and the safety filter are firmware-core's: one
//! implementation for the simulator and the device.
//!
//! - [`settings`]: the TOML configuration, validated; [`seeds`]: every
//!   random stream, from one seed;
//! - [`roads`], [`target`], [`obstacles`], [`wind`]: the world;
//! - [`reward`]: Algorithm 1;
//! - [`env`]: one episode, step by step; [`percept`]: what the UAV knows;
//! - [`policy`]: the [`policy::Policy`] trait and the baselines;
//! - [`trajectory`], [`metrics`], [`aggregate`]: the evaluation scheme;
//! - [`evaluate`]: running policies over episodes and seeds;
//!   [`filter_check`]: the safety filter under the random policy, at scale;
//! - [`qnet`], [`replay`], [`adam`], [`train`]: the Q-network (candle), the
//!   replay buffer, the optimiser and TF-DQN / TF-DDQN training;
//! - [`sweep`]: manifests of training cells for any batch engine;
//! - [`output`], [`table`], [`render`]: files, markdown tables, pictures.

pub mod ablation;
pub mod adam;
pub mod aggregate;
pub mod device_report;
pub mod env;
pub mod evaluate;
pub mod export;
pub mod figures;
pub mod filter_check;
pub mod fly;
pub mod link_faults;
pub mod metrics;
pub mod model_bytes;
pub mod obstacles;
pub mod output;
pub mod paper;
pub mod percept;
pub mod policy;
pub mod qnet;
pub mod readme;
pub mod readme_tables;
pub mod relay;
pub mod render;
pub mod replay;
pub mod reward;
pub mod roads;
pub mod rounding;
pub mod seeds;
pub mod settings;
pub mod sitl;
pub mod sweep;
pub mod table;
pub mod target;
pub mod train;
pub mod trajectory;
pub mod wind;
