//! One gradient step of TF-DDQN at the default batch size, and one acting
//! forward pass: `cargo bench -p sim-host --bench train_step`.

use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion};
use firmware_core::observe::OBSERVATION_LEN;
use firmware_core::safety::ActionMask;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_host::learn::replay::ReplayBuffer;
use sim_host::learn::train::{Learner, TrainArgs};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    train: TrainArgs,
}

fn train_step(c: &mut Criterion) {
    let args = Args::parse_from(["bench"]).train;
    let mut learner = Learner::new(&args, None).expect("networks build");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut buffer = ReplayBuffer::new(4096);
    for _ in 0..4096 {
        let obs: [f32; OBSERVATION_LEN] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
        buffer.push(
            &obs,
            rng.random_range(0..6),
            rng.random_range(-1.0..1.0),
            &obs,
            ActionMask::ALL,
            false,
        );
    }
    c.bench_function(&format!("gradient_step_batch{}", args.batch_size), |b| {
        b.iter(|| {
            learner
                .gradient_step(&args, &buffer, &mut rng)
                .expect("step")
        })
    });
    let obs = [0.5f32; OBSERVATION_LEN];
    let device = candle_core::Device::Cpu;
    c.bench_function("act_forward_batch1", |b| {
        b.iter(|| learner.online.q_values(&obs, &device).expect("forward"))
    });
}

criterion_group!(benches, train_step);
criterion_main!(benches);
