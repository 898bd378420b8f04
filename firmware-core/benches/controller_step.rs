//! Host time of one `Controller::step` with the shipped model: observation
//! encoding, int8 forward, safety filter (`cargo bench -p firmware-core
//! --bench controller_step`; `sim-host device-report` reads the estimate).

// A benchmark may stop on a broken setup.
#![allow(clippy::expect_used)]

use criterion::{criterion_group, criterion_main, Criterion};
use firmware_core::config::Config;
use firmware_core::controller::{Controller, Observation};
use firmware_core::geometry::{Obstacle, ObstacleMap};
use std::hint::black_box;

static MODEL: &firmware_core::model::Aligned<[u8]> =
    &firmware_core::model::Aligned(*include_bytes!("../../models/tfddqn.tfdq"));

fn step(c: &mut Criterion) {
    let config = Config::default().validate().expect("default config");
    let mut map = ObstacleMap::new();
    for (x, y, r, h) in [(37.5, 62.5, 6.0, 40.0), (62.5, 37.5, 8.0, 12.0)] {
        map.push(Obstacle::new(x, y, r, h).expect("obstacle"))
            .expect("capacity");
    }
    let mut controller = Controller::new(&MODEL.0, &config, map).expect("shipped model");
    let mut t = 0u64;
    c.bench_function("controller_step", |b| {
        b.iter(|| {
            t += 1000;
            let x = 20.0 + (t / 1000 % 60) as f32;
            let observation = Observation {
                uav: [x, 48.0, 15.0],
                target: Some([x + 2.0, 50.0]),
            };
            black_box(controller.step(t, black_box(&observation)))
        })
    });
}

criterion_group!(benches, step);
criterion_main!(benches);
