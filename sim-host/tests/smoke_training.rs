//! A smoke training on a trivial world: no obstacles, no wind, a target
//! that stands still under the UAV's start. Within a few thousand steps
//! TF-DDQN must learn the obvious behaviour, keeping the target in view,
//! which the untrained network does not do.

use clap::Parser;
use sim_host::eval::evaluate::run_episode;
use sim_host::eval::metrics::episode_metrics;
use sim_host::learn::train::{train, TrainArgs};
use sim_host::policy::LearnedPolicy;
use sim_host::world::settings::{SimConfig, ValidSettings};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: TrainArgs,
}

fn trivial_world() -> ValidSettings {
    let mut c = SimConfig::default();
    c.world.obstacle_count = 0;
    c.wind.strength = 0.0;
    c.roads.target_speed_m = 0.0;
    c.episode.max_steps = 60;
    c.validate().unwrap()
}

/// Mean TIME % of the greedy policy in `run` over ten unseen episodes.
fn greedy_time_pct(settings: &ValidSettings, run: &std::path::Path) -> f64 {
    let mut policy = LearnedPolicy::load(&run.join("model.safetensors"), settings).unwrap();
    let total: f64 = (0..10)
        .map(|e| {
            let t = run_episode(settings, &mut policy, 4242, e).unwrap();
            episode_metrics(&t, &settings.raw().evaluation).time_pct
        })
        .sum();
    total / 10.0
}

#[test]
fn tf_ddqn_learns_to_keep_a_standing_target_in_view() {
    let settings = trivial_world();
    let dir = std::env::temp_dir().join(format!("tfddqn-smoke-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let args = |episodes: &str| {
        Cli::parse_from([
            "train",
            "--episodes",
            episodes,
            "--learning-starts",
            "300",
            "--train-every",
            "2",
            "--target-sync",
            "100",
            "--batch-size",
            "32",
            "--seed",
            "5",
        ])
        .args
    };
    // One episode without a gradient step: the untrained network.
    let before = dir.join("before");
    train(&settings, &args("1"), &before, None, |_| {}).unwrap();
    let untrained = greedy_time_pct(&settings, &before);

    let after = dir.join("after");
    let (checkpoint, curve) = train(&settings, &args("40"), &after, None, |_| {}).unwrap();
    assert_eq!(checkpoint.episodes_done, 40);
    assert_eq!(curve.len(), 40);
    assert!(checkpoint.gradient_steps > 900, "{checkpoint:?}");
    let trained = greedy_time_pct(&settings, &after);
    eprintln!("greedy TIME: untrained {untrained:.1} %, trained {trained:.1} %");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        trained >= 90.0,
        "trained TIME {trained:.1} % (untrained {untrained:.1} %)"
    );
    assert!(
        trained > untrained + 20.0,
        "trained {trained:.1} %, untrained {untrained:.1} %"
    );
}

/// With `--validation-episodes`, every checkpoint flies the greedy policy
/// on unseen worlds, and `best.safetensors` holds the weights of the best
/// one: loading them gives exactly the recorded score.
#[test]
fn validation_keeps_the_weights_of_the_best_checkpoint() {
    let settings = trivial_world();
    let dir = std::env::temp_dir().join(format!("tfddqn-validation-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let args = Cli::parse_from([
        "train",
        "--episodes",
        "12",
        "--learning-starts",
        "100",
        "--checkpoint-every",
        "3",
        "--validation-episodes",
        "3",
        "--seed",
        "6",
    ])
    .args;
    let (checkpoint, _) = train(&settings, &args, &dir, None, |_| {}).unwrap();
    let validations =
        sim_host::learn::checkpoint::read_validations(&dir.join("validation.csv")).unwrap();
    let episodes: Vec<u64> = validations.iter().map(|v| v.episode).collect();
    assert_eq!(episodes, [3, 6, 9, 12]);
    let best = checkpoint.best.unwrap();
    let top = validations
        .iter()
        .map(|v| v.time_pct)
        .fold(f64::MIN, f64::max);
    assert_eq!(best.time_pct, top);
    assert_eq!(
        validations
            .iter()
            .find(|v| v.time_pct == top)
            .unwrap()
            .episode,
        best.episode,
        "the first checkpoint with the best score"
    );
    let mut policy = LearnedPolicy::load(&dir.join("best.safetensors"), &settings).unwrap();
    let seed = args.seed + sim_host::learn::train::VALIDATION_SEED_OFFSET;
    let again: f64 = (0..3)
        .map(|e| {
            let t = run_episode(&settings, &mut policy, seed, e).unwrap();
            episode_metrics(&t, &settings.raw().evaluation).time_pct
        })
        .sum::<f64>()
        / 3.0;
    assert!((again - best.time_pct).abs() < 1e-9, "{again} vs {best:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
