//! `load`: a config, a bundle folder or OpenSim files → [`Problem`].

use crate::py_err;
use musclespace::config::{LoadedConfig, Overrides};
use musclespace::inputs::Inputs;
use musclespace::problem::ProblemSpec;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

/// A loaded problem: the config (with its inputs) and the per-frame
/// equilibrium it defines, read by the CLI's readers.
#[pyclass(module = "musclespace", frozen)]
pub struct Problem {
    pub(crate) lc: LoadedConfig,
    pub(crate) inputs: Inputs,
    pub(crate) spec: ProblemSpec,
}

impl Problem {
    pub(crate) fn from_config(lc: LoadedConfig) -> musclespace::error::Result<Problem> {
        let (inputs, spec) = musclespace::load::problem(&lc)?;
        Ok(Problem { lc, inputs, spec })
    }

    /// The inputs and problem read at `load`, for every call on this
    /// problem (no call reads the input files again).
    pub(crate) fn loaded(&self) -> (Inputs, ProblemSpec) {
        (self.inputs.clone(), self.spec.clone())
    }

    /// The same config with `[table] key = value` set for every pair
    /// ([`Overrides`], so the CLI's validation applies and errors name the
    /// key as a file would).
    pub(crate) fn with_keys(
        &self,
        table: &str,
        keys: Vec<(&str, toml::Value)>,
    ) -> musclespace::error::Result<LoadedConfig> {
        let o = keys
            .into_iter()
            .fold(Overrides::new(), |o, (k, v)| o.set(table, k, v));
        Ok(self.lc.with_overrides(&o)?)
    }
}

impl Problem {
    fn map(&self, k: usize, joint: &str) -> PyResult<musclespace::inputs::JointMap> {
        let jm = self.inputs.joints.as_ref().ok_or_else(|| {
            PyValueError::new_err(format!(
                "{}: the inputs have no joint-reaction maps",
                self.inputs.source
            ))
        })?;
        let j = jm.joint(joint).ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown joint '{joint}' (the inputs have {})",
                jm.names.join(", ")
            ))
        })?;
        let f = *self.spec.frames.get(k).ok_or_else(|| {
            PyValueError::new_err(format!(
                "frame position {k} is outside the problem's {} frames",
                self.spec.frames.len()
            ))
        })?;
        Ok(jm.frame_map(f, j, self.inputs.n_muscles(), &self.spec.muscle_idx))
    }
}

fn path_str(p: &Path) -> musclespace::error::Result<String> {
    let abs = std::path::absolute(p)?;
    Ok(abs.to_string_lossy().into_owned())
}

/// The TOML text and the path messages name, for each way of naming inputs.
fn config_text(
    path: Option<&Path>,
    opensim: [Option<&Path>; 4],
) -> musclespace::error::Result<(String, PathBuf, PathBuf)> {
    let here = std::env::current_dir()?;
    let [model, id, ma, kin] = opensim;
    match (path, model) {
        (Some(_), Some(_)) => musclespace::bail!("give either a path or model=..., not both"),
        (Some(p), None) if p.is_dir() => Ok((
            format!("[inputs]\nbundle = {:?}\n", path_str(p)?),
            p.join("meta.json"),
            here,
        )),
        (Some(p), None) => {
            // The CLI's reader, so a missing or malformed file is its ConfigError.
            let lc = LoadedConfig::load(p)?;
            Ok((lc.text, lc.path, lc.base_dir))
        }
        (None, Some(m)) => {
            let mut t = format!("[inputs]\nmodel = {:?}\n", path_str(m)?);
            for (key, v) in [
                ("inverse_dynamics", id),
                ("moment_arms", ma),
                ("kinematics", kin),
            ] {
                if let Some(v) = v {
                    t += &format!("{key} = {:?}\n", path_str(v)?);
                }
            }
            Ok((t, m.to_path_buf(), here))
        }
        (None, None) => Ok((
            musclespace::example::EXAMPLE_CONFIG.to_string(),
            PathBuf::from("builtin:configs/example.toml"),
            here,
        )),
    }
}

