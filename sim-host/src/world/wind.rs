//! Wind drift (paper, "Urban Simulator": "a drift in the position of the UAV
//! from the expected position", of arbitrary and unknown direction).

use crate::world::settings::{WindMode, WindSettings};
use firmware_core::geometry::Vec2;
use rand::Rng;

/// The wind of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wind {
    drift_m: f32,
    mode: WindMode,
    /// Unit direction, for a per-episode wind.
    direction: Vec2,
}

fn random_unit(rng: &mut impl Rng) -> Vec2 {
    let angle = rng.random_range(0.0..std::f32::consts::TAU);
    Vec2::new(angle.cos(), angle.sin())
}

impl Wind {
    /// The wind of a new episode.
    pub fn new(settings: &WindSettings, rng: &mut impl Rng) -> Self {
        Self {
            drift_m: settings.drift_m(),
            mode: settings.mode,
            direction: random_unit(rng),
        }
    }

    /// This step's drift, metres.
    pub fn drift(&self, rng: &mut impl Rng) -> Vec2 {
        if self.drift_m == 0.0 {
            return Vec2::default();
        }
        let direction = match self.mode {
            WindMode::PerStep => random_unit(rng),
            WindMode::PerEpisode => self.direction,
        };
        direction * self.drift_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn per_step_drift_has_the_configured_size_and_no_bias() {
        let settings = WindSettings {
            strength: 2.0,
            drift_m_per_unit: 0.5,
            mode: WindMode::PerStep,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let wind = Wind::new(&settings, &mut rng);
        let n = 100_000;
        let mut sum = Vec2::default();
        for _ in 0..n {
            let d = wind.drift(&mut rng);
            assert!((d.norm() - 1.0).abs() < 1e-5);
            sum = sum + d;
        }
        // Mean of n unit vectors of random direction: standard error 1/√(2n).
        let mean = sum * (1.0 / n as f32);
        assert!(mean.norm() < 5.0 / (2.0 * n as f32).sqrt(), "{mean:?}");
    }

    #[test]
    fn per_episode_drift_is_constant_and_directions_spread() {
        let settings = WindSettings {
            strength: 3.0,
            drift_m_per_unit: 0.5,
            mode: WindMode::PerEpisode,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut sum = Vec2::default();
        let episodes = 20_000;
        for _ in 0..episodes {
            let wind = Wind::new(&settings, &mut rng);
            let first = wind.drift(&mut rng);
            assert!((first.norm() - 1.5).abs() < 1e-5);
            assert_eq!(wind.drift(&mut rng), first);
            sum = sum + first;
        }
        let mean = sum * (1.0 / episodes as f32);
        assert!(
            mean.norm() < 1.5 * 5.0 / (2.0 * episodes as f32).sqrt(),
            "{mean:?}"
        );
    }
}
