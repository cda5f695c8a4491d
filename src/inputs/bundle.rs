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
            // Fmax.npy is per muscle; every other array starts with frames.
            let which = if name == "Fmax.npy" {
                format!("muscle {}", idx[0])
            } else {
                format!("frame {}", idx[0])
            };
            return Err(InputError::format(
                self.path(name),
                format!(
                    "non-finite value {} at index {:?} ({which})",
                    arr.data[i], idx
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
    let (n, m) = (coord_names.len(), muscle_names.len());
    refuse_duplicates(&meta_path, &muscle_names, &coord_names)?;
    let body_mass_kg = body_mass(&meta, &meta_path)?;
    let coord_is_root: Vec<bool> =
        bools(&meta, "coord_is_root", n, &meta_path)?.ok_or_else(|| {
            InputError::format(
                &meta_path,
                format!("key 'coord_is_root' missing (a list of {n} booleans)"),
            )
        })?;
    let constraints = read_constraints(&meta, &meta_path, &coord_names, &coord_is_root)?;
    let times = frame_times(src)?;
    let t = times.len();
    let moment_arms_m = src.array("B.npy", "moment arms", &[t, n, m])?;
    let tau = src.array("tau.npy", "generalized forces", &[t, n])?;
    let muscles = muscles(src, &meta, &meta_path, &muscle_names)?;
    check_muscle_dofs(
        &meta,
        &meta_path,
        &constraints.kind,
        &coord_is_root,
        &moment_arms_m,
        (t, n, m),
        &coord_names,
    )?;
    let mut notes = constraints.notes;
    let reserves = reserves(
        &meta,
        &meta_path,
        &coord_names,
        &constraints.kind,
        &mut notes,
    )?;
    let joints = joint_maps(src, &meta, t, m)?;
    let reference_activation = src.optional_array("so_activation.npy", &[t, m])?;
    let coord_translational = motion_types(&meta, &meta_path, n)?;
    let com_height_m = com_height(&meta, &meta_path)?;
    let recorded_checks = super::check::read_recorded(&meta, &meta_path)?;
    Ok(Inputs {
        source: src.path("").display().to_string(),
        times_s: times,
        coord_has_moment_arms: vec![true; n],
        coord_names,
        coord_is_root,
        coord_constraint: constraints.kind,
        muscles,
        reserves,
        moment_arms_m,
        tau,
        body_mass_kg,
        coord_translational,
        com_height_m,
        recorded_checks,
        joints,
        reference_activation,
        notes,
    })
}

/// `coord_motion_type`: absent (None), or one of rotational, translational
/// or coupled per coordinate.
fn motion_types(meta: &Value, meta_path: &Path, n: usize) -> Result<Option<Vec<bool>>, InputError> {
    if meta.get("coord_motion_type").is_none() {
        return Ok(None);
    }
    let types = strings(meta, "coord_motion_type", meta_path)?;
    if types.len() != n {
        return Err(InputError::format(
            meta_path,
            format!(
                "key 'coord_motion_type': {} entries for {n} coordinates",
                types.len()
            ),
        ));
    }
    types
        .iter()
        .enumerate()
        .map(|(i, t)| match t.as_str() {
            "translational" => Ok(true),
            "rotational" | "coupled" => Ok(false),
            other => Err(InputError::format(
                meta_path,
                format!("key 'coord_motion_type[{i}]': '{other}', expected rotational, translational or coupled"),
            )),
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// `com_height_m`: absent or null, or a positive finite height.
fn com_height(meta: &Value, meta_path: &Path) -> Result<Option<f64>, InputError> {
    match meta.get("com_height_m") {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_f64() {
            Some(h) if h.is_finite() && h > 0.0 => Ok(Some(h)),
            _ => Err(InputError::format(
                meta_path,
                format!("key 'com_height_m': {v}, expected a positive height in m"),
            )),
        },
    }
}

/// A name twice in `muscle_names` or `coord_names` is an error naming both entries.
fn refuse_duplicates(
    meta_path: &Path,
    muscle_names: &[String],
    coord_names: &[String],
) -> Result<(), InputError> {
    for (key, names) in [("muscle_names", muscle_names), ("coord_names", coord_names)] {
        refuse_duplicate_names(meta_path, key, names)?;
    }
    Ok(())
}

/// Names become CSV headers and file names: unique, and without `,`, `"`,
/// `/` or control characters.
fn refuse_duplicate_names(meta_path: &Path, key: &str, names: &[String]) -> Result<(), InputError> {
    for (i, a) in names.iter().enumerate() {
        if a.is_empty()
            || a.chars()
                .any(|c| c == ',' || c == '"' || c == '/' || c.is_control())
        {
            return Err(InputError::format(
                meta_path,
                format!("key '{key}'[{i}]: {a:?} is empty or has a comma, quote, slash or control character"),
            ));
        }
    }
    {
        for (i, a) in names.iter().enumerate() {
            if let Some(j) = names[..i].iter().position(|b| b == a) {
                return Err(InputError::format(
                    meta_path,
                    format!("key '{key}': '{a}' appears twice (entries {j} and {i})"),
                ));
            }
        }
    }
    Ok(())
}

/// `body_mass_kg`: absent or null, or a positive mass.
fn body_mass(meta: &Value, meta_path: &Path) -> Result<Option<f64>, InputError> {
    Ok(match meta.get("body_mass_kg") {
        None | Some(Value::Null) => None,
        Some(v) => match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => Some(x),
            _ => {
                return Err(InputError::format(
                    meta_path,
                    format!("key 'body_mass_kg': {v} is not a positive mass in kg"),
                ))
            }
        },
    })
}

/// `times.npy`: a non-empty, finite, strictly increasing 1-D array (s).
fn frame_times(src: &BundleSource) -> Result<Vec<f64>, InputError> {
    let times_bytes = src.required("times.npy", "frame times")?;
    let times = npy::parse(&times_bytes, &src.path("times.npy"))?;
    if times.shape.len() != 1 || times.shape[0] == 0 {
        return Err(InputError::format(
            src.path("times.npy"),
            "expected a non-empty 1-D array",
        ));
    }
    for (i, w) in times.data.windows(2).enumerate() {
        if !(w[1] > w[0]) {
            return Err(InputError::format(
                src.path("times.npy"),
                format!(
                    "frame times must be finite and strictly increasing: frame {} is {} s after {} s",
                    i + 1,
                    w[1],
                    w[0]
                ),
            ));
        }
    }
    if let Some(i) = times.data.iter().position(|v| !v.is_finite()) {
        return Err(InputError::format(
            src.path("times.npy"),
            format!("frame {i}: time {} is not finite", times.data[i]),
        ));
    }
    Ok(times.data)
}

/// The muscles: names, classes, max forces (`Fmax.npy`, or a
/// `max_isometric_force_n` list in meta.json as the built-in example has)
/// and the SO lower activation bounds.
fn muscles(
    src: &BundleSource,
    meta: &Value,
    meta_path: &Path,
    muscle_names: &[String],
) -> Result<Vec<Muscle>, InputError> {
    let m = muscle_names.len();
    let classes =
        strings(meta, "muscle_class", meta_path).unwrap_or_else(|_| vec![String::new(); m]);
    let fmax = match meta.get("max_isometric_force_n").and_then(Value::as_array) {
        Some(a) if src.read("Fmax.npy")?.is_none() => {
            let v = numbers(a, "max_isometric_force_n", meta_path)?;
            if v.len() != m {
                return Err(InputError::format(
                    meta_path,
                    "max_isometric_force_n has the wrong length",
                ));
            }
            v
        }
        _ => src.array("Fmax.npy", "max isometric forces", &[m])?,
    };
    let so = meta.get("static_optimization");
    let key = "static_optimization.reserves.activation_lower_bound";
    let lower: Vec<f64> = match so.and_then(|s| s.pointer("/reserves/activation_lower_bound")) {
        None => vec![0.0; m],
        Some(Value::Array(a)) => numbers(a, key, meta_path)?,
        Some(v) => {
            return Err(InputError::format(
                meta_path,
                format!("key '{key}': {v} is not a list of {m} numbers"),
            ))
        }
    };
    if lower.len() != m {
        return Err(InputError::format(
            meta_path,
            "activation_lower_bound has the wrong length",
        ));
    }
    (0..m)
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
        .collect()
}

/// The SO reserves (`static_optimization.reserves.reserve_optimal_force`),
/// sorted by coordinate; those on locked or dependent coordinates noted and dropped.
fn reserves(
    meta: &Value,
    meta_path: &Path,
    coord_names: &[String],
    kind: &[Option<String>],
    notes: &mut Vec<String>,
) -> Result<Vec<Reserve>, InputError> {
    let so = meta.get("static_optimization");
    let mut reserves = Vec::new();
    if let Some(map) = so
        .and_then(|s| s.pointer("/reserves/reserve_optimal_force"))
        .and_then(Value::as_object)
    {
        for (coord, of) in map {
            let idx = coord_names.iter().position(|c| c == coord).ok_or_else(|| {
                InputError::format(
                    meta_path,
                    format!("reserve on unknown coordinate '{coord}'"),
                )
            })?;
            let optimal_force = of.as_f64().unwrap_or(f64::NAN);
            if !(optimal_force > 0.0) {
                return Err(InputError::format(
                    meta_path,
                    format!("reserve '{coord}': bad optimal force"),
                ));
            }
            if let Some(why) = &kind[idx] {
                notes.push(format!(
                    "reserve on coordinate '{coord}' ignored: the coordinate is {why}"
                ));
                continue;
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
    Ok(reserves)
}

/// Joint-reaction maps when `joints` lists joints and both arrays exist.
fn joint_maps(
    src: &BundleSource,
    meta: &Value,
    t: usize,
    m: usize,
) -> Result<Option<JointMaps>, InputError> {
    Ok(match meta.get("joints").and_then(Value::as_array) {
        Some(js) if !js.is_empty() => {
            let j = js.len();
            let f0 = src.optional_array("reaction_f0.npy", &[t, j, 6])?;
            let g = src.optional_array("reaction_G.npy", &[t, j, 6, m])?;
            let names: Vec<String> = js
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    v.get("joint")
                        .and_then(Value::as_str)
                        .map(String::from)
                        .ok_or_else(|| {
                            InputError::format(
                                src.path("meta.json"),
                                format!("key 'joints'[{i}].joint: missing or not a string"),
                            )
                        })
                })
                .collect::<Result<_, _>>()?;
            refuse_duplicate_names(&src.path("meta.json"), "joints", &names)?;
            let f0_missing = f0.is_none();
            match (f0, g) {
                (Some(_), None) | (None, Some(_)) => {
                    let missing = if f0_missing {
                        "reaction_f0.npy"
                    } else {
                        "reaction_G.npy"
                    };
                    return Err(InputError::format(
                        src.path(missing),
                        "missing: 'joints' lists reaction maps and the bundle has only one of \
                         reaction_f0.npy and reaction_G.npy",
                    ));
                }
                (Some(f0), Some(g)) => Some(JointMaps {
                    names,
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
    })
}

struct BundleConstraints {
    /// Per coordinate: why it is no equilibrium row (locked / dependent).
    kind: Vec<Option<String>>,
    notes: Vec<String>,
}

/// Every entry a JSON number (not a string, null or bool read as one).
fn numbers(a: &[Value], key: &str, path: &Path) -> Result<Vec<f64>, InputError> {
    a.iter()
        .enumerate()
        .map(|(i, v)| {
            v.as_f64().ok_or_else(|| {
                InputError::format(path, format!("key '{key}'[{i}]: {v} is not a number"))
            })
        })
        .collect()
}

fn bools(meta: &Value, key: &str, n: usize, path: &Path) -> Result<Option<Vec<bool>>, InputError> {
    match meta.get(key) {
        None => Ok(None),
        Some(v) => v
            .as_array()
            .filter(|a| a.len() == n)
            .and_then(|a| a.iter().map(Value::as_bool).collect::<Option<Vec<_>>>())
            .map(Some)
            .ok_or_else(|| {
                InputError::format(path, format!("key '{key}' is not a list of {n} booleans"))
            }),
    }
}

/// `coord_locked`, `coord_constrained`, `coupler_constraints`,
/// `tau_projected_onto_independent_coords` and `ignored_constraints`. A bundle
/// without them keeps every non-root coordinate as a candidate row.
fn read_constraints(
    meta: &Value,
    path: &Path,
    names: &[String],
    root: &[bool],
) -> Result<BundleConstraints, InputError> {
    let n = names.len();
    let err = |m: String| InputError::format(path, m);
    let locked = bools(meta, "coord_locked", n, path)?.unwrap_or_else(|| vec![false; n]);
    let constrained = bools(meta, "coord_constrained", n, path)?.unwrap_or_else(|| vec![false; n]);
    let mut kind: Vec<Option<String>> = vec![None; n];
    let mut notes = Vec::new();
    read_couplers(meta, path, names, root, &mut kind)?;
    notes.extend(ignored_constraints_note(meta, path)?);
    for c in 0..n {
        if locked[c] {
            kind[c] = Some("locked".into());
        } else if constrained[c] && kind[c].is_none() {
            return Err(err(format!(
                "coordinate '{}' is constrained (key 'coord_constrained') but neither locked nor the dependent of a coupler constraint",
                names[c]
            )));
        }
    }
    let excluded: Vec<&str> = (0..n)
        .filter(|&c| kind[c].is_some())
        .map(|c| names[c].as_str())
        .collect();
    if !excluded.is_empty() {
        notes.push(format!(
            "locked or dependent coordinates, no equilibrium rows: {}",
            excluded.join(", ")
        ));
    }
    Ok(BundleConstraints { kind, notes })
}

/// The coupler constraints: each names known coordinates, its dependent is
/// not a root coordinate and becomes no equilibrium row (`kind`); with any
/// coupler the bundle must say tau is projected.
fn read_couplers(
    meta: &Value,
    path: &Path,
    names: &[String],
    root: &[bool],
    kind: &mut [Option<String>],
) -> Result<(), InputError> {
    let err = |m: String| InputError::format(path, m);
    let couplers = match meta.get("coupler_constraints") {
        None => Vec::new(),
        Some(Value::Array(a)) => a.clone(),
        Some(_) => return Err(err("key 'coupler_constraints' is not a list".into())),
    };
    for (k, c) in couplers.iter().enumerate() {
        let key = format!("coupler_constraints[{k}]");
        let dep = c
            .get("dependent")
            .and_then(Value::as_str)
            .ok_or_else(|| err(format!("key '{key}.dependent' missing or not a string")))?;
        let ind: Vec<&str> = c
            .get("independent")
            .and_then(Value::as_array)
            .and_then(|a| a.iter().map(Value::as_str).collect())
            .ok_or_else(|| {
                err(format!(
                    "key '{key}.independent' missing or not a list of strings"
                ))
            })?;
        for name in ind.iter().chain(std::iter::once(&dep)) {
            if !names.iter().any(|x| x == name) {
                return Err(err(format!(
                    "key '{key}' names unknown coordinate '{name}'"
                )));
            }
        }
        let d = names.iter().position(|x| x == dep).expect("checked");
        if root[d] {
            return Err(err(format!(
                "key '{key}': dependent coordinate '{dep}' belongs to the root joint"
            )));
        }
        kind[d] = Some(format!(
            "dependent on {} (coupler constraint)",
            ind.join(", ")
        ));
    }
    if !couplers.is_empty()
        && meta
            .get("tau_projected_onto_independent_coords")
            .and_then(Value::as_bool)
            != Some(true)
    {
        return Err(err(
            "the bundle has coupler constraints but 'tau_projected_onto_independent_coords' is not true: \
             the dependent coordinates' forces are not in the independent rows; re-export it with tools/opensim_export"
                .into(),
        ));
    }
    Ok(())
}

/// The note on `ignored_constraints` (constraints the model does not enforce).
fn ignored_constraints_note(meta: &Value, path: &Path) -> Result<Option<String>, InputError> {
    let err = |m: String| InputError::format(path, m);
    // The exporter lists here the constraints that are not enforced in the model.
    match meta.get("ignored_constraints") {
        None => {}
        Some(Value::Array(a)) => {
            let names: Option<Vec<&str>> = a.iter().map(Value::as_str).collect();
            let names = names
                .ok_or_else(|| err("key 'ignored_constraints' is not a list of names".into()))?;
            if !names.is_empty() {
                return Ok(Some(format!(
                    "constraints not enforced in the model, not modelled (key 'ignored_constraints'): {}",
                    names.join(", ")
                )));
            }
        }
        Some(_) => {
            return Err(err(
                "key 'ignored_constraints' is not a list of names".into()
            ))
        }
    }
    Ok(None)
}

/// The exporter's `muscle_dofs` must be what this reader derives: not root,
/// not locked or dependent, and crossed by some muscle (max |B| > 1e-5 m, the
/// exporter's documented threshold).
fn check_muscle_dofs(
    meta: &Value,
    path: &Path,
    kind: &[Option<String>],
    root: &[bool],
    b: &[f64],
    (t, n, m): (usize, usize, usize),
    names: &[String],
) -> Result<(), InputError> {
    let Some(v) = meta.get("muscle_dofs") else {
        return Ok(());
    };
    let listed: Vec<usize> = v
        .as_array()
        .and_then(|a| {
            a.iter()
                .map(|x| x.as_u64().map(|u| u as usize))
                .collect::<Option<Vec<_>>>()
        })
        .filter(|l| l.iter().all(|&i| i < n))
        .ok_or_else(|| {
            InputError::format(
                path,
                format!("key 'muscle_dofs' is not a list of coordinate indices below {n}"),
            )
        })?;
    const EXPORT_THRESHOLD_M: f64 = 1e-5;
    let derived: Vec<usize> = (0..n)
        .filter(|&c| !root[c] && kind[c].is_none())
        .filter(|&c| {
            (0..t).any(|f| (0..m).any(|i| b[(f * n + c) * m + i].abs() > EXPORT_THRESHOLD_M))
        })
        .collect();
    if listed != derived {
        let show = |l: &[usize]| {
            l.iter()
                .map(|&i| names[i].as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        return Err(InputError::format(
            path,
            format!(
                "key 'muscle_dofs' lists [{}], but the free coordinates crossed by a muscle are [{}]",
                show(&listed),
                show(&derived)
            ),
        ));
    }
    Ok(())
}
