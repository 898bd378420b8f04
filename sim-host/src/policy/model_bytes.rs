//! A `.tfdq` file's bytes at a 4-byte boundary, as `firmware_core::model`
//! reads them (the kernels load weights as words; a flash image is aligned
//! by its linker script, a `Vec<u8>` is not guaranteed to be).

use std::path::Path;

/// The bytes of a model file, 4-byte aligned.
#[derive(Clone, Debug)]
pub struct ModelBytes {
    words: Vec<u32>,
    len: usize,
}

/// Reads the model file `path`, no further than the largest model the
/// device takes (`/dev/zero` is refused, not read until memory runs out).
/// A relative path that is not there is named with the directory it was
/// looked for in and the flag to pass.
pub fn read_model(path: &Path, flag: &str) -> anyhow::Result<Vec<u8>> {
    use std::io::Read;
    let limit = firmware_core::model::MAX_MODEL_BYTES as u64;
    let mut bytes = Vec::new();
    let read = std::fs::File::open(path).and_then(|f| f.take(limit + 1).read_to_end(&mut bytes));
    if let Err(e) = read {
        let hint = match std::env::current_dir() {
            Ok(here) if path.is_relative() && e.kind() == std::io::ErrorKind::NotFound => format!(
                " (looked in {}: run from the repository's root, or give {flag} PATH)",
                here.display()
            ),
            _ => String::new(),
        };
        anyhow::bail!("cannot read {}{hint}: {e}", path.display());
    }
    if bytes.len() as u64 > limit {
        anyhow::bail!(
            "{}: longer than the largest model the device takes ({limit} bytes)",
            path.display()
        );
    }
    Ok(bytes)
}

impl ModelBytes {
    /// A copy of `bytes` at a 4-byte boundary.
    pub fn new(bytes: &[u8]) -> Self {
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        Self {
            words,
            len: bytes.len(),
        }
    }

    /// The file's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u32, u8>(&self.words)[..self.len]
    }

    /// The bytes for the life of the process (a controller borrows its
    /// model, as it borrows flash on the device).
    pub fn leak(self) -> &'static [u8] {
        let len = self.len;
        let words: &'static [u32] = Box::leak(self.words.into_boxed_slice());
        &bytemuck::cast_slice::<u32, u8>(words)[..len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_length_keeps_its_bytes_at_a_word_boundary() {
        for len in 0..9 {
            let bytes: Vec<u8> = (0..len as u8).collect();
            let m = ModelBytes::new(&bytes);
            assert_eq!(m.as_bytes(), &bytes[..]);
            assert_eq!(m.as_bytes().as_ptr() as usize % 4, 0);
            assert_eq!(m.leak(), &bytes[..]);
        }
    }
}
