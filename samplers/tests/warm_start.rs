//! Warm starts: from any point of the previous frame (interior, a walk's
//! end state, or one pushed onto bounds), the start in a perturbed next
//! frame is feasible and inside by at least `margin` times the Chebyshev
//! radius; when the previous point already lies in the new polytope it is
//! kept (up to the margin's pull toward the centre).

mod common;
use common::*;
use musclespace_samplers::*;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};

/// Frame k+1: A + ε E, b' = A' x0' with x0' = x0 + ε e kept in (0.05, 0.95),
/// and bounds moved inward or outward by up to ε/10.
fn perturbed(p: &FrameProblem, x0: &[f64], eps: f64, seed: u64) -> FrameProblem {
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let mut u = || rng.random::<f64>() * 2.0 - 1.0;
    let a: Vec<f64> = p.a.iter().map(|v| v + eps * u()).collect();
    let x1: Vec<f64> = x0
        .iter()
        .map(|v| (v + eps * u()).clamp(0.05, 0.95))
        .collect();
    let b = a
        .chunks_exact(p.n_cols)
        .map(|row| row.iter().zip(&x1).map(|(a, x)| a * x).sum())
        .collect();
    let lo = p.lo.iter().map(|v| v + 0.1 * eps * u().abs()).collect();
    let hi = p.hi.iter().map(|v| v - 0.1 * eps * u().abs()).collect();
    FrameProblem {
        a,
        b,
        lo,
        hi,
        ..p.clone()
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn warm_start_is_strictly_inside_the_next_frame(
        seed in any::<u64>(), n in 1usize..5, extra in 3usize..10, eps in 0.0f64..0.3,
        kind in 0usize..3, margin in 0.001f64..0.5, same in any::<bool>(),
    ) {
        let eps = if same { 0.0 } else { eps };
        let m = n + extra;
        let (p0, x0) = random_problem(seed, n, m);
        let b0 = Basis::new(&p0).unwrap();
        let (c0, _) = chebyshev_centre(&p0, &b0).unwrap();
        let mut rng = stream(seed, 0, 0);
        let prev = match kind {
            0 => dispersed_start(&p0, &b0, &c0, &mut rng).unwrap(),
            1 => {
                let cfg = ChainConfig::new(Walk::HitAndRun { rounding: false }, 1, 50, 0);
                let mut sink = CollectSink::default();
                run_chain(&p0, &b0, &c0, &cfg, &mut rng, 0, 0, &mut sink).unwrap();
                sink.samples
            }
            // A vertex-like point: a feasible point clamped onto its bounds
            // where it is near them (off A x = b: the projection must fix it).
            _ => x0.iter().map(|&v| if v < 0.3 { 0.0 } else if v > 0.7 { 1.0 } else { v }).collect(),
        };
        let p1 = perturbed(&p0, &x0, eps, seed ^ 1);
        let Ok(b1) = Basis::new(&p1) else { return Ok(()) };
        // Frames without interior are not sampled: nothing to start.
        let Ok((c1, r1)) = chebyshev_centre(&p1, &b1) else { return Ok(()) };
        let w = warm_start(&p1, &b1, &c1, &prev, margin).unwrap();
        prop_assert!(p1.is_feasible(&w.x), "infeasible warm start");
        prop_assert!(p1.residual_inf(&w.x) <= p1.residual_tol());
        let r = inscribed_radius(&p1, &b1, &w.x);
        prop_assert!(r >= margin * r1 * (1.0 - 1e-9), "radius {r} < margin {margin} x {r1}");
        prop_assert!(w.lambda_max > 0.0 && w.lambda_max <= 1.0);
        prop_assert!((w.lambda - (1.0 - margin) * w.lambda_max).abs() <= 1e-15);
        // Unperturbed frame and an interior previous point: it stays where it
        // was, pulled toward the centre by the margin only.
        if eps == 0.0 && kind != 2 {
            prop_assert_eq!(w.lambda_max, 1.0);
            for i in 0..m {
                let want = c1[i] + (1.0 - margin) * (prev[i] - c1[i]);
                prop_assert!((w.x[i] - want).abs() <= 1e-9, "x[{}] {} != {}", i, w.x[i], want);
            }
        }
    }
}

#[test]
fn warm_start_refuses_bad_input() {
    let (p, _) = random_problem(3, 2, 6);
    let b = Basis::new(&p).unwrap();
    let (c, _) = chebyshev_centre(&p, &b).unwrap();
    for (prev, margin) in [
        (vec![0.5; 5], 0.01),
        (vec![f64::NAN; 6], 0.01),
        (vec![0.5; 6], 0.0),
        (vec![0.5; 6], 1.0),
        (vec![0.5; 6], f64::NAN),
    ] {
        let e = warm_start(&p, &b, &c, &prev, margin).unwrap_err();
        assert!(matches!(e, InteriorError::BadPoint { .. }), "{e:?}");
    }
}

/// Coordinate hit-and-run on axes carried from a neighbouring frame: they
/// become an orthonormal basis of this frame's null space, the chain counts
/// as rounded without re-rounding, and the target stays uniform (the
/// d-simplex's marginals are Beta(1, d), KS at α = 1e-3).
#[test]
fn carried_axes_fit_the_new_frame_and_keep_the_target_uniform() {
    let d = 6;
    let target = simplex(d);
    let m = target.n_cols;
    // The frame before: the simplex with its row perturbed by up to 10 %.
    let mut before = simplex(d);
    before.a = (0..m)
        .map(|i| 1.0 + 0.1 * ((i as f64 * 1.7).sin()))
        .collect();
    let b0 = Basis::new(&before).unwrap();
    let (c0, _) = chebyshev_centre(&before, &b0).unwrap();
    let walk = Walk::CoordinateHitAndRun { rounding: true };
    let cfg0 = ChainConfig::new(walk, 10, 1, 2000);
    let mut chain = Chain::start::<()>(&before, &b0, &c0, &cfg0, stream(1, 0, 0)).unwrap();
    chain.emit(10, 0, 0, &mut CollectSink::default()).unwrap();
    assert!(chain.report().rounded, "the frame before rounded");
    let axes = chain.axes().expect("rounded axes");
    assert_eq!(axes.len(), m * d);

    let basis = Basis::new(&target).unwrap();
    let (x0, _) = chebyshev_centre(&target, &basis).unwrap();
    // Too short a burn-in to round (fewer than 2d snapshots): only the
    // carried axes can make it rounded. Draws 200 steps apart, as in the
    // uniformity tests, so the KS bound for independent draws applies.
    let mut cfg = ChainConfig::new(walk, 5, 200, 4);
    cfg.axes = Some(std::sync::Arc::new(axes));
    let mut draws = Vec::new();
    for c in 0..400 {
        let mut chain = Chain::start::<()>(&target, &basis, &x0, &cfg, stream(2, 0, c)).unwrap();
        let mut sink = CollectSink::default();
        chain.emit(cfg.samples, 0, c as usize, &mut sink).unwrap();
        assert!(chain.report().rounded, "carried axes count as rounded");
        let dirs = chain.axes().unwrap();
        for j in 0..d {
            let col = &dirs[j * m..(j + 1) * m];
            // In ker A (A = 1ᵀ) and orthonormal.
            assert!(col.iter().sum::<f64>().abs() < 1e-12);
            for k in 0..d {
                let dot: f64 = col
                    .iter()
                    .zip(&dirs[k * m..(k + 1) * m])
                    .map(|(a, b)| a * b)
                    .sum();
                assert!(
                    (dot - f64::from(j == k)).abs() < 1e-12,
                    "axes {j}, {k}: {dot}"
                );
            }
        }
        draws.extend(sink.samples);
    }
    let n = draws.len() / m;
    for i in [0, 3, d] {
        let mut xi: Vec<f64> = draws.chunks_exact(m).map(|x| x[i]).collect();
        let ks = ks_stat(&mut xi, |x| 1.0 - (1.0 - x.clamp(0.0, 1.0)).powi(d as i32));
        assert!(ks < ks_crit(n), "x{i}: KS {ks} >= {}", ks_crit(n));
    }
    // Axes of another dimension do not fit: the chain rounds by itself.
    let mut other = ChainConfig::new(walk, 10, 1, 4);
    other.axes = Some(std::sync::Arc::new(vec![0.5; m * (d - 1)]));
    let chain = Chain::start::<()>(&target, &basis, &x0, &other, stream(3, 0, 0)).unwrap();
    assert!(!chain.report().rounded);
}
