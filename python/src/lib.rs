//! Python bindings: the engine's readers, solvers and samplers on numpy
//! arrays. Every function goes through the library's own path (config
//! validation, readers, `pipeline`, `cli`), so numbers, messages and files
//! are the command line's. Arrays are float64 and C-ordered.

mod draws;
mod files;
mod problem;
mod solve;

use pyo3::exceptions::PyException;
use pyo3::prelude::*;

pyo3::create_exception!(
    _core,
    MusclespaceError,
    PyException,
    "An engine error that is not a config or input error (the CLI's exit 1)."
);
pyo3::create_exception!(
    _core,
    ConfigError,
    MusclespaceError,
    "A config key missing or out of range, or a plan that cannot fit (the CLI's exit 2)."
);
pyo3::create_exception!(
    _core,
    InputError,
    MusclespaceError,
    "A bad input file, named with its frame and column (the CLI's exit 3)."
);
pyo3::create_exception!(
    _core,
    SampleFileError,
    InputError,
    "A bad, truncated or foreign sample file (the CLI's exit 3)."
);

/// The Python exception of an engine error, with the CLI's message.
pub(crate) fn py_err(e: musclespace::error::Error) -> PyErr {
    use musclespace::error::Kind;
    let msg = format!("{e:#}");
    match e.kind() {
        Kind::Config => ConfigError::new_err(msg),
        Kind::SampleFile => SampleFileError::new_err(msg),
        Kind::Input => InputError::new_err(msg),
        Kind::Other => MusclespaceError::new_err(msg),
    }
}

/// A rayon pool of `threads` workers (None: all cores), as `--threads`.
pub(crate) fn pool(threads: Option<usize>) -> PyResult<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        let max = musclespace::config::MAX_THREADS;
        if n == 0 || n > max {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "threads must be in 1..={max}, got {n}"
            )));
        }
        b = b.num_threads(n);
    }
    b.build()
        .map_err(|e| MusclespaceError::new_err(format!("cannot start {threads:?} threads: {e}")))
}

#[pymodule]
mod _core {
    #[pymodule_export]
    use super::{ConfigError, InputError, MusclespaceError, SampleFileError};

    #[pymodule_export]
    use super::draws::{iter_samples, read_samples, sample, SampleIter};

    #[pymodule_export]
    use super::files::{reduce, run};

    #[pymodule_export]
    use super::problem::{load, Problem};

    #[pymodule_export]
    use super::solve::{input_checks, solve};
}
