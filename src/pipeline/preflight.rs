//! What a run would refuse part-way, checked before any output exists: the
//! joints the config names are among the inputs' reaction maps, and each
//! measured-force file reads and passes its checks. `config check`, `solve`
//! and `run` call it before they create `--out`.

use crate::config::{ConfigError, LoadedConfig};
use crate::error::Result;
use crate::inputs::measured::Measured;
use crate::inputs::Inputs;
use crate::joint_force::G_BW;

pub fn check(lc: &LoadedConfig, inputs: &Inputs) -> Result<()> {
    let c = &lc.config;
    let key = |k: &str, msg: String| ConfigError::Key {
        path: lc.path.clone(),
        key: k.into(),
        msg,
    };
    let names: Vec<String> = inputs
        .joints
        .as_ref()
        .map(|j| j.names.clone())
        .unwrap_or_default();
    let known = || {
        if names.is_empty() {
            "the inputs have no joint-reaction maps".to_string()
        } else {
            format!("the inputs have {}", names.join(", "))
        }
    };
    let mut named: Vec<(String, &String)> = Vec::new();
    if let Some(js) = &c.reduce.joints {
        named.extend(
            js.iter()
                .enumerate()
                .map(|(i, j)| (format!("reduce.joints[{i}]"), j)),
        );
    }
    if let Some(j) = &c.reduce.met_joint {
        named.push(("reduce.met_joint".into(), j));
    }
    if let Some(jl) = &c.joint_load {
        let lists = [("joints", Some(&jl.joints)), ("report", jl.report.as_ref())];
        for (list, js) in lists {
            for (i, j) in js.into_iter().flatten().enumerate() {
                named.push((format!("joint_load.{list}[{i}]"), j));
            }
        }
        if let Some(j) = &jl.match_joint {
            named.push(("joint_load.match_joint".into(), j));
        }
    }
    for (k, j) in named {
        if !names.contains(j) {
            return Err(key(&k, format!("unknown joint '{j}' ({})", known())).into());
        }
    }
    if let (Some(js), Some(j)) = (&c.reduce.joints, &c.reduce.met_joint) {
        if !js.contains(j) {
            return Err(key(
                "reduce.met_joint",
                format!("'{j}' is not among reduce.joints ({})", js.join(", ")),
            )
            .into());
        }
    }
    let bw = inputs.body_mass_kg.map(|m| m * G_BW);
    if let Some(file) = &c.reduce.measured {
        Measured::read(&lc.resolve(file), c.reduce.measured_unit, bw)?;
    }
    if let Some(file) = c.joint_load.as_ref().and_then(|jl| jl.measured.as_ref()) {
        let unit = c.joint_load.as_ref().expect("just read").measured_unit;
        Measured::read(&lc.resolve(file), unit, bw)?;
    }
    Ok(())
}
