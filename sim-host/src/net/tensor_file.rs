//! Named f32 tensors in safetensors files, the format candle and PyTorch
//! write (the `safetensors` crate's): weights, Adam's moments. Read with a
//! size bound, written whole or not at all.

use crate::output::write_atomic;
use anyhow::{bail, Context, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

/// The largest file read, bytes: the network's weights are 0.1 MB and
/// Adam's moments twice that; anything near this is not ours.
pub const MAX_FILE_BYTES: u64 = 64 << 20;

/// One tensor: its shape and its values in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub values: Vec<f32>,
}

/// Every tensor of the f32 safetensors file `path`, by name.
pub fn load(path: &Path) -> Result<HashMap<String, Tensor>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        bail!("{} is larger than {MAX_FILE_BYTES} bytes", path.display());
    }
    let file = SafeTensors::deserialize(&bytes)
        .with_context(|| format!("{} is not a safetensors file", path.display()))?;
    file.tensors()
        .into_iter()
        .map(|(name, view)| {
            if view.dtype() != Dtype::F32 {
                bail!("{}: {name} is {:?}, not F32", path.display(), view.dtype());
            }
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            let shape = view.shape().to_vec();
            Ok((name, Tensor { shape, values }))
        })
        .collect()
}

/// Writes `tensors` to `path` as f32 safetensors, atomically.
pub fn save(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let bytes: HashMap<&str, (Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, t)| {
            let data = t.values.iter().flat_map(|v| v.to_le_bytes()).collect();
            (name.as_str(), (t.shape.clone(), data))
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(name, (shape, data))| Ok((*name, TensorView::new(Dtype::F32, shape.clone(), data)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .with_context(|| format!("cannot lay out {}", path.display()))?;
    let file = safetensors::tensor::serialize(views, None)
        .with_context(|| format!("cannot lay out {}", path.display()))?;
    write_atomic(path, |w| Ok(w.write_all(&file)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_round_trips_and_refuses_what_is_not_f32_safetensors() {
        let dir = std::env::temp_dir().join(format!("tensor-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.safetensors");
        let tensors = HashMap::from([
            (
                "a.weight".to_string(),
                Tensor {
                    shape: vec![2, 3],
                    values: vec![1.0, -2.5, 3.0, 0.0, f32::MIN_POSITIVE, 7.0],
                },
            ),
            (
                "b".to_string(),
                Tensor {
                    shape: vec![1],
                    values: vec![-0.0],
                },
            ),
        ]);
        save(&path, &tensors).unwrap();
        let back = load(&path).unwrap();
        assert_eq!(back, tensors);
        assert_eq!(back["b"].values[0].to_bits(), (-0.0f32).to_bits());
        std::fs::write(&path, b"not a safetensors file").unwrap();
        let e = load(&path).unwrap_err().to_string();
        assert!(e.contains("is not a safetensors file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
