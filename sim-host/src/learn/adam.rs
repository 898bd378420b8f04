//! Adam (Kingma & Ba 2015) with a state that can be saved and restored, so
//! that a resumed training run continues the very same optimisation.
//!
//! candle-nn's `AdamW` keeps its moments private; this is its update with
//! weight decay 0, term for term (bias-corrected moments, `ε` added to
//! `√v̂`), over the variables in name order:
//!
//! ```text
//! m ← β₁m + (1 − β₁)g      v ← β₂v + (1 − β₂)g²
//! θ ← θ − lr · (m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε)
//! ```

use anyhow::{bail, Context, Result};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use candle_nn::VarMap;
use std::collections::HashMap;
use std::path::Path;

/// Adam's constants (PyTorch's defaults but the learning rate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to `√v̂`.
    pub eps: f64,
}

impl AdamParams {
    /// β₁ 0.9, β₂ 0.999, ε 1e-8.
    pub fn with_lr(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// One optimised variable and its moments.
struct Slot {
    name: String,
    var: Var,
    m: Var,
    v: Var,
}

/// The optimiser.
pub struct Adam {
    slots: Vec<Slot>,
    steps: u64,
    params: AdamParams,
}

impl Adam {
    /// Optimises the variables of `vars` that `trainable` accepts by name,
    /// with zero moments.
    pub fn new(
        vars: &VarMap,
        trainable: impl Fn(&str) -> bool,
        params: AdamParams,
    ) -> Result<Self> {
        let data = vars
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned var map"))?;
        let mut names: Vec<&String> = data.keys().filter(|n| trainable(n)).collect();
        names.sort();
        let slots = names
            .into_iter()
            .map(|name| {
                let var = data[name].clone();
                Ok(Slot {
                    name: name.clone(),
                    m: Var::zeros(var.shape(), var.dtype(), var.device())?,
                    v: Var::zeros(var.shape(), var.dtype(), var.device())?,
                    var,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            slots,
            steps: 0,
            params,
        })
    }

    /// Steps taken (`t`).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Backpropagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.steps += 1;
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let scale_m = 1.0 / (1.0 - beta1.powi(t));
        let scale_v = 1.0 / (1.0 - beta2.powi(t));
        for slot in &self.slots {
            let Some(g) = grads.get(&slot.var) else {
                continue;
            };
            let m = ((slot.m.as_tensor() * beta1)? + (g * (1.0 - beta1))?)?;
            let v = ((slot.v.as_tensor() * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
            let step = ((&m * scale_m)? / ((&v * scale_v)?.sqrt()? + eps)?)?;
            let theta = (slot.var.as_tensor() - (step * lr)?)?;
            slot.m.set(&m)?;
            slot.v.set(&v)?;
            slot.var.set(&theta)?;
        }
        Ok(())
    }

    /// Writes the moments to `path` (safetensors, `m.<name>` and
    /// `v.<name>`); the step count goes in the checkpoint.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors: HashMap<String, Tensor> = self
            .slots
            .iter()
            .flat_map(|s| {
                [
                    (format!("m.{}", s.name), s.m.as_tensor().clone()),
                    (format!("v.{}", s.name), s.v.as_tensor().clone()),
                ]
            })
            .collect();
        candle_core::safetensors::save(&tensors, path)
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Restores the moments saved by [`Adam::save`] after `steps` steps.
    pub fn load(&mut self, path: &Path, steps: u64) -> Result<()> {
        let mut tensors = candle_core::safetensors::load(path, &candle_core::Device::Cpu)
            .with_context(|| format!("cannot read optimiser state {}", path.display()))?;
        for slot in &self.slots {
            for (kind, var) in [("m", &slot.m), ("v", &slot.v)] {
                let key = format!("{kind}.{}", slot.name);
                let Some(saved) = tensors.remove(&key) else {
                    bail!("{}: no {key}", path.display());
                };
                if saved.shape() != var.shape() {
                    bail!(
                        "{}: {key} has shape {:?}, the network {:?}",
                        path.display(),
                        saved.dims(),
                        var.dims()
                    );
                }
                var.set(&saved)?;
            }
        }
        if let Some(extra) = tensors.keys().next() {
            bail!("{}: {extra} belongs to no variable", path.display());
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    /// A quadratic loss on one variable, from the same start in both maps.
    fn problem() -> (VarMap, Tensor) {
        let vars = VarMap::new();
        let x = vars
            .get(
                (3,),
                "x",
                candle_nn::Init::Const(0.5),
                DType::F32,
                &Device::Cpu,
            )
            .unwrap();
        (vars, x)
    }

    fn loss(x: &Tensor) -> Tensor {
        let target = Tensor::new(&[1.0f32, -2.0, 3.0], &Device::Cpu).unwrap();
        (x - target).unwrap().sqr().unwrap().sum_all().unwrap()
    }

    #[test]
    fn matches_candle_adamw_without_weight_decay() {
        let (ours_vars, ours_x) = problem();
        let (ref_vars, ref_x) = problem();
        let mut ours = Adam::new(&ours_vars, |_| true, AdamParams::with_lr(0.1)).unwrap();
        let mut reference = AdamW::new(
            ref_vars.all_vars(),
            ParamsAdamW {
                lr: 0.1,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..20 {
            ours.backward_step(&loss(&ours_x)).unwrap();
            reference.backward_step(&loss(&ref_x)).unwrap();
        }
        let a = ours_x.to_vec1::<f32>().unwrap();
        let b = ref_x.to_vec1::<f32>().unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn a_restored_state_continues_the_same_steps() {
        let dir = std::env::temp_dir().join(format!("adam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("adam.safetensors");
        let (vars, x) = problem();
        let mut straight = Adam::new(&vars, |_| true, AdamParams::with_lr(0.1)).unwrap();
        for _ in 0..5 {
            straight.backward_step(&loss(&x)).unwrap();
        }
        straight.save(&path).unwrap();
        let resumed_vars = VarMap::new();
        let resumed_x = resumed_vars
            .get(
                (3,),
                "x",
                candle_nn::Init::Const(0.0),
                DType::F32,
                &Device::Cpu,
            )
            .unwrap();
        resumed_vars.data().lock().unwrap()["x"].set(&x).unwrap();
        let mut resumed = Adam::new(&resumed_vars, |_| true, AdamParams::with_lr(0.1)).unwrap();
        resumed.load(&path, straight.steps()).unwrap();
        for _ in 0..5 {
            straight.backward_step(&loss(&x)).unwrap();
            resumed.backward_step(&loss(&resumed_x)).unwrap();
        }
        assert_eq!(
            x.to_vec1::<f32>().unwrap(),
            resumed_x.to_vec1::<f32>().unwrap()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
