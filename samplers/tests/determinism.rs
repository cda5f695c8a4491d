//! Output per (frame, chain) is independent of thread count and of how the
//! (frame, chain) tasks are split: bitwise equality.

mod common;
use common::*;
use musclespace_samplers::*;

struct Frames {
    problems: Vec<FrameProblem>,
    bases: Vec<Basis>,
    starts: Vec<Vec<f64>>,
}

fn frames() -> Frames {
    let problems: Vec<FrameProblem> = (0..4).map(|f| random_problem(100 + f, 3, 12).0).collect();
    let bases: Vec<Basis> = problems.iter().map(|p| Basis::new(p).unwrap()).collect();
    let starts = problems
        .iter()
        .zip(&bases)
        .map(|(p, b)| chebyshev_centre(p, b).unwrap().0)
        .collect();
    Frames {
        problems,
        bases,
        starts,
    }
}

fn tasks<'a>(
    fr: &'a Frames,
    frames: std::ops::Range<usize>,
    cfg: &'a ChainConfig,
) -> Vec<Task<'a>> {
    frames
        .flat_map(|f| {
            (0..3).map(move |c| Task {
                frame_idx: f,
                chain_idx: c,
                problem: &fr.problems[f],
                basis: &fr.bases[f],
                start: &fr.starts[f],
                cfg,
            })
        })
        .collect()
}

fn run(
    fr: &Frames,
    range: std::ops::Range<usize>,
    walk: Walk,
    threads: usize,
) -> Vec<(usize, usize, Vec<f64>, ChainReport)> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let cfg = ChainConfig {
        batch: 37,
        ..ChainConfig::new(walk, 300, 2, 100)
    };
    let ts = tasks(fr, range, &cfg);
    pool.install(|| run_tasks(&ts, 42, |_, _| CollectSink::default()))
        .into_iter()
        .map(|o| (o.frame_idx, o.chain_idx, o.sink.samples, o.report.unwrap()))
        .collect()
}

