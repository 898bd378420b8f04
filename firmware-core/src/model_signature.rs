//! Signed model files: an Ed25519 signature (RFC 8032, strict) over the
//! whole model file, appended after its CRC, and the check a controller
//! built with a public key makes before it loads a model.
//!
//! ```text
//! model file (header … CRC-32) | "TFDS" | signature (64 bytes)
//! ```
//!
//! The digests and the CRC catch a corrupted file; anyone can recompute
//! them, so they cannot tell the exporter's file from a substituted one. A
//! signature can: a build that holds the exporter's public key
//! (`TFDQ_MODEL_KEY` for the Cortex-M4 images, `--model-key` on the host)
//! loads only files signed by its secret key (`sim-host export --sign`,
//! `sim-host sign-model`). A build without a key loads signed and unsigned
//! files alike ([`crate::model::Model::parse`] sets the trailer aside).
//!
//! Verification is strict (`verify_strict`: no small-order keys or `R`
//! points, `s` reduced), over every byte before the trailer, with the
//! curve arithmetic's portable 32-bit backend and no precomputed tables
//! (no flash for them; verifying once at start-up does not need them).

use crate::model::{Model, ModelError};
use ed25519_dalek::{Signature, VerifyingKey};

/// The trailer's magic, after the model file's CRC.
pub const SIGNATURE_MAGIC: [u8; 4] = *b"TFDS";
/// Bytes of an Ed25519 signature.
pub const SIGNATURE_LEN: usize = 64;
/// Bytes of the trailer: magic and signature.
pub const TRAILER_LEN: usize = SIGNATURE_MAGIC.len() + SIGNATURE_LEN;
/// Bytes of an Ed25519 public key.
pub const PUBLIC_KEY_LEN: usize = 32;

/// The public key a build trusts models from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModelKey(VerifyingKey);

impl ModelKey {
    /// The key of 32 bytes (the compressed Edwards point, as `sim-host
    /// keygen` writes it); [`ModelError::BadModelKey`] if they are not a
    /// point of the curve.
    pub fn from_bytes(bytes: &[u8; PUBLIC_KEY_LEN]) -> Result<Self, ModelError> {
        VerifyingKey::from_bytes(bytes)
            .map(Self)
            .map_err(|_| ModelError::BadModelKey)
    }

    /// The key's 32 bytes.
    pub fn to_bytes(&self) -> [u8; PUBLIC_KEY_LEN] {
        self.0.to_bytes()
    }
}

/// The model file and its signature, if `file` ends with a trailer after
/// exactly `model_len` bytes; `None` if it does not (unsigned files are
/// `model_len` bytes long).
pub(crate) fn split_trailer(
    file: &[u8],
    model_len: usize,
) -> Option<(&[u8], &[u8; SIGNATURE_LEN])> {
    let (model, trailer) = file.split_at_checked(model_len)?;
    let (magic, signature) = trailer.split_first_chunk::<4>()?;
    let signature = <&[u8; SIGNATURE_LEN]>::try_from(signature).ok()?;
    (*magic == SIGNATURE_MAGIC).then_some((model, signature))
}

/// The signature the model file `file` carries, if any, and the bytes it
/// covers: the model, its trailer set aside. Errors are the model's own.
pub fn signature(file: &[u8]) -> Result<(&[u8], Option<&[u8; SIGNATURE_LEN]>), ModelError> {
    let model = Model::parse(file)?.bytes();
    Ok((model, split_trailer(file, model.len()).map(|(_, s)| s)))
}

/// Whether the model file `file` is valid and carries a signature by
/// `key` over its model: [`ModelError::Unsigned`] without one,
/// [`ModelError::SignatureMismatch`] if it is not `key`'s signature of
/// these bytes.
#[inline(never)]
pub fn verify(file: &[u8], key: &ModelKey) -> Result<(), ModelError> {
    let (model, signature) = signature(file)?;
    let signature = signature.ok_or(ModelError::Unsigned)?;
    key.0
        .verify_strict(model, &Signature::from_bytes(signature))
        .map_err(|_| ModelError::SignatureMismatch)
}
