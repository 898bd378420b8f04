//! Environment steps per second on one core: the simulator is the inner
//! loop of training. `cargo bench -p sim-host --bench env_step`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use firmware_core::action::Action;
use firmware_core::safety::Command;
use sim_host::world::env::Env;
use sim_host::world::settings::SimConfig;
use std::hint::black_box;

/// Steps per measured iteration: one full episode.
const STEPS: u64 = 500;

fn env_step(c: &mut Criterion) {
    let mut config = SimConfig::default();
    config.world.obstacle_count = 7;
    let settings = config.validate().expect("defaults are valid");
    let mut group = c.benchmark_group("env");
    group.throughput(Throughput::Elements(STEPS));
    group.bench_function("step_n7_wind2", |b| {
        let mut episode = 0;
        b.iter(|| {
            let mut env = Env::new(&settings, 7, episode).expect("map fits");
            episode += 1;
            for k in 0..STEPS {
                let action = Action::ALL[(k % 6) as usize];
                black_box(env.step(Command::Move(action)));
            }
        });
    });
    group.bench_function("step_with_safety_mask_n7", |b| {
        let mut episode = 0;
        b.iter(|| {
            let mut env = Env::new(&settings, 7, episode).expect("map fits");
            episode += 1;
            for _ in 0..STEPS {
                let mask = settings.core().safety().mask(&env.uav(), env.obstacles());
                let command = mask.best_by(|a| -(a.index() as f32));
                black_box(env.step(command));
            }
        });
    });
    group.finish();
}

criterion_group!(benches, env_step);
criterion_main!(benches);