fn bits(v: &[(usize, usize, Vec<f64>, ChainReport)]) -> Vec<(usize, usize, Vec<u64>)> {
    v.iter()
        .map(|(f, c, s, _)| (*f, *c, s.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

#[test]
fn thread_count_and_sharding_do_not_change_draws() {
    let fr = frames();
    for (name, walk) in walks() {
        let one = run(&fr, 0..4, walk, 1);
        let two = run(&fr, 0..4, walk, 2);
        assert_eq!(bits(&one), bits(&two), "{name}: 1 vs 2 threads");
        let mut split = run(&fr, 0..1, walk, 2);
        split.extend(run(&fr, 1..4, walk, 1));
        assert_eq!(bits(&one), bits(&split), "{name}: split frames");
        assert_eq!(
            one.iter().map(|r| &r.3).collect::<Vec<_>>(),
            split.iter().map(|r| &r.3).collect::<Vec<_>>()
        );
        // Distinct chains get distinct streams.
        assert_ne!(one[0].2, one[1].2, "{name}");
        assert_eq!(one.len(), 12);
        assert!(one.windows(2).all(|w| (w[0].0, w[0].1) < (w[1].0, w[1].1)));
    }
}

/// The ordered stream: the same write sequence for 1, 2 and 5 threads; each
/// task's batches equal its `run_tasks` draws; round-robin, so at any point
/// the live tasks' batch counts differ by at most one; a write error stops
/// every chain and is returned.
#[test]
fn ordered_stream_is_thread_independent_round_robin_and_stoppable() {
    let fr = frames();
    let cfg = ChainConfig {
        batch: 37,
        ..ChainConfig::new(Walk::CoordinateHitAndRun { rounding: false }, 300, 2, 100)
    };
    // Unequal lengths: the short task ends first and is skipped from then on.
    let short = ChainConfig::new(Walk::HitAndRun { rounding: false }, 50, 1, 10);
    let mut ts = tasks(&fr, 0..4, &cfg);
    ts[5].cfg = &short;
    let stream_of = |threads: usize| {
        let mut seq: Vec<(usize, usize, u64, Vec<u64>)> = Vec::new();
        let out = run_tasks_ordered(
            &ts,
            42,
            threads,
            |_, _| CollectSink::default(),
            |t, first, rows| -> Result<(), ()> {
                seq.push((
                    t.frame_idx,
                    t.chain_idx,
                    first,
                    rows.iter().map(|x| x.to_bits()).collect(),
                ));
                Ok(())
            },
        )
        .unwrap();
        (seq, out)
    };
    let (one, out1) = stream_of(1);
    for threads in [2, 5] {
        assert_eq!(one, stream_of(threads).0, "{threads} threads");
    }
    // Every task's streamed rows are its own sink's draws, in order.
    let free = run_tasks(&ts, 42, |_, _| CollectSink::default());
    for (o, f) in out1.iter().zip(&free) {
        assert_eq!((o.frame_idx, o.chain_idx), (f.frame_idx, f.chain_idx));
        assert_eq!(o.sink.samples, f.sink.samples);
        let streamed: Vec<u64> = one
            .iter()
            .filter(|s| (s.0, s.1) == (o.frame_idx, o.chain_idx))
            .flat_map(|s| s.3.iter().copied())
            .collect();
        let own: Vec<u64> = f.sink.samples.iter().map(|x| x.to_bits()).collect();
        assert_eq!(streamed, own);
    }
    // Round-robin: counts of tasks that still have batches differ by ≤ 1.
    let total = |k: usize| {
        one.iter()
            .filter(|s| (s.0, s.1) == (ts[k].frame_idx, ts[k].chain_idx))
            .count()
    };
    let mut seen = vec![0usize; ts.len()];
    for s in &one {
        let k = ts
            .iter()
            .position(|t| (t.frame_idx, t.chain_idx) == (s.0, s.1))
            .unwrap();
        seen[k] += 1;
        let live: Vec<usize> = (0..ts.len()).filter(|&j| seen[j] < total(j)).collect();
        let lo = live.iter().map(|&j| seen[j]).min().unwrap_or(0);
        let hi = live.iter().map(|&j| seen[j]).max().unwrap_or(0);
        assert!(hi - lo <= 1, "not round-robin at {s:?}: {seen:?}");
    }
    assert!(total(5) < total(0), "the short task has fewer batches");
    // A writer error after 10 batches ends all chains and comes back.
    let mut n = 0;
    let r = run_tasks_ordered(
        &ts,
        42,
        2,
        |_, _| CollectSink::default(),
        |_, _, _| {
            n += 1;
            if n == 10 {
                Err("disk full")
            } else {
                Ok(())
            }
        },
    );
    assert_eq!(r.err(), Some("disk full"));
    assert_eq!(n, 10);
}

/// Rounds (a stop rule's): a chain started once and advanced in uneven
/// rounds emits exactly the draws of one uninterrupted run, for every walk,
/// plain or streamed, for 1 and 2 threads; the streamed sequence does not
/// depend on the thread count.
#[test]
fn chains_advanced_in_rounds_emit_the_draws_of_one_run() {
    let fr = frames();
    let rounds = [1u64, 40, 0, 259];
    for (name, walk) in walks() {
        let cfg = ChainConfig {
            batch: 37,
            ..ChainConfig::new(walk, rounds.iter().sum(), 2, 100)
        };
        let ts = tasks(&fr, 0..4, &cfg);
        let whole = run_tasks(&ts, 42, |_, _| CollectSink::default());
        let mut seqs = Vec::new();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut live = pool.install(|| start_tasks(&ts, 42, |_, _| CollectSink::default()));
            let mut seq: Vec<(usize, usize, u64, usize)> = Vec::new();
            for (r, &n) in rounds.iter().enumerate() {
                // Chain 1 of each frame sits out round 1 and catches up after.
                let counts: Vec<u64> = live
                    .iter()
                    .map(|t| match (r, t.chain_idx) {
                        (1, 1) => 0,
                        (3, 1) => n + rounds[1],
                        _ => n,
                    })
                    .collect();
                if r % 2 == 0 {
                    pool.install(|| advance_tasks(&mut live, &counts));
                } else {
                    advance_tasks_ordered(&mut live, &counts, threads, |f, c, first, rows| {
                        seq.push((f, c, first, rows.len()));
                        Ok::<(), ()>(())
                    })
                    .unwrap();
                }
            }
            assert!(!seq.is_empty());
            seqs.push(seq);
            let outs: Vec<TaskOutput<CollectSink>> =
                live.into_iter().map(LiveTask::finish).collect();
            for (o, w) in outs.iter().zip(&whole) {
                assert_eq!((o.frame_idx, o.chain_idx), (w.frame_idx, w.chain_idx));
                let (a, b) = (&o.sink.samples, &w.sink.samples);
                assert_eq!(a.len(), b.len(), "{name}: {threads} threads");
                assert!(
                    a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{name}: rounds differ from one run ({threads} threads)"
                );
                let (ra, rb) = (o.report.as_ref().unwrap(), w.report.as_ref().unwrap());
                assert_eq!((ra.emitted, ra.steps), (rb.emitted, rb.steps), "{name}");
            }
        }
        assert_eq!(seqs[0], seqs[1], "{name}: streamed order, 1 vs 2 threads");
    }
}

/// A sink that panics, or asks its chain to stop, at its `at`-th batch.
struct Trip {
    at: usize,
    panic: bool,
    seen: usize,
}

impl SampleSink for Trip {
    type Error = std::convert::Infallible;
    fn batch(&mut self, _: usize, _: usize, _: u64, _: &[f64]) -> Result<bool, Self::Error> {
        self.seen += 1;
        if self.seen == self.at && self.panic {
            panic!("sink tripped");
        }
        Ok(self.seen != self.at)
    }
}

/// The ordered stream with a task whose sink asks it to stop after its
/// third batch: that chain ends there (its report says so), the others run
/// to the end, for 1 and 2 threads alike. A sink that panics makes the call
/// panic with its message instead of leaving the writer waiting (checked on
/// a thread, with a generous deadline, so a hang fails rather than stalls).
#[test]
fn ordered_stream_ends_a_stopped_chain_and_passes_a_panic_on() {
    let fr = frames();
    let cfg = ChainConfig {
        batch: 37,
        ..ChainConfig::new(Walk::HitAndRun { rounding: false }, 300, 1, 50)
    };
    let ts = tasks(&fr, 0..2, &cfg);
    let trip = |panic| {
        move |f: usize, c: usize| Trip {
            at: if (f, c) == (1, 1) { 3 } else { usize::MAX },
            panic,
            seen: 0,
        }
    };
    let mut per_threads = Vec::new();
    for threads in [1, 2] {
        let mut written = vec![0usize; ts.len()];
        let out = run_tasks_ordered(&ts, 7, threads, trip(false), |t, _, rows| {
            let k = ts
                .iter()
                .position(|u| (u.frame_idx, u.chain_idx) == (t.frame_idx, t.chain_idx));
            written[k.unwrap()] += rows.len() / fr.problems[0].n_cols;
            Ok::<(), ()>(())
        })
        .unwrap();
        for (k, o) in out.iter().enumerate() {
            let rep = o.report.as_ref().unwrap();
            let stopped = (o.frame_idx, o.chain_idx) == (1, 1);
            assert_eq!(rep.stopped_early, stopped, "task {k}");
            assert_eq!(written[k] as u64, rep.emitted, "task {k}");
            assert_eq!(rep.emitted, if stopped { 3 * 37 } else { 300 }, "task {k}");
        }
        per_threads.push(written);
    }
    assert_eq!(per_threads[0], per_threads[1]);
    for threads in [1, 2] {
        // A detached thread: a hang fails the test at the deadline.
        let (tx, rx) = std::sync::mpsc::channel();
        let cfg = cfg.clone();
        std::thread::spawn(move || {
            let fr = frames();
            let ts = tasks(&fr, 0..2, &cfg);
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                run_tasks_ordered(&ts, 7, threads, trip(true), |_, _, _| Ok::<(), ()>(()))
                    .map(|_| ())
            }));
            let msg = r
                .err()
                .and_then(|p| p.downcast_ref::<&str>().map(|s| s.to_string()));
            let _ = tx.send(msg);
        });
        let got = rx.recv_timeout(std::time::Duration::from_secs(60));
        assert_eq!(
            got.expect("the ordered stream hung after a panic")
                .as_deref(),
            Some("sink tripped"),
            "{threads} threads"
        );
    }
}
