//! Every walk samples the uniform distribution: analytic marginals on a
//! simplex (Beta(1, d)) and a box slice (uniform), KS at α = 1e-3 on
//! near-independent draws (400 chains × 5 draws, thin 200, burn-in 1000).
//! Checked by hand to pass for seeds 1..=12 (max KS over the 25 statistics
//! 0.027-0.040 against the critical 0.0436), so the fixed seed is not cherry-picked.

mod common;
use common::*;
use musclespace_samplers::*;
use statrs::distribution::{Beta, ContinuousCDF};

fn cfg(walk: Walk) -> ChainConfig {
    ChainConfig::new(walk, 5, 200, 1000)
}

#[test]
fn simplex_marginals_are_beta_1_d() {
    let d = 4;
    let problem = simplex(d);
    let beta = Beta::new(1.0, d as f64).unwrap();
    for (name, walk) in walks() {
        let (draws, reps) = sample(&problem, &cfg(walk), 400, 7);
        let n = draws.len() / (d + 1);
        assert_eq!(n, 2000);
        for i in 0..=d {
            let mut xs: Vec<f64> = draws.chunks_exact(d + 1).map(|x| x[i]).collect();
            let mean = xs.iter().sum::<f64>() / n as f64;
            // Beta(1,4): mean 0.2, sd = sqrt(4/(25·6)) ≈ 0.163
            let se = (4.0f64 / 150.0).sqrt() / (n as f64).sqrt();
            assert!((mean - 0.2).abs() < 5.0 * se, "{name}: mean x{i} = {mean}");
            let ks = ks_stat(&mut xs, |x| beta.cdf(x));
            assert!(ks < ks_crit(n), "{name}: KS x{i} = {ks} ≥ {}", ks_crit(n));
        }
        let acc = reps.iter().map(|r| r.acceptance_rate()).sum::<f64>() / reps.len() as f64;
        assert!(acc > 0.05, "{name}: acceptance {acc}");
        if let Walk::RandomWalk {
            step: StepSize::Tuned { .. },
        } = walk
        {
            assert!((acc - 0.3).abs() < 0.1, "{name}: tuned acceptance {acc}");
        }
    }
}

#[test]
fn box_slice_marginals_are_uniform() {
    let c = 1.3;
    let problem = box_slice(c);
    for (name, walk) in walks() {
        let (draws, _) = sample(&problem, &cfg(walk), 400, 11);
        let n = draws.len() / 3;
        let mut x1: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
        let mut x3: Vec<f64> = draws.chunks_exact(3).map(|x| x[2]).collect();
        // The crate's documented equality tolerance (every emitted draw is
        // checked against it and re-projected beyond it).
        let drift = draws
            .chunks_exact(3)
            .map(|x| (x[0] + x[1] - c).abs())
            .fold(0.0, f64::max);
        eprintln!("{name}: max |x1 + x2 - c| = {drift:e}");
        assert!(drift <= problem.residual_tol(), "{name}: drift {drift:e}");
        let ks1 = ks_stat(&mut x1, |x| ((x - 0.3) / 0.7).clamp(0.0, 1.0));
        let ks3 = ks_stat(&mut x3, |x| x.clamp(0.0, 1.0));
        assert!(ks1 < ks_crit(n), "{name}: KS x1 {ks1}");
        assert!(ks3 < ks_crit(n), "{name}: KS x3 {ks3}");
    }
}

#[test]
fn rounding_is_applied_after_enough_burn_in() {
    let problem = simplex(6);
    for walk in [
        Walk::CoordinateHitAndRun { rounding: true },
        Walk::HitAndRun { rounding: true },
        Walk::Billiard {
            accelerated: true,
            rounding: true,
        },
        Walk::Billiard {
            accelerated: false,
            rounding: true,
        },
    ] {
        let (_, reps) = sample(&problem, &ChainConfig::new(walk, 10, 1, 2000), 2, 3);
        assert!(reps.iter().all(|r| r.rounded), "{walk:?}");
        let (_, reps) = sample(&problem, &ChainConfig::new(walk, 10, 1, 10), 2, 3);
        assert!(
            reps.iter().all(|r| !r.rounded),
            "{walk:?}: too short a burn-in skips rounding"
        );
    }
}

#[test]
fn ks_has_power_against_unmixed_chains() {
    // Negative control: 5 draws 1 step apart right after the Chebyshev
    // centre are far from Beta(1, d) and must fail the same test.
    let d = 4;
    let problem = simplex(d);
    let beta = Beta::new(1.0, d as f64).unwrap();
    let (draws, _) = sample(
        &problem,
        &ChainConfig::new(Walk::HitAndRun { rounding: false }, 5, 1, 0),
        400,
        7,
    );
    let mut xs: Vec<f64> = draws.chunks_exact(d + 1).map(|x| x[0]).collect();
    let n = xs.len();
    assert!(ks_stat(&mut xs, |x| beta.cdf(x)) > ks_crit(n));
}

/// The rounding rule (`ChainConfig::round_min_spread`): in a box slice as
/// wide every way (x ∈ [0, 1]^12, one equality) the coordinate walk keeps
/// its basis; stretch four of the muscles' boxes to [0, 8] and it rotates
/// onto the principal axes. With the rule off (0) it always rotates. The
/// draws stay in the polytope either way.
#[test]
fn rounding_rule_keeps_the_basis_on_a_round_body_and_rotates_on_a_long_one() {
    let m = 12;
    let slice = |hi_long: f64| FrameProblem {
        n_rows: 1,
        n_cols: m,
        a: vec![1.0; m],
        b: vec![0.5 * (m as f64 - 4.0) + 0.5 * 4.0 * hi_long],
        lo: vec![0.0; m],
        hi: (0..m).map(|i| if i < 4 { hi_long } else { 1.0 }).collect(),
    };
    let walk = Walk::CoordinateHitAndRun { rounding: true };
    let burn = 1000 * (m as u64 - 1);
    for (hi_long, min_spread, rounds) in [
        (1.0, ROUND_MIN_SPREAD, false),
        (8.0, ROUND_MIN_SPREAD, true),
        (1.0, 0.0, true),
    ] {
        let p = slice(hi_long);
        let cfg = ChainConfig {
            round_min_spread: min_spread,
            ..ChainConfig::new(walk, 200, 1, burn)
        };
        let (draws, reps) = sample(&p, &cfg, 4, 5);
        assert!(
            reps.iter().all(|r| r.rounded == rounds),
            "boxes up to {hi_long}, rule {min_spread}: rounded {:?}",
            reps.iter().map(|r| r.rounded).collect::<Vec<_>>()
        );
        assert!(draws.chunks_exact(m).all(|x| p.is_feasible(x)));
    }
}
