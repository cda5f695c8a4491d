//! The built-in example: one walking gait cycle of OpenSim's gait10dof18musc
//! model (18 muscles, planar), embedded in the binary so the main job runs on
//! a fresh machine with no files. See `data/gait10dof18musc_walk/README.md`
//! for its origin and how it was derived.

use crate::error::InputError;
use crate::inputs::bundle::{self, BundleSource};
use crate::inputs::Inputs;

pub const BUILTIN_NAME: &str = "gait10dof18musc_walk";

macro_rules! file {
    ($name:literal) => {
        (
            $name,
            include_bytes!(concat!("../data/gait10dof18musc_walk/", $name)) as &[u8],
        )
    };
}

const FILES: &[(&str, &[u8])] = &[
    file!("meta.json"),
    file!("times.npy"),
    file!("B.npy"),
    file!("tau.npy"),
    file!("reaction_f0.npy"),
    file!("reaction_G.npy"),
    file!("so_activation.npy"),
];

/// The example config, also shipped as `configs/example.toml`.
pub const EXAMPLE_CONFIG: &str = include_str!("../configs/example.toml");

pub fn load(name: &str) -> Result<Inputs, InputError> {
    if name != BUILTIN_NAME {
        return Err(InputError::Selection(format!(
            "config key 'inputs.builtin': unknown example '{name}' (available: {BUILTIN_NAME})"
        )));
    }
    bundle::read(&BundleSource::Embedded {
        label: "builtin:gait10dof18musc_walk",
        files: FILES,
    })
}
