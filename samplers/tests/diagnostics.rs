//! R̂ and ESS against chains with known answers.

use musclespace_samplers::*;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::Xoshiro256PlusPlus;

/// `n` draws of a stationary Gaussian AR(1), `x_t = ρ x_{t−1} + √(1−ρ²) ε_t`.
fn ar1(rng: &mut Xoshiro256PlusPlus, rho: f64, n: usize, shift: f64) -> Vec<f64> {
    let mut x: f64 = rng.sample(StandardNormal);
    let s = (1.0 - rho * rho).sqrt();
    (0..n)
        .map(|_| {
            x = rho * x + s * rng.sample::<f64, _>(StandardNormal);
            x + shift
        })
        .collect()
}

#[test]
fn ess_matches_ar1_theory() {
    // ESS = M n (1−ρ)/(1+ρ). The Geyer estimate has a relative sd of
    // roughly sqrt(2 τ_cut / n) ~ 2-4 % here; tolerance 12 %.
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    for &rho in &[0.0, 0.5, 0.9] {
        let (m, n) = (4, 20_000);
        let chains: Vec<Vec<f64>> = (0..m).map(|_| ar1(&mut rng, rho, n, 0.0)).collect();
        let refs: Vec<&[f64]> = chains.iter().map(|c| c.as_slice()).collect();
        let want = (m * n) as f64 * (1.0 - rho) / (1.0 + rho);
        for (what, got) in [("basic", ess_basic(&refs)), ("bulk", ess_bulk(&refs))] {
            assert!(
                (got / want - 1.0).abs() < 0.12,
                "ρ={rho} {what}: ESS {got} vs {want}"
            );
        }
        let r = rhat(&refs);
        assert!((0.99..1.01).contains(&r), "ρ={rho}: R̂ {r}");
        assert!((rhat_basic(&refs) - 1.0).abs() < 0.01);
    }
}

#[test]
fn rhat_flags_shifted_chains() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(10);
    let chains: Vec<Vec<f64>> = (0..4)
        .map(|k| ar1(&mut rng, 0.3, 2000, if k == 0 { 3.0 } else { 0.0 }))
        .collect();
    let refs: Vec<&[f64]> = chains.iter().map(|c| c.as_slice()).collect();
    // Rank normalisation compresses the shift (basic ≈ 1.7, rank ≈ 1.47).
    assert!(rhat(&refs) > 1.3, "{}", rhat(&refs));
    assert!(rhat_basic(&refs) > 1.5);
    // A trend within one chain is caught by splitting.
    let trend: Vec<f64> = (0..4000)
        .map(|i| i as f64 / 400.0 + rng.random::<f64>())
        .collect();
    assert!(rhat(&[&trend]) > 1.5);
}

#[test]
fn constant_and_degenerate_coordinates() {
    let c = vec![0.25; 100];
    assert_eq!(rhat(&[&c, &c]), 1.0);
    assert_eq!(ess_bulk(&[&c, &c]), 200.0);
    assert_eq!(ess_basic(&[&c, &c]), 200.0);
    let (a, b) = (vec![0.0; 100], vec![1.0; 100]);
    assert_eq!(rhat(&[&a, &b]), f64::INFINITY);
    assert!(ess_bulk(&[&[1.0, 2.0]]).is_nan(), "too short");
}

