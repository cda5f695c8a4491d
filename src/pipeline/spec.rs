//! One validated spec per command, built once from a [`LoadedConfig`]:
//! everything downstream reads these, never the raw config tables, so a
//! missing table or an unpaired key is decided here and nowhere else.

use crate::config::{
    ConfigError, JointLoadConfig, LoadedConfig, Overrides, ReduceTomlConfig, SamplingPlan,
};
use crate::inputs::measured::ForceUnit;
use crate::static_opt::SolveOptions;
use std::path::PathBuf;

/// An error naming config key `key` of the config at `path` (exit 2).
pub fn key_error(path: &std::path::Path, key: &str, msg: impl Into<String>) -> crate::error::Error {
    ConfigError::Key {
        path: path.to_path_buf(),
        key: key.into(),
        msg: msg.into(),
    }
    .into()
}

/// A measured joint force: its file (resolved against the config's folder),
/// its unit, and the joint it belongs to (None: chosen from the inputs).
#[derive(Debug, Clone)]
pub struct MeasuredSpec {
    pub file: PathBuf,
    pub unit: ForceUnit,
    pub joint: Option<String>,
}

/// `[joint_load]`: the joints J_Fj minimises, the joints reported, and the
/// J_Fmatch target (file and joint always set together).
#[derive(Debug, Clone)]
pub struct JointLoadSpec {
    /// The config file, for errors naming its keys.
    pub config: PathBuf,
    pub joints: Vec<String>,
    pub report: Vec<String>,
    pub matching: Option<MeasuredSpec>,
}

impl JointLoadSpec {
    fn new(lc: &LoadedConfig, jl: &JointLoadConfig) -> Self {
        let matching = match (&jl.measured, &jl.match_joint) {
            (Some(file), Some(joint)) => Some(MeasuredSpec {
                file: lc.resolve(file),
                unit: jl.measured_unit,
                joint: Some(joint.clone()),
            }),
            // `LoadedConfig::validate` refuses one without the other.
            _ => None,
        };
        JointLoadSpec {
            config: lc.path.clone(),
            joints: jl.joints.clone(),
            report: jl.report.clone().unwrap_or_else(|| jl.joints.clone()),
            matching,
        }
    }
}

/// What `solve` (and every command that solves first) needs.
#[derive(Debug, Clone)]
pub struct SolveSpec<'a> {
    pub lc: &'a LoadedConfig,
    pub options: SolveOptions,
    pub joint_load: Option<JointLoadSpec>,
    /// The activation radius sampling will use, when the solve feeds a run:
    /// frames that radius leaves unbounded are refused before solving.
    pub sampling_radius: Option<Option<f64>>,
}

impl<'a> SolveSpec<'a> {
    pub fn new(lc: &'a LoadedConfig) -> Self {
        let c = &lc.config;
        SolveSpec {
            lc,
            options: SolveOptions {
                tolerance: c.solver.tolerance,
                max_iterations: c.solver.max_iterations,
                radius: c.sampling.as_ref().and_then(|s| s.radius),
                ranges: true,
            },
            joint_load: c.joint_load.as_ref().map(|jl| JointLoadSpec::new(lc, jl)),
            sampling_radius: None,
        }
    }
}

/// What the reducers need from `[reduce]`, its measured file resolved.
#[derive(Debug, Clone)]
pub struct ReduceSpec<'a> {
    /// The config file, for errors naming its keys.
    pub config: PathBuf,
    pub reduce: &'a ReduceTomlConfig,
    pub measured: Option<MeasuredSpec>,
}

impl<'a> ReduceSpec<'a> {
    pub fn new(lc: &'a LoadedConfig) -> Self {
        let r = &lc.config.reduce;
        ReduceSpec {
            config: lc.path.clone(),
            reduce: r,
            measured: r.measured.as_ref().map(|p| MeasuredSpec {
                file: lc.resolve(p),
                unit: r.measured_unit,
                joint: r.met_joint.clone(),
            }),
        }
    }
}

/// A config that samples, resolved once: the config it was built from
/// (with any [`Overrides`] applied and validated), its sampling plan, and
/// the solve and reduce settings read from it. Owned and read-only; the
/// sampling path takes nothing else. The one place a missing `[sampling]`
/// table is an error.
#[derive(Debug, Clone)]
pub struct RunPlan {
    lc: LoadedConfig,
    sampling: SamplingPlan,
}

impl RunPlan {
    /// The plan of `lc` with `o`'s edits (parsed and validated as a file's
    /// would be; `Overrides::new()` for none).
    pub fn from_config(lc: &LoadedConfig, o: &Overrides) -> Result<Self, ConfigError> {
        let lc = if o.is_empty() {
            lc.clone()
        } else {
            lc.with_overrides(o)?
        };
        let Some(s) = &lc.config.sampling else {
            return Err(ConfigError::Key {
                path: lc.path.clone(),
                key: "sampling".into(),
                msg: "sampling (run, calibrate, a campaign) needs a [sampling] table (see `musclespace config template`)".into(),
            });
        };
        let sampling = SamplingPlan::new(s).with_threads(o.thread_count());
        Ok(RunPlan { lc, sampling })
    }

    /// The config the plan was resolved from (its text is what runs).
    pub fn config(&self) -> &LoadedConfig {
        &self.lc
    }
    pub fn sampling(&self) -> &SamplingPlan {
        &self.sampling
    }
    /// The solve that feeds this run (frames the radius leaves unbounded
    /// are refused before solving).
    pub fn solve(&self) -> SolveSpec<'_> {
        let mut solve = SolveSpec::new(&self.lc);
        solve.sampling_radius = Some(self.sampling.radius());
        solve
    }
    pub fn reduce(&self) -> ReduceSpec<'_> {
        ReduceSpec::new(&self.lc)
    }
}
