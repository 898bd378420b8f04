//! The cases the hand-written passes are held to candle on (the
//! reference), and candle's answers to them, recorded.
//!
//! Each case's inputs come from a fixed seed; candle's outputs on them are
//! in [`RECORDING`], and the tests beside the network, the optimiser and
//! the learner compare against it, so the tests hold the hand-written code
//! to candle without building candle (its compilation was a quarter of
//! the test build). With the `reference` feature,
//! `the_recording_is_candles` computes every output with candle again and
//! compares it with the recording, or writes the recording with
//! `TF_RECORD_CANDLE=1`:
//! `cargo test -p sim-host --features reference --lib reference_cases`.

use crate::learn::replay::{Batch, MASKED_Q};
use crate::net::layout::Layout;
use crate::net::tensor_file::{self, Tensor};
use crate::net::Weights;
use crate::policy::learned::Algorithm;
use crate::policy::qnet::OUTPUTS;
use firmware_core::observe::OBSERVATION_LEN;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::OnceLock;

/// candle's outputs on the cases below (safetensors, f32).
pub const RECORDING: &str = "tests/data/candle-reference.safetensors";
/// The weights of [`FILE_SEED`] as candle-nn's `VarMap::save` writes them.
pub const CANDLE_FILE: &str = "tests/data/candle-weights.safetensors";
pub const FILE_SEED: u64 = 3;

/// Seeds of the initial weights recorded as candle-nn's initialisation
/// draws them from the same stream (`init.SEED`).
pub const INIT_SEEDS: [u64; 2] = [1, 7];

/// The learner cases' learning rate and discount.
pub const LEARNING_RATE: f64 = 1e-3;
pub const GAMMA: f64 = 0.9;

/// Initial weights with batch norm's parameters and statistics moved off
/// their constants, so every term of the passes matters.
pub fn varied_weights(seed: u64) -> Weights {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut w = Weights::initial(&mut rng).expect("the layout's weights");
    for p in &Layout::new().convs {
        for i in p
            .scale
            .clone()
            .chain(p.shift.clone())
            .chain(p.running_mean.clone())
        {
            w.values[i] += rng.random_range(-0.3..0.3);
        }
        for i in p.running_var.clone() {
            w.values[i] = rng.random_range(0.5..2.0);
        }
    }
    w
}

/// `samples` observations uniform in ±1.
pub fn observations(samples: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..samples * OBSERVATION_LEN)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect()
}

/// The evaluation forward pass: weights and 7 observations.
pub fn evaluation_case() -> (Weights, Vec<f32>) {
    (
        varied_weights(1),
        observations(7, &mut ChaCha8Rng::seed_from_u64(2)),
    )
}

/// The training passes: weights, 16 observations and the upstream
/// gradient `∂L/∂Q` (the loss is `Σ Q ⊙ upstream`).
pub fn training_case() -> (Weights, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let samples = 16;
    let obs = observations(samples, &mut rng);
    let upstream = (0..samples * OUTPUTS)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    (varied_weights(3), obs, upstream)
}

/// Adam's case: 20 steps at learning rate 0.1 on `Σ (x − ADAM_TARGET)²`
/// from x = 0.5.
pub const ADAM_TARGET: [f32; 3] = [1.0, -2.0, 3.0];
pub const ADAM_STEPS: usize = 20;

/// One learner step from fresh weights on each of four random batches per
/// algorithm: (name, algorithm, weights, batch).
pub fn learner_cases() -> Vec<(String, Algorithm, Weights, Batch)> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut cases = Vec::new();
    for algo in [Algorithm::Ddqn, Algorithm::Dqn] {
        for i in 0..4 {
            let start = Weights::initial(&mut rng).expect("the layout's weights");
            let b = batch(32, &mut rng);
            cases.push((format!("learner.{algo:?}.{i}"), algo, start, b));
        }
    }
    cases
}

/// A batch of random transitions, a third of the next actions masked,
/// a tenth terminal.
fn batch(samples: usize, rng: &mut ChaCha8Rng) -> Batch {
    let obs = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..samples * OBSERVATION_LEN)
            .map(|_| rng.random_range(0.0..1.0))
            .collect()
    };
    Batch {
        observations: obs(rng),
        next_observations: obs(rng),
        actions: (0..samples).map(|_| rng.random_range(0..6)).collect(),
        rewards: (0..samples).map(|_| rng.random_range(-2.0..2.0)).collect(),
        next_mask: (0..samples * OUTPUTS)
            .map(|_| if rng.random_bool(0.3) { MASKED_Q } else { 0.0 })
            .collect(),
        terminal: (0..samples)
            .map(|_| f32::from(rng.random_bool(0.1)))
            .collect(),
    }
}

/// candle's recorded outputs, by name.
pub struct Recording(HashMap<String, Tensor>);

