//! Loads the inputs a config points at, and builds the problem.

use crate::config::LoadedConfig;
use crate::error::InputError;
use crate::inputs::{bundle, opensim, Inputs};
use crate::problem::ProblemSpec;

pub fn inputs(lc: &LoadedConfig) -> Result<Inputs, InputError> {
    let i = &lc.config.inputs;
    let mut inputs = if let Some(name) = &i.builtin {
        crate::example::load(name)?
    } else if let Some(dir) = &i.bundle {
        bundle::read(&bundle::BundleSource::Dir(lc.resolve(dir)))?
    } else {
        let model = lc.resolve(i.model.as_ref().expect("validated"));
        let id = lc.resolve(i.inverse_dynamics.as_ref().expect("validated"));
        let ma = lc.resolve(i.moment_arms.as_ref().expect("validated"));
        let kin = i.kinematics.as_ref().map(|k| lc.resolve(k));
        opensim::read(&opensim::OpenSimPaths {
            model: &model,
            inverse_dynamics: &id,
            moment_arm_dir: &ma,
            kinematics: kin.as_deref(),
            body_mass_kg: i.body_mass_kg,
            window_s: (
                lc.config.frames.start_s.unwrap_or(f64::NEG_INFINITY),
                lc.config.frames.end_s.unwrap_or(f64::INFINITY),
            ),
        })?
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
