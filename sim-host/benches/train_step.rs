//! One TF-DDQN gradient step at the default batch size and one acting
//! forward pass, each on the hand-written network and on the candle
//! reference, in the same run: `cargo bench -p sim-host --bench train_step`.

use candle_core::{Device, Tensor};
use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion};
use firmware_core::observe::OBSERVATION_LEN;
use firmware_core::safety::ActionMask;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_host::learn::reference::ReferenceLearner;
use sim_host::learn::replay::{Batch, ReplayBuffer};
use sim_host::learn::train::{Learner, TrainArgs};
use sim_host::net::{Network, Workspace};
use sim_host::policy::qnet::QNet;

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
    let weights = learner.online().clone();
    let mut reference =
        ReferenceLearner::new(&weights, &weights, args.learning_rate).expect("networks build");
    let mut batch = Batch::default();
    buffer.sample(args.batch_size, &mut rng, &mut batch);
    c.bench_function(&format!("gradient_step_batch{}", args.batch_size), |b| {
        b.iter(|| {
            learner
                .gradient_step(&args, &buffer, &mut rng)
                .expect("step")
        })
    });
    c.bench_function(
        &format!("reference_gradient_step_batch{}", args.batch_size),
        |b| {
            b.iter(|| {
                reference
                    .step_on(args.algo, args.gamma, &batch)
                    .expect("step")
            })
        },
    );
    let obs = [0.5f32; OBSERVATION_LEN];
    let net = Network::new();
    let mut workspace = Workspace::default();
    c.bench_function("act_forward_batch1", |b| {
        b.iter(|| net.forward_eval(&weights, &obs, &mut workspace)[0])
    });
    let vars = candle_nn::VarMap::new();
    let candle_net = QNet::new(&vars, &Device::Cpu).expect("network builds");
    weights.write_to(&vars).expect("weights fit");
    c.bench_function("reference_act_forward_batch1", |b| {
        b.iter(|| {
            let input = Tensor::from_slice(&obs, (1, OBSERVATION_LEN), &Device::Cpu)?;
            candle_net.forward_t(&input, false)
        })
    });
}

criterion_group!(benches, train_step);
criterion_main!(benches);
