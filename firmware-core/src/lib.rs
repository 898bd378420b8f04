//! # firmware-core
//!
//! The deterministic core of the TF-DDQN target-following controller
//! (Bhagat & Sujit, "Target-Following Double Deep Q-Networks for UAVs"): a
//! `#![no_std]`, allocation-free, panic-free crate that runs the same on a
//! Cortex-M4F and on the host, so the simulator evaluates exactly what flies.
//!
//! ## Layers
//!
//! - [`geometry`]: world types in ENU metres, altitude levels, field of view,
//!   line of sight, collision, visibility, geofence;
//! - [`action`]: the six actions and the motion they command;
//! - [`safety`]: the hard safety filter over the six actions;
//! - [`track`]: what the controller knows of the target (last report,
//!   velocity, `t_nv`);
//! - [`model`], [`qnet`]: the model file and the integer Q-network;
//! - [`model_signature`]: Ed25519-signed model files;
//! - [`observe`]: the Q-network's input, an egocentric grid and scalars;
//! - [`roads`]: the road grid and a target's state on it;
//! - [`belief`]: where a lost target may be on its roads (a Bayes filter);
//! - [`tracker`]: that belief kept step by step, and the target's speed
//!   measured from the reports;
//! - [`recovery`]: the plan that looks for a lost target on that belief;
//! - [`workspace`]: the memory the network and the plan take turns in;
//! - [`rng`]: the exploration's ChaCha8 stream, one block at a time;
//! - [`config`]: the one validated configuration, with the paper's Table 1
//!   defaults;
//! - `mission` (feature `mission`): one episode for a companion, as bytes.
//!
//! ## Guarantees
//!
//! - No function panics on any input: values are validated once, at the type
//!   that holds them, and every failure is a typed error.
//! - Every capacity is a named constant ([`geometry::MAX_OBSTACLES`],
//!   [`geometry::MAX_ALTITUDE_LEVELS`], ...).
//! - Same inputs, same bits: `f32` arithmetic in a fixed order, transcendental
//!   functions from `libm`; the QEMU harness in `firmware-m4/` checks the
//!   Cortex-M4's results against the host's bit for bit.
//! - The crate owns no clock and no randomness source: callers pass them in.

#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    test,
    allow(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

pub mod action;
pub mod belief;
pub mod config;
pub mod controller;
pub mod geometry;
#[cfg(feature = "mission")]
pub mod mission;
pub mod model;
pub mod model_signature;
pub mod observe;
pub mod qnet;
pub mod recovery;
pub mod rng;
pub mod roads;
pub mod safety;
pub mod track;
pub mod tracker;
pub mod workspace;
