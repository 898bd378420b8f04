//! The shipped `.tfdq` file and corrupt variants of it: every defect is a
//! typed error, never a panic.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use firmware_core::config::Config;
use firmware_core::controller::{Controller, Observation};
use firmware_core::geometry::ObstacleMap;
use firmware_core::model::{crc32, field, Aligned, Model, ModelError, HEADER_LEN, SELF_TEST_LEN};
use firmware_core::model_signature::{self, ModelKey, SIGNATURE_MAGIC, TRAILER_LEN};
use firmware_core::qnet::kernels::MAX_WIDE_WEIGHT;
use proptest::prelude::*;

static MODEL: &[u8] = &ALIGNED.0;
static ALIGNED: &Aligned<[u8]> = &Aligned(*include_bytes!("../../models/tfddqn.tfdq"));

/// The controller of a copy of `bytes` at a 4-byte boundary.
fn controller(bytes: &[u8]) -> Result<(), ModelError> {
    let config = Config::default().validate().unwrap();
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    Controller::new(aligned, &config, ObstacleMap::new()).map(|_| ())
}

fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = bytes.len() - 4;
    let crc = crc32(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

#[test]
fn the_shipped_model_loads_and_decides() {
    let config = Config::default().validate().unwrap();
    let mut c = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
    let d = c.step(
        0,
        &Observation {
            uav: [50.0, 50.0, 10.0],
            target: Some([52.0, 50.0]),
        },
    );
    assert!(d.target_visible);
    assert!(d.q.iter().all(|q| q.is_finite()));
    let m = Model::parse(MODEL).unwrap();
    // 14 046 parameters less 190 biases and batch-norm terms: 13 856
    // weights, the 3 456 of conv1 and conv2 int8, the other 10 400 int16.
    assert_eq!(m.weight_bytes(), 3_456 + 2 * 10_400);
    assert!(m.self_test_count() >= firmware_core::model::MIN_SELF_TESTS);
}

/// Exact reports, none missed or false, on the paper's roads.
fn exact_roads(detection: f32) -> firmware_core::belief::TargetRoads {
    use firmware_core::belief::{TargetAssumptions, TargetRoads};
    use firmware_core::roads::RoadGrid;
    let assumed = TargetAssumptions {
        report_sigma_m: 0.01,
        detection,
        false_reports: 0.0,
        ..TargetAssumptions::DEFAULT
    };
    TargetRoads::new(RoadGrid::new(100.0, 25.0).unwrap(), assumed).unwrap()
}

#[test]
fn with_roads_a_lost_target_is_looked_for_by_the_recovery_plan() {
    use firmware_core::action::{Action, UavState};
    use firmware_core::recovery;
    use firmware_core::safety::Command;
    let config = Config::default().validate().unwrap();
    let roads = exact_roads(1.0);
    let seen = Observation {
        uav: [50.0, 50.0, 10.0],
        target: Some([50.0, 50.0]),
    };
    // 10 m south: the 5.8 m footprint covers only the places south of the
    // junction the target can have driven to.
    let lost = Observation {
        uav: [50.0, 40.0, 10.0],
        target: None,
    };
    let mut plain = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
    let mut tracker = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
    tracker.set_roads(Some(roads));
    // In view, both let the network decide alike.
    let (a, b) = (plain.step(0, &seen), tracker.step(0, &seen));
    assert_eq!(a, b);
    assert!(!b.recovering);
    assert_eq!(tracker.belief().states().len(), 4);
    // One sighting measures no speed: the belief drives every speed.
    assert_eq!(tracker.tracker().speed().speed_m(), None);
    let motion = roads.motion(None);
    // Lost: only the one with roads plans, on the belief a step on.
    let a = plain.step(1_000, &lost);
    assert!(!a.recovering && a.q.iter().all(|q| q.is_finite()));
    let before = tracker.belief().clone();
    let b = tracker.step(1_000, &lost);
    assert!(b.recovering && b.q.iter().all(|q| q.is_nan()));
    let level = config.levels().nearest_level(10.0);
    let state = UavState::new(50.0, 40.0, level, config.levels()).unwrap();
    let obstacles = ObstacleMap::new();
    let here = state.position();
    let mut expected_belief = before;
    expected_belief.predict(&roads, &motion);
    assert!(expected_belief
        .correct(&roads, None, &here, &obstacles, config.fov())
        .is_some());
    assert_eq!(tracker.belief(), &expected_belief);
    let scores = recovery::scores(
        &config,
        &roads,
        &motion,
        &expected_belief,
        &state,
        &obstacles,
        &mut recovery::PlanScratch::new(),
    )
    .unwrap();
    let mask = config.safety().mask(&state, &obstacles);
    assert_eq!(b.command, mask.best_by(|a| scores[a.index()]));
    // Every place the target may be lies north: it flies north, or climbs
    // to see farther.
    for (s, _) in expected_belief.states() {
        assert!(s.position(roads.grid()).y > 45.0, "{s:?}");
    }
    assert!(
        matches!(b.command, Command::Move(Action::North | Action::Up)),
        "{b:?}"
    );
}

#[test]
fn a_report_lost_over_a_target_in_view_keeps_the_belief() {
    // Seen driving north 4 m a step to a junction, the camera right above
    // it, then no report from the same place: every place the target can
    // have driven to (three roads, 3.2 to 4.8 m on) is in the 5.8 m
    // footprint. A camera that never misses would rule all nine out and
    // start over from every junction; one that misses a report in ten
    // keeps the nine, as they were.
    let config = Config::default().validate().unwrap();
    let at = |y: f32| Observation {
        uav: [50.0, y, 10.0],
        target: Some([50.0, y]),
    };
    let lost = Observation {
        target: None,
        ..at(50.0)
    };
    let mut states = Vec::new();
    for detection in [1.0, 0.9] {
        let mut c = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
        c.set_roads(Some(exact_roads(detection)));
        for (i, y) in [42.0, 46.0, 50.0].into_iter().enumerate() {
            c.step(i as u64 * 1_000, &at(y));
        }
        assert_eq!(c.tracker().speed().speed_m(), Some(4.0));
        assert!(c.step(3_000, &lost).recovering);
        states.push(c.belief().states().len());
    }
    assert!(states[0] > 9, "{states:?}");
    assert_eq!(states[1], 9);
}

/// Offsets of the weight bytes in the file: every layer's weights.
fn weight_offsets() -> Vec<usize> {
    let m = Model::parse(MODEL).unwrap();
    let base = MODEL.as_ptr() as usize;
    let mut sections: Vec<&[u32]> = m.convs.iter().map(|c| c.weights.words).collect();
    sections.extend([
        m.fc1_grid.weights.words,
        m.fc1_scalars.weights.words,
        m.fc2.weights.words,
    ]);
    sections
        .iter()
        .flat_map(|w| {
            let start = w.as_ptr() as usize - base;
            start..start + 4 * w.len()
        })
        .collect()
}

#[test]
fn a_clock_that_steps_back_holds_for_that_call_only() {
    use firmware_core::controller::HoldReason;
    let config = Config::default().validate().unwrap();
    let mut c = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
    let seen = Observation {
        uav: [50.0, 50.0, 10.0],
        target: Some([52.0, 50.0]),
    };
    assert_eq!(c.step(1_000, &seen).hold_reason, None);
    // One stamp far in the future, then the true time again.
    assert_eq!(c.step(u64::MAX, &seen).hold_reason, None);
    assert_eq!(
        c.step(2_000, &seen).hold_reason,
        Some(HoldReason::ClockWentBackwards)
    );
    assert_eq!(c.step(3_000, &seen).hold_reason, None);
    assert_eq!(c.step(4_000, &seen).hold_reason, None);
}

#[test]
fn a_target_outside_the_geofence_holds_at_the_edge_until_it_comes_back() {
    use firmware_core::controller::HoldReason;
    use firmware_core::safety::Command;
    let config = Config::default().validate().unwrap();
    let mut c = Controller::new(MODEL, &config, ObstacleMap::new()).unwrap();
    // The default world: the square [0, 100]² grown by a 10 m margin.
    let edge = [109.0, 50.0, 10.0];
    for (t, target) in [[111.0, 50.0], [300.0, -40.0], [50.0, -10.5]]
        .into_iter()
        .enumerate()
    {
        let d = c.step(
            1_000 * t as u64,
            &Observation {
                uav: edge,
                target: Some(target),
            },
        );
        assert_eq!(d.command, Command::Hold, "{target:?}");
        assert_eq!(d.hold_reason, Some(HoldReason::TargetOutsideWorld));
        let held = d.setpoint.unwrap();
        assert_eq!([held.horizontal().x, held.horizontal().y, held.z()], edge);
        assert!(!d.target_visible);
    }
    // On the fence is inside: the controller flies again.
    let back = Observation {
        uav: edge,
        target: Some([110.0, 50.0]),
    };
    let d = c.step(4_000, &back);
    assert_eq!(d.hold_reason, None);
    assert!(matches!(d.command, Command::Move(_)));
}

#[test]
fn every_single_byte_flip_of_header_and_tables_is_an_error() {
    // Header and the start of the first self-test; every flip elsewhere is
    // caught the same way by the CRC.
    for at in 0..HEADER_LEN + 64 {
        for bit in [0x01u8, 0x80, 0xFF] {
            let mut bytes = MODEL.to_vec();
            bytes[at] ^= bit;
            assert!(
                controller(&bytes).is_err(),
                "flip {bit:#x} at byte {at} accepted"
            );
        }
    }
    // Flipping the CRC itself.
    let mut bytes = MODEL.to_vec();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    assert_eq!(controller(&bytes), Err(ModelError::CrcMismatch));
}

#[test]
fn a_file_off_a_word_boundary_is_refused_as_such() {
    let config = Config::default().validate().unwrap();
    let mut shifted = vec![0u8; MODEL.len() + 1];
    shifted[1..].copy_from_slice(MODEL);
    let at = if (shifted.as_ptr() as usize).is_multiple_of(4) {
        1
    } else {
        0
    };
    let bytes = &shifted[at..at + MODEL.len()];
    assert_eq!(
        Controller::new(bytes, &config, ObstacleMap::new()).err(),
        (!(bytes.as_ptr() as usize).is_multiple_of(4)).then_some(ModelError::Misaligned)
    );
}

#[test]
fn truncation_at_every_length_is_an_error() {
    for len in 0..MODEL.len() {
        assert!(controller(&MODEL[..len]).is_err(), "accepted {len} bytes");
    }
    let mut longer = MODEL.to_vec();
    longer.push(0);
    assert_eq!(controller(&longer), Err(ModelError::TrailingBytes));
}

#[test]
fn resealed_defects_get_their_own_error() {
    let with = |edit: &dyn Fn(&mut Vec<u8>)| {
        let mut bytes = MODEL.to_vec();
        edit(&mut bytes);
        controller(&resealed(bytes))
    };
    assert_eq!(with(&|b| b[4] = 1), Err(ModelError::UnsupportedVersion(1)));
    assert_eq!(with(&|b| b[8] = 5), Err(ModelError::InputShapeMismatch)); // grid channels
    assert_eq!(with(&|b| b[16] = 200), Err(ModelError::ShapeOverCapacity)); // conv channels
    assert_eq!(with(&|b| b[16] = 6), Err(ModelError::ShapeOverCapacity)); // not a multiple of 4
                                                                          // Fully connected inputs not a multiple of 8: 60 hidden units, or conv2's
                                                                          // 4 channels × 3 × 3 = 36 flat inputs.
    assert_eq!(with(&|b| b[22] = 60), Err(ModelError::ShapeOverCapacity));
    assert_eq!(with(&|b| b[20] = 4), Err(ModelError::ShapeOverCapacity));
    assert_eq!(with(&|b| b[27] = 7), Err(ModelError::SelfTestCount));
    let nan = f32::NAN.to_le_bytes();
    assert_eq!(
        with(&|b| b[28..32].copy_from_slice(&nan)), // grid 1/scale
        Err(ModelError::BadQuantization)
    );
    assert_eq!(
        with(&|b| b[36..40].copy_from_slice(&f32::MAX.to_le_bytes())), // scalar 0's 1/scale
        Err(ModelError::BadQuantization)
    );
    let m = Model::parse(MODEL).unwrap();
    let exponent = m.convs[0].records.as_ptr() as usize - MODEL.as_ptr() as usize + 8;
    assert_eq!(
        with(&|b| b[exponent..exponent + 4].copy_from_slice(&32i32.to_le_bytes())), // conv0 channel 0's exponent
        Err(ModelError::BadQuantization)
    );
    // The last fc2 record's Q scale: f32::MAX (Q = [inf; 6] before format 2).
    assert_eq!(
        with(&|b| {
            let at = b.len() - 8;
            b[at..at + 4].copy_from_slice(&f32::MAX.to_le_bytes());
        }),
        Err(ModelError::BadQuantization)
    );
    // The ReLU range: 0 and past 12 bits are refused.
    let relu_max = field::RELU_MAX.start;
    for bad in [0u32, 4096] {
        assert_eq!(
            with(&|b| b[relu_max..relu_max + 4].copy_from_slice(&bad.to_le_bytes())),
            Err(ModelError::BadQuantization)
        );
    }
    // An int16 weight (conv0's first) past ±MAX_WIDE_WEIGHT.
    let first = weight_offsets()[0];
    let too_wide = (MAX_WIDE_WEIGHT as i16 + 1).to_le_bytes();
    assert_eq!(
        with(&|b| b[first..first + 2].copy_from_slice(&too_wide)),
        Err(ModelError::BadQuantization)
    );
    // conv2 at stride 1: fc1 gets 6 × 6 × 16 = 576 inputs, more than the
    // 256 a layer of int16 weights may have.
    assert_eq!(with(&|b| b[26] = 1), Err(ModelError::ShapeOverCapacity));
    // A weight changed and the CRC recomputed: only the self-tests notice.
    let first = weight_offsets()[0];
    assert_eq!(
        with(&|b| b[first] = b[first].wrapping_add(1)),
        Err(ModelError::LayerDigestMismatch(0))
    );
    // A requantization multiplier changed: its layer's digest notices.
    let m = Model::parse(MODEL).unwrap();
    let record = m.convs[1].records.as_ptr() as usize - MODEL.as_ptr() as usize;
    assert_eq!(
        with(&|b| b[record + 4 + 3] ^= 0x10),
        Err(ModelError::LayerDigestMismatch(1))
    );
    // A recorded state changed: its digest no longer matches the pass.
    let state = HEADER_LEN + 5 * SELF_TEST_LEN;
    assert_eq!(
        with(&|b| {
            let cell = f32::from_le_bytes(b[state..state + 4].try_into().unwrap());
            b[state..state + 4].copy_from_slice(&(cell + 0.5).to_le_bytes());
        }),
        Err(ModelError::SelfTestFailed(5))
    );
    // A self-test's digest changed: that vector fails.
    let digest = HEADER_LEN + 3 * SELF_TEST_LEN - 4;
    assert_eq!(
        with(&|b| b[digest] ^= 1),
        Err(ModelError::SelfTestFailed(2))
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2048))]

    #[test]
    fn random_bytes_are_rejected(bytes in proptest::collection::vec(any::<u8>(), 0..20_000)) {
        prop_assert!(controller(&bytes).is_err());
    }

    #[test]
    fn random_bytes_behind_a_valid_header_are_rejected(tail in proptest::collection::vec(any::<u8>(), 0..20_000)) {
        let mut bytes = MODEL[..HEADER_LEN + 8 * SELF_TEST_LEN].to_vec();
        bytes.extend(tail);
        prop_assert!(controller(&bytes).is_err());
    }

    /// Any weight byte changed by any amount, the file resealed: its
    /// layer's digest fails (or, where an int16 weight leaves its range,
    /// the range check before it).
    #[test]
    fn a_resealed_file_with_a_changed_weight_fails_its_self_tests(pick in any::<prop::sample::Index>(), delta in 1u8..=255) {
        let offsets = weight_offsets();
        let at = offsets[pick.index(offsets.len())];
        let mut bytes = MODEL.to_vec();
        bytes[at] = bytes[at].wrapping_add(delta);
        let verdict = controller(&resealed(bytes));
        prop_assert!(matches!(verdict, Err(ModelError::LayerDigestMismatch(_) | ModelError::BadQuantization)), "byte {} changed by {}: {:?}", at, delta, verdict);
    }
}

