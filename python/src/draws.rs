//! `sample`, `iter_samples` and `read_samples`: draws as numpy arrays.

use crate::problem::Problem;
use crate::py_err;
use crate::solve::positions;
use musclespace::config::LoadedConfig;
use musclespace::error::Result;
use musclespace::pipeline::sample::{self as ps, DrawWriter, FrameRun, RunTargets};
use musclespace::pipeline::RunPlan;
use musclespace::progress::ProgressMode;
use musclespace::stream::{Precision, SampleReader as Reader};
use numpy::ndarray::{Array2, Array3};
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::HashMap;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Mutex;

/// The `[sampling]` keys a call may set, as `[sampling]` names them.
#[derive(Clone, Default)]
pub struct SamplingArgs {
    walk: Option<String>,
    n: Option<u64>,
    chains: Option<u32>,
    thin: Option<u64>,
    burn_in: Option<u64>,
    seed: Option<u64>,
    radius: Option<f64>,
}

impl SamplingArgs {
    /// `problem`'s config with these keys set; validated as a config file is.
    fn config(&self, p: &Problem) -> Result<LoadedConfig> {
        // A config value is a TOML integer (i64): a larger one is refused,
        // never wrapped to a negative number.
        for (k, v) in [
            ("samples_per_frame", self.n),
            ("thin", self.thin),
            ("burn_in", self.burn_in),
            ("seed", self.seed),
        ] {
            if let Some(v) = v.filter(|&v| v > i64::MAX as u64) {
                return Err(musclespace::config::ConfigError::Key {
                    path: "sample()".into(),
                    key: format!("sampling.{k}"),
                    msg: format!("{v} is above {} (the largest config integer)", i64::MAX),
                }
                .into());
            }
        }
        let int = |v: u64| toml::Value::Integer(v as i64);
        let keys: Vec<(&str, toml::Value)> = [
            ("walk", self.walk.clone().map(toml::Value::String)),
            ("samples_per_frame", self.n.map(int)),
            ("chains_per_frame", self.chains.map(|c| int(c as u64))),
            ("thin", self.thin.map(int)),
            ("burn_in", self.burn_in.map(int)),
            ("seed", self.seed.map(int)),
            ("radius", self.radius.map(toml::Value::Float)),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect();
        p.with_keys("sampling", keys)
    }

    /// The config, the frame positions and the thread pool of a call.
    fn setup(
        &self,
        p: &Problem,
        frames: Option<Vec<usize>>,
        threads: Option<usize>,
    ) -> PyResult<(LoadedConfig, Vec<usize>, rayon::ThreadPool)> {
        let lc = self.config(p).map_err(py_err)?;
        Ok((lc, positions(p, frames), crate::pool(threads)?))
    }
}

/// A frame's status after sampling: "sampled" or why it was skipped.
fn status_of(f: &FrameRun) -> String {
    match f {
        FrameRun::Sampled { .. } => "sampled".into(),
        FrameRun::Skipped(why) => why.to_string(),
    }
}

/// A `Problem`'s inputs and problem, read once: the keyword arguments set
/// `[sampling]` keys only, which neither depends on.
type Loaded = (
    musclespace::inputs::Inputs,
    musclespace::problem::ProblemSpec,
);

/// Runs the sampling of `positions` of `lc` into `writer`: the CLI's
/// path (`pipeline::sample`), so draws equal the stored ones.
fn run_into(
    lc: &LoadedConfig,
    loaded: Loaded,
    pos: &[usize],
    writer: &mut dyn DrawWriter,
) -> Result<Vec<FrameRun>> {
    let spec = RunPlan::from_config(lc, &Default::default())?;
    let solved = ps::solve_frames_loaded(&spec.solve(), loaded, pos)?;
    let targets = RunTargets {
        frames: None,
        reduction: None,
        writer: Some(writer),
        precision: lc.config.output.precision,
    };
    let c = spec.sampling().chains();
    Ok(ps::sample_chains(&spec, solved, ProgressMode::None, targets, 0..c)?.frames)
}

/// Draws at the stored precision: what a sample file holds.
fn stored(rows: &[f64], p: Precision) -> Vec<f64> {
    match p {
        Precision::F64 => rows.to_vec(),
        Precision::F32 => rows.iter().map(|&v| v as f32 as f64).collect(),
    }
}

/// Collects every (frame, chain)'s draws in step order.
struct Collect {
    precision: Precision,
    chains: HashMap<(usize, usize), Vec<f64>>,
}

impl DrawWriter for Collect {
    fn write_batch(&mut self, f: usize, c: usize, _first: u64, rows: &[f64]) -> Result<()> {
        self.chains
            .entry((f, c))
            .or_default()
            .extend(stored(rows, self.precision));
        Ok(())
    }
}

fn too_big(frames: usize, n: usize, na: usize) -> PyErr {
    pyo3::exceptions::PyMemoryError::new_err(format!(
        "sample(): {frames} frames x {n} draws x {na} actuators (about {:.1} GiB, twice while \
         sampling) do not fit in the memory this process may use; sample fewer frames or draws, \
         or stream them with iter_samples()",
        frames as f64 * n as f64 * na as f64 * 8.0 / (1u64 << 30) as f64
    ))
}

/// Samples `frames` (positions into `problem.frame_indices`; default all)
/// as `musclespace run` does, with any `[sampling]` key given here set in
/// the config (`n` = `samples_per_frame`, `chains` = `chains_per_frame`).
/// Returns a float64 array frames × n × actuators: chain 0's draws first,
/// each chain in step order, exactly the draws the CLI stores for the same
/// config and seed. Frames that were not sampled are NaN; with
/// `diagnostics=True` a dict with `status`, `walk`, `rhat`, `ess_bulk`,
/// `ess_tail` (frames × actuators), `mean_j` and `mean_distance_j_act` (per
/// frame) comes second. The GIL is released while sampling.
#[pyfunction]
#[pyo3(signature = (problem, frames=None, *, walk=None, n=None, chains=None, thin=None, burn_in=None, seed=None, radius=None, threads=None, diagnostics=false))]
#[allow(clippy::too_many_arguments)]
pub fn sample<'py>(
    py: Python<'py>,
    problem: &Problem,
    frames: Option<Vec<usize>>,
    walk: Option<String>,
    n: Option<u64>,
    chains: Option<u32>,
    thin: Option<u64>,
    burn_in: Option<u64>,
    seed: Option<u64>,
    radius: Option<f64>,
    threads: Option<usize>,
    diagnostics: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let args = SamplingArgs {
        walk,
        n,
        chains,
        thin,
        burn_in,
        seed,
        radius,
    };
    let (lc, pos, pool) = args.setup(problem, frames, threads)?;
    let plan = musclespace::pipeline::RunPlan::from_config(&lc, &Default::default())
        .map_err(|e| crate::py_err(e.into()))?;
    let s = plan.sampling();
    let na = problem.spec.n_actuators();
    let n = s.samples_per_frame() as usize;
    // Everything this call holds, reserved before sampling: a request past
    // the memory limit is a MemoryError, never an aborted interpreter.
    let mut sink = Collect {
        precision: lc.config.output.precision,
        chains: HashMap::new(),
    };
    let chains = s.chains() as usize;
    let per_chain = n.div_ceil(chains.max(1)).saturating_mul(na);
    // A position outside the frames is refused by the run itself.
    for &f in pos.iter().filter_map(|&p| problem.spec.frames.get(p)) {
        for c in 0..chains {
            let mut v = Vec::new();
            v.try_reserve_exact(per_chain)
                .map_err(|_| too_big(pos.len(), n, na))?;
            sink.chains.insert((f, c), v);
        }
    }
    let mut out: Vec<f64> = Vec::new();
    out.try_reserve_exact(pos.len().saturating_mul(n).saturating_mul(na))
        .map_err(|_| too_big(pos.len(), n, na))?;
    let runs = py
        .detach(|| pool.install(|| run_into(&lc, problem.loaded(), &pos, &mut sink)))
        .map_err(py_err)?;
    out.resize(pos.len() * n * na, f64::NAN);
    let mut a = Array3::from_shape_vec((pos.len(), n, na), out).expect("frames × n × actuators");
    for (i, &p) in pos.iter().enumerate() {
        let f = problem.spec.frames[p];
        let mut flat = Vec::with_capacity(n * na);
        for c in 0..s.chains() as usize {
            flat.extend(sink.chains.remove(&(f, c)).unwrap_or_default());
        }
        if flat.len() == n * na {
            a.index_axis_mut(numpy::ndarray::Axis(0), i)
                .assign(&Array2::from_shape_vec((n, na), flat).expect("n × actuators"));
        }
    }
    let arr = a.into_pyarray(py).into_any();
    if !diagnostics {
        return Ok(arr);
    }
    let d = diagnostics_dict(py, &runs, na)?;
    Ok((arr, d).into_pyobject(py)?.into_any())
}

