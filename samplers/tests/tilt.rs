//! The tilted target `∝ exp(−β J)` on a polytope, coordinate hit-and-run
//! and exact HMC: exact marginals on a box slice and a triangle (KS at fixed
//! seeds), β = 0 is the uniform walk draw for draw, large β concentrates at
//! the minimiser at the rate of the Laplace approximation, and walks without
//! a tilted kernel refuse it (exact HMC also refuses no tilt, or a tilt that
//! is not definite).

/// The tilted walks with their (thin, burn-in) for the KS tests: a sweep
/// thinning of 20 coordinate steps, or one HMC trajectory.
fn tilted_walks() -> Vec<(&'static str, Walk, u64, u64)> {
    vec![
        (
            "coordinate",
            Walk::CoordinateHitAndRun { rounding: false },
            20,
            2000,
        ),
        (
            "coordinate rounded",
            Walk::CoordinateHitAndRun { rounding: true },
            20,
            2000,
        ),
        ("exact HMC", Walk::ExactHmc, 1, 100),
    ]
}

mod common;
use common::*;
use musclespace_samplers::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// `J = ½‖x − c‖²`.
fn around(c: &[f64], beta: f64) -> Tilt {
    let m = c.len();
    let mut p = vec![0.0; m * m];
    for i in 0..m {
        p[i * m + i] = 1.0;
    }
    Tilt {
        beta,
        p,
        q: c.iter().map(|v| -v).collect(),
    }
}

fn tn_cdf(mu: f64, sd: f64, lo: f64, hi: f64) -> impl Fn(f64) -> f64 {
    let z = Normal::new(mu, sd).unwrap();
    let (fa, fb) = (z.cdf(lo), z.cdf(hi));
    move |x| (z.cdf(x) - fa) / (fb - fa)
}

/// On {x ∈ [0,1]³ : x1 + x2 = 0.8} with J = ½‖x − (0.1, 0.5, 0.7)‖² and
/// β = 10: x1 ~ N(0.2, 1/20) on [0, 0.8] and x3 ~ N(0.7, 1/10) on [0, 1],
/// independent (complete the square along the slice).
#[test]
fn tilted_box_slice_has_the_closed_form_marginals() {
    let p = box_slice(0.8);
    for (rounding, (name, walk, thin, burn)) in tilted_walks()
        .into_iter()
        .enumerate()
        .map(|(k, w)| (k == 1, w))
    {
        let cfg = ChainConfig {
            tilt: Some(around(&[0.1, 0.5, 0.7], 10.0)),
            ..ChainConfig::new(walk, 1000, thin, burn)
        };
        let (draws, reps) = sample(&p, &cfg, 4, 3);
        assert!(reps.iter().all(|r| r.rounded == rounding), "{name}");
        let n = draws.len() / 3;
        assert!(draws.chunks_exact(3).all(|x| p.is_feasible(x)));
        let mut x1: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
        let mut x3: Vec<f64> = draws.chunks_exact(3).map(|x| x[2]).collect();
        let d1 = ks_stat(&mut x1, tn_cdf(0.2, (1.0f64 / 20.0).sqrt(), 0.0, 0.8));
        let d3 = ks_stat(&mut x3, tn_cdf(0.7, (1.0f64 / 10.0).sqrt(), 0.0, 1.0));
        assert!(d1 < ks_crit(n), "x1 ({name}): KS {d1:.4}");
        assert!(d3 < ks_crit(n), "x3 ({name}): KS {d3:.4}");
        // Not the uniform marginal (the test can tell them apart).
        let mut u1: Vec<f64> = x1.clone();
        assert!(ks_stat(&mut u1, |x| x / 0.8) > 5.0 * ks_crit(n));
    }
}