/// Loads a problem. `path`: a config (`.toml`) or a bundle folder; or
/// `model=` with `inverse_dynamics=`, `moment_arms=` (and `kinematics=`)
/// for OpenSim results; neither: the built-in example. `config`: TOML text
/// whose tables are added to or replace those of the config (e.g.
/// `'[problem]\nmuscles = ["*_r"]'`). Raises ConfigError or InputError
/// with the CLI's messages.
#[pyfunction]
#[pyo3(signature = (path=None, *, model=None, inverse_dynamics=None, moment_arms=None, kinematics=None, config=None))]
pub fn load(
    py: Python<'_>,
    path: Option<PathBuf>,
    model: Option<PathBuf>,
    inverse_dynamics: Option<PathBuf>,
    moment_arms: Option<PathBuf>,
    kinematics: Option<PathBuf>,
    config: Option<&str>,
) -> PyResult<Problem> {
    let paths = [
        model.as_deref(),
        inverse_dynamics.as_deref(),
        moment_arms.as_deref(),
        kinematics.as_deref(),
    ];
    let (mut text, cfg_path, base) = config_text(path.as_deref(), paths).map_err(py_err)?;
    if let Some(extra) = config {
        let mut doc: toml::Table =
            toml::from_str(&text).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let add: toml::Table =
            toml::from_str(extra).map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
        for (k, v) in add {
            match (doc.get_mut(&k), v) {
                (Some(toml::Value::Table(t)), toml::Value::Table(a)) => t.extend(a),
                (_, v) => {
                    doc.insert(k, v);
                }
            }
        }
        text = toml::to_string(&doc).map_err(|e| PyValueError::new_err(e.to_string()))?;
    }
    py.detach(|| {
        let lc = LoadedConfig::from_str(&text, &cfg_path, &base)?;
        Problem::from_config(lc)
    })
    .map_err(py_err)
}

