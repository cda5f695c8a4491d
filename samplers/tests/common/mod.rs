//! Shared test helpers: analytic polytopes, random feasible frames, KS.
#![allow(dead_code)]

use musclespace_samplers::*;
use rand::{RngExt, SeedableRng};

/// `{x ∈ R^{d+1} : Σx = 1, 0 ≤ x ≤ 1}`: the d-simplex, marginals Beta(1, d).
pub fn simplex(d: usize) -> FrameProblem {
    let m = d + 1;
    FrameProblem {
        n_rows: 1,
        n_cols: m,
        a: vec![1.0; m],
        b: vec![1.0],
        lo: vec![0.0; m],
        hi: vec![1.0; m],
    }
}

/// `{x ∈ [0,1]^3 : x1 + x2 = c}`: x1 ~ U[max(0,c−1), min(1,c)], x3 ~ U[0,1].
pub fn box_slice(c: f64) -> FrameProblem {
    FrameProblem {
        n_rows: 1,
        n_cols: 3,
        a: vec![1.0, 1.0, 0.0],
        b: vec![c],
        lo: vec![0.0; 3],
        hi: vec![1.0; 3],
    }
}

/// Random A (n × m, entries U(−1, 1)), interior x0 ∈ [0.2, 0.8]^m, b = A x0, box [0, 1].
pub fn random_problem(seed: u64, n: usize, m: usize) -> (FrameProblem, Vec<f64>) {
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let a: Vec<f64> = (0..n * m)
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    let x0: Vec<f64> = (0..m).map(|_| 0.2 + 0.6 * rng.random::<f64>()).collect();
    let b = a
        .chunks_exact(m)
        .map(|row| row.iter().zip(&x0).map(|(a, x)| a * x).sum())
        .collect();
    (
        FrameProblem {
            n_rows: n,
            n_cols: m,
            a,
            b,
            lo: vec![0.0; m],
            hi: vec![1.0; m],
        },
        x0,
    )
}

/// Two-sided KS statistic of `xs` against `cdf`.
pub fn ks_stat(xs: &mut [f64], cdf: impl Fn(f64) -> f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len() as f64;
    xs.iter().enumerate().fold(0.0f64, |d, (i, &x)| {
        let f = cdf(x);
        d.max((f - i as f64 / n).abs())
            .max(((i + 1) as f64 / n - f).abs())
    })
}

/// KS critical value at α = 1e-3 (asymptotic): 1.949 / √n.
pub fn ks_crit(n: usize) -> f64 {
    1.949 / (n as f64).sqrt()
}

/// Runs `n_chains` chains of one frame from the Chebyshev centre; returns
/// all draws (row-major) and reports.
pub fn sample(
    problem: &FrameProblem,
    cfg: &ChainConfig,
    n_chains: usize,
    seed: u64,
) -> (Vec<f64>, Vec<ChainReport>) {
    let basis = Basis::new(problem).expect("basis");
    let (x0, _) = chebyshev_centre(problem, &basis).expect("interior");
    let tasks: Vec<Task> = (0..n_chains)
        .map(|c| Task {
            frame_idx: 0,
            chain_idx: c,
            problem,
            basis: &basis,
            start: &x0,
            cfg,
        })
        .collect();
    let out = run_tasks(&tasks, seed, |_, _| CollectSink::default());
    let mut all = Vec::new();
    let mut reps = Vec::new();
    for o in out {
        reps.push(o.report.expect("chain ran"));
        all.extend_from_slice(&o.sink.samples);
    }
    (all, reps)
}

/// All walks under test.
pub fn walks() -> Vec<(&'static str, Walk)> {
    vec![
        (
            "random walk tuned",
            Walk::RandomWalk {
                step: StepSize::Tuned {
                    target_acceptance: 0.3,
                },
            },
        ),
        (
            "random walk fixed",
            Walk::RandomWalk {
                step: StepSize::Fixed(0.1),
            },
        ),
        ("hit-and-run", Walk::HitAndRun { rounding: false }),
        ("hit-and-run rounded", Walk::HitAndRun { rounding: true }),
        (
            "coordinate hit-and-run",
            Walk::CoordinateHitAndRun { rounding: false },
        ),
        (
            "coordinate hit-and-run rounded",
            Walk::CoordinateHitAndRun { rounding: true },
        ),
        (
            "billiard",
            Walk::Billiard {
                accelerated: true,
                rounding: false,
            },
        ),
        (
            "billiard rounded",
            Walk::Billiard {
                accelerated: true,
                rounding: true,
            },
        ),
        (
            "billiard plain",
            Walk::Billiard {
                accelerated: false,
                rounding: false,
            },
        ),
        (
            "billiard plain rounded",
            Walk::Billiard {
                accelerated: false,
                rounding: true,
            },
        ),
    ]
}
