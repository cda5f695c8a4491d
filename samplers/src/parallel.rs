//! Parallel driver over (frame, chain) tasks with rayon.
//!
//! Task `(frame_idx, chain_idx)` uses only `stream(seed, frame_idx,
//! chain_idx)` and its own sink, so results are bitwise identical for any
//! thread count and any split of tasks across processes; the output is
//! sorted by `(frame_idx, chain_idx)`. Linear algebra inside the kernels is
//! plain sequential loops (faer is only used with `Par::Seq`).

use crate::chain::{Chain, ChainConfig, ChainError, ChainReport};
use crate::ordered::{stream_ordered, Batch};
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

impl Task<'_> {
    /// Runs the chain on its own stream `stream(seed, frame_idx, chain_idx)`
    /// (the draws of [`crate::run_chain`]); also returns where it ended.
    fn run<S: SampleSink>(
        &self,
        seed: u64,
        sink: &mut S,
    ) -> (Result<ChainReport, ChainError<S::Error>>, Option<ChainEnd>) {
        let rng = stream(seed, self.frame_idx as u64, self.chain_idx as u64);
        let mut chain = match Chain::start(self.problem, self.basis, self.start, self.cfg, rng) {
            Ok(c) => c,
            Err(e) => return (Err(e), None),
        };
        match chain.emit(self.cfg.samples, self.frame_idx, self.chain_idx, sink) {
            Ok(()) => (Ok(chain.report()), Some(ChainEnd::of(&chain))),
            Err(e) => (Err(e), None),
        }
    }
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
    /// Where the chain ended, `None` when it failed.
    pub end: Option<ChainEnd>,
}

/// A chain's final state, for a warm start of its next frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainEnd {
    /// Its last point (length m).
    pub x: Vec<f64>,
}

impl ChainEnd {
    fn of(c: &Chain<'_>) -> Self {
        ChainEnd {
            x: c.state().to_vec(),
        }
    }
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
            let mut sink = make_sink(t.frame_idx, t.chain_idx);
            let (report, end) = t.run(seed, &mut sink);
            TaskOutput {
                frame_idx: t.frame_idx,
                chain_idx: t.chain_idx,
                sink,
                report,
                end,
            }
        })
        .collect();
    out.sort_by_key(|o| (o.frame_idx, o.chain_idx));
    out
}

/// Most tasks interleaved in one ordered stream by [`run_tasks_ordered`].
/// Fixed (never the thread count), so the stream order, and a file written
/// from it, is the same for any number of threads.
pub const STREAM_WIDTH: usize = 32;

/// Batches a task may have queued for the writer before it is not run
/// further (back-pressure: memory stays bounded).
pub const STREAM_QUEUE: usize = 4;

/// Passes each batch to the task's own sink and keeps a copy for the writer.
struct Collect<'o, S> {
    inner: &'o mut S,
    out: &'o mut Vec<Batch>,
}

impl<S: SampleSink> SampleSink for Collect<'_, S> {
    type Error = S::Error;
    fn batch(&mut self, f: usize, c: usize, first: u64, samples: &[f64]) -> Result<bool, S::Error> {
        let go_on = self.inner.batch(f, c, first, samples)?;
        self.out.push((first, samples.to_vec()));
        Ok(go_on)
    }
}

/// A task of [`run_tasks_ordered`], run one batch at a time.
struct Ordered<'t, 'a, S: SampleSink> {
    task: &'t Task<'a>,
    chain: Option<Chain<'a>>,
    sink: Option<S>,
    left: u64,
    out: Option<TaskOutput<S>>,
}

