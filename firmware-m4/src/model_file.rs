//! The model linked into flash (`TFDQ_MODEL`, else the shipped one) and,
//! for an image built with `TFDQ_MODEL_KEY`, the check that it is signed
//! by that key before any controller loads it.

use firmware_core::model::{Aligned, ModelError};
use firmware_core::model_signature::{self, ModelKey};

include!(concat!(env!("OUT_DIR"), "/model_key.rs"));

/// The model, at a 4-byte boundary.
pub static MODEL: &[u8] = &ALIGNED_MODEL.0;
static ALIGNED_MODEL: &Aligned<[u8]> = &Aligned(*include_bytes!(env!("TFDQ_MODEL_PATH")));

/// `Ok` if the model may be loaded, `Ok(true)` if its signature was
/// verified: an image built without a key loads any model, one with a key
/// only a model signed by it. Inlined, so an image without a key holds
/// no refusal to report (nor the error texts a report of it would link).
#[inline(always)]
pub fn check_signature() -> Result<bool, ModelError> {
    match MODEL_KEY {
        None => Ok(false),
        Some(key) => verify_signature(&key).map(|()| true),
    }
}

/// The model's signature checked against `key`.
#[inline(never)]
fn verify_signature(key: &[u8; 32]) -> Result<(), ModelError> {
    model_signature::verify(MODEL, &ModelKey::from_bytes(key)?)
}
