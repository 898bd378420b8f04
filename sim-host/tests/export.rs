//! The int8 exporter on the committed TF-DDQN run: batch-norm folding keeps
//! the f32 Q-values, the same calibration states give the same file, the
//! file parses and passes firmware-core's self-tests at load, and its
//! decisions agree with the f32 network's on unseen states.

use sim_host::learn::export::{agreement, quantize, record_states, FoldedNet, WeightRounding};
use sim_host::policy::{LearnedPolicy, QuantizedPolicy};
use sim_host::world::settings::SimConfig;
use std::path::Path;

fn run_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../reports/training/ddqn_n3")
}

/// Largest |Q| difference allowed between the folded and the candle
/// network: folding reorders f32 sums, nothing more.
const FOLD_TOLERANCE: f32 = 1e-3;

#[test]
fn folding_calibration_file_and_agreement() {
    let run = run_dir();
    let settings = SimConfig::load(&run.join("config.toml")).unwrap();
    let weights = run.join("model.safetensors");
    let mut policy = LearnedPolicy::load(&weights, &settings).unwrap();
    let folded = FoldedNet::load(&weights).unwrap();

    let calibration = record_states(&settings, &mut policy, 5000, 2).unwrap();
    assert_eq!(calibration.len(), 1000);
    for (obs, _) in calibration.iter().step_by(25) {
        let reference = policy.q_values(obs);
        let ours = folded.q_values(obs);
        for (a, b) in reference.iter().zip(&ours) {
            let scale = a.abs().max(1.0);
            assert!(
                (a - b).abs() <= FOLD_TOLERANCE * scale,
                "{reference:?} vs {ours:?}"
            );
        }
    }

    let adaptive = WeightRounding::Adaptive;
    let (bytes, (before, after)) =
        quantize(&folded, &calibration, policy.target_estimate, adaptive).unwrap();
    let (again, _) = quantize(&folded, &calibration, policy.target_estimate, adaptive).unwrap();
    assert!(bytes == again, "calibration is deterministic");
    assert!(after >= before, "adaptive rounding {before} → {after}");

    // The file parses and passes its self-tests at load, in the controller.
    QuantizedPolicy::new("int8", bytes.clone(), settings.core(), None).unwrap();

    let unseen = record_states(&settings, &mut policy, 6000, 1).unwrap();
    let measured = agreement(&mut policy, &folded, &bytes, &unseen).unwrap();
    assert_eq!(measured.states, 500);
    assert!(measured.folded_pct >= 99.0, "{measured:?}");
    assert!(measured.int8_pct >= 95.0, "{measured:?}");
    // The checks can fail: a file with one byte flipped is refused, and
    // another network agrees less.
    let mut broken = bytes.clone();
    let at = broken.len() - 200;
    broken[at] ^= 0x55;
    assert!(QuantizedPolicy::new("broken", broken, settings.core(), None).is_err());
    let other = run_dir().join("../dqn_n3/model.safetensors");
    let mut other_policy = LearnedPolicy::load(&other, &settings).unwrap();
    let cross = agreement(&mut other_policy, &folded, &bytes, &unseen).unwrap();
    assert!(
        cross.int8_pct < measured.int8_pct,
        "{cross:?} vs {measured:?}"
    );
}
