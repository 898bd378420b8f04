//! Randomized worlds: one policy for every setting a user will fly.
//!
//! A `[randomize]` section of the settings gives ranges; each episode then
//! draws its own obstacle count, wind, camera half-angle, target speed and
//! road spacing, uniformly and independently, from the stream
//! [`Purpose::Settings`] of `(seed, episode)`, so an episode's world is the
//! same wherever it falls in a run. Every constraint between fields is
//! monotone in each randomized field (wind ≤ half a step, target speed ≤ a
//! step, road clearance ≤ half a spacing, …), so a range whose two ends
//! validate gives only worlds that validate: [`Randomization::check`]
//! refuses any other range before a run starts. Whether the obstacles fit
//! the roads is known only once they are placed: a world where they do not
//! is drawn again ([`MAX_WORLD_DRAWS`]).
//!
//! What the policy is told about the drawn world is only what the device
//! knows too: the camera and altitude band through firmware-core's
//! observation (the footprint channel), the target's speed through its
//! track. The wind's strength reaches only the safety filter's drift bound
//! (the device is configured with it).

use crate::seeds::{stream, Purpose};
use crate::world::settings::{SettingsError, SimConfig, ValidSettings};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Inclusive ranges drawn per episode; an absent field keeps its value.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Randomization {
    /// `world.obstacle_count`, `[least, most]`.
    pub obstacle_count: Option<[u8; 2]>,
    /// `wind.strength`.
    pub wind_strength: Option<[f32; 2]>,
    /// `vehicle.fov_half_angle_deg`.
    pub fov_half_angle_deg: Option<[f32; 2]>,
    /// `roads.target_speed_m`.
    pub target_speed_m: Option<[f32; 2]>,
    /// `roads.spacing_m`.
    pub road_spacing_m: Option<[f32; 2]>,
}

/// Which end of every range.
#[derive(Clone, Copy)]
enum End {
    Least,
    Most,
}

impl Randomization {
    /// No field is randomized.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Refuses a range with its ends reversed or not finite, or one whose
    /// ends do not validate with the rest of `base`, naming the field.
    pub fn check(&self, base: &SimConfig) -> Result<(), SettingsError> {
        if self.is_none() {
            return Ok(());
        }
        let ranges = [
            (
                "randomize.obstacle_count",
                self.obstacle_count.map(|r| r.map(f32::from)),
            ),
            ("randomize.wind_strength", self.wind_strength),
            ("randomize.fov_half_angle_deg", self.fov_half_angle_deg),
            ("randomize.target_speed_m", self.target_speed_m),
            ("randomize.road_spacing_m", self.road_spacing_m),
        ];
        for (field, range) in ranges {
            if let Some([least, most]) = range {
                if !(least.is_finite() && most.is_finite() && least <= most) {
                    return Err(SettingsError::Range {
                        field: field.to_string(),
                        value: f64::from(least),
                        allowed: format!("a finite [least, most] with least ≤ most = {most}"),
                    });
                }
            }
        }
        for end in [End::Least, End::Most] {
            let mut corner = base.clone();
            corner.randomize = Randomization::default();
            self.apply(&mut corner, |[least, most]| match end {
                End::Least => least,
                End::Most => most,
            });
            corner.validate().map_err(|e| SettingsError::RangeEnd {
                end: end.name(),
                source: Box::new(e),
            })?;
        }
        Ok(())
    }

    /// Sets every randomized field of `config` to `pick(range)`.
    fn apply(&self, config: &mut SimConfig, mut pick: impl FnMut([f32; 2]) -> f32) {
        if let Some([least, most]) = self.obstacle_count {
            // Uniform over the integers least..=most: floor of a draw over
            // [least, most + 1), clamped in case it lands on the open end.
            let drawn = pick([f32::from(least), f32::from(most) + 1.0]).floor();
            config.world.obstacle_count = (drawn as u8).clamp(least, most);
        }
        if let Some(range) = self.wind_strength {
            config.wind.strength = pick(range);
        }
        if let Some(range) = self.fov_half_angle_deg {
            config.vehicle.fov_half_angle_deg = pick(range);
        }
        if let Some(range) = self.target_speed_m {
            config.roads.target_speed_m = pick(range);
        }
        if let Some(range) = self.road_spacing_m {
            config.roads.spacing_m = pick(range);
        }
    }
}

impl End {
    fn name(self) -> &'static str {
        match self {
            End::Least => "least",
            End::Most => "most",
        }
    }
}

/// Worlds drawn for one episode before it fails: a draw whose obstacles do
/// not fit its road grid (12 obstacles of up to 10 m among roads every
/// 34 m do not) is drawn again from the same stream, so the worlds are
/// uniform over the ranges' combinations that can be built.
pub const MAX_WORLD_DRAWS: u32 = 100;

/// The worlds of episode `episode` of `seed`, in the order they are drawn.
#[derive(Clone, Debug)]
pub struct WorldDraws<'a> {
    base: &'a ValidSettings,
    rng: ChaCha8Rng,
}

