//! Every random stream of the project, derived from one seed in one place
//! (as CleanRL seeds Python, NumPy and torch in one block at the top of a
//! run).
//!
//! A stream is ChaCha8 keyed by the run's seed (`seed_from_u64`) on a
//! 64-bit stream id of its own. The ids are disjoint for episode indices
//! below [`MAX_EPISODES`], so no two purposes ever draw the same numbers,
//! and a stream depends on nothing but `(seed, purpose)`: an episode's world
//! is the same whether it is the first of a run or the thousandth.
//!
//! Neither ChaCha8 call can fail, so there is no seeding result to check.
//! candle's own generator is never used: its CPU backend refuses
//! `Device::set_seed`, which once left every training run unrepeatable;
//! initial weights come from [`Purpose::Weights`] instead
//! (`qnet::initialize`).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Episode indices below this keep every stream id distinct.
pub const MAX_EPISODES: u64 = 1 << 38;

/// What a stream is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// Obstacle placement of an episode's world.
    Obstacles { episode: u64 },
    /// The target's start and turns.
    Target { episode: u64 },
    /// The wind's direction and gusts.
    Wind { episode: u64 },
    /// The drawn values of a randomized world (`[randomize]`).
    Settings { episode: u64 },
    /// The vision baseline's random choices.
    Vision { episode: u64 },
    /// The learned policy's exploration and search-space moves.
    Learned { episode: u64 },
    /// The random policy's choices.
    Random { episode: u64 },
    /// Replay-batch sampling of a training run.
    Replay,
    /// Initial weights of a training run.
    Weights,
    /// The link-fault relay's drops, delays and duplicates.
    Relay,
    /// The action walk flown to identify the vehicle model.
    Identify,
    /// The camera detector's noise, misses and false reports.
    Detector { episode: u64 },
    /// The target's speed on each road segment (`roads.target_speed_variation`).
    TargetSpeed { episode: u64 },
}

impl Purpose {
    /// The ChaCha8 stream id. World streams keep the layout of earlier
    /// rounds (`4·episode + part`), so committed evaluations reproduce.
    pub fn stream_id(self) -> u64 {
        match self {
            Purpose::Obstacles { episode } => episode.wrapping_mul(4),
            Purpose::Target { episode } => episode.wrapping_mul(4).wrapping_add(1),
            Purpose::Wind { episode } => episode.wrapping_mul(4).wrapping_add(2),
            Purpose::Settings { episode } => episode.wrapping_mul(4).wrapping_add(3),
            Purpose::Vision { episode } => (1 << 40) + episode,
            Purpose::Learned { episode } => (2 << 40) + episode,
            Purpose::Replay => 3 << 40,
            Purpose::Weights => 4 << 40,
            Purpose::Relay => 5 << 40,
            Purpose::Identify => 7 << 40,
            Purpose::Random { episode } => (6 << 40) + episode,
            Purpose::Detector { episode } => (8 << 40) + episode,
            Purpose::TargetSpeed { episode } => (9 << 40) + episode,
        }
    }
}

/// The generator of `purpose` under `seed`.
pub fn stream(seed: u64, purpose: Purpose) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(purpose.stream_id());
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn purposes_never_share_a_stream() {
        let last = MAX_EPISODES - 1;
        let mut ids = Vec::new();
        for episode in [0, 1, 2, 1000, last] {
            ids.extend(
                [
                    Purpose::Obstacles { episode },
                    Purpose::Target { episode },
                    Purpose::Wind { episode },
                    Purpose::Settings { episode },
                    Purpose::Vision { episode },
                    Purpose::Learned { episode },
                    Purpose::Random { episode },
                    Purpose::Detector { episode },
                    Purpose::TargetSpeed { episode },
                ]
                .map(Purpose::stream_id),
            );
        }
        ids.extend(
            [
                Purpose::Replay,
                Purpose::Weights,
                Purpose::Relay,
                Purpose::Identify,
            ]
            .map(Purpose::stream_id),
        );
        let count = ids.len();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), count);
        // Every world id lies below the first policy id.
        assert!(
            Purpose::Settings { episode: last }.stream_id()
                < Purpose::Vision { episode: 0 }.stream_id()
        );
    }

    #[test]
    fn a_stream_is_a_function_of_seed_and_purpose() {
        let draw = |seed, purpose| stream(seed, purpose).random::<u64>();
        assert_eq!(draw(5, Purpose::Weights), draw(5, Purpose::Weights));
        assert_ne!(draw(5, Purpose::Weights), draw(6, Purpose::Weights));
        assert_ne!(draw(5, Purpose::Weights), draw(5, Purpose::Replay));
    }
}
