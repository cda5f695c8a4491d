//! `run` and `reduce`: the library's folder runs behind the CLI's
//! commands, with the same files and exit codes (nothing on stdout).

use crate::py_err;
use musclespace::commands::reduce::MeasuredArg;
use musclespace::config::LoadedConfig;
use musclespace::inputs::measured::ForceUnit;
use musclespace::progress::ProgressMode;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;

/// `musclespace run CONFIG --out OUT_DIR` (no config: the built-in
/// example): solve outputs, diagnostics, `samples.mcap` and `reduced/`.
/// Returns the CLI's exit code, 0 or 4 (partial: skipped frames); errors
/// raise. `force` replaces a folder holding another run's results.
#[pyfunction]
#[pyo3(signature = (config, out_dir, *, force=false, threads=None, progress=false))]
pub fn run(
    py: Python<'_>,
    config: Option<PathBuf>,
    out_dir: PathBuf,
    force: bool,
    threads: Option<usize>,
    progress: bool,
) -> PyResult<u8> {
    let pool = crate::pool(threads)?;
    let mode = if progress {
        ProgressMode::Log
    } else {
        ProgressMode::None
    };
    py.detach(|| {
        let lc = match &config {
            Some(c) => LoadedConfig::load(c)?,
            None => musclespace::cli::example_config()?,
        };
        pool.install(|| {
            musclespace::commands::run::run_folder(&lc, &out_dir, mode, threads, force)
                .map(|r| r.exit)
        })
    })
    .map(|e| e as u8)
    .map_err(py_err)
}

/// `musclespace reduce FILES --out OUT_DIR [--measured F --joint J
/// --measured-unit N|BW --reference-label L --trajectory NAME=FILE]`:
/// tables, plots and `manifest.json` from stored samples. Returns the
/// CLI's exit code (4: an incomplete file or frames short of draws).
#[pyfunction]
#[pyo3(signature = (files, out_dir, *, measured=None, joint=None, measured_unit="N", reference_label=None, trajectories=Vec::new(), force=false))]
#[allow(clippy::too_many_arguments)]
pub fn reduce(
    py: Python<'_>,
    files: Vec<PathBuf>,
    out_dir: PathBuf,
    measured: Option<PathBuf>,
    joint: Option<String>,
    measured_unit: &str,
    reference_label: Option<String>,
    trajectories: Vec<String>,
    force: bool,
) -> PyResult<u8> {
    let unit = match measured_unit {
        "N" => ForceUnit::Newton,
        "BW" => ForceUnit::BodyWeight,
        u => {
            return Err(PyValueError::new_err(format!(
                "measured_unit '{u}': expected 'N' or 'BW'"
            )))
        }
    };
    let m = measured.map(|path| MeasuredArg {
        path,
        unit,
        joint,
        label: reference_label,
    });
    py.detach(|| {
        musclespace::commands::reduce::reduce_folder(&files, &out_dir, m, &trajectories, force).map(
            |r| {
                // The notes make the exit code 4; they are the user's to read.
                for n in &r.notes {
                    eprintln!("warning: {n}");
                }
                r.exit
            },
        )
    })
    .map(|e| e as u8)
    .map_err(py_err)
}
