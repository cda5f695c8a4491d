//! The engine of the ordered runs ([`crate::run_tasks_ordered`],
//! [`crate::advance_tasks_ordered`]): `threads` workers run the jobs one
//! batch at a time, always the runnable job the writer needs soonest, and
//! the calling thread writes the batches round-robin in job order.
//!
//! The workers pick their jobs themselves. With one thread per job and a
//! permit handed from thread to thread, every hand-over woke a thread, and
//! a woken thread was often queued behind the busy core while the other
//! core idled.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};

/// A batch for the writer: the index of its first draw, and the draws.
pub(crate) type Batch = (u64, Vec<f64>);

struct State<'j, J> {
    /// The jobs, `None` while a worker runs one.
    jobs: Vec<Option<&'j mut J>>,
    ended: Vec<bool>,
    queues: Vec<VecDeque<Batch>>,
    /// Batches each job has produced: its place in the writer's order.
    produced: Vec<u64>,
    /// The job the writer waits for.
    awaited: Option<usize>,
    /// The writer failed: no job is run further.
    stop: bool,
}

impl<J> State<'_, J> {
    /// The runnable job the writer needs soonest (fewest batches produced,
    /// then the lowest index), if any.
    fn pick(&self, queue: usize) -> Option<usize> {
        (0..self.jobs.len())
            .filter(|&i| self.jobs[i].is_some() && !self.ended[i] && self.queues[i].len() < queue)
            .min_by_key(|&i| (self.produced[i], i))
    }
    fn done(&self) -> bool {
        self.stop || self.ended.iter().all(|&e| e)
    }
}

struct Shared<'j, J> {
    state: Mutex<State<'j, J>>,
    /// Wakes a worker: a queue has room, a job came back, or the run ended.
    work: Condvar,
    /// Wakes the writer: the job it waits for queued a batch or ended.
    writer: Condvar,
    /// Batches a job may have queued before it is not run further.
    queue: usize,
}

impl<'j, J> Shared<'j, J> {
    fn lock(&self) -> MutexGuard<'_, State<'j, J>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn wait<'g>(
        &self,
        cv: &Condvar,
        g: MutexGuard<'g, State<'j, J>>,
    ) -> MutexGuard<'g, State<'j, J>> {
        cv.wait(g).unwrap_or_else(|e| e.into_inner())
    }
}

/// Stops the run if a worker panics, so neither the writer nor the other
/// workers wait for the job it held; the panic is passed on when the
/// workers are joined.
struct Held<'s, 'j, J> {
    shared: &'s Shared<'j, J>,
    job: usize,
    armed: bool,
}

impl<J> Drop for Held<'_, '_, J> {
    fn drop(&mut self) {
        if self.armed {
            let mut st = self.shared.lock();
            st.ended[self.job] = true;
            st.stop = true;
            drop(st);
            self.shared.writer.notify_one();
            self.shared.work.notify_all();
        }
    }
}

/// Runs `jobs` on `threads` workers: `slice(job, out)` runs a job until it
/// has put at most one batch into `out` and returns whether the job has
/// ended. Every batch goes to `write(job index, first, draws)` in a fixed
/// order: round-robin over the jobs, one batch each, skipping ended jobs.
/// A job has at most `queue` batches waiting for the writer. Returns the
/// first error of `write`; after it no job is run further.
pub(crate) fn stream_ordered<J, F, W, E>(
    jobs: &mut [J],
    threads: usize,
    queue: usize,
    slice: F,
    mut write: W,
) -> Option<E>
where
    J: Send,
    F: Fn(&mut J, &mut Vec<Batch>) -> bool + Sync,
    W: FnMut(usize, u64, &[f64]) -> Result<(), E>,
{
    let n = jobs.len();
    let shared = Shared {
        state: Mutex::new(State {
            jobs: jobs.iter_mut().map(Some).collect(),
            ended: vec![false; n],
            queues: (0..n).map(|_| VecDeque::new()).collect(),
            produced: vec![0; n],
            awaited: None,
            stop: false,
        }),
        work: Condvar::new(),
        writer: Condvar::new(),
        queue: queue.max(1),
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads.clamp(1, n.max(1)))
            .map(|_| scope.spawn(|| work(&shared, &slice)))
            .collect();
        let failed = drain(&shared, n, &mut write);
        if failed.is_some() {
            shared.lock().stop = true;
            shared.work.notify_all();
        }
        for h in handles {
            if let Err(panic) = h.join() {
                std::panic::resume_unwind(panic);
            }
        }
        failed
    })
}

/// A worker: runs the picked job for one slice, queues its batch, repeats
/// until every job has ended or the writer failed.
fn work<J, F>(shared: &Shared<'_, J>, slice: &F)
where
    F: Fn(&mut J, &mut Vec<Batch>) -> bool,
{
    let mut st = shared.lock();
    while !st.done() {
        let Some(i) = st.pick(shared.queue) else {
            st = shared.wait(&shared.work, st);
            continue;
        };
        let job = st.jobs[i].take().expect("a picked job is not held");
        // Another runnable job: another worker may take it.
        if st.pick(shared.queue).is_some() {
            shared.work.notify_one();
        }
        drop(st);
        let mut held = Held {
            shared,
            job: i,
            armed: true,
        };
        let mut out = Vec::with_capacity(1);
        let ended = slice(&mut *job, &mut out);
        st = shared.lock();
        held.armed = false;
        st.produced[i] += out.len() as u64;
        st.queues[i].extend(out);
        st.ended[i] |= ended;
        st.jobs[i] = Some(job);
        if st.awaited == Some(i) {
            shared.writer.notify_one();
        }
        if st.done() {
            shared.work.notify_all();
        }
    }
}

/// The writer's side: one batch of each live job in turn until every job
/// has ended, or the first error of `write`.
fn drain<J, W, E>(shared: &Shared<'_, J>, n: usize, write: &mut W) -> Option<E>
where
    W: FnMut(usize, u64, &[f64]) -> Result<(), E>,
{
    let mut live: Vec<usize> = (0..n).collect();
    while !live.is_empty() {
        let mut failed = None;
        live.retain(|&i| {
            if failed.is_some() {
                return true;
            }
            match next_batch(shared, i) {
                Some((first, rows)) => {
                    failed = write(i, first, &rows).err();
                    true
                }
                None => false,
            }
        });
        if failed.is_some() {
            return failed;
        }
    }
    None
}

/// Job `i`'s next batch, waiting for it; `None` once the job has ended
/// with nothing left queued, or the run was stopped.
fn next_batch<J>(shared: &Shared<'_, J>, i: usize) -> Option<Batch> {
    let mut st = shared.lock();
    loop {
        if let Some(b) = st.queues[i].pop_front() {
            st.awaited = None;
            drop(st);
            // Its queue has room again.
            shared.work.notify_one();
            return Some(b);
        }
        if st.ended[i] || st.stop {
            st.awaited = None;
            return None;
        }
        st.awaited = Some(i);
        st = shared.wait(&shared.writer, st);
    }
}
