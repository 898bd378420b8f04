//! The paper's vision-based baseline ("Baselines"): moves toward the target
//! while it is in the field of view, randomly otherwise, and steps around the
//! obstacles it can see.
//!
//! It sees only the obstacles whose base reaches into its footprint, so it
//! can hit one it has not seen, as the paper's baseline does. Variants by FOV
//! radius are runs with another `vehicle.fov_half_angle_deg`.

use super::{random_allowed, Policy};
use crate::seeds::{stream, Purpose};
use crate::world::percept::Percept;
use crate::world::settings::ValidSettings;
use firmware_core::action::Action;
use firmware_core::config::ValidConfig;
use firmware_core::geometry::ObstacleMap;
use firmware_core::safety::Command;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The vision baseline.
#[derive(Clone, Debug)]
pub struct VisionBaseline {
    config: ValidConfig,
    rng: ChaCha8Rng,
}

impl VisionBaseline {
    /// A baseline for `config`.
    pub fn new(config: &ValidConfig) -> Self {
        Self {
            config: *config,
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }

    /// The obstacles within sight: their base reaches into the footprint.
    fn seen_obstacles(&self, percept: &Percept<'_>) -> ObstacleMap {
        let uav = percept.uav.position();
        let reach = self.config.fov().footprint_radius(uav.z());
        let mut seen = ObstacleMap::new();
        for o in percept.obstacles.as_slice() {
            if (o.centre() - uav.horizontal()).norm() <= reach + o.radius() {
                // `seen` has the capacity of `percept.obstacles`.
                let _ = seen.push(*o);
            }
        }
        seen
    }
}

impl Policy for VisionBaseline {
    fn name(&self) -> String {
        "vision".into()
    }

    fn begin_episode(&mut self, seed: u64, episode: u64, world: &ValidSettings) {
        self.config = *world.core();
        self.rng = stream(seed, Purpose::Vision { episode });
    }

    fn act(&mut self, percept: &Percept<'_>) -> Command {
        let known = self.seen_obstacles(percept);
        let step = self.config.motion().step_m();
        let rng = &mut self.rng;
        self.config.safety().decide(&percept.uav, &known, |mask| {
            let Some(target) = percept.target_report else {
                return random_allowed(mask, rng);
            };
            let offset = target.horizontal() - percept.uav.position().horizontal();
            // Toward the target in the horizontal plane; altitude changes
            // only when no horizontal move is allowed.
            mask.best_by(|action| match action {
                Action::Up | Action::Down => -offset.norm() - 2.0 * step,
                _ => -(offset - action.direction() * step).norm(),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::env::Env;
    use crate::world::settings::SimConfig;
    use firmware_core::geometry::TargetPosition;

    #[test]
    fn moves_toward_a_visible_target() {
        let settings = SimConfig::default().validate().unwrap();
        let env = Env::new(&settings, 3, 0).unwrap();
        let mut policy = VisionBaseline::new(settings.core());
        policy.begin_episode(3, 0, env.settings());
        // The target reported 20 m away in each of eight directions: the
        // policy's horizontal move shrinks the offset every time.
        let p = env.percept();
        let here = p.uav.position().horizontal();
        for k in 0..8 {
            let angle = k as f32 * std::f32::consts::FRAC_PI_4;
            let offset = firmware_core::geometry::Vec2::new(angle.cos(), angle.sin()) * 20.0;
            let target = here + offset;
            let seen = Percept {
                target_report: Some(TargetPosition::new(target.x, target.y).unwrap()),
                ..p
            };
            let Command::Move(a) = policy.act(&seen) else {
                panic!("holds with the target 20 m away at {k}·45°");
            };
            assert!(a.direction().norm() > 0.0, "{a:?} at {k}·45°");
            let after = offset - a.direction() * 5.0;
            assert!(after.norm() < offset.norm(), "{a:?} at {k}·45°");
        }
    }
}