#[test]
fn diagnostics_sink_streams_and_thins() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let mut sinks = Vec::new();
    let mut all = Vec::new();
    for chain in 0..4 {
        let col = ar1(&mut rng, 0.5, 10_000, 0.0);
        let mut s = DiagnosticsSink::with_cap(2, 1000);
        let draws: Vec<f64> = col.iter().flat_map(|&v| [v, 7.0]).collect();
        for (k, batch) in draws.chunks(2 * 256).enumerate() {
            assert!(s.batch(0, chain, (k * 256) as u64, batch).unwrap());
        }
        assert_eq!(s.count(), 10_000);
        assert!(s.kept().len() / 2 <= 1000 && s.kept().len() / 2 >= 500);
        // Kept draws are exactly every stride-th draw.
        let stride = s.stride() as usize;
        assert_eq!(stride, 16);
        for (j, x) in s.kept().chunks_exact(2).enumerate() {
            assert_eq!(x[0], col[j * stride]);
        }
        all.extend(col);
        sinks.push(s);
    }
    let refs: Vec<&DiagnosticsSink> = sinks.iter().collect();
    let fd = FrameDiagnostics::from_chains(&refs);
    let mean = all.iter().sum::<f64>() / all.len() as f64;
    let min = all.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((fd.mean[0] - mean).abs() < 1e-12);
    assert_eq!(fd.min[0], min);
    assert_eq!((fd.mean[1], fd.min[1], fd.max[1]), (7.0, 7.0, 7.0));
    assert_eq!(
        (fd.rhat[1], fd.ess_bulk[1]),
        (1.0, (4 * fd.draws_per_chain) as f64)
    );
    assert_eq!(fd.n_draws, 40_000);
    // Stride 16 ≫ AR(1) correlation time: thinned draws ≈ independent.
    let n_thin = (4 * fd.draws_per_chain) as f64;
    assert!(
        (fd.ess_bulk[0] / n_thin - 1.0).abs() < 0.15,
        "{} of {n_thin}",
        fd.ess_bulk[0]
    );
    assert!((fd.rhat[0] - 1.0).abs() < 0.02);
}

#[test]
fn sampler_chains_converge_on_simplex() {
    let d = 5;
    let problem = FrameProblem {
        n_rows: 1,
        n_cols: d + 1,
        a: vec![1.0; d + 1],
        b: vec![1.0],
        lo: vec![0.0; d + 1],
        hi: vec![1.0; d + 1],
    };
    let basis = Basis::new(&problem).unwrap();
    let (x0, _) = chebyshev_centre(&problem, &basis).unwrap();
    let cfg = ChainConfig::new(
        Walk::CoordinateHitAndRun { rounding: false },
        20_000,
        1,
        1000,
    );
    let tasks: Vec<Task> = (0..4)
        .map(|c| Task {
            frame_idx: 0,
            chain_idx: c,
            problem: &problem,
            basis: &basis,
            start: &x0,
            cfg: &cfg,
        })
        .collect();
    let out = run_tasks(&tasks, 5, |_, _| DiagnosticsSink::new(d + 1));
    let sinks: Vec<&DiagnosticsSink> = out.iter().map(|o| &o.sink).collect();
    let fd = FrameDiagnostics::from_chains(&sinks);
    for i in 0..=d {
        assert!(fd.rhat[i] < 1.02, "R̂[{i}] = {}", fd.rhat[i]);
        assert!(fd.ess_bulk[i] > 500.0, "ESS[{i}] = {}", fd.ess_bulk[i]);
        assert!((fd.mean[i] - 1.0 / 6.0).abs() < 0.01);
    }
}

#[test]
fn tail_ess_and_mcse_match_independent_and_ar1_theory() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
    let (m, n) = (4, 20_000);
    // Independent draws: the tail indicators are Bernoulli(0.05), ESS = M n.
    let iid: Vec<Vec<f64>> = (0..m).map(|_| ar1(&mut rng, 0.0, n, 0.0)).collect();
    let refs: Vec<&[f64]> = iid.iter().map(|c| c.as_slice()).collect();
    let t = ess_tail(&refs);
    // Relative sd of a Geyer ESS of a Bernoulli(0.05) series ~ a few %; 15 %.
    assert!((t / (m * n) as f64 - 1.0).abs() < 0.15, "iid tail ESS {t}");
    // AR(1), ρ = 0.5: MCSE of the mean = sd · sqrt((1+ρ)/(1−ρ) / (M n)), sd = 1.
    let rho = 0.5;
    let ar: Vec<Vec<f64>> = (0..m).map(|_| ar1(&mut rng, rho, n, 0.0)).collect();
    let refs: Vec<&[f64]> = ar.iter().map(|c| c.as_slice()).collect();
    let want = ((1.0 + rho) / (1.0 - rho) / (m * n) as f64).sqrt();
    let got = mcse_mean(&refs);
    assert!((got / want - 1.0).abs() < 0.1, "MCSE {got} vs {want}");
    // Correlation lowers the tail ESS below the iid one.
    assert!(ess_tail(&refs) < 0.8 * t, "{} vs iid {t}", ess_tail(&refs));
    // A chain that never visits the lower tail: tail ESS collapses while bulk stays high.
    let mut stuck = ar.clone();
    for x in stuck[0].iter_mut() {
        *x = x.abs() + 0.5;
    }
    let refs: Vec<&[f64]> = stuck.iter().map(|c| c.as_slice()).collect();
    assert!(ess_tail(&refs) < 0.5 * ess_tail(&ar.iter().map(|c| c.as_slice()).collect::<Vec<_>>()));
}