#[test]
fn zero_tilt_is_the_uniform_walk_draw_for_draw() {
    let (p, _) = random_problem(7, 3, 12);
    for rounding in [false, true] {
        let walk = Walk::CoordinateHitAndRun { rounding };
        let plain = ChainConfig::new(walk, 500, 3, 300);
        let zero = ChainConfig {
            tilt: Some(around(&[0.5; 12], 0.0)),
            ..plain.clone()
        };
        let (a, _) = sample(&p, &plain, 2, 1);
        let (b, _) = sample(&p, &zero, 2, 1);
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}

/// A minimiser deep inside (c = 0.5 in [0, 1]⁵, σ = β^{-1/2} = 0.01): the
/// draws are N(c, I/β) on the slice up to e^{-1250}, so E‖x − c‖² = d/β
/// (d = 5). Tolerance: 6 standard errors of the mean of a χ²₅/β over the
/// effective draws (thinning 5 sweeps leaves them nearly independent).
#[test]
fn large_tilt_concentrates_at_the_laplace_rate() {
    let m = 6;
    let p = pinned_six();
    let beta = 1e4;
    for (walk, thin) in [
        (Walk::CoordinateHitAndRun { rounding: false }, 25),
        (Walk::ExactHmc, 1),
    ] {
        let cfg = ChainConfig {
            tilt: Some(around(&[0.5; 6], beta)),
            ..ChainConfig::new(walk, 2000, thin, 500)
        };
        let (draws, _) = sample(&p, &cfg, 4, 9);
        let sq: Vec<f64> = draws
            .chunks_exact(m)
            .map(|x| x.iter().map(|v| (v - 0.5) * (v - 0.5)).sum::<f64>() * beta)
            .collect();
        assert_chi2_mean(&sq, 5.0, &format!("{walk:?}: β E‖x − c‖²"));
    }
}

/// The mean of draws of a χ²_k statistic is k within 6 standard errors of
/// its mean over the (nearly independent) draws: sd √(2k/n).
fn assert_chi2_mean(v: &[f64], k: f64, what: &str) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let se = (2.0 * k / n).sqrt();
    assert!(
        (mean - k).abs() < 6.0 * se,
        "{what} = {mean:.3}, Laplace {k} ± {se:.3}"
    );
}

