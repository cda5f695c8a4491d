//! Exact draws of the one-dimensional truncated normal N(μ, σ²) restricted
//! to [lo, hi], finite and exact however deep in a tail the interval lies
//! (the chord conditional of a Gaussian-tilted target on a polytope; see
//! issue "tilted sampling").
//!
//! In the standardised variable `s = (x − μ)/σ` on `[a, b]`:
//! - `a ≥ 0` (all in the right tail; `b ≤ 0` by symmetry): rejection from
//!   the exponential `λ e^{−λ(s−a)}` truncated to `[a, b]` (drawn by its
//!   inverse CDF), `λ = (a + √(a² + 4))/2` (Robert 1995), accepted with
//!   probability `exp(h(s) − h(s*))`, `h(s) = λ s − s²/2`, `s* = clamp(λ, a, b)`
//!   its maximum on `[a, b]`. Only differences of nearby `s` enter an
//!   exponent, so nothing overflows or underflows at a = 100.
//! - `a < 0 < b`, `b − a ≤` [`UNIFORM_WIDTH`]: uniform proposal, accepted with
//!   `exp(−s²/2)` (on average ≥ 0.49: the mean over an interval through 0
//!   of width ≤ 2.5 is least for [0, 2.5]).
//! - `a < 0 < b`, wider: standard normal proposals until one lands inside
//!   (probability ≥ Φ(2.5) − 1/2 = 0.49).
//!
//! Acceptance is bounded below in every case, so the expected number of
//! proposals is at most a small constant.

use crate::rng::Xoshiro256PlusPlus;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};

/// Widest interval through 0 drawn by uniform proposals.
pub const UNIFORM_WIDTH: f64 = 2.5;

/// A draw of N(`mu`, `sigma`²) truncated to [`lo`, `hi`] (`lo ≤ hi`, `sigma > 0`,
/// bounds may be infinite). Returns `lo` when `lo == hi`.
pub fn truncated_normal(
    mu: f64,
    sigma: f64,
    lo: f64,
    hi: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> f64 {
    debug_assert!(sigma > 0.0 && lo <= hi, "sigma {sigma}, [{lo}, {hi}]");
    if lo >= hi {
        return lo;
    }
    let (a, b) = ((lo - mu) / sigma, (hi - mu) / sigma);
    let s = if a >= 0.0 {
        right_tail(a, b, rng)
    } else if b <= 0.0 {
        -right_tail(-b, -a, rng)
    } else {
        through_zero(a, b, rng)
    };
    // Round-off of μ + σ s may step just outside: keep the draw in the chord.
    (mu + sigma * s).clamp(lo, hi)
}

/// Standard normal on [a, b], 0 ≤ a < b (b may be +∞).
fn right_tail(a: f64, b: f64, rng: &mut Xoshiro256PlusPlus) -> f64 {
    let lambda = 0.5 * (a + (a * a + 4.0).sqrt());
    let star = lambda.clamp(a, b);
    let h = |s: f64| lambda * s - 0.5 * s * s;
    // 1 − e^{−λ(b − a)}: the truncated exponential's mass (1 for b = ∞).
    let mass = -(-lambda * (b - a)).exp_m1();
    loop {
        let u: f64 = rng.random::<f64>();
        // Inverse CDF: s = a − ln(1 − u·mass)/λ, in [a, b).
        let s = (a - (-u * mass).ln_1p() / lambda).min(b);
        let v: f64 = rng.random::<f64>();
        // h(s) − h(s*) = (s − s*)(λ − (s + s*)/2): no cancellation of large terms.
        let log_acc = (s - star) * (lambda - 0.5 * (s + star));
        debug_assert!(log_acc <= 1e-9 * (1.0 + h(star).abs()));
        if v.ln() <= log_acc {
            return s;
        }
    }
}

/// Standard normal on [a, b], a < 0 < b.
fn through_zero(a: f64, b: f64, rng: &mut Xoshiro256PlusPlus) -> f64 {
    if b - a <= UNIFORM_WIDTH {
        loop {
            let s = a + rng.random::<f64>() * (b - a);
            if rng.random::<f64>().ln() <= -0.5 * s * s {
                return s;
            }
        }
    }
    loop {
        let s: f64 = StandardNormal.sample(rng);
        if (a..=b).contains(&s) {
            return s;
        }
    }
}

/// A draw of the density `∝ exp(−rate · x)` on [`lo`, `hi`] (finite bounds,
/// any sign of `rate`), by its inverse CDF in a form that neither overflows
/// nor cancels; uniform when `|rate| · (hi − lo) ≤ 1e-12` (the density then
/// varies by less than a factor e^{1e-12} over the interval).
pub fn truncated_exponential(rate: f64, lo: f64, hi: f64, rng: &mut Xoshiro256PlusPlus) -> f64 {
    let w = hi - lo;
    let u: f64 = rng.random::<f64>();
    if !(rate.abs() * w > 1e-12) {
        return lo + u * w;
    }
    // Distance from the end where the density is largest, Exp(|rate|)
    // truncated to [0, w]: −ln(1 − u (1 − e^{−|rate| w})) / |rate|.
    let k = rate.abs();
    let mass = -(-k * w).exp_m1();
    let e = -(-u * mass).ln_1p() / k;
    let x = if rate > 0.0 { lo + e } else { hi - e };
    x.clamp(lo, hi)
}