impl<'a> WorldDraws<'a> {
    /// The draws of `base`'s ranges for `(seed, episode)`.
    pub fn new(base: &'a ValidSettings, seed: u64, episode: u64) -> Self {
        Self {
            base,
            rng: stream(seed, Purpose::Settings { episode }),
        }
    }

    /// Whether `base` randomizes anything (else every draw is `base`).
    pub fn randomized(&self) -> bool {
        !self.base.raw().randomize.is_none()
    }

    /// The next world: `base` itself when nothing is randomized, else its
    /// ranges drawn (in the order of the fields, one uniform number each).
    pub fn next_world(&mut self) -> Result<ValidSettings, SettingsError> {
        if !self.randomized() {
            return Ok(self.base.clone());
        }
        let ranges = self.base.raw().randomize;
        let mut drawn = self.base.raw().clone();
        drawn.randomize = Randomization::default();
        let rng = &mut self.rng;
        ranges.apply(&mut drawn, |[least, most]| {
            if least < most {
                rng.random_range(least..most)
            } else {
                least
            }
        });
        drawn.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn issue_ranges() -> SimConfig {
        SimConfig {
            randomize: Randomization {
                obstacle_count: Some([0, 12]),
                wind_strength: Some([0.0, 4.0]),
                fov_half_angle_deg: Some([15.0, 60.0]),
                target_speed_m: Some([2.0, 5.0]),
                road_spacing_m: Some([25.0, 50.0]),
            },
            ..SimConfig::default()
        }
    }

    #[test]
    fn draws_cover_each_range_and_depend_only_on_seed_and_episode() {
        let settings = issue_ranges().validate().unwrap();
        let mut counts = [0u32; 13];
        let (mut fov_lo, mut fov_hi) = (f32::MAX, f32::MIN);
        for episode in 0..2000 {
            let world = WorldDraws::new(&settings, 9, episode).next_world().unwrap();
            let raw = world.raw();
            assert!(raw.randomize.is_none());
            counts[usize::from(raw.world.obstacle_count)] += 1;
            fov_lo = fov_lo.min(raw.vehicle.fov_half_angle_deg);
            fov_hi = fov_hi.max(raw.vehicle.fov_half_angle_deg);
            assert!((2.0..=5.0).contains(&raw.roads.target_speed_m));
            assert!((25.0..=50.0).contains(&raw.roads.spacing_m));
            assert!((0.0..=4.0).contains(&raw.wind.strength));
        }
        // Each of the 13 counts about 2000/13 ≈ 154 times.
        assert!(
            counts.iter().all(|&c| (100..=210).contains(&c)),
            "{counts:?}"
        );
        assert!(fov_lo < 16.0 && fov_hi > 59.0, "{fov_lo}..{fov_hi}");
        let a = WorldDraws::new(&settings, 9, 77).next_world().unwrap();
        let b = WorldDraws::new(&settings, 9, 77).next_world().unwrap();
        assert_eq!(a.raw(), b.raw());
        let c = WorldDraws::new(&settings, 10, 77).next_world().unwrap();
        assert_ne!(a.raw(), c.raw());
    }

    #[test]
    fn every_episode_of_the_issue_ranges_builds_a_world_drawn_for_it() {
        let settings = issue_ranges().validate().unwrap();
        let mut counts = std::collections::BTreeSet::new();
        for episode in 0..300 {
            let env = crate::world::env::Env::new(&settings, 4, episode).unwrap();
            let n = env.settings().raw().world.obstacle_count;
            assert_eq!(env.obstacles().len(), usize::from(n));
            counts.insert(n);
        }
        assert_eq!(counts.len(), 13, "{counts:?}");
    }

    #[test]
    fn without_ranges_every_episode_is_the_base_world() {
        let settings = SimConfig::default().validate().unwrap();
        let world = WorldDraws::new(&settings, 1, 5).next_world().unwrap();
        assert_eq!(world.raw(), settings.raw());
    }

    #[test]
    fn a_range_whose_end_does_not_validate_is_refused_naming_the_field() {
        let mut config = issue_ranges();
        config.randomize.wind_strength = Some([0.0, 6.0]);
        let e = config.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("[randomize]: the world with every range at its most end is invalid")
                && e.contains("wind.strength"),
            "{e}"
        );
        let mut config = issue_ranges();
        config.randomize.target_speed_m = Some([4.0, 2.0]);
        let e = config.validate().unwrap_err().to_string();
        assert!(e.starts_with("randomize.target_speed_m = 4"), "{e}");
        let mut config = issue_ranges();
        config.randomize.fov_half_angle_deg = Some([f32::NAN, 30.0]);
        assert!(config.validate().is_err());
    }

    #[test]
    fn ranges_round_trip_through_toml() {
        let text = "[randomize]\nobstacle_count = [0, 12]\nwind_strength = [0.0, 4.0]\n";
        let config = SimConfig::from_toml(text, "t").unwrap();
        assert_eq!(config.randomize.obstacle_count, Some([0, 12]));
        let again = SimConfig::from_toml(&toml::to_string(&config).unwrap(), "t").unwrap();
        assert_eq!(again, config);
        let plain = toml::to_string(&SimConfig::default()).unwrap();
        assert!(!plain.contains("randomize"), "{plain}");
    }
}
