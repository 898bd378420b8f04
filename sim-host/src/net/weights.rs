//! The network's parameters as one vector, and their safetensors files.

use crate::net::layout::{Layout, Part};
use crate::policy::qnet::{initialize, QNet};
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;

/// Every parameter of one network, laid out by [`Layout`].
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    /// The flat vector.
    pub values: Vec<f32>,
}

impl Weights {
    /// Weights drawn from `rng` as [`initialize`] draws candle-nn's
    /// variables (same order, same distributions), batch norm's constants
    /// as candle-nn sets them.
    pub fn initial(rng: &mut ChaCha8Rng) -> Result<Self> {
        let vars = VarMap::new();
        QNet::new(&vars, &Device::Cpu)?;
        initialize(&vars, rng)?;
        Self::from_var_map(&vars)
    }

    /// The values of a candle-nn variable map built by [`QNet::new`].
    pub fn from_var_map(vars: &VarMap) -> Result<Self> {
        let data = vars
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
        let tensors = data
            .iter()
            .map(|(name, var)| (name.clone(), var.as_tensor().clone()))
            .collect();
        Self::from_tensors(tensors, "the variable map")
    }

    /// Writes the values into a candle-nn variable map built by
    /// [`QNet::new`].
    pub fn write_to(&self, vars: &VarMap) -> Result<()> {
        let data = vars
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
        for part in Layout::new().parts() {
            let var = data
                .get(&part.name)
                .with_context(|| format!("the variable map has no {}", part.name))?;
            var.set(&self.tensor(&part)?)?;
        }
        Ok(())
    }

    /// The weights a safetensors file holds (every part, no other).
    pub fn load(path: &Path) -> Result<Self> {
        let tensors = candle_core::safetensors::load(path, &Device::Cpu)
            .with_context(|| format!("cannot load weights from {}", path.display()))?;
        Self::from_tensors(tensors, &path.display().to_string())
    }

    /// Writes every part to `path` (safetensors).
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors = Layout::new()
            .parts()
            .iter()
            .map(|part| Ok((part.name.clone(), self.tensor(part)?)))
            .collect::<Result<HashMap<_, _>>>()?;
        candle_core::safetensors::save(&tensors, path)
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// The learned parameters.
    pub fn learned(&self) -> &[f32] {
        &self.values[..Layout::new().learned]
    }

    fn tensor(&self, part: &Part) -> Result<Tensor> {
        Ok(Tensor::from_slice(
            &self.values[part.range.clone()],
            part.shape.as_slice(),
            &Device::Cpu,
        )?)
    }

    fn from_tensors(mut tensors: HashMap<String, Tensor>, source: &str) -> Result<Self> {
        let layout = Layout::new();
        let mut values = vec![0.0f32; layout.len];
        for part in layout.parts() {
            let Some(tensor) = tensors.remove(&part.name) else {
                bail!("{source} has no {}", part.name);
            };
            if tensor.dims() != part.shape.as_slice() {
                bail!(
                    "{source}: {} has shape {:?}, the network {:?}",
                    part.name,
                    tensor.dims(),
                    part.shape
                );
            }
            let flat: Vec<f32> = tensor
                .to_dtype(candle_core::DType::F32)?
                .flatten_all()?
                .to_vec1()?;
            values[part.range].copy_from_slice(&flat);
        }
        if let Some(extra) = tensors.keys().next() {
            bail!("{source}: {extra} belongs to no part of the network");
        }
        Ok(Self { values })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn files_and_var_maps_round_trip() {
        let weights = Weights::initial(&mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let dir = std::env::temp_dir().join(format!("weights-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        weights.save(&path).unwrap();
        assert_eq!(Weights::load(&path).unwrap(), weights);
        let vars = VarMap::new();
        QNet::new(&vars, &Device::Cpu).unwrap();
        weights.write_to(&vars).unwrap();
        assert_eq!(Weights::from_var_map(&vars).unwrap(), weights);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_file_of_another_network_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("weights-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        let tensors = HashMap::from([(
            "conv0.weight".to_string(),
            Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
        )]);
        candle_core::safetensors::save(&tensors, &path).unwrap();
        let err = Weights::load(&path).unwrap_err().to_string();
        assert!(err.contains("conv0.weight has shape [3]"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
