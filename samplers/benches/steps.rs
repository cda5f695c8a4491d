//! Micro benchmark: cost of one step per walk at the perf-notes sizes
//! (5 × 43 and 13 × 92, random A, box [0, 1]). Best of 5 repeats of 1e6 steps.
//! Run: `cargo bench -p musclespace-samplers --bench steps` (burn-in 20 000 steps;
//! set `BURN=500000` to let the tuned random walk reach its target acceptance;
//! `WALKS=coordinate` runs only the walks whose name contains `coordinate`;
//! `WALKS==billiard` only the one named `billiard`; `STEPS=200000` shortens
//! each repeat).
//! Under `cargo test --all-targets` it runs one short pass as a smoke test.

use musclespace_samplers::*;
use rand::{RngExt, SeedableRng};
use std::time::Instant;

struct Null;
impl SampleSink for Null {
    type Error = ();
    fn batch(&mut self, _: usize, _: usize, _: u64, s: &[f64]) -> Result<bool, ()> {
        std::hint::black_box(s);
        Ok(true)
    }
}

fn problem(n: usize, m: usize) -> FrameProblem {
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
    let a: Vec<f64> = (0..n * m)
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    let x0: Vec<f64> = (0..m).map(|_| 0.2 + 0.6 * rng.random::<f64>()).collect();
    let b = a
        .chunks_exact(m)
        .map(|r| r.iter().zip(&x0).map(|(a, x)| a * x).sum())
        .collect();
    FrameProblem {
        n_rows: n,
        n_cols: m,
        a,
        b,
        lo: vec![0.0; m],
        hi: vec![1.0; m],
    }
}

/// A plain coordinate hit-and-run, as `shared/docs/perf-notes.md` measured
/// it (one column of N, precomputed 1/N, no bookkeeping): the floor the
/// engine's walk is compared against on the same machine, in the same run.
fn plain_coordinate(p: &FrameProblem, basis: &Basis, x0: &[f64], steps: u64) -> f64 {
    let (m, d) = (p.n_cols, basis.dim);
    let recip: Vec<f64> = basis.null.iter().map(|v| 1.0 / v).collect();
    let mut x = x0.to_vec();
    let mut rng = stream(0, 0, 99);
    let t = Instant::now();
    for _ in 0..steps {
        let j = rng.random_range(0..d);
        let (col, r) = (&basis.null[j * m..(j + 1) * m], &recip[j * m..(j + 1) * m]);
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..m {
            let a = (p.lo[i] - x[i]) * r[i];
            let b = (p.hi[i] - x[i]) * r[i];
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
        let s = lo + rng.random::<f64>() * (hi - lo);
        for (xi, &c) in x.iter_mut().zip(col) {
            *xi += s * c;
        }
    }
    let dt = t.elapsed().as_secs_f64();
    std::hint::black_box(&x);
    dt / steps as f64
}

fn main() {
    // `cargo bench` passes --bench; under `cargo test` run a quick smoke pass.
    let full = std::env::args().any(|a| a == "--bench");
    let (steps, reps) = if full {
        let steps = std::env::var("STEPS").ok().and_then(|s| s.parse().ok());
        (steps.unwrap_or(1_000_000u64), 5)
    } else {
        (10_000u64, 1)
    };
    let walks = [
        (
            "coordinate hit-and-run",
            Walk::CoordinateHitAndRun { rounding: false },
        ),
        (
            "coordinate hit-and-run, rounded",
            Walk::CoordinateHitAndRun { rounding: true },
        ),
        ("hit-and-run", Walk::HitAndRun { rounding: false }),
        (
            "billiard",
            Walk::Billiard {
                accelerated: true,
                rounding: false,
            },
        ),
        (
            "billiard, rounded",
            Walk::Billiard {
                accelerated: true,
                rounding: true,
            },
        ),
        (
            "billiard, plain",
            Walk::Billiard {
                accelerated: false,
                rounding: false,
            },
        ),
        (
            "random walk, tuned 0.25",
            Walk::RandomWalk {
                step: StepSize::Tuned {
                    target_acceptance: 0.25,
                },
            },
        ),
    ];
    // `WALKS=coordinate` runs only the walks whose name contains it, `WALKS==x` only `x`.
    let only = std::env::var("WALKS").ok();
    for (n, m) in [(5, 43), (13, 92)] {
        let p = problem(n, m);
        let t = Instant::now();
        let basis = Basis::new(&p).unwrap();
        let t_basis = t.elapsed();
        let t = Instant::now();
        let (x0, _) = chebyshev_centre(&p, &basis).unwrap();
        let t_cheb = t.elapsed();
        println!(
            "{n} x {m} (d = {}): basis {t_basis:?}, Chebyshev LP {t_cheb:?}",
            basis.dim
        );
        let plain = (0..reps)
            .map(|_| plain_coordinate(&p, &basis, &x0, steps))
            .fold(f64::INFINITY, f64::min);
        println!(
            "  {:34} {:7.1} ns/step  (reference floor)",
            "plain coordinate hit-and-run",
            plain * 1e9
        );
        for (name, walk) in walks {
            let picked = |o: &str| match o.strip_prefix('=') {
                Some(exact) => name == exact,
                None => name.contains(o),
            };
            if only.as_deref().is_some_and(|o| !picked(o)) {
                continue;
            }
            let burn: u64 = std::env::var("BURN")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(20_000);
            let cfg = ChainConfig::new(walk, 1000, steps / 1000, burn);
            let mut best = f64::INFINITY;
            let mut acc = 0.0;
            for rep in 0..reps {
                let mut rng = stream(0, 0, rep);
                let t = Instant::now();
                let r = run_chain(&p, &basis, &x0, &cfg, &mut rng, 0, 0, &mut Null).unwrap();
                best = best.min(t.elapsed().as_secs_f64() / r.steps as f64);
                acc = r.acceptance_rate();
            }
            println!(
                "  {name:34} {:7.1} ns/step  ({:.2}× the plain floor; acceptance {acc:.2})",
                best * 1e9,
                best / plain
            );
        }
    }
}
