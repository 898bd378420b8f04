//! Adam (Kingma & Ba 2015) over one flat parameter vector, with a state
//! that can be saved and restored, so that a resumed training run continues
//! the very same optimisation.
//!
//! It is candle-nn's `AdamW` with weight decay 0, term for term and in the
//! same precision (bias-corrected moments, `ε` added to `√v̂`, every
//! constant rounded to f32 as candle's `affine` rounds it):
//!
//! ```text
//! m ← β₁m + (1 − β₁)g      v ← β₂v + (1 − β₂)g²
//! θ ← θ − lr · (m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε)
//! ```

use crate::net::layout::Part;
use crate::net::tensor_file::{self, Tensor};
use anyhow::{bail, Context, Result};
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

/// The optimiser of a vector of `len` parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    steps: u64,
    params: AdamParams,
}

impl Adam {
    /// Zero moments for `len` parameters.
    pub fn new(len: usize, params: AdamParams) -> Self {
        Self {
            m: vec![0.0; len],
            v: vec![0.0; len],
            steps: 0,
            params,
        }
    }

    /// Steps taken (`t`).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One step of `theta` along `grads` (both as long as the moments).
    pub fn step(&mut self, theta: &mut [f32], grads: &[f32]) {
        self.steps += 1;
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let scale_m = (1.0 / (1.0 - beta1.powi(t))) as f32;
        let scale_v = (1.0 / (1.0 - beta2.powi(t))) as f32;
        let (beta1, keep1) = (beta1 as f32, (1.0 - beta1) as f32);
        let (beta2, keep2) = (beta2 as f32, (1.0 - beta2) as f32);
        let (lr, eps) = (lr as f32, eps as f32);
        for (((theta, &g), m), v) in theta
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            *m = *m * beta1 + g * keep1;
            *v = *v * beta2 + g * g * keep2;
            let step = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
            *theta -= step * lr;
        }
    }

    /// Writes the moments of `parts` to `path` (safetensors, `m.<name>` and
    /// `v.<name>`); the step count goes in the checkpoint.
    pub fn save(&self, path: &Path, parts: &[Part]) -> Result<()> {
        let mut tensors = HashMap::new();
        for part in parts {
            for (kind, moments) in [("m", &self.m), ("v", &self.v)] {
                let tensor = Tensor {
                    shape: part.shape.clone(),
                    values: moments[part.range.clone()].to_vec(),
                };
                tensors.insert(format!("{kind}.{}", part.name), tensor);
            }
        }
        tensor_file::save(path, &tensors)
    }

    /// Restores the moments [`Adam::save`] wrote for `parts` after `steps`
    /// steps.
    pub fn load(&mut self, path: &Path, steps: u64, parts: &[Part]) -> Result<()> {
        let mut tensors = tensor_file::load(path)
            .with_context(|| format!("cannot read optimiser state {}", path.display()))?;
        for part in parts {
            for (kind, moments) in [("m", &mut self.m), ("v", &mut self.v)] {
                let key = format!("{kind}.{}", part.name);
                let Some(saved) = tensors.remove(&key) else {
                    bail!("{}: no {key}", path.display());
                };
                if saved.shape != part.shape {
                    bail!(
                        "{}: {key} has shape {:?}, the network {:?}",
                        path.display(),
                        saved.shape,
                        part.shape
                    );
                }
                moments[part.range.clone()].copy_from_slice(&saved.values);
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

    const TARGET: [f32; 3] = crate::learn::reference_cases::ADAM_TARGET;

    /// ∂/∂x of Σ (x − target)².
    fn gradient(x: &[f32]) -> Vec<f32> {
        x.iter().zip(TARGET).map(|(x, t)| 2.0 * (x - t)).collect()
    }

    /// Bit for bit candle's AdamW without weight decay (recorded:
    /// `learn::reference_cases`).
    #[test]
    fn matches_candle_adamw_without_weight_decay() {
        use crate::learn::reference_cases::{Recording, ADAM_STEPS};
        let mut ours = Adam::new(3, AdamParams::with_lr(0.1));
        let mut theta = vec![0.5f32; 3];
        for _ in 0..ADAM_STEPS {
            let g = gradient(&theta);
            ours.step(&mut theta, &g);
        }
        assert_eq!(theta, Recording::committed().get("adam.theta"));
    }

    #[test]
    fn a_restored_state_continues_the_same_steps() {
        let dir = std::env::temp_dir().join(format!("adam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("adam.safetensors");
        let parts = [Part {
            name: "x".into(),
            shape: vec![3],
            range: 0..3,
            learned: true,
        }];
        let mut straight = Adam::new(3, AdamParams::with_lr(0.1));
        let mut x = vec![0.5f32; 3];
        for _ in 0..5 {
            let g = gradient(&x);
            straight.step(&mut x, &g);
        }
        straight.save(&path, &parts).unwrap();
        let mut resumed = Adam::new(3, AdamParams::with_lr(0.1));
        resumed.load(&path, straight.steps(), &parts).unwrap();
        assert_eq!(resumed, straight);
        let mut y = x.clone();
        for _ in 0..5 {
            let g = gradient(&x);
            straight.step(&mut x, &g);
            let g = gradient(&y);
            resumed.step(&mut y, &g);
        }
        assert_eq!(x, y);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