fn diagnostics_dict<'py>(
    py: Python<'py>,
    runs: &[FrameRun],
    na: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("status", runs.iter().map(status_of).collect::<Vec<_>>())?;
    // The walk each frame ran (`auto` resolved), None for a skipped frame.
    let walks: Vec<Option<&str>> = runs
        .iter()
        .map(|r| match r {
            FrameRun::Sampled { walk, .. } => Some(walk.name()),
            FrameRun::Skipped(_) => None,
        })
        .collect();
    d.set_item("walk", walks)?;
    // Where each frame's draws sit (NaN for a skipped frame).
    let (js, ds): (Vec<f64>, Vec<f64>) = runs
        .iter()
        .map(|r| match r {
            FrameRun::Sampled {
                mean_j,
                mean_distance,
                ..
            } => (*mean_j, *mean_distance),
            FrameRun::Skipped(_) => (f64::NAN, f64::NAN),
        })
        .unzip();
    d.set_item("mean_j", js)?;
    d.set_item("mean_distance_j_act", ds)?;
    type Pick = fn(&musclespace_samplers::FrameDiagnostics) -> &Vec<f64>;
    let fields: [(&str, Pick); 3] = [
        ("rhat", |g| &g.rhat),
        ("ess_bulk", |g| &g.ess_bulk),
        ("ess_tail", |g| &g.ess_tail),
    ];
    for (name, pick) in fields {
        let mut a = Array2::<f64>::from_elem((runs.len(), na), f64::NAN);
        for (i, r) in runs.iter().enumerate() {
            if let FrameRun::Sampled { diagnostics, .. } = r {
                for (j, v) in pick(diagnostics).iter().enumerate().take(na) {
                    a[[i, j]] = *v;
                }
            }
        }
        d.set_item(name, a.into_pyarray(py))?;
    }
    Ok(d)
}