impl<'a, S: SampleSink> Ordered<'_, 'a, S> {
    /// Starts the chain (checks and burn-in) on the first call, then emits
    /// its next batch: the draws and batches of one `emit` of all of them.
    /// Returns whether the task has ended.
    fn slice<F>(&mut self, seed: u64, make_sink: &F, out: &mut Vec<Batch>) -> bool
    where
        F: Fn(usize, usize) -> S,
    {
        let t = self.task;
        if self.out.is_some() {
            return true;
        }
        let sink = self
            .sink
            .get_or_insert_with(|| make_sink(t.frame_idx, t.chain_idx));
        if self.chain.is_none() {
            let rng = stream(seed, t.frame_idx as u64, t.chain_idx as u64);
            match Chain::start(t.problem, t.basis, t.start, t.cfg, rng) {
                Ok(c) => self.chain = Some(c),
                Err(e) => return self.finish(Err(e)),
            }
        }
        let chain = self.chain.as_mut().expect("started above");
        let mut collect = Collect { inner: sink, out };
        match chain.emit_batch(self.left, t.frame_idx, t.chain_idx, &mut collect) {
            Err(e) => self.finish(Err(e)),
            Ok(n) => {
                self.left -= n;
                if self.left == 0 || chain.is_stopped() {
                    let report = Ok(chain.report());
                    self.finish(report)
                } else {
                    false
                }
            }
        }
    }

    fn finish(&mut self, report: Result<ChainReport, ChainError<S::Error>>) -> bool {
        let t = self.task;
        let end = match (&report, &self.chain) {
            (Ok(_), Some(c)) => Some(ChainEnd::of(c)),
            _ => None,
        };
        self.out = Some(TaskOutput {
            frame_idx: t.frame_idx,
            chain_idx: t.chain_idx,
            sink: self
                .sink
                .take()
                .expect("the sink is made before the chain starts"),
            report,
            end,
        });
        self.chain = None;
        true
    }
}

/// Runs `tasks` (at most [`STREAM_WIDTH`]) on `threads` workers, and hands
/// every batch to `write` in a fixed order: round-robin over the tasks in
/// the given order, one batch each, skipping finished tasks. The order
/// depends only on the tasks and their configs, so `write` sees the same
/// sequence for any `threads`. Memory is bounded: each task holds at most
/// [`STREAM_QUEUE`] batches for the writer, plus the one it is filling. An
/// error from `write` stops every chain and is returned. Outputs are in
/// task order.
pub fn run_tasks_ordered<S, F, W, E>(
    tasks: &[Task<'_>],
    seed: u64,
    threads: usize,
    make_sink: F,
    mut write: W,
) -> Result<Vec<TaskOutput<S>>, E>
where
    S: SampleSink + Send,
    S::Error: Send,
    F: Fn(usize, usize) -> S + Sync,
    W: FnMut(&Task<'_>, u64, &[f64]) -> Result<(), E>,
{
    assert!(
        tasks.len() <= STREAM_WIDTH,
        "at most STREAM_WIDTH tasks per call"
    );
    let mut jobs: Vec<Ordered<S>> = tasks
        .iter()
        .map(|t| Ordered {
            task: t,
            chain: None,
            sink: None,
            left: t.cfg.samples,
            out: None,
        })
        .collect();
    let failed = stream_ordered(
        &mut jobs,
        threads,
        STREAM_QUEUE,
        |job, out| job.slice(seed, &make_sink, out),
        |i, first, rows| write(&tasks[i], first, rows),
    );
    match failed {
        Some(e) => Err(e),
        None => Ok(jobs
            .into_iter()
            .map(|j| j.out.expect("every job ran"))
            .collect()),
    }
}

/// One chain kept between the rounds of a stop rule, with its sink.
pub struct LiveTask<'a, S: SampleSink> {
    /// Frame index.
    pub frame_idx: usize,
    /// Chain index.
    pub chain_idx: usize,
    /// The chain past burn-in, or why it could not start or went wrong.
    pub chain: Result<Chain<'a>, ChainError<S::Error>>,
    /// Its sink.
    pub sink: S,
}

/// Emits `n` draws of a live chain to `sink`; a failure ends the chain.
fn emit_live<E, T: SampleSink<Error = E>>(
    chain: &mut Result<Chain<'_>, ChainError<E>>,
    n: u64,
    frame_idx: usize,
    chain_idx: usize,
    sink: &mut T,
) {
    if let Ok(c) = chain {
        if let Err(e) = c.emit(n, frame_idx, chain_idx, sink) {
            *chain = Err(e);
        }
    }
}

impl<S: SampleSink> LiveTask<'_, S> {
    /// The task's final output.
    pub fn finish(self) -> TaskOutput<S> {
        let end = self.chain.as_ref().ok().map(ChainEnd::of);
        TaskOutput {
            frame_idx: self.frame_idx,
            chain_idx: self.chain_idx,
            sink: self.sink,
            report: self.chain.map(|c| c.report()),
            end,
        }
    }
}

