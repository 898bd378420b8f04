//! # sim-host
//!
//! The urban target-tracking simulator of the TF-DDQN paper, its policies,
//! their training, the paper's evaluation scheme, the SITL vehicle and the
//! reports. Geometry, motion, the safety filter, the observation and the
//! int8 network are firmware-core's: one implementation for the simulator
//! and the device.
//!
//! The layers, each using only those before it (as smoltcp stacks `phy`,
//! `iface`, `socket`): [`world`] is one episode of the simulated city (the
//! validated settings, roads, the target, obstacles, wind, Algorithm 1's
//! reward, what the UAV perceives, the step); [`policy`] decides a command
//! from a percept (the baselines, the random policy, the f32 Q-network and
//! the int8 controller); [`eval`] runs policies over episodes and seeds and
//! computes the paper's metrics; [`learn`] trains TF-DQN / TF-DDQN, exports
//! the int8 model and plans sweeps; [`sitl`] flies a policy through the
//! MAVLink bridge against the simulated vehicle; [`report`] draws and
//! writes what the README shows. Two utilities serve every layer:
//! [`seeds`] (every random stream from one seed) and [`output`] (atomic
//! files).

pub mod eval;
pub mod learn;
pub mod net;
pub mod output;
pub mod policy;
pub mod report;
pub mod seeds;
pub mod sitl;
pub mod world;
