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
use firmware_core::model::{crc32, Model, ModelError, TENSORS_OFFSET};
use proptest::prelude::*;

static MODEL: &[u8] = include_bytes!("../../models/tfddqn.tfdq");

fn controller(bytes: &[u8]) -> Result<(), ModelError> {
    let config = Config::default().validate().unwrap();
    Controller::new(bytes, &config, ObstacleMap::new()).map(|_| ())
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
    assert!(m.weight_bytes() <= 64 * 1024);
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
fn every_single_byte_flip_of_header_and_tables_is_an_error() {
    // Header, self-test vector and the first layer's tables; every flip
    // elsewhere is caught the same way by the CRC.
    for at in 0..TENSORS_OFFSET + 64 {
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
    let mut bytes = MODEL.to_vec();
    bytes[4] = 2;
    assert_eq!(
        controller(&resealed(bytes)),
        Err(ModelError::UnsupportedVersion(2))
    );
    let mut bytes = MODEL.to_vec();
    bytes[8] = 5; // grid channels
    assert_eq!(
        controller(&resealed(bytes)),
        Err(ModelError::InputShapeMismatch)
    );
    let mut bytes = MODEL.to_vec();
    bytes[16] = 200; // conv channels over capacity
    assert_eq!(
        controller(&resealed(bytes)),
        Err(ModelError::ShapeOverCapacity)
    );
    let mut bytes = MODEL.to_vec();
    bytes[28..32].copy_from_slice(&f32::NAN.to_le_bytes()); // input scale
    assert_eq!(
        controller(&resealed(bytes)),
        Err(ModelError::BadQuantization)
    );
    // A weight changed and the CRC recomputed: only the self-test notices.
    let mut bytes = MODEL.to_vec();
    for b in &mut bytes[TENSORS_OFFSET..TENSORS_OFFSET + 32] {
        *b = b.wrapping_add(77);
    }
    assert_eq!(
        controller(&resealed(bytes)),
        Err(ModelError::SelfTestFailed)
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
        let mut bytes = MODEL[..TENSORS_OFFSET].to_vec();
        bytes.extend(tail);
        prop_assert!(controller(&bytes).is_err());
    }
}
