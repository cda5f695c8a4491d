//! Joint-load solutions over all frames: J_Fj per listed joint and
//! J_Fmatch against a measured force, beside J_act.

use crate::config::{JointLoadConfig, LoadedConfig};
use crate::inputs::measured::Measured;
use crate::inputs::Inputs;
use crate::joint_load::{j_f, j_fmatch, joint_map, LoadStatus, G_BW};
use crate::problem::ProblemSpec;
use crate::solve::{FrameSolution, FrameStatus, SolveOptions};
use anyhow::{bail, Result};
use rayon::prelude::*;

/// One solution over all frames: activations and a status per frame.
pub struct Solution {
    pub label: String,
    pub x: Vec<Vec<f64>>,
    pub status: Vec<LoadStatus>,
}

pub struct JointLoadOutcome {
    pub report_joints: Vec<String>,
    pub body_weight_n: f64,
    /// J_act first, then J_F<joint> per joint, then J_Fmatch if requested.
    pub solutions: Vec<Solution>,
    pub targets_n: Option<Vec<Option<f64>>>,
}

/// J_Fj per joint of `jl` and J_Fmatch, from the J_act `solutions`.
pub fn compute(
    inputs: &Inputs,
    spec: &ProblemSpec,
    solutions_act: &[FrameSolution],
    lc: &LoadedConfig,
    jl: &JointLoadConfig,
    opts: &SolveOptions,
) -> Result<JointLoadOutcome> {
    let Some(maps) = &inputs.joints else {
        bail!("[joint_load] needs joint-reaction maps (reaction_f0/reaction_G in the bundle); {} has none", inputs.source);
    };
    let Some(mass) = inputs.body_mass_kg else {
        bail!("[joint_load] needs the body mass: set inputs.body_mass_kg");
    };
    let report_joints = jl.report.clone().unwrap_or_else(|| jl.joints.clone());
    for (key, list) in [
        ("joint_load.joints", &jl.joints),
        ("joint_load.report", &report_joints),
    ] {
        for (i, j) in list.iter().enumerate() {
            if !maps.names.contains(j) {
                bail!(
                    "config key '{key}[{i}]': unknown joint '{j}' (the inputs have {})",
                    maps.names.join(", ")
                );
            }
        }
    }
    let n = spec.frames.len();
    let act = Solution {
        label: "j_act".into(),
        x: solutions_act.iter().map(|s| s.activation.clone()).collect(),
        status: solutions_act
            .iter()
            .map(|s| {
                if s.status == FrameStatus::Optimal {
                    LoadStatus::Optimal
                } else {
                    LoadStatus::NoReference
                }
            })
            .collect(),
    };
    let mut solutions = vec![];
    for joint in &jl.joints {
        let per: Vec<(Vec<f64>, LoadStatus)> = (0..n)
            .into_par_iter()
            .map(|k| {
                let s = &solutions_act[k];
                if s.status != FrameStatus::Optimal {
                    return (s.activation.clone(), LoadStatus::NoReference);
                }
                let map = joint_map(inputs, spec, k, joint).expect("joint checked");
                j_f(spec, &spec.frame(inputs, k), &map, &s.activation, opts)
            })
            .collect();
        let (x, status) = per.into_iter().unzip();
        solutions.push(Solution {
            label: format!("j_f_{joint}"),
            x,
            status,
        });
    }
    let mut targets_n = None;
    if let (Some(file), Some(joint)) = (&jl.measured, &jl.match_joint) {
        if !maps.names.contains(joint) {
            bail!("config key 'joint_load.match_joint': unknown joint '{joint}'");
        }
        let meas = Measured::read(&lc.resolve(file), jl.measured_unit, Some(mass * G_BW))?;
        let targets: Vec<Option<f64>> = spec
            .frames
            .iter()
            .map(|&f| meas.at(inputs.times_s[f]))
            .collect();
        let per: Vec<(Vec<f64>, LoadStatus)> = (0..n)
            .into_par_iter()
            .map(|k| match targets[k] {
                Some(t) if t > 0.0 => {
                    let map = joint_map(inputs, spec, k, joint).expect("joint checked");
                    j_fmatch(spec, &spec.frame(inputs, k), &map, t, opts)
                }
                _ => (
                    vec![f64::NAN; spec.n_actuators()],
                    LoadStatus::Failed("no measured force at this frame".into()),
                ),
            })
            .collect();
        let (x, status) = per.into_iter().unzip();
        solutions.push(Solution {
            label: "j_fmatch".into(),
            x,
            status,
        });
        targets_n = Some(targets);
    }
    solutions.insert(0, act);
    Ok(JointLoadOutcome {
        report_joints,
        body_weight_n: mass * G_BW,
        solutions,
        targets_n,
    })
}