impl Recording {
    /// The committed recording, read once for every test of the binary.
    pub fn committed() -> &'static Self {
        static RECORDING_READ: OnceLock<Recording> = OnceLock::new();
        RECORDING_READ.get_or_init(|| {
            let path = recording_path();
            Self(tensor_file::load(&path).unwrap_or_else(|e| {
                panic!(
                    "{e:#}: record it with `TF_RECORD_CANDLE=1 cargo test -p sim-host \
                     --features reference --lib reference_cases`"
                )
            }))
        })
    }

    /// The values recorded as `name`.
    pub fn get(&self, name: &str) -> &[f32] {
        match self.0.get(name) {
            Some(t) => &t.values,
            None => panic!("{} has no {name}", recording_path().display()),
        }
    }
}

fn recording_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(RECORDING)
}

/// [`CANDLE_FILE`]'s path.
pub fn candle_file_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(CANDLE_FILE)
}

fn largest(x: &[f32]) -> f32 {
    x.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

/// Each value within `tolerance` of the reference's, relative to the
/// largest of the reference's values or `floor`.
pub fn assert_close(ours: &[f32], theirs: &[f32], tolerance: f32, floor: f32, what: &str) {
    assert_eq!(ours.len(), theirs.len(), "{what}");
    let scale = largest(theirs).max(floor);
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        assert!(
            (a - b).abs() <= tolerance * scale,
            "{what}[{i}]: {a} vs the reference's {b} (largest {scale})"
        );
    }
}

/// The training case's gradients (`grads`, over the learned parameters)
/// and statistics (`after`, the whole weights after the training forward)
/// against the reference's.
pub fn assert_training_close(
    grads: &[f32],
    after: &[f32],
    theirs_grads: &[f32],
    theirs_after: &[f32],
) {
    // A convolution's bias cancels in batch norm: its gradient is zero
    // but for rounding (both sides' within 1e-3 of the largest
    // gradient), so it is judged against that.
    let floor = largest(theirs_grads);
    for part in Layout::new().parts() {
        let r = part.range.clone();
        if part.learned {
            let cancelled = part.name.starts_with("conv") && part.name.ends_with("bias");
            let tolerance = if cancelled { 1e-3 } else { 1e-4 };
            let floor = if cancelled { floor } else { 1e-3 * floor };
            assert_close(
                &grads[r.clone()],
                &theirs_grads[r],
                tolerance,
                floor,
                &part.name,
            );
        } else {
            assert_close(&after[r.clone()], &theirs_after[r], 1e-6, 1e-3, &part.name);
        }
    }
}

/// A learner step (its loss, the online weights after) against the
/// reference's. Adam's first step moves each parameter by the learning
/// rate along its gradient's sign. Where a gradient is rounding noise (the
/// convolutions' biases, which batch norm cancels, and a few near-zero
/// others) the two sides may step apart: every parameter stays within two
/// steps of the reference's, and all but 1 % within a hundredth of one.
pub fn assert_step_close(what: &str, loss: f32, online: &[f32], theirs_loss: f32, theirs: &[f32]) {
    assert!(
        (loss - theirs_loss).abs() <= 1e-5 * theirs_loss.abs().max(1.0),
        "{what}: loss {loss} vs {theirs_loss}"
    );
    assert_eq!(online.len(), theirs.len(), "{what}");
    let lr = LEARNING_RATE as f32;
    let mut close = 0;
    for (i, (x, y)) in online.iter().zip(theirs).enumerate() {
        assert!(
            (x - y).abs() <= 2.1 * lr,
            "{what} parameter {i}: {x} vs {y}"
        );
        close += usize::from((x - y).abs() <= 1e-5);
    }
    let share = close as f64 / online.len() as f64;
    assert!(share >= 0.99, "{what}: {share:.4} within 1e-5");
}

/// candle's outputs, computed again, against the recording.
#[cfg(feature = "reference")]
mod recording {
    use super::*;
    use crate::learn::reference::ReferenceLearner;
    use crate::learn::reference_net::{initialize, read_weights, write_weights, QNet};
    use candle_core::{DType, Device, Tensor as CandleTensor};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
    use std::collections::BTreeSet;

    fn tensor(values: Vec<f32>) -> Tensor {
        Tensor {
            shape: vec![values.len()],
            values,
        }
    }

    fn flat(t: &CandleTensor) -> Vec<f32> {
        t.flatten_all()
            .and_then(|t| t.to_vec1())
            .expect("an f32 tensor")
    }

    /// The reference network holding `w`.
    fn network(w: &Weights) -> (VarMap, QNet) {
        let vars = VarMap::new();
        let net = QNet::new(&vars, &Device::Cpu).expect("the network");
        write_weights(w, &vars).expect("the weights");
        (vars, net)
    }

