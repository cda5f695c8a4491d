//! Reader for the bundle layout: `meta.json` plus float64 `.npy` arrays
//! (times, B, tau, Fmax, and optionally reaction maps and OpenSim's SO
//! activations). The built-in example uses the same layout, embedded.

use super::{npy, Inputs, JointMaps, Muscle, Reserve};
use crate::error::InputError;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Where bundle files come from: a directory, or bytes embedded in the binary.
pub enum BundleSource<'a> {
    Dir(PathBuf),
    Embedded {
        label: &'a str,
        files: &'a [(&'a str, &'a [u8])],
    },
}

impl BundleSource<'_> {
    fn path(&self, name: &str) -> PathBuf {
        match self {
            BundleSource::Dir(d) => d.join(name),
            BundleSource::Embedded { label, .. } => Path::new(label).join(name),
        }
    }

    fn read(&self, name: &str) -> Result<Option<Vec<u8>>, InputError> {
        match self {
            BundleSource::Dir(d) => match std::fs::read(d.join(name)) {
                Ok(b) => Ok(Some(b)),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(e) => Err(InputError::io(d.join(name), e)),
            },
            BundleSource::Embedded { files, .. } => Ok(files
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, b)| b.to_vec())),
        }
    }

    fn required(&self, name: &str, what: &str) -> Result<Vec<u8>, InputError> {
        self.read(name)?.ok_or_else(|| InputError::MissingFile {
            path: self.path(name),
            what: what.into(),
        })
    }

    fn array(&self, name: &str, what: &str, shape: &[usize]) -> Result<Vec<f64>, InputError> {
        let bytes = self.required(name, what)?;
        self.check(name, npy::parse(&bytes, &self.path(name))?, shape)
    }

    fn optional_array(&self, name: &str, shape: &[usize]) -> Result<Option<Vec<f64>>, InputError> {
        match self.read(name)? {
            None => Ok(None),
            Some(b) => Ok(Some(self.check(
                name,
                npy::parse(&b, &self.path(name))?,
                shape,
            )?)),
        }
    }

    fn check(
        &self,
        name: &str,
        arr: npy::NpyArray,
        shape: &[usize],
    ) -> Result<Vec<f64>, InputError> {
        if arr.shape != shape {
            return Err(InputError::format(
                self.path(name),
                format!("shape {:?}, expected {:?} from meta.json", arr.shape, shape),
            ));
        }
        if let Some(i) = arr.data.iter().position(|v| !v.is_finite()) {
            let idx = unravel(i, shape);
            return Err(InputError::format(
                self.path(name),
                format!(
                    "non-finite value {} at index {:?} (frame {})",
                    arr.data[i], idx, idx[0]
                ),
            ));
        }
        Ok(arr.data)
    }
}

fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for (k, &s) in shape.iter().enumerate().rev() {
        idx[k] = i % s.max(1);
        i /= s.max(1);
    }
    idx
}

fn strings(meta: &Value, key: &str, path: &Path) -> Result<Vec<String>, InputError> {
    meta.get(key)
        .and_then(Value::as_array)
        .and_then(|a| a.iter().map(|v| v.as_str().map(str::to_string)).collect())
        .ok_or_else(|| {
            InputError::format(
                path,
                format!("key '{key}' missing or not a list of strings"),
            )
        })
}

