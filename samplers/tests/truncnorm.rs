//! The one-dimensional truncated normal: exact (Kolmogorov-Smirnov against
//! the closed-form CDF) and finite deep in the tails (10, 30 and 100
//! standard deviations), through zero, and after location and scale.

use musclespace_samplers::*;
use rand::SeedableRng;
use statrs::distribution::{ContinuousCDF, Normal};

const N: usize = 20_000;
/// KS critical value at α = 0.001: 1.95 / √N (fixed seeds; a failure means
/// a wrong distribution, not bad luck, with probability 0.999 per test).
fn ks_crit() -> f64 {
    1.95 / (N as f64).sqrt()
}

/// ln Q(x) = ln P(Z > x) for x ≥ 5: ln φ(x) + ln R(x), the Mills ratio R by
/// Laplace's continued fraction (converges fast for large x).
fn ln_q(x: f64) -> f64 {
    let mut r = x;
    for k in (1..=60).rev() {
        r = x + k as f64 / r;
    }
    -0.5 * x * x - 0.5 * (2.0 * std::f64::consts::PI).ln() - r.ln()
}

/// CDF of the standard normal truncated to [a, b], a ≥ 5 (b may be ∞).
fn tail_cdf(x: f64, a: f64, b: f64) -> f64 {
    let rel = |y: f64| {
        if y.is_infinite() {
            0.0
        } else {
            (ln_q(y) - ln_q(a)).exp()
        }
    };
    (1.0 - rel(x)) / (1.0 - rel(b))
}

fn ks(mut xs: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len() as f64;
    xs.iter()
        .enumerate()
        .map(|(i, &x)| {
            let f = cdf(x);
            (f - i as f64 / n).abs().max((f - (i + 1) as f64 / n).abs())
        })
        .fold(0.0, f64::max)
}

fn draws(mu: f64, sigma: f64, lo: f64, hi: f64, seed: u64) -> Vec<f64> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    (0..N)
        .map(|_| truncated_normal(mu, sigma, lo, hi, &mut rng))
        .collect()
}

#[test]
fn deep_tails_are_exact_and_finite() {
    for (k, &a) in [10.0f64, 30.0, 100.0].iter().enumerate() {
        // A half-line, a width of a few tail scales (1/a), and a sliver.
        for (j, b) in [f64::INFINITY, a + 3.0 / a, a + 0.01 / a]
            .into_iter()
            .enumerate()
        {
            let seed = 10 * k as u64 + j as u64;
            let xs = draws(0.0, 1.0, a, b, seed);
            assert!(
                xs.iter().all(|x| x.is_finite() && (a..=b).contains(x)),
                "a = {a}, b = {b}"
            );
            let d = ks(xs, |x| tail_cdf(x, a, b));
            assert!(d < ks_crit(), "right tail [{a}, {b}]: KS {d:.4}");
            // The left tail by symmetry, shifted and scaled: N(2, 0.5²) on
            // [2 − 0.5 b, 2 − 0.5 a].
            let ys = draws(2.0, 0.5, 2.0 - 0.5 * b, 2.0 - 0.5 * a, seed + 100);
            assert!(ys.iter().all(|y| y.is_finite() && *y <= 2.0 - 0.5 * a));
            let d = ks(ys, |y| 1.0 - tail_cdf((2.0 - y) / 0.5, a, b));
            assert!(d < ks_crit(), "left tail [{}, {}]: KS {d:.4}", -b, -a);
        }
    }
}

#[test]
fn intervals_through_and_near_zero_are_exact() {
    let z = Normal::standard();
    for (k, &(a, b)) in [
        (-1.0, 1.2),
        (-0.2, 2.3),
        (-3.0, 4.0),
        (-0.001, 0.001),
        (0.0, 0.5),
        (1.0, 6.0),
        (-f64::INFINITY, f64::INFINITY),
    ]
    .iter()
    .enumerate()
    {
        let xs = draws(0.0, 1.0, a, b, 1000 + k as u64);
        assert!(xs.iter().all(|x| x.is_finite() && (a..=b).contains(x)));
        let (fa, fb) = (z.cdf(a), z.cdf(b));
        let d = ks(xs, |x| (z.cdf(x) - fa) / (fb - fa));
        assert!(d < ks_crit(), "[{a}, {b}]: KS {d:.4}");
    }
}

#[test]
fn location_scale_and_degenerate_intervals() {
    // N(5, 0.01²) on [4.995, 5.03]: standardised [-0.5, 3].
    let z = Normal::standard();
    let xs = draws(5.0, 0.01, 4.995, 5.03, 7);
    let (fa, fb) = (z.cdf(-0.5), z.cdf(3.0));
    let d = ks(xs, |x| (z.cdf((x - 5.0) / 0.01) - fa) / (fb - fa));
    assert!(d < ks_crit(), "KS {d:.4}");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    assert_eq!(truncated_normal(0.0, 1.0, 3.0, 3.0, &mut rng), 3.0);
    // The chord of a nearly flat tilt: σ huge, a uniform draw in effect.
    let xs = draws(0.0, 1e12, -1.0, 1.0, 8);
    let d = ks(xs, |x| (x + 1.0) / 2.0);
    assert!(d < ks_crit(), "flat: KS {d:.4}");
}

/// The truncated exponential ∝ e^{−rate x} on [lo, hi]: exact for either
/// sign of the rate, steep or nearly flat, and uniform at rate 0.
#[test]
fn truncated_exponential_is_exact() {
    for (k, &(rate, lo, hi)) in [
        (3.0, 0.0, 1.0),
        (-3.0, 0.0, 1.0),
        (500.0, 2.0, 2.5),
        (-500.0, -1.0, 4.0),
        (1e-6, 0.0, 1.0),
        (0.0, -1.0, 1.0),
    ]
    .iter()
    .enumerate()
    {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(50 + k as u64);
        let xs: Vec<f64> = (0..N)
            .map(|_| truncated_exponential(rate, lo, hi, &mut rng))
            .collect();
        assert!(xs.iter().all(|x| (lo..=hi).contains(x)));
        // CDF (1 − e^{−rate (x − lo)}) / (1 − e^{−rate (hi − lo)}); the
        // uniform where the sampler documents it draws one.
        let cdf = |x: f64| {
            if rate.abs() * (hi - lo) <= 1e-12 {
                (x - lo) / (hi - lo)
            } else {
                (-rate * (x - lo)).exp_m1() / (-rate * (hi - lo)).exp_m1()
            }
        };
        let d = ks(xs, cdf);
        assert!(d < ks_crit(), "rate {rate} on [{lo}, {hi}]: KS {d:.4}");
    }
}
