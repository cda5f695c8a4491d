//! The tilted target of `sampling.tilt` per frame: the effort term β·J
//! (J the static-optimization objective) and each joint-load term
//! γ_j·(‖F_j(a)‖/BW)², F_j from the inputs' reaction maps, combined into the
//! one quadratic tilt the samplers take ([`Tilt::with_norm_terms`]).

use super::SolveOutcome;
use crate::config::{ConfigError, LoadedConfig, SamplingPlan};
use crate::inputs::Inputs;
use crate::joint_force::{joint_map, G_BW};
use musclespace_samplers::{NormTerm, Tilt};

/// Refuses a joint-load term the inputs cannot evaluate (no reaction maps,
/// an unknown joint, no body mass), naming its key, before anything is
/// solved or written.
pub fn check_inputs(lc: &LoadedConfig, inputs: &Inputs) -> Result<(), ConfigError> {
    let Some(s) = &lc.config.sampling else {
        return Ok(());
    };
    let key = |j: &str, msg: String| ConfigError::Key {
        path: lc.path.clone(),
        key: format!("sampling.tilt.joint_load.{j}"),
        msg,
    };
    for (j, _) in SamplingPlan::new(s).load_weights() {
        let Some(maps) = &inputs.joints else {
            return Err(key(
                j,
                format!("the inputs ({}) have no joint-reaction maps", inputs.source),
            ));
        };
        if maps.joint(j).is_none() {
            return Err(key(
                j,
                format!(
                    "unknown joint '{j}'; the inputs' reaction maps have: {}",
                    maps.names.join(", ")
                ),
            ));
        }
        if inputs.body_mass_kg.is_none() {
            return Err(key(
                j,
                "needs the body weight: set inputs.body_mass_kg (or body_mass_kg in the bundle's meta.json)".into(),
            ));
        }
    }
    Ok(())
}

/// A joint-load term of frame `k`: γ and `F/BW = f0 + M a` over the
/// problem's actuators.
#[derive(Debug, Clone)]
pub struct LoadTerm {
    pub joint: String,
    pub weight: f64,
    /// 3 × n_actuators, row-major, BW per unit activation.
    pub m: Vec<f64>,
    /// BW.
    pub f0: [f64; 3],
}

impl LoadTerm {
    /// `(‖F_j(x)‖/BW)²`.
    pub fn value(&self, x: &[f64]) -> f64 {
        self.as_norm_term().value(x)
    }
    fn as_norm_term(&self) -> NormTerm {
        NormTerm {
            weight: self.weight,
            m: self.m.clone(),
            f0: self.f0.to_vec(),
        }
    }
}

/// Frame `k`'s joint-load terms, every listed joint (weight 0 included:
/// its mean is still reported). Inputs are checked by [`check_inputs`].
pub fn load_terms(s: &SamplingPlan, solved: &SolveOutcome, k: usize) -> Vec<LoadTerm> {
    let bw = solved.inputs.body_mass_kg.unwrap_or(f64::NAN) * G_BW;
    s.load_weights()
        .iter()
        .filter_map(|(j, weight)| {
            let map = joint_map(&solved.inputs, &solved.spec, k, j)?;
            Some(LoadTerm {
                joint: j.to_string(),
                weight: *weight,
                m: map.g.iter().map(|v| v / bw).collect(),
                f0: map.f0.map(|v| v / bw),
            })
        })
        .collect()
}

/// Frame `k`'s tilted target, or none for the uniform one. Without a
/// joint-load weight above 0 it is `exp(−β J)` exactly as the effort-only
/// form builds it.
pub fn tilt_of(s: &SamplingPlan, solved: &SolveOutcome, k: usize) -> Option<Tilt> {
    if !s.tilted() {
        return None;
    }
    let (p, q) = crate::static_opt::objective(&solved.spec, &solved.frames[k]);
    let effort = Tilt {
        beta: s.beta().unwrap_or(0.0),
        p,
        q,
    };
    let terms: Vec<NormTerm> = load_terms(s, solved, k)
        .iter()
        .map(LoadTerm::as_norm_term)
        .collect();
    Some(Tilt::with_norm_terms(effort, &terms))
}