/// Every field of the file as (offset, bytes): each header field, each
/// word of the self-test vectors, each record word (biases, requantization
/// multipliers and exponents, fc2's Q scales) and each weight word.
fn fields() -> [Vec<(usize, usize)>; 4] {
    let word = |f: &field::Field| (f.start, 4);
    let mut header: Vec<(usize, usize)> = vec![
        word(&field::MAGIC),
        (field::VERSION.start, 2),
        (field::HEADER_LEN.start, 2),
        (field::HIDDEN.start, 2),
        (field::SELF_TESTS, 1),
        word(&field::TARGET_ESTIMATE),
        word(&field::RELU_MAX),
        word(&field::HEADER_DIGEST),
    ];
    header.extend(field::INPUT_SHAPE.iter().map(|f| (f.start, 2)));
    header.extend(field::CONV_CHANNELS.iter().map(|f| (f.start, 2)));
    header.extend(field::STRIDES.iter().map(|at| (*at, 1)));
    for quant in [field::GRID_QUANT, field::SCALAR_QUANT, field::LAYER_DIGESTS] {
        header.extend(quant.step_by(4).map(|at| (at, 4)));
    }
    let m = Model::parse(MODEL).unwrap();
    let self_tests = (HEADER_LEN..HEADER_LEN + m.self_test_count() * SELF_TEST_LEN)
        .step_by(4)
        .map(|at| (at, 4))
        .collect();
    let base = MODEL.as_ptr() as usize;
    let mut records: Vec<&[u32]> = m.convs.iter().map(|c| c.records).collect();
    records.extend([m.fc1_grid.records, m.fc1_scalars.records, m.fc2.records]);
    let records = records
        .iter()
        .flat_map(|r| {
            let start = r.as_ptr() as usize - base;
            (start..start + 4 * r.len()).step_by(4).map(|at| (at, 4))
        })
        .collect();
    let weights = weight_offsets()
        .into_iter()
        .step_by(4)
        .map(|at| (at, 4))
        .collect();
    [header, self_tests, records, weights]
}

