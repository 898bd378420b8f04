//! The random policy: a uniformly random action among those the safety
//! filter allows, its fallback when none is. It tests the filter, not
//! tracking: whatever such a policy does, nothing may collide.

use super::{random_allowed, Policy};
use crate::seeds::{stream, Purpose};
use crate::world::percept::Percept;
use firmware_core::config::ValidConfig;
use firmware_core::safety::Command;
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

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64) {
        self.rng = stream(seed, Purpose::Random { episode });
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let safety = self.config.safety();
        let mask = safety.mask(&percept.uav, percept.obstacles);
        let pick = random_allowed(mask, &mut self.rng);
        safety.or_fallback(pick, &percept.uav, percept.obstacles)
    }
}