/// [0, 1]⁶ with x6 = 0.5: five free coordinates around c = 0.5.
fn pinned_six() -> FrameProblem {
    let m = 6;
    FrameProblem {
        n_rows: 1,
        n_cols: m,
        a: vec![0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        b: vec![0.5],
        lo: vec![0.0; m],
        hi: vec![1.0; m],
    }
}

#[test]
fn walks_without_a_tilted_kernel_refuse_a_tilt() {
    let (p, _) = random_problem(7, 3, 12);
    for (name, walk) in walks() {
        let cfg = ChainConfig {
            tilt: Some(around(&[0.5; 12], 1.0)),
            ..ChainConfig::new(walk, 10, 1, 10)
        };
        let ok = matches!(walk, Walk::CoordinateHitAndRun { .. });
        assert_eq!(cfg.validate().is_ok(), ok, "{name}");
    }
    let bad = ChainConfig {
        tilt: Some(around(&[0.5; 12], f64::NAN)),
        ..ChainConfig::new(Walk::CoordinateHitAndRun { rounding: false }, 10, 1, 10)
    };
    assert!(bad.validate().is_err());
    // P of the wrong size for the frame.
    let wrong = ChainConfig {
        tilt: Some(around(&[0.5; 5], 1.0)),
        ..ChainConfig::new(Walk::CoordinateHitAndRun { rounding: false }, 10, 1, 10)
    };
    let b = Basis::new(&p).unwrap();
    let (x0, _) = chebyshev_centre(&p, &b).unwrap();
    let mut rng = stream(1, 0, 0);
    let r = run_chain(
        &p,
        &b,
        &x0,
        &wrong,
        &mut rng,
        0,
        0,
        &mut CollectSink::default(),
    );
    assert!(matches!(r, Err(ChainError::Config(_))), "{r:?}");
    // Exact HMC: no tilt, β = 0, and a linear tilt (P = 0, not definite).
    for tilt in [None, Some(around(&[0.5; 12], 0.0))] {
        let cfg = ChainConfig {
            tilt,
            ..ChainConfig::new(Walk::ExactHmc, 10, 1, 10)
        };
        assert!(cfg.validate().is_err());
    }
    let linear = ChainConfig {
        tilt: Some(Tilt {
            beta: 1.0,
            p: vec![0.0; 144],
            q: vec![1.0; 12],
        }),
        ..ChainConfig::new(Walk::ExactHmc, 10, 1, 10)
    };
    let r = run_chain(
        &p,
        &b,
        &x0,
        &linear,
        &mut rng,
        0,
        0,
        &mut CollectSink::default(),
    );
    assert!(
        matches!(r, Err(ChainError::Config(e)) if e.contains("positive definite")),
        "{r:?}"
    );
}

/// Density of x0 on the triangle {x ≥ 0, Σx = 1} under J = ½‖x‖², up to a
/// constant: integrating y out, exp(−β a²/2 − β s²/4) erf(√β s / 2), s = 1 − a.
fn triangle_density(a: f64, beta: f64) -> f64 {
    let s = 1.0 - a;
    (-beta * a * a / 2.0 - beta * s * s / 4.0).exp()
        * statrs::function::erf::erf(beta.sqrt() * s / 2.0)
}

/// CDF of a density on [0, 1] by Simpson's rule on a fine grid.
fn cdf_on_unit(f: impl Fn(f64) -> f64) -> impl Fn(f64) -> f64 {
    let n = 4000;
    let h = 1.0 / n as f64;
    let mut acc = vec![0.0; n + 1];
    for i in 0..n {
        let (a, b) = (i as f64 * h, (i + 1) as f64 * h);
        acc[i + 1] = acc[i] + h / 6.0 * (f(a) + 4.0 * f(0.5 * (a + b)) + f(b));
    }
    let total = acc[n];
    move |x: f64| {
        let i = ((x / h).floor() as usize).min(n - 1);
        let frac = (x - i as f64 * h) / h;
        (acc[i] + frac * (acc[i + 1] - acc[i])) / total
    }
}

/// The 2-D triangle: a quadratic tilt (closed-form marginal up to a 1-D
/// quadrature) and a linear one, J = x0 with P = 0 (marginal ∝ (1 − a) e^{−β a}),
/// where every chord's conditional is the truncated exponential.
#[test]
fn tilted_triangle_has_the_closed_form_marginals() {
    let p = simplex(2);
    let beta = 6.0;
    let quad = around(&[0.0; 3], beta);
    let linear = Tilt {
        beta,
        p: vec![0.0; 9],
        q: vec![1.0, 0.0, 0.0],
    };
    let lin_cdf = |a: f64| {
        let i = |x: f64| {
            (1.0 - (1.0 - x) * (-beta * x).exp()) / beta - (1.0 - (-beta * x).exp()) / (beta * beta)
        };
        i(a) / i(1.0)
    };
    let quad_cdf = cdf_on_unit(|a| triangle_density(a, beta));
    for (name, tilt) in [("quadratic", quad), ("linear", linear)] {
        for (walk_name, walk, thin, burn) in tilted_walks() {
            // Exact HMC needs a definite P: the linear tilt is coordinate-only.
            if name == "linear" && walk == Walk::ExactHmc {
                continue;
            }
            let rounding = walk_name;
            let cfg = ChainConfig {
                tilt: Some(tilt.clone()),
                ..ChainConfig::new(walk, 1000, thin, burn)
            };
            let (draws, _) = sample(&p, &cfg, 4, 21);
            assert!(draws.chunks_exact(3).all(|x| p.is_feasible(x)));
            let mut x0: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
            let n = x0.len();
            let d = if name == "linear" {
                ks_stat(&mut x0, lin_cdf)
            } else {
                ks_stat(&mut x0, &quad_cdf)
            };
            assert!(d < ks_crit(n), "{name} tilt ({rounding}): KS {d:.4}");
        }
    }
}

/// The two-term target exp(−β J − γ ‖f0 + M x‖²) (effort and a joint's
/// load, `Tilt::with_norm_terms`).
fn two_term(effort: Tilt, gamma: f64, m: Vec<f64>, f0: Vec<f64>) -> Tilt {
    Tilt::with_norm_terms(
        effort,
        &[NormTerm {
            weight: gamma,
            m,
            f0,
        }],
    )
}

/// On the box slice {x1 + x2 = 0.8} with J = ½‖x − (0.1, 0.5, 0.7)‖², β = 10,
/// and the load ‖(x1 − x2, x3 − 0.3, 0)‖² at γ = 5: along the slice
/// x1 − x2 = 2x1 − 0.8, so x1 has precision 2β + 8γ = 60 and mean
/// (2β·0.2 + 8γ·0.4)/60 = 1/3 on [0, 0.8], and x3 precision β + 2γ = 20
/// and mean (0.7β + 0.6γ)/20 = 0.5 on [0, 1], independent.
#[test]
fn two_term_box_slice_has_the_closed_form_marginals() {
    let p = box_slice(0.8);
    let rows = vec![1.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let tilt = two_term(
        around(&[0.1, 0.5, 0.7], 10.0),
        5.0,
        rows,
        vec![0.0, -0.3, 0.0],
    );
    for (name, walk, thin, burn) in tilted_walks() {
        let cfg = ChainConfig {
            tilt: Some(tilt.clone()),
            ..ChainConfig::new(walk, 1000, thin, burn)
        };
        let (draws, _) = sample(&p, &cfg, 4, 5);
        let n = draws.len() / 3;
        assert!(draws.chunks_exact(3).all(|x| p.is_feasible(x)));
        let mut x1: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
        let mut x3: Vec<f64> = draws.chunks_exact(3).map(|x| x[2]).collect();
        let d1 = ks_stat(&mut x1, tn_cdf(1.0 / 3.0, (1.0f64 / 60.0).sqrt(), 0.0, 0.8));
        let d3 = ks_stat(&mut x3, tn_cdf(0.5, (1.0f64 / 20.0).sqrt(), 0.0, 1.0));
        assert!(d1 < ks_crit(n), "x1 ({name}): KS {d1:.4}");
        assert!(d3 < ks_crit(n), "x3 ({name}): KS {d3:.4}");
        // Not the effort-only marginal (the test can tell them apart).
        let effort_only = tn_cdf(0.2, (1.0f64 / 20.0).sqrt(), 0.0, 0.8);
        assert!(ks_stat(&mut x1, effort_only) > 5.0 * ks_crit(n), "{name}");
    }
}

/// The triangle {x ≥ 0, Σx = 1}, J = ½‖x‖² at β = 6 and the load γ x0² at
/// γ = 4: x0's density is the effort one times e^{−γ a²}.
#[test]
fn two_term_triangle_has_the_closed_form_marginal() {
    let p = simplex(2);
    let (beta, gamma) = (6.0, 4.0);
    let tilt = two_term(
        around(&[0.0; 3], beta),
        gamma,
        vec![1.0, 0.0, 0.0],
        vec![0.0],
    );
    let cdf = cdf_on_unit(|a| triangle_density(a, beta) * (-gamma * a * a).exp());
    let effort_cdf = cdf_on_unit(|a| triangle_density(a, beta));
    for (name, walk, thin, burn) in tilted_walks() {
        let cfg = ChainConfig {
            tilt: Some(tilt.clone()),
            ..ChainConfig::new(walk, 1000, thin, burn)
        };
        let (draws, _) = sample(&p, &cfg, 4, 23);
        assert!(draws.chunks_exact(3).all(|x| p.is_feasible(x)));
        let mut x0: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
        let n = x0.len();
        let d = ks_stat(&mut x0, &cdf);
        assert!(d < ks_crit(n), "{name}: KS {d:.4}");
        assert!(ks_stat(&mut x0, &effort_cdf) > 2.0 * ks_crit(n), "{name}");
    }
}

/// Large weights: around c = 0.5 in [0, 1]⁵ (x6 fixed at 0.5) the energy's
/// Hessian is H = βI + 2γ MᵀM with the load ‖(x1 + x2 − 1, x3 − 0.5, 0)‖²
/// (minimised at c too), so (x − c)ᵀH(x − c) ~ χ²₅: mean 5, 6 standard
/// errors of tolerance.
#[test]
fn two_term_large_weights_concentrate_at_the_laplace_rate() {
    let m = 6;
    let p = pinned_six();
    let (beta, gamma) = (1e4, 2e4);
    let mut rows = vec![0.0; 3 * m];
    rows[0] = 1.0;
    rows[1] = 1.0;
    rows[m + 2] = 1.0;
    let tilt = two_term(
        around(&[0.5; 6], beta),
        gamma,
        rows.clone(),
        vec![-1.0, -0.5, 0.0],
    );
    // H = βI + 2γ MᵀM on the first five coordinates.
    let mut h = vec![0.0; 25];
    for i in 0..5 {
        h[i * 5 + i] = beta;
        for j in 0..5 {
            h[i * 5 + j] += 2.0
                * gamma
                * (0..3)
                    .map(|r| rows[r * m + i] * rows[r * m + j])
                    .sum::<f64>();
        }
    }
    for (walk, thin) in [
        (Walk::CoordinateHitAndRun { rounding: false }, 25),
        (Walk::ExactHmc, 1),
    ] {
        let cfg = ChainConfig {
            tilt: Some(tilt.clone()),
            ..ChainConfig::new(walk, 2000, thin, 500)
        };
        let (draws, _) = sample(&p, &cfg, 4, 9);
        let quad: Vec<f64> = draws
            .chunks_exact(m)
            .map(|x| {
                let e: Vec<f64> = x[..5].iter().map(|v| v - 0.5).collect();
                (0..5)
                    .map(|i| e[i] * (0..5).map(|j| h[i * 5 + j] * e[j]).sum::<f64>())
                    .sum::<f64>()
            })
            .collect();
        assert_chi2_mean(&quad, 5.0, &format!("{walk:?}: E (x − c)ᵀH(x − c)"));
    }
}

/// A zero load weight leaves the effort tilt as it is: the same draws, bit
/// for bit, for both tilted walks.
#[test]
fn zero_load_weight_is_the_effort_tilt_draw_for_draw() {
    let (p, _) = random_problem(7, 3, 12);
    let effort = around(&[0.3; 12], 20.0);
    let with_zero = two_term(effort.clone(), 0.0, vec![1.0; 36], vec![0.5; 3]);
    assert_eq!(with_zero, effort);
    for walk in [Walk::CoordinateHitAndRun { rounding: true }, Walk::ExactHmc] {
        let a_cfg = ChainConfig {
            tilt: Some(effort.clone()),
            ..ChainConfig::new(walk, 300, 3, 100)
        };
        let b_cfg = ChainConfig {
            tilt: Some(with_zero.clone()),
            ..a_cfg.clone()
        };
        let (a, _) = sample(&p, &a_cfg, 2, 4);
        let (b, _) = sample(&p, &b_cfg, 2, 4);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        // A positive weight does move them.
        let c_cfg = ChainConfig {
            tilt: Some(two_term(effort.clone(), 1.0, vec![1.0; 36], vec![0.5; 3])),
            ..a_cfg.clone()
        };
        let (c, _) = sample(&p, &c_cfg, 2, 4);
        assert!(a.iter().zip(&c).any(|(x, y)| x.to_bits() != y.to_bits()));
    }
}

/// `tn_cdf` from the upper tail (for a mean many sd below `lo`, where the
/// lower-tail CDF rounds to 1 over the whole box).
fn tn_cdf_far_below(mu: f64, sd: f64, lo: f64, hi: f64) -> impl Fn(f64) -> f64 {
    let z = Normal::new(mu, sd).unwrap();
    let (sa, sb) = (z.sf(lo), z.sf(hi));
    move |x| (sa - z.sf(x)) / (sa - sb)
}

/// A target piled against a face: on the box slice {x1 + x2 = 0.8} with
/// J = ½‖x − (−3, 3.8, −3)‖² at β = 50, x1 ~ N(−3, 1/100) on [0, 0.8]
/// and x3 ~ N(−3, 1/50) on [0, 1] (30 and 21 sd below the box). A π/2
/// trajectory there bounces off the face many times, so exact HMC's
/// burn-in must pick a shorter travel time, and the draws it then makes
/// must still have these marginals.
#[test]
fn exact_hmc_keeps_the_target_at_a_short_travel_time() {
    let p = box_slice(0.8);
    let cfg = ChainConfig {
        tilt: Some(around(&[-3.0, 3.8, -3.0], 50.0)),
        ..ChainConfig::new(Walk::ExactHmc, 2000, 1, 200)
    };
    let (draws, reps) = sample(&p, &cfg, 4, 31);
    for r in &reps {
        let t = r.travel_time.expect("exact HMC reports its travel time");
        assert!(t < 0.5 * std::f64::consts::FRAC_PI_2, "travel time {t}");
    }
    let n = draws.len() / 3;
    assert!(draws.chunks_exact(3).all(|x| p.is_feasible(x)));
    let mut x1: Vec<f64> = draws.chunks_exact(3).map(|x| x[0]).collect();
    let mut x3: Vec<f64> = draws.chunks_exact(3).map(|x| x[2]).collect();
    let d1 = ks_stat(&mut x1, tn_cdf_far_below(-3.0, 0.1, 0.0, 0.8));
    let d3 = ks_stat(
        &mut x3,
        tn_cdf_far_below(-3.0, (1.0f64 / 50.0).sqrt(), 0.0, 1.0),
    );
    assert!(d1 < ks_crit(n), "x1: KS {d1:.4}");
    assert!(d3 < ks_crit(n), "x3: KS {d3:.4}");
    // Not the marginal at half the precision (the test can tell them apart).
    let wider = tn_cdf_far_below(-3.0, 0.1 * 2f64.sqrt(), 0.0, 0.8);
    assert!(ks_stat(&mut x1, wider) > 5.0 * ks_crit(n));
}