pub fn read(src: &BundleSource) -> Result<Inputs, InputError> {
    let meta_path = src.path("meta.json");
    let meta_bytes = src.required("meta.json", "bundle metadata")?;
    let meta: Value = serde_json::from_slice(&meta_bytes)
        .map_err(|e| InputError::format(&meta_path, format!("invalid JSON: {e}")))?;
    let coord_names = strings(&meta, "coord_names", &meta_path)?;
    let muscle_names = strings(&meta, "muscle_names", &meta_path)?;
    let classes = strings(&meta, "muscle_class", &meta_path)
        .unwrap_or_else(|_| vec![String::new(); muscle_names.len()]);
    let (n, m) = (coord_names.len(), muscle_names.len());
    let coord_is_root: Vec<bool> = match meta.get("coord_is_root").and_then(Value::as_array) {
        Some(a) if a.len() == n => a.iter().map(|v| v.as_bool().unwrap_or(false)).collect(),
        _ => {
            return Err(InputError::format(
                &meta_path,
                format!("key 'coord_is_root' missing or not {n} booleans"),
            ))
        }
    };
    let times_bytes = src.required("times.npy", "frame times")?;
    let times = npy::parse(&times_bytes, &src.path("times.npy"))?;
    if times.shape.len() != 1 || times.shape[0] == 0 {
        return Err(InputError::format(
            src.path("times.npy"),
            "expected a non-empty 1-D array",
        ));
    }
    let t = times.shape[0];
    let moment_arms_m = src.array("B.npy", "moment arms", &[t, n, m])?;
    let tau = src.array("tau.npy", "generalized forces", &[t, n])?;
    // Fmax.npy, or a `max_isometric_force_n` list in meta.json (built-in example).
    let fmax = match meta.get("max_isometric_force_n").and_then(Value::as_array) {
        Some(a) if src.read("Fmax.npy")?.is_none() => {
            let v: Vec<f64> = a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
            if v.len() != m {
                return Err(InputError::format(
                    &meta_path,
                    "max_isometric_force_n has the wrong length",
                ));
            }
            v
        }
        _ => src.array("Fmax.npy", "max isometric forces", &[m])?,
    };
    let so = meta.get("static_optimization");
    let lower: Vec<f64> = so
        .and_then(|s| s.pointer("/reserves/activation_lower_bound"))
        .and_then(Value::as_array)
        .map(|a| a.iter().map(|v| v.as_f64().unwrap_or(0.0)).collect())
        .unwrap_or_else(|| vec![0.0; m]);
    if lower.len() != m {
        return Err(InputError::format(
            &meta_path,
            "activation_lower_bound has the wrong length",
        ));
    }
    let muscles = (0..m)
        .map(|i| {
            if !(fmax[i] > 0.0) {
                return Err(InputError::format(
                    src.path("Fmax.npy"),
                    format!("muscle '{}' has max force {} N", muscle_names[i], fmax[i]),
                ));
            }
            Ok(Muscle {
                name: muscle_names[i].clone(),
                class: classes.get(i).cloned().unwrap_or_default(),
                max_force_n: fmax[i],
                min_activation: lower[i],
                max_activation: 1.0,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut reserves = Vec::new();
    if let Some(map) = so
        .and_then(|s| s.pointer("/reserves/reserve_optimal_force"))
        .and_then(Value::as_object)
    {
        for (coord, of) in map {
            let idx = coord_names.iter().position(|c| c == coord).ok_or_else(|| {
                InputError::format(
                    &meta_path,
                    format!("reserve on unknown coordinate '{coord}'"),
                )
            })?;
            let optimal_force = of.as_f64().unwrap_or(f64::NAN);
            if !(optimal_force > 0.0) {
                return Err(InputError::format(
                    &meta_path,
                    format!("reserve '{coord}': bad optimal force"),
                ));
            }
            // The bundle exporter's SO ran with unbounded reserve controls.
            reserves.push(Reserve {
                name: format!("reserve_{coord}"),
                coord_idx: idx,
                optimal_force,
                min_control: f64::NEG_INFINITY,
                max_control: f64::INFINITY,
            });
        }
        reserves.sort_by_key(|r| r.coord_idx);
    }
    let joints = match meta.get("joints").and_then(Value::as_array) {
        Some(js) if !js.is_empty() => {
            let j = js.len();
            let f0 = src.optional_array("reaction_f0.npy", &[t, j, 6])?;
            let g = src.optional_array("reaction_G.npy", &[t, j, 6, m])?;
            match (f0, g) {
                (Some(f0), Some(g)) => Some(JointMaps {
                    names: js
                        .iter()
                        .map(|v| {
                            v.get("joint")
                                .and_then(Value::as_str)
                                .unwrap_or("")
                                .to_string()
                        })
                        .collect(),
                    child_bodies: js
                        .iter()
                        .map(|v| {
                            v.get("child_body")
                                .and_then(Value::as_str)
                                .unwrap_or("")
                                .to_string()
                        })
                        .collect(),
                    f0,
                    g,
                }),
                _ => None,
            }
        }
        _ => None,
    };
    let reference_activation = src.optional_array("so_activation.npy", &[t, m])?;
    Ok(Inputs {
        source: src.path("").display().to_string(),
        times_s: times.data,
        coord_has_moment_arms: vec![true; n],
        coord_names,
        coord_is_root,
        muscles,
        reserves,
        moment_arms_m,
        tau,
        body_mass_kg: meta.get("body_mass_kg").and_then(Value::as_f64),
        joints,
        reference_activation,
    })
}