fn arr1(py: Python<'_>, v: Vec<f64>) -> Bound<'_, PyArray1<f64>> {
    Array1::from(v).into_pyarray(py)
}

#[pymethods]
impl Problem {
    /// The config as TOML text (what a sample file stores).
    #[getter]
    fn config_toml(&self) -> &str {
        &self.lc.text
    }
    /// Where the inputs came from.
    #[getter]
    fn source(&self) -> &str {
        &self.inputs.source
    }
    /// Input frame index of each problem frame (the frames `[frames]` selects).
    #[getter]
    fn frame_indices(&self) -> Vec<usize> {
        self.spec.frames.clone()
    }
    /// Time of each problem frame, s.
    #[getter]
    fn times_s<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arr1(
            py,
            self.spec
                .frames
                .iter()
                .map(|&f| self.inputs.times_s[f])
                .collect(),
        )
    }
    #[getter]
    fn muscle_names(&self) -> Vec<String> {
        self.spec.muscle_names.clone()
    }
    /// Muscles then reserves: the columns of every activation array.
    #[getter]
    fn actuator_names(&self) -> Vec<String> {
        self.spec.actuator_names()
    }
    /// The equilibrium coordinates (rows of `A`).
    #[getter]
    fn coordinate_names(&self) -> Vec<String> {
        self.spec.coord_names.clone()
    }
    /// Max isometric force of each muscle, reserve optimal force, N.
    #[getter]
    fn max_force_n<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        arr1(py, self.spec.max_force_n.clone())
    }
    #[getter]
    fn body_mass_kg(&self) -> Option<f64> {
        self.inputs.body_mass_kg
    }
    /// Joints with reaction maps.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.inputs
            .joints
            .as_ref()
            .map_or(Vec::new(), |j| j.names.clone())
    }
    /// How the readers interpreted the inputs (the CLI's `note:` lines).
    #[getter]
    fn notes(&self) -> Vec<String> {
        self.inputs.notes.clone()
    }
    /// The inputs' moment arms, m: frames × coordinates × muscles, over
    /// every input frame, coordinate and muscle (names: `input_*`).
    #[getter]
    fn input_moment_arms_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let i = &self.inputs;
        let shape = (i.n_frames(), i.n_coords(), i.n_muscles());
        let a = Array3::from_shape_vec(shape, i.moment_arms_m.clone())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
    #[getter]
    fn input_coordinate_names(&self) -> Vec<String> {
        self.inputs.coord_names.clone()
    }
    #[getter]
    fn input_muscle_names(&self) -> Vec<String> {
        self.inputs.muscles.iter().map(|m| m.name.clone()).collect()
    }
    /// `(A, b)` of problem frame `k`: `A x = b` with `A` coordinates ×
    /// actuators (N·m per unit activation) and `b` the torques less the
    /// root residuals' share, N·m.
    fn equilibrium<'py>(
        &self,
        py: Python<'py>,
        k: usize,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        if k >= self.spec.frames.len() {
            return Err(PyValueError::new_err(format!(
                "frame position {k} is outside the problem's {} frames",
                self.spec.frames.len()
            )));
        }
        let mut one = self.spec.clone();
        one.frames = vec![self.spec.frames[k]];
        let fd = musclespace::static_opt::frame_data(&one, &self.inputs).remove(0);
        let a = Array2::from_shape_vec((fd.n_rows, fd.n_cols), fd.a)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((a.into_pyarray(py), arr1(py, fd.b)))
    }
    /// `(f0, G)` of `joint` at problem frame `k`: the contact force is
    /// `f0 + G @ (a[:m] * max_force_n[:m])`, N (f0: 3; G: 3 × muscles, N
    /// per N of muscle force; m muscles).
    fn joint_map<'py>(
        &self,
        py: Python<'py>,
        k: usize,
        joint: &str,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let map = self.map(k, joint)?;
        let g = Array2::from_shape_vec((3, self.spec.n_muscles()), map.g)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((arr1(py, map.f0.to_vec()), g.into_pyarray(py)))
    }
    /// Contact-force magnitude of `joint`, N, for `draws` (frames ×
    /// draws × actuators, as `sample` returns for `frames`, default all):
    /// frames × draws, NaN where a draw is NaN. The reducers' arithmetic,
    /// as in the reduced joint-force tables.
    #[pyo3(signature = (draws, joint, frames=None))]
    fn joint_force_n<'py>(
        &self,
        py: Python<'py>,
        draws: numpy::PyReadonlyArray3<'py, f64>,
        joint: &str,
        frames: Option<Vec<usize>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let d = draws.as_array();
        let pos = crate::solve::positions(self, frames);
        let (nf, nd, na) = d.dim();
        if nf != pos.len() || na != self.spec.n_actuators() {
            return Err(PyValueError::new_err(format!(
                "draws are {nf} × {nd} × {na}; expected {} frames × draws × {} actuators",
                pos.len(),
                self.spec.n_actuators()
            )));
        }
        let m = self.spec.n_muscles();
        let mut out = Array2::<f64>::zeros((nf, nd));
        for (i, &k) in pos.iter().enumerate() {
            let map = self.map(k, joint)?;
            let gs: Vec<f64> = map
                .g
                .iter()
                .enumerate()
                .map(|(c, g)| g * self.spec.max_force_n[c % m])
                .collect();
            for r in 0..nd {
                let a: Vec<f64> = (0..m).map(|c| d[[i, r, c]]).collect();
                let f = musclespace::reducers::joint_force_kernel(&map.f0, &gs, &a);
                out[[i, r]] = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
            }
        }
        Ok(out.into_pyarray(py))
    }
    fn __len__(&self) -> usize {
        self.spec.frames.len()
    }
    fn __repr__(&self) -> String {
        format!(
            "Problem({} frames, {} muscles, {} reserves, {} coordinates; {})",
            self.spec.frames.len(),
            self.spec.n_muscles(),
            self.spec.reserves.len(),
            self.spec.n_rows(),
            self.inputs.source
        )
    }
}