/// The decisions of a controller of `bytes` over a fixed walk with the
/// target seen, lost and seen again: commands and Q-values, as bits.
fn decisions(bytes: &[u8]) -> Option<Vec<(String, [u32; 6])>> {
    let config = Config::default().validate().unwrap();
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    let mut c = Controller::new(aligned, &config, ObstacleMap::new()).ok()?;
    let walk = (0..24u64).map(|i| {
        let t = i as f32;
        let uav = [30.0 + 2.0 * t, 40.0 + 1.5 * t, 6.0 + (t * 0.7) % 20.0];
        let target = (i % 5 != 3).then_some([uav[0] + 4.0 - 0.5 * t, uav[1] - 3.0 + 0.3 * t]);
        (i * 1_000, Observation { uav, target })
    });
    Some(
        walk.map(|(ms, o)| {
            let d = c.step(ms, &o);
            (format!("{:?}", d.command), d.q.map(f32::to_bits))
        })
        .collect(),
    )
}

/// `bytes` with every digest but the self-tests' recomputed, and the CRC:
/// a substituted file, sealed as the exporter seals it.
fn resealed_with_digests(bytes: Vec<u8>) -> Vec<u8> {
    let mut bytes = resealed(bytes);
    let (header, layers) = {
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
        let m = Model::parse(&bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()]).unwrap();
        (
            m.header_digest(),
            firmware_core::qnet::QNet::new(m).layer_digests(),
        )
    };
    bytes[field::HEADER_DIGEST].copy_from_slice(&header.to_le_bytes());
    for (d, at) in layers.iter().zip(field::LAYER_DIGESTS.step_by(4)) {
        bytes[at..at + 4].copy_from_slice(&d.to_le_bytes());
    }
    resealed(bytes)
}

