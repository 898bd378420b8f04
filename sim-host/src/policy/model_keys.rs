//! Ed25519 keys for model files: a key pair made from the operating
//! system's randomness (`sim-host keygen`), the exporter's signature
//! appended to a model (`export --sign`, `sign-model`) and the host's check
//! of it (`fly --model-key`), the same check the Cortex-M4 images make
//! ([`firmware_core::model_signature`]).
//!
//! Key files are 32 raw bytes: the secret key's seed (RFC 8032), written
//! readable by its owner only, and the public key beside it as `NAME.pub`,
//! the file `TFDQ_MODEL_KEY` and `--model-key` name.

use anyhow::{bail, Context, Result};
use ed25519_dalek::{Signer, SigningKey};
use firmware_core::model::Model;
use firmware_core::model_signature::{
    self, ModelKey, PUBLIC_KEY_LEN, SIGNATURE_MAGIC, TRAILER_LEN,
};
use std::path::{Path, PathBuf};

/// Reads the 32 bytes of the key file `path`, no further than that.
fn read_key(path: &Path, what: &str) -> Result<[u8; 32]> {
    use std::io::Read;
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(33).read_to_end(&mut bytes))
        .with_context(|| format!("cannot read the {what} {}", path.display()))?;
    <[u8; 32]>::try_from(bytes.as_slice()).map_err(|_| {
        anyhow::anyhow!(
            "{}: a {what} is 32 raw bytes (`sim-host keygen` writes one), this file is {}",
            path.display(),
            if bytes.len() > 32 {
                "longer".to_string()
            } else {
                format!("{} bytes", bytes.len())
            }
        )
    })
}

/// The public key in `path`.
pub fn read_public_key(path: &Path) -> Result<ModelKey> {
    let bytes = read_key(path, "model public key")?;
    ModelKey::from_bytes(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// The secret key in `path`.
pub fn read_secret_key(path: &Path) -> Result<SigningKey> {
    Ok(SigningKey::from_bytes(&read_key(path, "model secret key")?))
}

/// The public key file beside the secret key `secret`: `secret.pub`.
pub fn public_key_path(secret: &Path) -> PathBuf {
    let mut name = secret.as_os_str().to_owned();
    name.push(".pub");
    PathBuf::from(name)
}

/// A new key pair from the operating system's randomness: the secret key
/// written to `secret` (mode 0600, never over an existing file), the public
/// key to `secret.pub`. Returns the public key.
pub fn generate(secret: &Path) -> Result<ModelKey> {
    use rand::TryRngCore;
    use std::io::Write;
    let mut seed = [0u8; 32];
    rand::rngs::OsRng
        .try_fill_bytes(&mut seed)
        .context("the operating system gave no randomness for the key")?;
    let key = SigningKey::from_bytes(&seed);
    let public = public_key_path(secret);
    for path in [secret, public.as_path()] {
        if path.exists() {
            bail!(
                "{} exists: a key is never overwritten (remove it first)",
                path.display()
            );
        }
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    options
        .open(secret)
        .and_then(|mut f| f.write_all(&seed).and_then(|()| f.sync_all()))
        .with_context(|| format!("cannot write {}", secret.display()))?;
    let public_bytes = key.verifying_key().to_bytes();
    crate::output::write_atomic(&public, |w| Ok(w.write_all(&public_bytes)?))?;
    ModelKey::from_bytes(&public_bytes).map_err(|e| anyhow::anyhow!("the new key: {e}"))
}

/// The model file `model` (a signature it carries already is replaced)
/// signed with `key`: the file, then the trailer. The model must parse.
pub fn sign(model: &[u8], key: &SigningKey) -> Result<Vec<u8>> {
    let aligned = super::model_bytes::ModelBytes::new(model);
    let parsed = Model::parse(aligned.as_bytes())
        .map_err(|e| anyhow::anyhow!("the model to sign is not valid: {e}"))?;
    let body = parsed.bytes();
    let mut signed = Vec::with_capacity(body.len() + TRAILER_LEN);
    signed.extend_from_slice(body);
    signed.extend_from_slice(&SIGNATURE_MAGIC);
    signed.extend_from_slice(&key.sign(body).to_bytes());
    Ok(signed)
}

/// Whether the model `bytes` (at a 4-byte boundary) carries `key`'s
/// signature: the controller's check, with the file named in the error.
pub fn verify(bytes: &[u8], key: &ModelKey, name: &Path) -> Result<()> {
    use firmware_core::model::ModelError;
    model_signature::verify(bytes, key).map_err(|e| match e {
        ModelError::Unsigned | ModelError::SignatureMismatch => {
            anyhow::anyhow!("{}: refused: {e}", name.display())
        }
        e => anyhow::anyhow!("{}: invalid model: {e}", name.display()),
    })
}

/// The key's 32 bytes as hex, for printing.
pub fn hex(key: &ModelKey) -> String {
    let bytes: [u8; PUBLIC_KEY_LEN] = key.to_bytes();
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> Vec<u8> {
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../models/tfddqn.tfdq"
        ))
        .unwrap()
    }

    #[test]
    fn a_generated_key_signs_a_model_its_public_key_accepts_and_another_refuses() {
        let dir = std::env::temp_dir().join(format!("tfdq-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a"), dir.join("b"));
        let public = generate(&a).unwrap();
        let other = generate(&b).unwrap();
        assert_eq!(read_public_key(&public_key_path(&a)).unwrap(), public);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&a).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let err = format!("{:#}", generate(&a).unwrap_err());
        assert!(err.contains("never overwritten"), "{err}");

        let signed = sign(&shipped(), &read_secret_key(&a).unwrap()).unwrap();
        let aligned = super::super::model_bytes::ModelBytes::new(&signed);
        let name = Path::new("m.tfdq");
        verify(aligned.as_bytes(), &public, name).unwrap();
        let err = format!(
            "{:#}",
            verify(aligned.as_bytes(), &other, name).unwrap_err()
        );
        assert!(
            err.contains("m.tfdq: refused") && err.contains("another key"),
            "{err}"
        );
        // Re-signing replaces the signature.
        let again = sign(&signed, &read_secret_key(&b).unwrap()).unwrap();
        assert_eq!(again.len(), signed.len());
        verify(
            super::super::model_bytes::ModelBytes::new(&again).as_bytes(),
            &other,
            name,
        )
        .unwrap();
        let unsigned = super::super::model_bytes::ModelBytes::new(&shipped());
        let err = format!(
            "{:#}",
            verify(unsigned.as_bytes(), &public, name).unwrap_err()
        );
        assert!(err.contains("not signed"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn key_files_of_the_wrong_length_are_refused_with_their_length() {
        let dir = std::env::temp_dir().join(format!("tfdq-badkeys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let short = dir.join("short");
        std::fs::write(&short, [1u8; 31]).unwrap();
        let err = format!("{:#}", read_public_key(&short).unwrap_err());
        assert!(
            err.contains("32 raw bytes") && err.contains("31 bytes"),
            "{err}"
        );
        let err = format!("{:#}", read_secret_key(Path::new("/dev/zero")).unwrap_err());
        assert!(err.contains("longer"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
