//! The deterministic references of every frame: J_act, residuals and LP
//! ranges, plus J_Fj / J_Fmatch when the config asks for them.

use super::joint_load::JointLoadOutcome;
use crate::config::LoadedConfig;
use crate::inputs::Inputs;
use crate::problem::FrameData;
use crate::problem::ProblemSpec;
use crate::progress::{Progress, ProgressMode};
use crate::static_opt::{frame_data, solve_all, FrameSolution, FrameStatus, SolveOptions};
use anyhow::Result;

/// The inputs, the problem and every frame's solution.
pub struct SolveOutcome {
    pub inputs: Inputs,
    pub spec: ProblemSpec,
    pub solutions: Vec<FrameSolution>,
    /// Each frame's A, b and root rows, built once (solving, sampling and
    /// joint loads all read them).
    pub frames: Vec<FrameData>,
    /// J_Fj / J_Fmatch when the config has a [joint_load] table.
    pub joint_load: Option<JointLoadOutcome>,
}

impl SolveOutcome {
    pub fn n_not_optimal(&self) -> usize {
        self.solutions
            .iter()
            .filter(|s| s.status != FrameStatus::Optimal)
            .count()
    }
}

pub fn options(lc: &LoadedConfig) -> SolveOptions {
    SolveOptions {
        tolerance: lc.config.solver.tolerance,
        max_iterations: lc.config.solver.max_iterations,
        radius: lc.config.sampling.as_ref().and_then(|s| s.radius),
        ranges: true,
    }
}

pub fn solve(lc: &LoadedConfig, progress: ProgressMode) -> Result<SolveOutcome> {
    let (inputs, spec) = crate::load::problem(lc).map_err(anyhow::Error::from)?;
    let opts = options(lc);
    let p = Progress::new(progress, "solve", spec.frames.len() as u64);
    let frames = frame_data(&spec, &inputs);
    let solutions = solve_all(&spec, &frames, &opts, &|| p.tick());
    p.finish();
    let mut out = SolveOutcome {
        inputs,
        spec,
        solutions,
        frames,
        joint_load: None,
    };
    if let Some(jl) = &lc.config.joint_load {
        out.joint_load = Some(super::joint_load::compute(
            &out.inputs,
            &out.spec,
            &out.frames,
            &out.solutions,
            lc,
            jl,
            &opts,
        )?);
    }
    Ok(out)
}