enum Msg {
    Batch(usize, usize, u64, Vec<f64>),
    End(Result<Vec<FrameRun>>),
}

/// Hands batches to the iterator; a dropped iterator stops the chains.
struct Channel {
    tx: SyncSender<Msg>,
    precision: Precision,
}

impl DrawWriter for Channel {
    fn write_batch(&mut self, f: usize, c: usize, first: u64, rows: &[f64]) -> Result<()> {
        self.tx
            .send(Msg::Batch(f, c, first, stored(rows, self.precision)))
            .map_err(|_| musclespace::err!("the Python iterator was closed"))
    }
}

/// Batches of draws as sampling produces them: `(frame_idx, chain_idx,
/// first_step, draws)` with `draws` a rows × actuators float64 array, in the
/// order a sample file stores them. Memory stays bounded whatever `n`:
/// chains wait while the consumer is behind. After the last batch,
/// `status` holds each frame's status.
#[pyclass(module = "musclespace")]
pub struct SampleIter {
    rx: std::sync::Arc<Mutex<Receiver<Msg>>>,
    n_cols: usize,
    #[pyo3(get)]
    status: Option<Vec<String>>,
}

#[pymethods]
impl SampleIter {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }
    fn __next__<'py>(mut slf: PyRefMut<'py, Self>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let py = slf.py();
        let rx = std::sync::Arc::clone(&slf.rx);
        let msg = py.detach(move || match rx.lock() {
            Ok(rx) => rx.recv().ok(),
            Err(_) => None,
        });
        match msg {
            Some(Msg::Batch(f, c, first, rows)) => {
                let n = rows.len() / slf.n_cols.max(1);
                let a = Array2::from_shape_vec((n, slf.n_cols), rows).expect("rows × actuators");
                let t = (f, c, first, a.into_pyarray(py));
                Ok(Some(t.into_pyobject(py)?.into_any()))
            }
            Some(Msg::End(Ok(runs))) => {
                slf.status = Some(runs.iter().map(status_of).collect());
                Ok(None)
            }
            Some(Msg::End(Err(e))) => Err(py_err(e)),
            // The sampling thread is gone (ended earlier, or panicked).
            None if slf.status.is_some() => Ok(None),
            None => Err(crate::MusclespaceError::new_err(
                "the sampling thread stopped without a result",
            )),
        }
    }
}

