//! The random policy: a uniformly random action among those the safety
//! filter allows, its fallback when none is. It tests the filter, not
//! tracking: whatever such a policy does, nothing may collide.

use super::{random_allowed, Policy};
use crate::seeds::{stream, Purpose};
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use firmware_core::config::ValidConfig;
use firmware_core::safety::{ActionMask, Command};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The policy.
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    config: ValidConfig,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A random policy under `config`'s safety filter.
    pub fn new(config: &ValidConfig) -> Self {
        Self {
            config: *config,
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }
}

impl RandomPolicy {
    /// The command and the mask it was chosen under (the filter check
    /// counts the steps where that mask was empty).
    pub fn choose(&mut self, percept: &Percept<'_>) -> (Command, ActionMask) {
        let mut offered = ActionMask::NONE;
        let rng = &mut self.rng;
        let command = self
            .config
            .safety()
            .decide(&percept.uav, percept.obstacles, |mask| {
                offered = mask;
                random_allowed(mask, rng)
            });
        (command, offered)
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64, world: &ValidSettings) {
        self.config = *world.core();
        self.rng = stream(seed, Purpose::Random { episode });
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        self.choose(percept).0
    }
}