/// Starts every task (checks and burn-in) on the current rayon pool, each on
/// its own stream, for [`advance_tasks`] to run in rounds.
pub fn start_tasks<'a, S, F>(tasks: &[Task<'a>], seed: u64, make_sink: F) -> Vec<LiveTask<'a, S>>
where
    S: SampleSink + Send,
    S::Error: Send,
    F: Fn(usize, usize) -> S + Sync,
{
    tasks
        .par_iter()
        .with_max_len(1)
        .map(|t| LiveTask {
            frame_idx: t.frame_idx,
            chain_idx: t.chain_idx,
            chain: Chain::start(
                t.problem,
                t.basis,
                t.start,
                t.cfg,
                stream(seed, t.frame_idx as u64, t.chain_idx as u64),
            ),
            sink: make_sink(t.frame_idx, t.chain_idx),
        })
        .collect()
}

/// Emits the next `counts[i]` draws of `live[i]` into its sink, in parallel.
pub fn advance_tasks<S>(live: &mut [LiveTask<'_, S>], counts: &[u64])
where
    S: SampleSink + Send,
    S::Error: Send,
{
    assert_eq!(live.len(), counts.len(), "one count per task");
    live.par_iter_mut()
        .with_max_len(1)
        .zip(counts.par_iter())
        .for_each(|(t, &n)| {
            let LiveTask {
                frame_idx,
                chain_idx,
                chain,
                sink,
            } = t;
            emit_live(chain, n, *frame_idx, *chain_idx, sink);
        });
}

/// [`advance_tasks`] with the batches also handed to `write` in the fixed
/// order of [`run_tasks_ordered`] (at most [`STREAM_WIDTH`] tasks).
pub fn advance_tasks_ordered<S, W, E>(
    live: &mut [LiveTask<'_, S>],
    counts: &[u64],
    threads: usize,
    mut write: W,
) -> Result<(), E>
where
    S: SampleSink + Send,
    S::Error: Send,
    W: FnMut(usize, usize, u64, &[f64]) -> Result<(), E>,
{
    assert_eq!(live.len(), counts.len(), "one count per task");
    assert!(
        live.len() <= STREAM_WIDTH,
        "at most STREAM_WIDTH tasks per call"
    );
    let ids: Vec<(usize, usize)> = live.iter().map(|t| (t.frame_idx, t.chain_idx)).collect();
    let mut jobs: Vec<(&mut LiveTask<'_, S>, u64)> =
        live.iter_mut().zip(counts.iter().copied()).collect();
    let failed = stream_ordered(
        &mut jobs,
        threads,
        STREAM_QUEUE,
        |(t, left), out| {
            let LiveTask {
                frame_idx,
                chain_idx,
                chain,
                sink,
            } = &mut **t;
            // One batch per slice: the batches of one emit of all `left`.
            let Ok(c) = chain else {
                return true;
            };
            match c.emit_batch(
                *left,
                *frame_idx,
                *chain_idx,
                &mut Collect { inner: sink, out },
            ) {
                Ok(n) => *left -= n,
                Err(e) => *chain = Err(e),
            }
            *left == 0 || chain.as_ref().map_or(true, |c| c.is_stopped())
        },
        |i, first, rows| write(ids[i].0, ids[i].1, first, rows),
    );
    failed.map_or(Ok(()), Err)
}
