//! Joint-load solutions over all frames: J_Fj per listed joint and
//! J_Fmatch against a measured force, beside J_act.

use crate::config::{JointLoadConfig, LoadedConfig};
use crate::inputs::measured::Measured;
use crate::inputs::Inputs;
use crate::joint_force::{j_f, j_fmatch, joint_map, LoadStatus, G_BW};
use crate::problem::{FrameData, ProblemSpec};
use crate::static_opt::{FrameSolution, FrameStatus, SolveOptions};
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
    frames: &[FrameData],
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
    let mut solutions = vec![j_act_solution(solutions_act)];
    for joint in &jl.joints {
        solutions.push(j_f_solution(
            inputs,
            spec,
            frames,
            solutions_act,
            joint,
            opts,
        ));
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
        solutions.push(j_fmatch_solution(
            inputs, spec, frames, joint, &targets, opts,
        ));
        targets_n = Some(targets);
    }
    Ok(JointLoadOutcome {
        report_joints,
        body_weight_n: mass * G_BW,
        solutions,
        targets_n,
    })
}

/// J_act as a solution (its statuses in joint-load terms).
fn j_act_solution(solutions_act: &[FrameSolution]) -> Solution {
    Solution {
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
    }
}

/// J_Fj for `joint` on every frame (J_act where it is not optimal).
fn j_f_solution(
    inputs: &Inputs,
    spec: &ProblemSpec,
    frames: &[FrameData],
    solutions_act: &[FrameSolution],
    joint: &str,
    opts: &SolveOptions,
) -> Solution {
    let per: Vec<(Vec<f64>, LoadStatus)> = (0..spec.frames.len())
        .into_par_iter()
        .map(|k| {
            let s = &solutions_act[k];
            if s.status != FrameStatus::Optimal {
                return (s.activation.clone(), LoadStatus::NoReference);
            }
            let map = joint_map(inputs, spec, k, joint).expect("joint checked");
            j_f(spec, &frames[k], &map, &s.activation, opts)
        })
        .collect();
    let (x, status) = per.into_iter().unzip();
    Solution {
        label: format!("j_f_{joint}"),
        x,
        status,
    }
}

/// J_Fmatch of `joint` against `targets` (N per frame; none: failed frame).
fn j_fmatch_solution(
    inputs: &Inputs,
    spec: &ProblemSpec,
    frames: &[FrameData],
    joint: &str,
    targets: &[Option<f64>],
    opts: &SolveOptions,
) -> Solution {
    let per: Vec<(Vec<f64>, LoadStatus)> = (0..spec.frames.len())
        .into_par_iter()
        .map(|k| match targets[k] {
            Some(t) if t > 0.0 => {
                let map = joint_map(inputs, spec, k, joint).expect("joint checked");
                j_fmatch(spec, &frames[k], &map, t, opts)
            }
            _ => (
                vec![f64::NAN; spec.n_actuators()],
                LoadStatus::Failed("no measured force at this frame".into()),
            ),
        })
        .collect();
    let (x, status) = per.into_iter().unzip();
    Solution {
        label: "j_fmatch".into(),
        x,
        status,
    }
}
