//! One TF-DDQN gradient step at the default batch size (on one thread and
//! on two) and one acting forward pass, each on the hand-written network
//! and on the candle reference, in the same run:
//! `cargo bench -p sim-host --features reference --bench train_step`.

use candle_core::{Device, Tensor};
use clap::Parser;
use criterion::{criterion_group, criterion_main, Criterion};
use firmware_core::observe::OBSERVATION_LEN;
use firmware_core::safety::Command;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim_host::learn::reference::ReferenceLearner;
use sim_host::learn::reference_net::{write_weights, QNet};
use sim_host::learn::replay::{Batch, ReplayBuffer};
use sim_host::learn::train::{Learner, TrainArgs};
use sim_host::net::{Network, Workspace};
use sim_host::policy::{LearnedPolicy, Policy};
use sim_host::world::env::Env;
use sim_host::world::settings::SimConfig;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    train: TrainArgs,
}

/// Transitions as training stores them: eight episodes of the default world
/// flown by the untrained network with ε = 1.
fn flown_transitions(learner: &Learner) -> ReplayBuffer {
    let settings = SimConfig::default().validate().expect("defaults are valid");
    let mut policy = LearnedPolicy::new("bench", learner.online().clone(), settings.core(), None);
    policy.epsilon = 1.0;
    let mut buffer = ReplayBuffer::new(4096);
    for episode in 0..8 {
        let mut env = Env::new(&settings, 1, episode).expect("map fits");
        policy.begin_episode(1, episode, env.settings());
        let mut situation = policy.observe(&env.percept());
        while !env.is_done() {
            let command = policy.choose(&situation);
            let outcome = env.step(command);
            let next = policy.observe(&env.percept());
            if let Command::Move(action) = command {
                let terminal = outcome.done && outcome.collision || next.mask.is_empty();
                buffer.push(
                    &situation.input,
                    action.index(),
                    outcome.reward * 0.01,
                    &next.input,
                    next.mask,
                    terminal,
                );
            }
            situation = next;
        }
    }
    buffer
}

fn train_step(c: &mut Criterion) {
    let args = Args::parse_from(["bench", "--threads", "1"]).train;
    let mut learner = Learner::new(&args, None).expect("networks build");
    let two = Args::parse_from(["bench", "--threads", "2"]).train;
    let mut learner_two = Learner::new(&two, None).expect("networks build");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let buffer = flown_transitions(&learner);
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
        &format!("gradient_step_batch{}_threads2", args.batch_size),
        |b| {
            b.iter(|| {
                learner_two
                    .gradient_step(&two, &buffer, &mut rng)
                    .expect("step")
            })
        },
    );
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
        b.iter(|| net.forward_eval(&weights, &obs, &mut workspace, None)[0])
    });
    let vars = candle_nn::VarMap::new();
    let candle_net = QNet::new(&vars, &Device::Cpu).expect("network builds");
    write_weights(&weights, &vars).expect("weights fit");
    c.bench_function("reference_act_forward_batch1", |b| {
        b.iter(|| {
            let input = Tensor::from_slice(&obs, (1, OBSERVATION_LEN), &Device::Cpu)?;
            candle_net.forward_t(&input, false)
        })
    });
}

criterion_group!(benches, train_step);
criterion_main!(benches);