/// [`sample`] as an iterator over batches (see `SampleIter`), for draw
/// counts that do not fit in memory. Same arguments and the same draws.
#[pyfunction]
#[pyo3(signature = (problem, frames=None, *, walk=None, n=None, chains=None, thin=None, burn_in=None, seed=None, radius=None, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn iter_samples(
    problem: &Problem,
    frames: Option<Vec<usize>>,
    walk: Option<String>,
    n: Option<u64>,
    chains: Option<u32>,
    thin: Option<u64>,
    burn_in: Option<u64>,
    seed: Option<u64>,
    radius: Option<f64>,
    threads: Option<usize>,
) -> PyResult<SampleIter> {
    let args = SamplingArgs {
        walk,
        n,
        chains,
        thin,
        burn_in,
        seed,
        radius,
    };
    let (lc, pos, pool) = args.setup(problem, frames, threads)?;
    let (tx, rx) = sync_channel(4);
    let precision = lc.config.output.precision;
    let loaded = problem.loaded();
    std::thread::spawn(move || {
        let mut w = Channel {
            tx: tx.clone(),
            precision,
        };
        let r = pool.install(|| run_into(&lc, loaded, &pos, &mut w));
        let _ = tx.send(Msg::End(r));
    });
    Ok(SampleIter {
        rx: std::sync::Arc::new(Mutex::new(rx)),
        n_cols: problem.spec.n_actuators(),
        status: None,
    })
}

/// One frame's draws from `r`, chains in order, each in step order.
fn frame_draws(r: &Reader, f: usize) -> Result<Vec<f64>> {
    Ok(r.frame_batches(f)?
        .into_iter()
        .flat_map(|b| b.samples)
        .collect())
}

/// Reads a sample file with the CLI's reader (index, CRC and size checks;
/// a killed run's `.partial` is recovered). Returns a dict: `draws`
/// (frames × n × actuators float64 when every sampled frame holds n draws,
/// NaN for frames without draws; else a list of n_k × actuators arrays), `frame_indices`, `times_s`,
/// `actuator_names`, `n_muscles`, `seed`, `config_toml`, `precision`,
/// `complete`, `status`, `j_act`, `lo`, `hi`. Raises SampleFileError.
#[pyfunction]
pub fn read_samples<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let (r, draws) = py
        .detach(|| -> Result<_> {
            let r = Reader::open(&path)?;
            let frames = r.metadata().frame_indices.clone();
            let d = frames
                .iter()
                .map(|&f| frame_draws(&r, f))
                .collect::<Result<Vec<_>>>()?;
            Ok((r, d))
        })
        .map_err(py_err)?;
    let m = r.metadata();
    let na = m.actuator_names.len();
    let d = PyDict::new(py);
    // Frames without draws (not sampled) are NaN in the 3-D form.
    let n0 = draws.iter().map(Vec::len).max().unwrap_or(0);
    if draws.iter().all(|v| v.is_empty() || v.len() == n0) {
        let flat: Vec<f64> = draws
            .into_iter()
            .flat_map(|v| if v.is_empty() { vec![f64::NAN; n0] } else { v })
            .collect();
        let a = Array3::from_shape_vec((m.frame_indices.len(), n0 / na.max(1), na), flat)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        d.set_item("draws", a.into_pyarray(py))?;
    } else {
        let l = PyList::empty(py);
        for v in draws {
            let a = Array2::from_shape_vec((v.len() / na.max(1), na), v)
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            l.append(a.into_pyarray(py))?;
        }
        d.set_item("draws", l)?;
    }
    metadata_items(py, &d, &r)?;
    Ok(d)
}

fn metadata_items<'py>(py: Python<'py>, d: &Bound<'py, PyDict>, r: &Reader) -> PyResult<()> {
    let m = r.metadata();
    d.set_item("frame_indices", m.frame_indices.clone())?;
    d.set_item(
        "times_s",
        numpy::ndarray::Array1::from(m.frame_times_s.clone()).into_pyarray(py),
    )?;
    d.set_item("actuator_names", m.actuator_names.clone())?;
    d.set_item("n_muscles", m.n_muscles)?;
    d.set_item("seed", m.seed)?;
    d.set_item("config_toml", m.config_toml.clone())?;
    d.set_item("precision", format!("{:?}", m.precision).to_lowercase())?;
    d.set_item("inputs_hash", m.inputs_hash.clone())?;
    d.set_item("complete", r.is_complete())?;
    d.set_item("recovery_note", r.recovery_note())?;
    let refs = r.references().map_err(|e| py_err(e.into()))?;
    let na = m.actuator_names.len();
    let grid = |pick: fn(&musclespace::stream::FrameReference) -> &Vec<f64>| {
        let flat: Vec<f64> = refs.iter().flat_map(|x| pick(x).clone()).collect();
        Array2::from_shape_vec((refs.len(), na), flat).map(|a| a.into_pyarray(py))
    };
    let e = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
    d.set_item(
        "status",
        refs.iter().map(|x| x.status.clone()).collect::<Vec<_>>(),
    )?;
    d.set_item("j_act", grid(|x| &x.j_act).map_err(e)?)?;
    d.set_item("lo", grid(|x| &x.lo).map_err(e)?)?;
    d.set_item("hi", grid(|x| &x.hi).map_err(e)?)?;
    Ok(())
}
