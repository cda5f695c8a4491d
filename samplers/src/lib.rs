//! Pure-compute MCMC samplers over the muscle-activation solution polytope.
//!
//! Per frame: `A x = b`, `lo ≤ x ≤ hi` (science.md §1, eq. 4.2). The feasible
//! set is parametrised as `x = a_p + N z` ([`Basis`]); a chain starts in the
//! interior ([`chebyshev_centre`], [`Start`]) and moves in `z` with one of the
//! [`Walk`]s, all targeting the uniform distribution. Draws go to a
//! [`SampleSink`]; chains never store samples. No IO happens in this crate.

pub mod basis;
pub mod problem;
pub mod rng;

pub use basis::{Basis, BasisError};
pub use problem::{FrameProblem, ProblemError};
pub use rng::{stream, Xoshiro256PlusPlus};
pub mod interior;
pub use interior::{chebyshev_centre, inscribed_radius, resolve_start, InteriorError, Start};
pub mod chain;
pub mod parallel;
pub mod sink;
pub mod walk;
pub use chain::{run_chain, ChainConfig, ChainError, ChainReport};
pub use parallel::{run_tasks, Task, TaskOutput};
pub use sink::{CollectSink, SampleSink};
pub use walk::{StepSize, Walk};
pub mod diagnostics;
pub use diagnostics::{ess_basic, ess_bulk, rhat, rhat_basic};
pub mod diagnostics_sink;
pub use diagnostics_sink::{DiagnosticsSink, FrameDiagnostics};
