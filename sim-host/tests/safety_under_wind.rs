//! The safety filter under wind, at reduced scale (`sim-host filter-check`
//! runs 10^4 episodes per cell): the random policy never collides in the
//! most crowded, windiest worlds, while the same random moves without the
//! filter do.

use firmware_core::action::Action;
use firmware_core::safety::Command;
use rand::{Rng, SeedableRng};
use sim_host::eval::filter_check::{cell_settings, run_cell};
use sim_host::world::env::Env;
use sim_host::world::settings::SimConfig;

const EPISODES: u64 = 400;

#[test]
fn the_random_policy_never_collides_at_capacity_in_strong_wind() {
    let base = SimConfig::default();
    for obstacles in [7, 16] {
        let settings = cell_settings(&base, obstacles, 4.0).unwrap();
        let counts = run_cell(&settings, 77, EPISODES, 2, &|| {}).unwrap();
        assert_eq!(counts.collision_steps, 0, "n = {obstacles}: {counts:?}");
        assert_eq!(counts.steps, EPISODES * 500);
    }
}

#[test]
fn without_the_filter_the_same_worlds_collide() {
    let settings = cell_settings(&SimConfig::default(), 16, 4.0).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(77);
    let mut collisions = 0u64;
    for episode in 0..20 {
        let mut env = Env::new(&settings, 77, episode).unwrap();
        while !env.is_done() {
            let action = Action::ALL[rng.random_range(0..Action::ALL.len())];
            collisions += u64::from(env.step(Command::Move(action)).collision);
        }
    }
    assert!(collisions > 100, "{collisions} collision steps unfiltered");
}
