//! Training is a function of its arguments: the same run twice writes the
//! same bytes, on one thread or on two, and a run stopped and resumed
//! writes the bytes of the run that went through in one go (weights, target
//! network, optimiser state, replay buffer and curve). Runs are tiny: 40-step episodes, a 100-slot
//! buffer that wraps, a gradient step every second step.

use clap::Parser;
use sim_host::learn::train::{resume, train, TrainArgs};
use sim_host::world::settings::{SimConfig, ValidSettings};
use std::path::{Path, PathBuf};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: TrainArgs,
}

fn small_world() -> ValidSettings {
    let mut c = SimConfig::default();
    c.episode.max_steps = 40;
    c.validate().unwrap()
}

fn args(algo: &str, episodes: u64) -> TrainArgs {
    Cli::parse_from([
        "train",
        "--algo",
        algo,
        "--episodes",
        &episodes.to_string(),
        "--learning-starts",
        "30",
        "--train-every",
        "2",
        "--target-sync",
        "7",
        "--batch-size",
        "16",
        "--buffer-size",
        "100",
        "--seed",
        "5",
    ])
    .args
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tfddqn-repro-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The files a run writes that must not depend on when or how it ran.
const DETERMINED: [&str; 5] = [
    "model.safetensors",
    "target.safetensors",
    "optimizer.safetensors",
    "replay.zst",
    "curve.csv",
];

fn assert_same_files(a: &Path, b: &Path) {
    for name in DETERMINED {
        let read = |dir: &Path| {
            std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        };
        assert!(read(a) == read(b), "{name} differs between {a:?} and {b:?}");
    }
}

#[test]
fn the_same_training_twice_writes_the_same_bytes_on_one_thread_or_two() {
    let world = small_world();
    let (a, b, two) = (scratch("twice-a"), scratch("twice-b"), scratch("twice-two"));
    for (dir, threads) in [(&a, 1), (&b, 1), (&two, 2)] {
        let mut run = args("ddqn", 3);
        run.threads = threads;
        train(&world, &run, dir, None, |_| {}).unwrap();
    }
    assert_same_files(&a, &b);
    assert_same_files(&a, &two);
    // And another seed gives other weights: the test can fail.
    let c = scratch("twice-c");
    let mut other = args("ddqn", 3);
    other.seed = 6;
    train(&world, &other, &c, None, |_| {}).unwrap();
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(model(&a) != model(&c));
    for dir in [a, b, two, c] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn a_resumed_run_is_the_run_in_one_go() {
    let world = small_world();
    for algo in ["dqn", "ddqn"] {
        let (whole, split) = (
            scratch(&format!("whole-{algo}")),
            scratch(&format!("split-{algo}")),
        );
        train(&world, &args(algo, 4), &whole, None, |_| {}).unwrap();
        let (first, _) = train(&world, &args(algo, 2), &split, None, |_| {}).unwrap();
        assert!(
            first.gradient_steps > 0,
            "the first part must learn already"
        );
        // Resumed on two threads: the count changes no byte.
        let (done, curve) = resume(&split, 4, 2, |_| {}).unwrap();
        assert_eq!(done.episodes_done, 4);
        assert_eq!(curve.len(), 2, "only the new episodes");
        assert_same_files(&whole, &split);
        // The resumed run kept its own algorithm and world.
        let text = std::fs::read_to_string(split.join("checkpoint.json")).unwrap();
        assert!(text.contains(&format!("\"algo\": \"{algo}\"")), "{text}");
        // Asking for fewer episodes than done is refused, and changes nothing.
        let err = resume(&split, 3, 1, |_| {}).unwrap_err().to_string();
        assert!(err.contains("4 episodes already"), "{err}");
        assert_same_files(&whole, &split);
        for dir in [whole, split] {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

#[test]
fn a_run_directory_is_never_overwritten_by_a_fresh_run() {
    let world = small_world();
    let dir = scratch("twice-into-one");
    train(&world, &args("ddqn", 1), &dir, None, |_| {}).unwrap();
    let before = std::fs::read(dir.join("model.safetensors")).unwrap();
    let err = train(&world, &args("ddqn", 1), &dir, None, |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("holds a run already"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("model.safetensors")).unwrap(),
        before
    );
    let _ = std::fs::remove_dir_all(dir);
}
