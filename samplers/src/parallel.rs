//! Parallel driver over (frame, chain) tasks with rayon.
//!
//! Task `(frame_idx, chain_idx)` uses only `stream(seed, frame_idx,
//! chain_idx)` and its own sink, so results are bitwise identical for any
//! thread count and any split of tasks across processes; the output is
//! sorted by `(frame_idx, chain_idx)`. Linear algebra inside the kernels is
//! plain sequential loops (faer is only used with `Par::Seq`).

use crate::chain::{run_chain, ChainConfig, ChainError, ChainReport};
use crate::rng::stream;
use crate::sink::SampleSink;
use crate::{Basis, FrameProblem};
use rayon::prelude::*;

/// One chain to run.
#[derive(Clone, Copy, Debug)]
pub struct Task<'a> {
    /// Frame index (RNG stream and sink argument).
    pub frame_idx: usize,
    /// Chain index within the frame.
    pub chain_idx: usize,
    /// The frame.
    pub problem: &'a FrameProblem,
    /// Its basis.
    pub basis: &'a Basis,
    /// Start point (length m, feasible).
    pub start: &'a [f64],
    /// What the chain does (draws, thinning, burn-in may differ per task).
    pub cfg: &'a ChainConfig,
}

/// Result of one task.
#[derive(Debug)]
pub struct TaskOutput<S: SampleSink> {
    /// Frame index.
    pub frame_idx: usize,
    /// Chain index.
    pub chain_idx: usize,
    /// The sink, after the chain finished.
    pub sink: S,
    /// Report, or why the chain failed.
    pub report: Result<ChainReport, ChainError<S::Error>>,
}

/// Runs all tasks on the current rayon pool (use `ThreadPool::install` to
/// choose one); `make_sink(frame_idx, chain_idx)` builds each task's sink.
pub fn run_tasks<S, F>(tasks: &[Task<'_>], seed: u64, make_sink: F) -> Vec<TaskOutput<S>>
where
    S: SampleSink + Send,
    S::Error: Send,
    F: Fn(usize, usize) -> S + Sync,
{
    let mut out: Vec<TaskOutput<S>> = tasks
        .par_iter()
        .with_max_len(1)
        .map(|t| {
            let mut rng = stream(seed, t.frame_idx as u64, t.chain_idx as u64);
            let mut sink = make_sink(t.frame_idx, t.chain_idx);
            let report = run_chain(
                t.problem,
                t.basis,
                t.start,
                t.cfg,
                &mut rng,
                t.frame_idx,
                t.chain_idx,
                &mut sink,
            );
            TaskOutput {
                frame_idx: t.frame_idx,
                chain_idx: t.chain_idx,
                sink,
                report,
            }
        })
        .collect();
    out.sort_by_key(|o| (o.frame_idx, o.chain_idx));
    out
}