    fn candle_outputs() -> HashMap<String, Tensor> {
        let d = &Device::Cpu;
        let mut out = HashMap::new();

        let (w, obs) = evaluation_case();
        let (_, net) = network(&w);
        let input =
            CandleTensor::from_slice(&obs, (obs.len() / OBSERVATION_LEN, OBSERVATION_LEN), d)
                .expect("input");
        out.insert(
            "eval.q".into(),
            tensor(flat(&net.forward_t(&input, false).expect("forward"))),
        );

        let (w, obs, upstream) = training_case();
        let samples = obs.len() / OBSERVATION_LEN;
        let (vars, net) = network(&w);
        let input = CandleTensor::from_slice(&obs, (samples, OBSERVATION_LEN), d).expect("input");
        let q = net.forward_t(&input, true).expect("forward");
        let up = CandleTensor::from_slice(&upstream, (samples, OUTPUTS), d).expect("upstream");
        let loss = (&q * &up).and_then(|l| l.sum_all()).expect("loss");
        let store = loss.backward().expect("backward");
        out.insert("train.q".into(), tensor(flat(&q)));
        let after = read_weights(&vars).expect("the weights after");
        let layout = Layout::new();
        let mut grads = vec![0.0; layout.learned];
        {
            let data = vars.data().lock().expect("the var map");
            for part in layout.parts().iter().filter(|p| p.learned) {
                let g = store.get(data[&part.name].as_tensor()).expect("a gradient");
                grads[part.range.clone()].copy_from_slice(&flat(g));
            }
        }
        out.insert("train.grads".into(), tensor(grads));
        out.insert("train.after".into(), tensor(after.values));

        let vars = VarMap::new();
        let x = vars
            .get((3,), "x", candle_nn::Init::Const(0.5), DType::F32, d)
            .expect("x");
        let mut adam = AdamW::new(
            vars.all_vars(),
            ParamsAdamW {
                lr: 0.1,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .expect("AdamW");
        let target = CandleTensor::new(&ADAM_TARGET, d).expect("target");
        for _ in 0..ADAM_STEPS {
            let loss = (&x - &target)
                .and_then(|e| e.sqr())
                .and_then(|e| e.sum_all())
                .expect("loss");
            adam.backward_step(&loss).expect("step");
        }
        out.insert("adam.theta".into(), tensor(flat(&x)));

        for seed in INIT_SEEDS {
            let vars = VarMap::new();
            QNet::new(&vars, d).expect("the network");
            initialize(&vars, &mut ChaCha8Rng::seed_from_u64(seed)).expect("initialised");
            let w = read_weights(&vars).expect("the weights");
            out.insert(format!("init.{seed}"), tensor(w.values));
        }

        for (name, algo, start, batch) in learner_cases() {
            let mut learner =
                ReferenceLearner::new(&start, &start, LEARNING_RATE).expect("the learner");
            let loss = learner.step_on(algo, GAMMA, &batch).expect("a step");
            out.insert(format!("{name}.loss"), tensor(vec![loss]));
            let online = learner.online().expect("the online weights");
            out.insert(format!("{name}.online"), tensor(online.values));
        }
        out
    }

    /// The weights of [`FILE_SEED`], saved by candle-nn.
    fn candle_file() -> Vec<u8> {
        let dir = std::env::temp_dir().join(format!("candle-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let path = dir.join("candle.safetensors");
        let weights = Weights::initial(&mut ChaCha8Rng::seed_from_u64(FILE_SEED))
            .expect("the layout's weights");
        let vars = VarMap::new();
        QNet::new(&vars, &Device::Cpu).expect("the network");
        write_weights(&weights, &vars).expect("the weights");
        vars.save(&path).expect("saved");
        let bytes = std::fs::read(&path).expect("read back");
        let _ = std::fs::remove_dir_all(&dir);
        bytes
    }

    /// Every recorded output is candle's (within rounding: candle's
    /// matrix products may sum in another order on another machine; the
    /// initial weights and the file bit for bit).
    #[test]
    fn the_recording_is_candles() {
        let live = candle_outputs();
        if std::env::var_os("TF_RECORD_CANDLE").is_some() {
            tensor_file::save(&recording_path(), &live).expect("the recording written");
            std::fs::write(candle_file_path(), candle_file()).expect("the file written");
            return;
        }
        assert!(
            std::fs::read(candle_file_path()).expect("the recorded file") == candle_file(),
            "{} is not the file candle writes",
            candle_file_path().display()
        );
        let recorded = Recording::committed();
        assert_eq!(
            recorded.0.keys().collect::<BTreeSet<_>>(),
            live.keys().collect::<BTreeSet<_>>()
        );
        for (name, t) in &live {
            let theirs = recorded.get(name);
            if name.starts_with("init.") {
                assert_eq!(&t.values[..], theirs, "{name}");
            } else if name.ends_with(".online") {
                let loss = name.replace(".online", ".loss");
                assert_step_close(
                    name,
                    live[&loss].values[0],
                    &t.values,
                    recorded.get(&loss)[0],
                    theirs,
                );
            } else {
                assert_close(&t.values, theirs, 1e-6, 1e-3, name);
            }
        }
    }
}