#[test]
fn dispersed_starts_are_feasible_distinct_and_reproducible() {
    let d = 6;
    let problem = FrameProblem {
        n_rows: 1,
        n_cols: d + 1,
        a: vec![1.0; d + 1],
        b: vec![1.0],
        lo: vec![0.0; d + 1],
        hi: vec![1.0; d + 1],
    };
    let basis = Basis::new(&problem).unwrap();
    let (cheb, _) = chebyshev_centre(&problem, &basis).unwrap();
    let starts: Vec<Vec<f64>> = (0..8)
        .map(|c| dispersed_start(&problem, &basis, &cheb, &mut start_stream(3, 5, c)).unwrap())
        .collect();
    for (c, s) in starts.iter().enumerate() {
        assert!(problem.is_feasible(s), "chain {c}");
        assert!(
            inscribed_radius(&problem, &basis, s) > 0.0,
            "chain {c} on the boundary"
        );
        let again =
            dispersed_start(&problem, &basis, &cheb, &mut start_stream(3, 5, c as u64)).unwrap();
        assert_eq!(*s, again);
        // 50-90 % of the way to the boundary: well away from the centre.
        let dist = s
            .iter()
            .zip(&cheb)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        assert!(dist > 0.05, "chain {c} starts {dist} from the centre");
    }
    for i in 0..8 {
        for j in 0..i {
            assert_ne!(starts[i], starts[j]);
        }
    }
}

/// The combined per-actuator diagnostics (one split, one sort) give the
/// separate functions' values bit for bit: continuous draws, draws with
/// ties and at bounds (exact repeats, ±0), constant chains, short chains.
#[test]
fn combined_diagnostics_equal_the_separate_ones_bitwise() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(31);
    for case in 0..40 {
        let (m, n) = (1 + case % 5, 3 + (case * 37) % 400);
        let chains: Vec<Vec<f64>> = (0..m)
            .map(|c| {
                (0..n)
                    .map(|i| match case % 4 {
                        0 => rng.sample::<f64, _>(StandardNormal),
                        // Clamped onto bounds: many exact 0s and 1s, some -0.0.
                        1 => {
                            let v: f64 = rng.sample::<f64, _>(StandardNormal).clamp(0.0, 1.0);
                            if i % 7 == 0 && v <= 0.0 {
                                -0.0
                            } else {
                                v
                            }
                        }
                        // Few distinct values.
                        2 => (rng.random::<f64>() * 4.0).floor(),
                        _ => c as f64,
                    })
                    .collect()
            })
            .collect();
        let refs: Vec<&[f64]> = chains.iter().map(|c| c.as_slice()).collect();
        let (r, e, t) = rhat_ess_bulk_tail(&refs);
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        assert!(
            same(r, rhat(&refs)),
            "case {case}: rhat {r} vs {}",
            rhat(&refs)
        );
        assert!(
            same(e, ess_bulk(&refs)),
            "case {case}: ess {e} vs {}",
            ess_bulk(&refs)
        );
        assert!(
            same(t, ess_tail(&refs)),
            "case {case}: tail {t} vs {}",
            ess_tail(&refs)
        );
    }
}
