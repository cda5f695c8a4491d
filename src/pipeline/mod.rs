//! The computation, one direction: inputs → problem → per-frame
//! references (this module's `solve`) → sampling → reductions. Commands
//! call it and write what it returns; nothing here prints or writes files.

pub mod joint_load;
mod outcome;
pub mod preflight;
pub mod prepare;
pub mod reduce;
pub mod rounds;
pub mod sample;
mod sinks;
mod solve;
pub mod spec;
pub mod tilt;
pub mod verdict;
mod warm;

pub use solve::{solve, solve_loaded, SolveOutcome};
pub use spec::{JointLoadSpec, MeasuredSpec, ReduceSpec, RunPlan, SolveSpec};
