//! One episode of the simulated city.
//!
//! - [`settings`]: the TOML configuration, validated;
//! - [`randomize`]: worlds drawn per episode from ranges;
//! - [`roads`]: the road grid;
//! - [`target`]: the target driving on it;
//! - [`obstacles`]: obstacle maps in the blocks;
//! - [`wind`]: the drift;
//! - [`detector`]: the camera's reports of the target (noise, misses,
//!   false reports);
//! - [`dynamics`]: how the vehicle flies a setpoint (ideal, PX4, ArduPilot);
//! - [`reward`]: Algorithm 1;
//! - [`percept`]: what the UAV knows;
//! - [`env`]: one episode, step by step.

pub mod detector;
pub mod dynamics;
pub mod env;
pub mod obstacles;
pub mod percept;
pub mod randomize;
pub mod reward;
pub mod roads;
pub mod settings;
pub mod target;
pub mod wind;
