//! Benchmark: min over muscles of the bulk ESS per CPU-second, per walk, on
//! muscle-like instances (B with 1-3 DoFs per muscle, |moment arm| 0.01-0.07
//! m, Fmax log-uniform 100-5000 N, b = A a* with a* ~ U(0.05, 0.4)) in two
//! regimes: `full` = [0, 1] and `radius` = a* ± 0.1 clipped to [0, 1] (a*
//! stands in for J_act here: this crate has no QP). 4 chains, one after the
//! other on one core, from the Chebyshev centre; the time includes burn-in.
//! Run: `cargo bench -p musclespace-samplers --bench ess` (1e5 draws per
//! instance; `DRAWS=...` to change). Under `cargo test --all-targets` one
//! short pass runs as a smoke test.

use musclespace_samplers::*;
use rand::{RngExt, SeedableRng};
use std::time::Instant;

fn instance(n: usize, m: usize, radius: bool, seed: u64) -> FrameProblem {
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut a = vec![0.0; n * m];
    for c in 0..m {
        let fmax = (100f64.ln() + rng.random::<f64>() * (5000f64 / 100.0).ln()).exp();
        let dofs = 1 + (rng.random::<f64>() * 3.0) as usize;
        let first = (rng.random::<f64>() * n as f64) as usize;
        for k in 0..dofs.min(n) {
            let r = (first + k) % n;
            let arm = 0.01 + 0.06 * rng.random::<f64>();
            let sign = if rng.random::<f64>() < 0.5 { -1.0 } else { 1.0 };
            a[r * m + c] = sign * arm * fmax;
        }
    }
    let star: Vec<f64> = (0..m).map(|_| 0.05 + 0.35 * rng.random::<f64>()).collect();
    let b = a
        .chunks_exact(m)
        .map(|row| row.iter().zip(&star).map(|(a, x)| a * x).sum())
        .collect();
    let (lo, hi) = if radius {
        let lo = star.iter().map(|s| (s - 0.1).max(0.0)).collect();
        let hi = star.iter().map(|s| (s + 0.1).min(1.0)).collect();
        (lo, hi)
    } else {
        (vec![0.0; m], vec![1.0; m])
    };
    FrameProblem {
        n_rows: n,
        n_cols: m,
        a,
        b,
        lo,
        hi,
    }
}

struct Result {
    min_ess_per_s: f64,
    ess_per_draw: f64,
    ns_per_step: f64,
    max_rhat: f64,
    acceptance: f64,
}

fn measure(
    p: &FrameProblem,
    basis: &Basis,
    x0: &[f64],
    walk: Walk,
    draws: u64,
    thin: u64,
    burn: u64,
) -> Result {
    let m = p.n_cols;
    let per_chain = draws / 4;
    let cfg = ChainConfig::new(walk, per_chain, thin, burn);
    let mut chains = Vec::new();
    let (mut secs, mut steps, mut acc) = (0.0, 0u64, 0.0);
    for c in 0..4 {
        let mut sink = CollectSink::default();
        let mut rng = stream(7, 0, c);
        let t = Instant::now();
        let r = run_chain(p, basis, x0, &cfg, &mut rng, 0, c as usize, &mut sink).unwrap();
        secs += t.elapsed().as_secs_f64();
        steps += r.steps;
        acc += r.acceptance_rate() / 4.0;
        chains.push(sink.samples);
    }
    let (mut min_ess, mut max_rhat) = (f64::INFINITY, 0.0f64);
    for i in 0..m {
        if p.hi[i] - p.lo[i] < 1e-9 {
            continue;
        }
        let cols: Vec<Vec<f64>> = chains
            .iter()
            .map(|s| s.chunks_exact(m).map(|x| x[i]).collect())
            .collect();
        let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
        min_ess = min_ess.min(ess_bulk(&refs));
        max_rhat = max_rhat.max(rhat(&refs));
    }
    Result {
        min_ess_per_s: min_ess / secs,
        ess_per_draw: min_ess / (per_chain * 4) as f64,
        ns_per_step: secs / steps as f64 * 1e9,
        max_rhat,
        acceptance: acc,
    }
}

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let draws: u64 = std::env::var("DRAWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if full { 100_000 } else { 2_000 });
    let sizes: &[(usize, usize)] = if full {
        &[(5, 43), (13, 92), (30, 300)]
    } else {
        &[(5, 43)]
    };
    println!("min-ESS per CPU-second, {draws} draws over 4 chains, one core");
    for &(n, m) in sizes {
        for radius in [false, true] {
            let p = instance(n, m, radius, 42 + m as u64);
            let basis = Basis::new(&p).unwrap();
            let (x0, _) = chebyshev_centre(&p, &basis).unwrap();
            let d = basis.dim as u64;
            println!(
                "{m} x {n} {} (d = {d})",
                if radius { "radius" } else { "full" }
            );
            let walks: [(&str, Walk, u64, u64); 6] = [
                (
                    "coordinate HR, thin d",
                    Walk::CoordinateHitAndRun { rounding: true },
                    d,
                    100 * d,
                ),
                (
                    "hit-and-run, thin 1",
                    Walk::HitAndRun { rounding: false },
                    1,
                    100 * d,
                ),
                (
                    "hit-and-run rounded, thin 1",
                    Walk::HitAndRun { rounding: true },
                    1,
                    100 * d,
                ),
                (
                    "billiard, thin 1",
                    Walk::Billiard {
                        accelerated: true,
                        rounding: false,
                    },
                    1,
                    10 * d,
                ),
                (
                    "billiard rounded, thin 1",
                    Walk::Billiard {
                        accelerated: true,
                        rounding: true,
                    },
                    1,
                    20 * d,
                ),
                (
                    "billiard plain, thin 1",
                    Walk::Billiard {
                        accelerated: false,
                        rounding: false,
                    },
                    1,
                    10 * d,
                ),
            ];
            for (name, walk, thin, burn) in walks {
                let r = measure(&p, &basis, &x0, walk, draws, thin, burn);
                println!(
                    "  {name:24} {:9.0} ESS/s  {:6.3} ESS/draw  {:8.1} ns/step  R-hat {:.3}  acceptance {:.2}",
                    r.min_ess_per_s, r.ess_per_draw, r.ns_per_step, r.max_rhat, r.acceptance
                );
            }
        }
    }
}
