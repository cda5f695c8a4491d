//! Pure-compute MCMC samplers over the muscle-activation solution polytope.
//!
//! Per frame: `A x = b`, `lo ≤ x ≤ hi` (science.md §1, eq. 4.2). The feasible
//! set is parametrised as `x = a_p + N z` ([`Basis`]); a chain starts in the
//! interior ([`chebyshev_centre`], [`resolve_start`] with a [`Start`]) and
//! moves in `z` with one of the [`Walk`]s, all targeting the uniform
//! distribution. Draws go to a [`SampleSink`]; chains never store samples.
//! [`run_tasks`] runs (frame, chain) tasks with rayon, reproducibly
//! ([`stream`]). [`diagnostics`] and [`DiagnosticsSink`] give R̂ and ESS.
//!
//! Invariants: no IO (files, network, printing); every emitted draw satisfies
//! `lo ≤ x ≤ hi` exactly and `‖A x − b‖∞ ≤ 1e-9 · max(1, ‖b‖∞)`; the draws of
//! a (seed, frame, chain) do not depend on threads or sharding (with a
//! [`warm_start`], they also depend on the chain's earlier frames, which the
//! caller keeps together).

#![deny(dead_code)]

pub mod basis;
mod centre_lp;
pub mod chain;
pub mod diagnostics;
pub mod diagnostics_sink;
pub mod interior;
mod ordered;
pub mod parallel;
pub mod problem;
pub mod rng;
pub mod sink;
pub mod tilt;
pub mod truncnorm;
pub mod walk;

pub use basis::{Basis, BasisError, FIXED_ROW_TOL};
pub use chain::{run_chain, Chain, ChainConfig, ChainError, ChainReport};
pub use diagnostics::{
    ess_basic, ess_bulk, ess_tail, mcse_mean, rhat, rhat_basic, rhat_ess_bulk_tail,
};
pub use diagnostics_sink::{DiagnosticsSink, FrameDiagnostics};
pub use interior::{
    centre_solver, chebyshev_centre, dispersed_start, inscribed_radius, resolve_start, warm_start,
    CentreSolver, InteriorError, Start, WarmStart, NO_INTERIOR_RTOL,
};
pub use parallel::{
    advance_tasks, advance_tasks_ordered, run_tasks, run_tasks_ordered, start_tasks, ChainEnd,
    LiveTask, Task, TaskOutput, STREAM_QUEUE, STREAM_WIDTH,
};
pub use problem::{FrameProblem, ProblemError};
pub use rng::{splitmix64, start_stream, stream, Xoshiro256PlusPlus};
pub use sink::{CollectSink, SampleSink};
pub use tilt::{NormTerm, Tilt};
pub use truncnorm::{truncated_exponential, truncated_normal};
pub use walk::{StepSize, Walk, REFLECTIONS_PER_DIM, ROUND_MIN_SPREAD, TAU_PER_CHORD};

/// This crate's version (recorded in sample files).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
