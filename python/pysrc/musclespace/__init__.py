"""musclespace from Python: the engine's own readers, solvers and samplers
on numpy arrays (float64). See the README section "Python"."""

from ._core import (
    ConfigError,
    InputError,
    input_checks,
    MusclespaceError,
    Problem,
    SampleFileError,
    SampleIter,
    iter_samples,
    load,
    read_samples,
    reduce,
    run,
    sample,
    solve,
)

__all__ = [
    "ConfigError",
    "InputError",
    "input_checks",
    "MusclespaceError",
    "Problem",
    "SampleFileError",
    "SampleIter",
    "iter_samples",
    "load",
    "read_samples",
    "reduce",
    "run",
    "sample",
    "solve",
]
