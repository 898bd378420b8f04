//! The network's parameters as one vector, and their safetensors files.

use crate::net::layout::{Layout, Part};
use crate::net::tensor_file::{self, Tensor};
use anyhow::{bail, Result};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::collections::HashMap;
use std::path::Path;

/// Every parameter of one network, laid out by [`Layout`].
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    /// The flat vector.
    pub values: Vec<f32>,
}

impl Weights {
    /// Weights drawn from `rng` with candle-nn's distributions (PyTorch's),
    /// a part at a time in name order, as candle-nn's variable map holds
    /// them: weights of rank ≥ 2 (convolutions, linear layers)
    /// Kaiming-normal, `N(0, 2/fan_in)`; their biases uniform in
    /// `±1/√inputs`, `inputs` being the weight's second dimension
    /// (candle-nn uses the input channels, not the fan-in, for a
    /// convolution's bias); batch norm's scales 1, shifts 0, running means
    /// 0 and variances 1. A test holds this to candle-nn's own draw.
    pub fn initial(rng: &mut ChaCha8Rng) -> Result<Self> {
        let layout = Layout::new();
        let mut parts = layout.parts();
        parts.sort_by(|a, b| a.name.cmp(&b.name));
        let shape_of = |name: &str| {
            parts
                .iter()
                .find(|p| p.name == name)
                .map(|p| p.shape.clone())
        };
        let mut values = vec![0.0f32; layout.len];
        for part in &parts {
            let Some((layer, field)) = part.name.rsplit_once('.') else {
                bail!("parameter {} has no layer", part.name);
            };
            let weight = shape_of(&format!("{layer}.weight")).filter(|dims| dims.len() >= 2);
            let out = &mut values[part.range.clone()];
            match (field, weight) {
                ("weight", Some(dims)) => {
                    let fan_in: usize = dims.iter().skip(1).product();
                    let normal = Normal::new(0.0, (2.0 / fan_in as f64).sqrt())?;
                    out.iter_mut().for_each(|v| *v = normal.sample(rng) as f32);
                }
                ("bias", Some(dims)) => {
                    let bound = 1.0 / (dims[1] as f64).sqrt();
                    out.iter_mut()
                        .for_each(|v| *v = rng.random_range(-bound..bound) as f32);
                }
                ("weight" | "running_var", None) => out.fill(1.0),
                ("bias" | "running_mean", None) => out.fill(0.0),
                _ => bail!("parameter {} has no initial value", part.name),
            }
        }
        Ok(Self { values })
    }

    /// The weights a safetensors file holds (every part, no other).
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_tensors(tensor_file::load(path)?, &path.display().to_string())
    }

    /// Writes every part to `path` (safetensors), atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        tensor_file::save(path, &self.tensors())
    }

    /// The learned parameters.
    pub fn learned(&self) -> &[f32] {
        &self.values[..Layout::new().learned]
    }

    fn tensor(&self, part: &Part) -> Tensor {
        Tensor {
            shape: part.shape.clone(),
            values: self.values[part.range.clone()].to_vec(),
        }
    }

    /// The weights in `tensors` (every part of the layout, no other);
    /// `source` names them in errors.
    pub fn from_tensors(mut tensors: HashMap<String, Tensor>, source: &str) -> Result<Self> {
        let layout = Layout::new();
        let mut values = vec![0.0f32; layout.len];
        for part in layout.parts() {
            let Some(tensor) = tensors.remove(&part.name) else {
                bail!("{source} has no {}", part.name);
            };
            if tensor.shape != part.shape {
                bail!(
                    "{source}: {} has shape {:?}, the network {:?}",
                    part.name,
                    tensor.shape,
                    part.shape
                );
            }
            values[part.range].copy_from_slice(&tensor.values);
        }
        if let Some(extra) = tensors.keys().next() {
            bail!("{source}: {extra} belongs to no part of the network");
        }
        Ok(Self { values })
    }

    /// Every part, by name (for a bridge to another framework).
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        Layout::new()
            .parts()
            .iter()
            .map(|part| (part.name.clone(), self.tensor(part)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::reference_cases::{candle_file_path, Recording, FILE_SEED, INIT_SEEDS};
    use rand::SeedableRng;

    #[test]
    fn files_round_trip() {
        let weights = Weights::initial(&mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let dir = std::env::temp_dir().join(format!("weights-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        weights.save(&path).unwrap();
        assert_eq!(Weights::load(&path).unwrap(), weights);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_file_of_another_network_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("weights-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        let tensors = HashMap::from([(
            "conv0.weight".to_string(),
            Tensor {
                shape: vec![3],
                values: vec![0.0; 3],
            },
        )]);
        tensor_file::save(&path, &tensors).unwrap();
        let err = Weights::load(&path).unwrap_err().to_string();
        assert!(err.contains("conv0.weight has shape [3]"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `initial` draws what candle-nn's initialisation draws from the same
    /// stream, bit for bit (recorded: `learn::reference_cases`), so a run's
    /// first weights are the candle network's.
    #[test]
    fn initial_weights_are_candles() {
        let recorded = Recording::committed();
        for seed in INIT_SEEDS {
            let ours = Weights::initial(&mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            assert_eq!(
                ours.values,
                recorded.get(&format!("init.{seed}")),
                "seed {seed}"
            );
        }
    }

    /// A weights file is the one candle-nn's `VarMap::save` writes, byte
    /// for byte.
    #[test]
    fn our_files_are_candles_byte_for_byte() {
        let dir = std::env::temp_dir().join(format!("weights-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ours.safetensors");
        Weights::initial(&mut ChaCha8Rng::seed_from_u64(FILE_SEED))
            .unwrap()
            .save(&path)
            .unwrap();
        let ours = std::fs::read(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(ours == std::fs::read(candle_file_path()).unwrap());
    }
}
