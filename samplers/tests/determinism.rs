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
