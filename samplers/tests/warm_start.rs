//! Warm starts: from any point of the previous frame (interior, a walk's
//! end state, or one pushed onto bounds), the start in a perturbed next
//! frame is feasible and inside by at least `margin` times the Chebyshev
//! radius; when the previous point already lies in the new polytope it is
//! kept (up to the margin's pull toward the centre). The billiard walk's
//! `chord_point`.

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
        if same && kind != 2 {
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

/// The billiard walk's first diameter estimate at `chord_point` (a warm
/// start passes the Chebyshev centre): from a start near a vertex it is
/// then at least the longest basis chord through the centre, so a short
/// burn-in keeps a long trajectory; the target stays uniform (the
/// d-simplex's marginals are Beta(1, d), KS at α = 1e-3), and a point off
/// the polytope is refused.
#[test]
fn billiard_chord_point_sets_the_first_diameter_estimate() {
    let d = 6;
    let p = simplex(d);
    let m = p.n_cols;
    let basis = Basis::new(&p).unwrap();
    let (centre, _) = chebyshev_centre(&p, &basis).unwrap();
    // Near the vertex e_0: every basis chord through it is short.
    let mut near: Vec<f64> = vec![0.01 / d as f64; m];
    near[0] = 0.99;
    let walk = Walk::Billiard {
        accelerated: true,
        rounding: false,
    };
    let tau = |point: Option<&Vec<f64>>| {
        let mut cfg = ChainConfig::new(walk, 1, 1, 0);
        cfg.chord_point = point.map(|c| std::sync::Arc::new(c.clone()));
        let chain = Chain::start::<()>(&p, &basis, &near, &cfg, stream(1, 0, 0)).unwrap();
        chain.report().trajectory_length.unwrap()
    };
    let (plain, at_centre) = (tau(None), tau(Some(&centre)));
    // Every basis chord through the centre is longer than 1/d here.
    assert!(
        at_centre > 2.0 * plain && at_centre >= TAU_PER_CHORD / d as f64,
        "tau {plain} from the start, {at_centre} with the centre"
    );
    // Draws 22 trajectories from the start, one per chain: independent.
    let mut cfg = ChainConfig::new(walk, 1, 20, 2);
    cfg.chord_point = Some(std::sync::Arc::new(centre.clone()));
    let mut xs = Vec::new();
    for c in 0..2000 {
        let mut chain = Chain::start::<()>(&p, &basis, &near, &cfg, stream(3, 0, c)).unwrap();
        let mut sink = CollectSink::default();
        chain.emit(1, 0, c as usize, &mut sink).unwrap();
        xs.extend(sink.samples);
    }
    let n = xs.len() / m;
    for i in [0, 3, d] {
        let mut xi: Vec<f64> = xs.chunks_exact(m).map(|x| x[i]).collect();
        let ks = ks_stat(&mut xi, |x| 1.0 - (1.0 - x.clamp(0.0, 1.0)).powi(d as i32));
        assert!(ks < ks_crit(n), "x{i}: KS {ks} >= {}", ks_crit(n));
    }
    let mut bad = ChainConfig::new(walk, 1, 1, 0);
    bad.chord_point = Some(std::sync::Arc::new(vec![2.0; m]));
    let r = Chain::start::<()>(&p, &basis, &near, &bad, stream(1, 0, 0));
    assert!(matches!(r, Err(ChainError::Start(_))));
}
