//! Sample reducers (OpenSim-Analysis style): [`SampleSink`]s that turn the
//! draws of a frame into the statistics of science.md §5, merge exactly
//! across chains, shards and processes, and finish into [`Tables`].
//!
//! - [`FrameContext`] + [`ReduceConfig`]: everything fixed before sampling
//!   (LP range, box, J_act, joint maps, histogram edges, checkpoints).
//! - [`FrameReducer`]: one per (frame, chain); range (Eq 3.4, 5.7), distance
//!   histogram (Eq 3.5), joint force per joint, Met_close / J_met,
//!   sample-size checkpoints. [`Reduction`] holds one per frame.
//! - [`fit_metrics`]: RMSE and R² (Eq 5.5–5.6) of any trajectory.
//! - [`mod@write`]: CSV/JSON text and `write_dir` (the only IO here).
//! - [`Reduction::state_json`] / [`Reduction::from_state_json`]: exact
//!   accumulator state, to merge reducers of other processes.
//!
//! **Invariant:** merging is exact and order-free: counts are integers,
//! ranges are min/max, sums are fixed-point ([`FixedSum`]), J_met ties break
//! by `(chain_idx, step)`, and every histogram edge comes from the context
//! and config only. So `finish()` of merged shards `==` that of one reducer.
//!
//! [`SampleSink`]: musclespace_samplers::SampleSink

mod agree;
mod context;
mod fit;
mod frame;
mod hist;
mod reduction;
mod state;
mod summary;
pub mod write;

pub use crate::inputs::JointMap;
pub use agree::Parts;
pub use context::{
    default_reference_label, joint_force_kernel, DistanceBins, ForceBins, FrameContext,
    ReduceConfig, ReduceError,
};
pub use fit::{fit_metrics, r_squared, rmse, FitMetrics};
pub use frame::{ratios, FrameReducer, QUANTILES, ZERO_WIDTH};
pub use hist::{FixedSum, Histogram};
pub use reduction::Reduction;
pub use state::STATE_SCHEMA_VERSION;
pub use summary::{
    CheckpointSummary, ForceBand, FrameSummary, JMet, JointSummary, MetSummary, MuscleVerdict,
    Tables,
};
