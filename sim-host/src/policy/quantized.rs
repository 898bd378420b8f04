//! The int8 policy: firmware-core's [`Controller`] itself, so what is
//! evaluated here is the code that flies.

use super::Policy;
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use firmware_core::config::ValidConfig;
use firmware_core::controller::{Controller, Observation};
use firmware_core::model::ModelError;
use firmware_core::safety::Command;

pub use crate::world::env::STEP_MS;

/// The exploration seed of episode `episode` of `seed` (the simulator's
/// policy and the MAVLink flight use the same, so they draw alike).
pub fn exploration_seed(seed: u64, episode: u64) -> u64 {
    seed ^ episode.rotate_left(32)
}

/// The int8 controller as a policy.
#[derive(Debug)]
pub struct QuantizedPolicy {
    name: String,
    controller: Controller<'static>,
    training_hours: Option<f64>,
}

impl QuantizedPolicy {
    /// A policy over a `.tfdq` file's bytes (kept for the process's life:
    /// the controller borrows them, as it borrows flash on the device).
    pub fn new(
        name: &str,
        bytes: Vec<u8>,
        config: &ValidConfig,
        training_hours: Option<f64>,
    ) -> Result<Self, ModelError> {
        let bytes = crate::policy::model_bytes::ModelBytes::new(&bytes).leak();
        let controller =
            Controller::new(bytes, config, firmware_core::geometry::ObstacleMap::new())?;
        Ok(Self {
            name: name.into(),
            controller,
            training_hours,
        })
    }

    /// Q-values the controller computes for `percept` (for agreement tests).
    pub fn controller(&mut self) -> &mut Controller<'static> {
        &mut self.controller
    }
}

impl Policy for QuantizedPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64, world: &ValidSettings) {
        self.controller.set_config(world.core());
        self.controller.set_roads(world.recovery_roads());
        self.controller.reset(exploration_seed(seed, episode));
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        if percept.step == 0 {
            // An episode's map is fixed: hand it over once, at its start.
            self.controller.set_obstacles(percept.obstacles.clone());
        }
        let p = percept.uav.position();
        let observation = Observation {
            uav: [p.horizontal().x, p.horizontal().y, p.z()],
            target: percept
                .target_report
                .map(|t| [t.horizontal().x, t.horizontal().y]),
        };
        self.controller
            .step(u64::from(percept.step) * STEP_MS, &observation)
            .command
    }

    fn parameter_count(&self) -> usize {
        crate::policy::qnet::parameter_count()
    }

    fn training_hours(&self) -> Option<f64> {
        self.training_hours
    }
}
