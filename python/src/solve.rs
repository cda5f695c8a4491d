//! `solve`: J_act, LP ranges and statuses per frame (and the joint-load
//! solutions when the config has `[joint_load]`).

use crate::problem::Problem;
use crate::py_err;
use musclespace::pipeline::{self, SolveOutcome};
use musclespace::progress::ProgressMode;
use numpy::ndarray::{Array1, Array2};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Rows of `rows` (each `width` long) as a frames × width array.
fn table<'py>(
    py: Python<'py>,
    rows: impl Iterator<Item = Vec<f64>>,
    width: usize,
) -> Bound<'py, PyAny> {
    let flat: Vec<f64> = rows.flatten().collect();
    let n = flat.len() / width.max(1);
    Array2::from_shape_vec((n, width), flat)
        .expect("rows of equal width")
        .into_pyarray(py)
        .into_any()
}

/// Positions to solve: all, or the given ones (ascending, distinct).
pub(crate) fn positions(p: &Problem, frames: Option<Vec<usize>>) -> Vec<usize> {
    frames.unwrap_or_else(|| (0..p.spec.frames.len()).collect())
}

fn references<'py>(py: Python<'py>, d: &Bound<'py, PyDict>, out: &SolveOutcome) -> PyResult<()> {
    let (na, m) = (out.spec.n_actuators(), out.spec.n_muscles());
    let s = &out.solutions;
    d.set_item("frame_indices", out.spec.frames.clone())?;
    d.set_item(
        "times_s",
        Array1::from_iter(s.iter().map(|x| x.time_s)).into_pyarray(py),
    )?;
    d.set_item(
        "status",
        s.iter().map(|x| x.status.name()).collect::<Vec<_>>(),
    )?;
    let detail: Vec<String> = s
        .iter()
        .map(|x| serde_json::to_string(&x.status).unwrap_or_default())
        .collect();
    d.set_item("status_detail", detail)?;
    d.set_item(
        "activation",
        table(py, s.iter().map(|x| x.activation.clone()), na),
    )?;
    d.set_item("lo", table(py, s.iter().map(|x| x.lo.clone()), na))?;
    d.set_item("hi", table(py, s.iter().map(|x| x.hi.clone()), na))?;
    d.set_item(
        "range_min",
        table(py, s.iter().map(|x| x.range_min.clone()), m),
    )?;
    d.set_item(
        "range_max",
        table(py, s.iter().map(|x| x.range_max.clone()), m),
    )?;
    let eq = Array1::from_iter(s.iter().map(|x| x.equilibrium_error));
    d.set_item("equilibrium_error", eq.into_pyarray(py))?;
    d.set_item("actuator_names", out.spec.actuator_names())?;
    d.set_item("muscle_names", out.spec.muscle_names.clone())?;
    Ok(())
}

/// `{label: {"activation": frames × actuators, "status": [...],
/// "force_n": {joint: frames}}}` for J_act, J_F<joint> and J_Fmatch.
fn joint_loads<'py>(py: Python<'py>, out: &SolveOutcome) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let Some(jo) = &out.joint_load else {
        return Ok(d);
    };
    let na = out.spec.n_actuators();
    for s in &jo.solutions {
        let e = PyDict::new(py);
        e.set_item("activation", table(py, s.x.iter().cloned(), na))?;
        let st: Vec<String> = s
            .status
            .iter()
            .map(musclespace::files::joint_load::status_label)
            .collect();
        e.set_item("status", st)?;
        let f = PyDict::new(py);
        for j in &jo.report {
            let v = (0..s.x.len()).map(|k| j.magnitude(s, k));
            f.set_item(&j.name, Array1::from_iter(v).into_pyarray(py))?;
        }
        e.set_item("force_n", f)?;
        d.set_item(&s.label, e)?;
    }
    Ok(d)
}

/// Solves the deterministic references of `problem` as `musclespace solve`
/// does. `frames`: positions into `problem.frame_indices` (default: all;
/// the joint-load solutions need all). Infeasible frames are a status
/// (`"infeasible"`, details in `status_detail`), their rows NaN. Returns a
/// dict of numpy arrays: `activation`, `lo`, `hi` (frames × actuators),
/// `range_min`, `range_max` (frames × muscles), `times_s`,
/// `equilibrium_error`, `status`, and `joint_load` (see the README).
#[pyfunction]
#[pyo3(signature = (problem, frames=None, threads=None))]
pub fn solve<'py>(
    py: Python<'py>,
    problem: &Problem,
    frames: Option<Vec<usize>>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let pool = crate::pool(threads)?;
    let all = frames.is_none();
    let pos = positions(problem, frames);
    let spec = pipeline::SolveSpec::new(&problem.lc);
    let out = py
        .detach(|| {
            pool.install(|| {
                if all {
                    pipeline::solve_loaded(&spec, problem.loaded(), ProgressMode::None)
                } else {
                    pipeline::sample::solve_frames_loaded(&spec, problem.loaded(), &pos)
                }
            })
        })
        .map_err(py_err)?;
    let d = PyDict::new(py);
    references(py, &d, &out)?;
    d.set_item("joint_load", joint_loads(py, &out)?)?;
    if let Some(jo) = &out.joint_load {
        d.set_item("body_weight_n", jo.body_weight_n)?;
    }
    d.set_item("notes", out.inputs.notes.clone())?;
    d.set_item("input_checks", checks_json(&out.checks))?;
    Ok(d)
}

fn checks_json(checks: &[musclespace::checks::Check]) -> String {
    serde_json::to_string(checks).expect("checks serialise")
}

/// The input checks of a config (`musclespace solve`'s `input_checks`):
/// solves every frame and returns the checks as a JSON list of
/// `{name, status, value, limit, unit, message, frames, source}`.
#[pyfunction]
#[pyo3(signature = (config, threads=None))]
pub fn input_checks(
    py: Python<'_>,
    config: std::path::PathBuf,
    threads: Option<usize>,
) -> PyResult<String> {
    let pool = crate::pool(threads)?;
    let out = py
        .detach(|| {
            pool.install(|| {
                let lc = musclespace::config::LoadedConfig::load(&config)?;
                pipeline::solve(&pipeline::SolveSpec::new(&lc), ProgressMode::None)
            })
        })
        .map_err(py_err)?;
    Ok(checks_json(&out.checks))
}
