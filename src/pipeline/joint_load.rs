//! Joint-load solutions over all frames: J_Fj per listed joint and
//! J_Fmatch against a measured force, beside J_act.

use super::spec::{key_error, JointLoadSpec, MeasuredSpec};
use crate::error::Result;
use crate::inputs::measured::Measured;
use crate::inputs::{Inputs, JointMaps};
use crate::joint_force::{actuator_map, j_f, j_fmatch, ActuatorMap, LoadStatus, G_BW};
use crate::problem::{FrameData, ProblemSpec};
use crate::static_opt::{FrameSolution, FrameStatus, SolveOptions};
use rayon::prelude::*;

/// One solution over all frames: activations and a status per frame.
pub struct Solution {
    pub label: String,
    pub x: Vec<Vec<f64>>,
    pub status: Vec<LoadStatus>,
}

/// A reported joint and its map at every frame (N per unit activation).
pub struct ReportJoint {
    pub name: String,
    pub maps: Vec<ActuatorMap>,
}

impl ReportJoint {
    /// F_j (N) of solution `s` at frame k; NaN where the solution is missing.
    pub fn force(&self, s: &Solution, k: usize) -> [f64; 3] {
        if s.x[k].iter().all(|v| v.is_finite()) {
            self.maps[k].force(&s.x[k])
        } else {
            [f64::NAN; 3]
        }
    }
    /// ‖F_j‖ (N) of solution `s` at frame k; NaN where the solution is missing.
    pub fn magnitude(&self, s: &Solution, k: usize) -> f64 {
        crate::joint_force::norm3(self.force(s, k))
    }
}

pub struct JointLoadOutcome {
    pub report: Vec<ReportJoint>,
    pub body_weight_n: f64,
    /// J_act first, then J_F<joint> per joint, then J_Fmatch if requested.
    pub solutions: Vec<Solution>,
    pub targets_n: Option<Vec<Option<f64>>>,
}

impl JointLoadOutcome {
    /// The reported joint `name`, if it is reported.
    pub fn joint(&self, name: &str) -> Option<&ReportJoint> {
        self.report.iter().find(|r| r.name == name)
    }
}

/// Joint `name`'s index in `maps`, or an error naming config key `key`.
fn resolve(maps: &JointMaps, jl: &JointLoadSpec, key: &str, name: &str) -> Result<usize> {
    maps.joint(name).ok_or_else(|| {
        key_error(
            &jl.config,
            key,
            format!(
                "unknown joint '{name}' (the inputs have {})",
                maps.names.join(", ")
            ),
        )
    })
}

/// The inputs' reaction maps and body mass, which `[joint_load]` needs.
fn maps_and_mass<'a>(inputs: &'a Inputs, jl: &JointLoadSpec) -> Result<(&'a JointMaps, f64)> {
    let Some(maps) = &inputs.joints else {
        return Err(key_error(
            &jl.config,
            "joint_load",
            format!(
                "needs joint-reaction maps (reaction_f0/reaction_G in the bundle); {} has none",
                inputs.source
            ),
        ));
    };
    let Some(mass) = inputs.body_mass_kg else {
        return Err(key_error(
            &jl.config,
            "inputs.body_mass_kg",
            "[joint_load] needs the body mass: set it",
        ));
    };
    Ok((maps, mass))
}

/// J_Fj per joint of `jl` and J_Fmatch, from the J_act `solutions`.
pub fn compute(
    inputs: &Inputs,
    spec: &ProblemSpec,
    frames: &[FrameData],
    solutions_act: &[FrameSolution],
    jl: &JointLoadSpec,
    opts: &SolveOptions,
) -> Result<JointLoadOutcome> {
    let (maps, mass) = maps_and_mass(inputs, jl)?;
    let per_frame = |j: usize| -> Vec<ActuatorMap> {
        (0..spec.frames.len())
            .map(|k| actuator_map(inputs, maps, spec, k, j))
            .collect()
    };
    let mut minimised = Vec::new();
    for (i, name) in jl.joints.iter().enumerate() {
        let j = resolve(maps, jl, &format!("joint_load.joints[{i}]"), name)?;
        minimised.push((name, per_frame(j)));
    }
    let mut report = Vec::new();
    for (i, name) in jl.report.iter().enumerate() {
        let j = resolve(maps, jl, &format!("joint_load.report[{i}]"), name)?;
        report.push(ReportJoint {
            name: name.clone(),
            maps: per_frame(j),
        });
    }
    let mut solutions = vec![j_act_solution(solutions_act)];
    for (name, jmaps) in &minimised {
        solutions.push(j_f_solution(spec, frames, solutions_act, name, jmaps, opts));
    }
    let mut targets_n = None;
    if let Some(MeasuredSpec {
        file,
        unit,
        joint: Some(joint),
    }) = &jl.matching
    {
        let Some(j) = maps.joint(joint) else {
            return Err(key_error(
                &jl.config,
                "joint_load.match_joint",
                format!(
                    "unknown joint '{joint}' (the inputs have {})",
                    maps.names.join(", ")
                ),
            ));
        };
        let meas = Measured::read(file, *unit, Some(mass * G_BW))?;
        let targets: Vec<Option<f64>> = spec
            .frames
            .iter()
            .map(|&f| meas.at(inputs.times_s[f]))
            .collect();
        solutions.push(j_fmatch_solution(
            spec,
            frames,
            &per_frame(j),
            &targets,
            opts,
        ));
        targets_n = Some(targets);
    }
    Ok(JointLoadOutcome {
        report,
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

/// J_Fj for `joint` (its map per frame) on every frame (J_act where it is not optimal).
fn j_f_solution(
    spec: &ProblemSpec,
    frames: &[FrameData],
    solutions_act: &[FrameSolution],
    joint: &str,
    maps: &[ActuatorMap],
    opts: &SolveOptions,
) -> Solution {
    let per: Vec<(Vec<f64>, LoadStatus)> = (0..spec.frames.len())
        .into_par_iter()
        .map(|k| {
            let s = &solutions_act[k];
            if s.status != FrameStatus::Optimal {
                return (s.activation.clone(), LoadStatus::NoReference);
            }
            j_f(spec, &frames[k], &maps[k], &s.activation, opts)
        })
        .collect();
    let (x, status) = per.into_iter().unzip();
    Solution {
        label: format!("j_f_{joint}"),
        x,
        status,
    }
}

/// J_Fmatch of the joint with per-frame `maps` against `targets` (N per
/// frame; none: failed frame).
fn j_fmatch_solution(
    spec: &ProblemSpec,
    frames: &[FrameData],
    maps: &[ActuatorMap],
    targets: &[Option<f64>],
    opts: &SolveOptions,
) -> Solution {
    let per: Vec<(Vec<f64>, LoadStatus)> = (0..spec.frames.len())
        .into_par_iter()
        .map(|k| match targets[k] {
            Some(t) if t > 0.0 => j_fmatch(spec, &frames[k], &maps[k], t, opts),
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
