//! What the export measures: the states the f32 policy meets, and how
//! often the int8 file (on firmware-core's own kernels) and the folded f32
//! network decide as the f32 network does.

use crate::learn::fold::FoldedNet;
use crate::policy::{LearnedPolicy, Policy};
use crate::world::env::Env;
use crate::world::settings::ValidSettings;
use anyhow::{anyhow, Result};
use firmware_core::model::Model;
use firmware_core::observe::NetworkInput;
use firmware_core::qnet::{Arena, QNet};
use firmware_core::safety::ActionMask;

/// The states (observation, safety mask) the f32 `policy` meets flying
/// `episodes` episodes of `settings` from `seed`: what calibration and the
/// agreement measurement run on.
pub fn record_states(
    settings: &ValidSettings,
    policy: &mut LearnedPolicy,
    seed: u64,
    episodes: u64,
) -> Result<Vec<(NetworkInput, ActionMask)>> {
    let mut states = Vec::new();
    for episode in 0..episodes {
        let mut env = Env::new(settings, seed, episode)?;
        policy.begin_episode(seed, episode, env.settings());
        while !env.is_done() {
            let situation = policy.observe(&env.percept());
            states.push((situation.input, situation.mask));
            env.step(policy.choose(&situation));
        }
    }
    Ok(states)
}

/// How often a network's decision is the f32 network's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agreement {
    /// States compared.
    pub states: usize,
    /// Same allowed argmax as f32, the int8 network on firmware-core's
    /// kernels, %.
    pub int8_pct: f64,
    /// The same for the folded f32 network (batch norm folded, no
    /// quantization): what folding alone costs.
    pub folded_pct: f64,
}

/// The argmax agreement over the allowed actions of `int8` (the exported
/// file) and `folded` with the f32 `policy`'s network on `states`.
pub fn agreement(
    policy: &mut LearnedPolicy,
    folded: &FoldedNet,
    int8: &[u8],
    states: &[(NetworkInput, ActionMask)],
) -> Result<Agreement> {
    let aligned = crate::policy::model_bytes::ModelBytes::new(int8);
    let model = Model::parse(aligned.as_bytes())
        .map_err(|e| anyhow!("the exported model does not parse: {e}"))?;
    let qnet = QNet::new(model);
    let mut arena = Arena::new();
    let (mut same, mut folded_same) = (0usize, 0usize);
    for (obs, mask) in states {
        let q32 = policy.q_values(obs);
        let q8 = qnet.forward(obs, &mut arena);
        let qf = folded.q_values(obs);
        let pick = |q: &dyn Fn(usize) -> f32| mask.best_by(|a| q(a.index()));
        let reference = pick(&|i| q32[i]);
        same += usize::from(pick(&|i| q8[i]) == reference);
        folded_same += usize::from(pick(&|i| qf.get(i).copied().unwrap_or(f32::NAN)) == reference);
    }
    let pct = |n: usize| 100.0 * n as f64 / states.len().max(1) as f64;
    Ok(Agreement {
        states: states.len(),
        int8_pct: pct(same),
        folded_pct: pct(folded_same),
    })
}
