//! The deterministic references of every frame: J_act, residuals and LP
//! ranges, plus J_Fj / J_Fmatch when the config asks for them.

use super::joint_load::JointLoadOutcome;
use super::spec::SolveSpec;
use crate::error::Result;
use crate::inputs::Inputs;
use crate::problem::FrameData;
use crate::problem::ProblemSpec;
use crate::progress::{Progress, ProgressMode};
use crate::static_opt::{frame_data, solve_all, FrameSolution, FrameStatus};

/// The inputs, the problem and every frame's solution.
pub struct SolveOutcome {
    pub inputs: Inputs,
    pub spec: ProblemSpec,
    pub solutions: Vec<FrameSolution>,
    /// Each frame's A, b and root rows, built once (solving, sampling and
    /// joint loads all read them).
    pub frames: Vec<FrameData>,
    /// The input checks (`crate::checks`) over these frames.
    pub checks: Vec<crate::checks::Check>,
    /// J_Fj / J_Fmatch when the config has a [joint_load] table.
    pub joint_load: Option<JointLoadOutcome>,
    /// Each frame's position in the config's frame list (0..n for a whole
    /// run; a shard's or a selection's own): warm-start segments are cut
    /// by position.
    pub positions: Vec<usize>,
}

impl SolveOutcome {
    pub fn n_not_optimal(&self) -> usize {
        self.solutions
            .iter()
            .filter(|s| s.status != FrameStatus::Optimal)
            .count()
    }
    /// The names of the failed input checks.
    pub fn failed_checks(&self) -> Vec<&str> {
        crate::checks::failed(&self.checks)
    }
}

/// Solves every frame of `spec`'s config; with `spec.sampling_radius`, a
/// frame that radius leaves unbounded is refused before any solve.
pub fn solve(spec: &SolveSpec, progress: ProgressMode) -> Result<SolveOutcome> {
    let loaded = crate::load::problem(spec.lc).map_err(crate::error::Error::from)?;
    solve_loaded(spec, loaded, progress)
}

/// [`solve`] on inputs already loaded from `spec`'s config (a run that
/// checked them before touching its folder does not read them twice).
pub fn solve_loaded(
    spec: &SolveSpec,
    (inputs, problem): (Inputs, ProblemSpec),
    progress: ProgressMode,
) -> Result<SolveOutcome> {
    refuse_unbounded(spec, &problem)?;
    super::tilt::check_inputs(spec.lc, &inputs)?;
    super::preflight::check(spec.lc, &inputs)?;
    let p = Progress::new(progress, "solve", problem.frames.len() as u64);
    let frames = frame_data(&problem, &inputs);
    let solutions = solve_all(&problem, &frames, &spec.options, &|| p.tick());
    p.finish();
    let positions = (0..frames.len()).collect();
    let checks = crate::checks::input_checks(&inputs, &problem, &solutions);
    let mut out = SolveOutcome {
        checks,
        positions,
        inputs,
        spec: problem,
        solutions,
        frames,
        joint_load: None,
    };
    if let Some(jl) = &spec.joint_load {
        out.joint_load = Some(super::joint_load::compute(
            &out.inputs,
            &out.spec,
            &out.frames,
            &out.solutions,
            jl,
            &spec.options,
        )?);
    }
    Ok(out)
}

/// Refuses a problem that sampling at `spec.sampling_radius` cannot bound
/// (exit 2, naming the key); nothing when the solve does not feed a run.
pub fn refuse_unbounded(spec: &SolveSpec, problem: &ProblemSpec) -> Result<()> {
    let Some(radius) = spec.sampling_radius else {
        return Ok(());
    };
    match problem.unbounded_for_sampling(radius) {
        None => Ok(()),
        Some((key, msg)) => Err(crate::config::ConfigError::Key {
            path: spec.lc.path.clone(),
            key,
            msg,
        }
        .into()),
    }
}