#[test]
fn fields_no_self_test_sees_change_decisions_and_only_a_digest_refuses_them() {
    // The target estimate (the observation's, not the network's) and fc2's
    // Q scales (applied after the accumulators the self-tests digest):
    // changed with only the CRC recomputed, a digest refuses the file; with
    // every digest recomputed too (a substitution, which only a signature
    // refuses) it loads and decides otherwise.
    let original = decisions(MODEL).unwrap();
    let m = Model::parse(MODEL).unwrap();
    let first_q_scale = m.fc2.records.as_ptr() as usize - MODEL.as_ptr() as usize + 4;
    let scale = f32::from_le_bytes(MODEL[first_q_scale..first_q_scale + 4].try_into().unwrap());
    let edits: [(usize, [u8; 4], ModelError); 2] = [
        (
            field::TARGET_ESTIMATE.start,
            [1, 0, 0, 0],
            ModelError::HeaderDigestMismatch,
        ),
        (
            first_q_scale,
            (scale * 1.5).to_le_bytes(),
            ModelError::LayerDigestMismatch(5),
        ),
    ];
    for (at, value, refusal) in edits {
        let mut bytes = MODEL.to_vec();
        assert_ne!(bytes[at..at + 4], value);
        bytes[at..at + 4].copy_from_slice(&value);
        assert_eq!(controller(&resealed(bytes.clone())), Err(refusal));
        let substituted = decisions(&resealed_with_digests(bytes)).expect("a substitution loads");
        assert_ne!(substituted, original, "field at {at}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    /// Any one field (header, self-test, record or weight) changed, by a
    /// random flip of its bits or by a step of a few units of its
    /// little-endian value (the least significant bits of a scale: the
    /// changes self-tests round away), and the CRC recomputed: the file is
    /// refused, or it decides exactly as the shipped one (a self-test state
    /// changed within its rounding).
    #[test]
    fn a_resealed_file_with_any_field_changed_is_refused_or_decides_alike(
        kind in 0usize..4,
        pick in any::<prop::sample::Index>(),
        change in prop_oneof![any::<u32>().prop_map(Change::Flip), (-3i64..=3).prop_map(Change::Step)],
    ) {
        let fields = fields();
        let (at, len) = fields[kind][pick.index(fields[kind].len())];
        let mut bytes = MODEL.to_vec();
        let field = &mut bytes[at..at + len];
        let mut value = [0u8; 8];
        value[..len].copy_from_slice(field);
        let value = u64::from_le_bytes(value);
        let changed = match change {
            Change::Flip(bits) => value ^ u64::from(bits),
            Change::Step(step) => value.wrapping_add_signed(step),
        };
        field.copy_from_slice(&changed.to_le_bytes()[..len]);
        if bytes[at..at + len] == MODEL[at..at + len] {
            return Ok(()); // no change within this field's bytes
        }
        let bytes = resealed(bytes);
        if let Some(d) = decisions(&bytes) {
            prop_assert_eq!(&d, &decisions(MODEL).unwrap(), "field at {} ({} bytes) changed by {:?}: accepted", at, len, change);
        }
    }
}

/// How the property test changes a field.
#[derive(Clone, Copy, Debug)]
enum Change {
    /// XOR with these bits (the field's low bytes).
    Flip(u32),
    /// Add this to the field's value.
    Step(i64),
}

/// The shipped model signed with the key of `seed`, as `sim-host
/// sign-model` signs it.
fn signed(seed: u8) -> (Vec<u8>, ModelKey) {
    use ed25519_dalek::Signer;
    let key = ed25519_dalek::SigningKey::from_bytes(&[seed; 32]);
    let mut bytes = MODEL.to_vec();
    let signature = key.sign(MODEL).to_bytes();
    bytes.extend(SIGNATURE_MAGIC);
    bytes.extend(signature);
    let public = ModelKey::from_bytes(&key.verifying_key().to_bytes()).unwrap();
    (bytes, public)
}

/// The verdict of a build trusting `key` on `bytes`: the signature, then
/// the controller.
fn trusted(bytes: &[u8], key: &ModelKey) -> Result<(), ModelError> {
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
    let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    model_signature::verify(aligned, key)?;
    controller(aligned)
}

#[test]
fn a_signed_model_loads_with_its_key_and_without_one() {
    let (bytes, key) = signed(7);
    assert_eq!(bytes.len(), MODEL.len() + TRAILER_LEN);
    assert_eq!(trusted(&bytes, &key), Ok(()));
    // A build without a key sets the trailer aside and decides alike.
    assert_eq!(decisions(&bytes), decisions(MODEL));
}

#[test]
fn unsigned_wrongly_signed_and_changed_files_are_refused_by_a_keyed_build() {
    let (bytes, key) = signed(7);
    let (other, other_key) = signed(8);
    assert_eq!(trusted(MODEL, &key), Err(ModelError::Unsigned));
    assert_eq!(trusted(&other, &key), Err(ModelError::SignatureMismatch));
    assert_eq!(
        trusted(&bytes, &other_key),
        Err(ModelError::SignatureMismatch)
    );
    // A model substituted and sealed, its digests and CRC recomputed, and
    // the original signature kept.
    let mut substituted = resealed_with_digests({
        let mut b = MODEL.to_vec();
        b[field::TARGET_ESTIMATE.start] = 1;
        b
    });
    substituted.extend_from_slice(&bytes[MODEL.len()..]);
    assert_eq!(
        trusted(&substituted, &key),
        Err(ModelError::SignatureMismatch)
    );
    // A trailer with another magic, or cut short, is no signature.
    let mut foreign = bytes.clone();
    foreign[MODEL.len()] ^= 0x20;
    assert_eq!(trusted(&foreign, &key), Err(ModelError::TrailingBytes));
    for cut in [1, 32, TRAILER_LEN - 1] {
        assert_eq!(
            trusted(&bytes[..bytes.len() - cut], &key),
            Err(ModelError::TrailingBytes),
            "{cut} bytes cut"
        );
    }
    // Not a point of the curve.
    let mut not_a_point = [0u8; 32];
    not_a_point[0] = 2;
    not_a_point[31] = 0x7f;
    assert!(
        (0u8..=255).any(|b| {
            not_a_point[1] = b;
            ModelKey::from_bytes(&not_a_point) == Err(ModelError::BadModelKey)
        }),
        "no invalid key found"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// One byte of a signed file flipped anywhere (model, magic or
    /// signature): a keyed build refuses it.
    #[test]
    fn a_signed_file_with_any_byte_flipped_is_refused(pick in any::<prop::sample::Index>(), flip in 1u8..) {
        let (mut bytes, key) = signed(7);
        let at = pick.index(bytes.len());
        bytes[at] ^= flip;
        prop_assert!(trusted(&bytes, &key).is_err(), "byte {} ^ {:#x} accepted", at, flip);
    }
}
