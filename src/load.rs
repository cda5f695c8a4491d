//! Loads the inputs a config points at, and builds the problem.

use crate::config::{InputSource, LoadedConfig};
use crate::error::InputError;
use crate::inputs::{bundle, opensim, Inputs};
use crate::problem::ProblemSpec;

pub fn inputs(lc: &LoadedConfig) -> Result<Inputs, InputError> {
    let i = &lc.config.inputs;
    let source = i.source().ok_or_else(|| {
        InputError::Selection(format!(
            "{}: [inputs] must name exactly one of 'builtin', 'bundle' or 'model' (with \
             'inverse_dynamics' and 'moment_arms')",
            lc.path.display()
        ))
    })?;
    let mut inputs = match source {
        InputSource::Builtin(name) => crate::example::load(name)?,
        InputSource::Bundle(dir) => bundle::read(&bundle::BundleSource::Dir(lc.resolve(dir)))?,
        InputSource::OpenSim {
            model,
            inverse_dynamics,
            moment_arms,
            kinematics,
        } => {
            let kin = kinematics.map(|k| lc.resolve(k));
            opensim::read(&opensim::OpenSimPaths {
                model: &lc.resolve(model),
                inverse_dynamics: &lc.resolve(inverse_dynamics),
                moment_arm_dir: &lc.resolve(moment_arms),
                kinematics: kin.as_deref(),
                body_mass_kg: i.body_mass_kg,
                window_s: (
                    lc.config.frames.start_s.unwrap_or(f64::NEG_INFINITY),
                    lc.config.frames.end_s.unwrap_or(f64::INFINITY),
                ),
            })?
        }
    };
    if let Some(m) = i.body_mass_kg {
        inputs.body_mass_kg = Some(m);
    }
    Ok(inputs)
}

pub fn problem(lc: &LoadedConfig) -> Result<(Inputs, ProblemSpec), InputError> {
    let inputs = inputs(lc)?;
    let spec = ProblemSpec::build(&inputs, &lc.config)?;
    Ok((inputs, spec))
}
