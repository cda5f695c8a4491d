//! Markov kernels on the null-space coordinates `z` (`x = a_p + N z`), all
//! targeting the uniform distribution on the polytope (science.md §4):
//!
//! - [`Walk::RandomWalk`]: bounded Gaussian random walk (Metabolica-style),
//!   `z' = z + s ξ`, `ξ ~ N(0, I_d)`, rejected when outside the bounds. A
//!   symmetric proposal + rejection of infeasible points is Metropolis for a
//!   uniform target.
//! - [`Walk::HitAndRun`]: uniform direction in `ker A`, exact chord, uniform
//!   point on the chord (Smith 1984).
//! - [`Walk::CoordinateHitAndRun`]: the same along one column of `N` at a
//!   time, the columns in turn (each move leaves the target invariant, so
//!   the cycle does; it is not reversible, which the target does not need).
//! - [`Walk::Billiard`]: uniform direction, exponential trajectory length,
//!   specular reflection at the bounds (Polyak & Gryazina 2014); see
//!   `walk/billiard.rs`.
//! - [`Walk::ExactHmc`]: for a tilted target only, exact Hamiltonian Monte
//!   Carlo of the truncated Gaussian (Pakman & Paninski 2014); see
//!   `walk/hmc.rs`.
//!
//! Every kernel keeps `x` (m-vector) and, but for the billiard walk (whose
//! refresh projects `x` itself: `z = Nᵀ (x − a_p)`), its own `z` in step; `x` is updated
//! incrementally in O(m) per step (O(m·d) for the full-direction walks) and
//! clamped into `[lo, hi]` so round-off never leaves the box. Only *free*
//! muscles (`‖N_i‖ > 1e-12`, see [`crate::Basis::is_free`]) bound the chords;
//! fixed ones are constants of the frame. Drift of `A x = b` is removed by
//! a periodic refresh `x = a_p + N z`, called by the chain driver.

mod billiard;
mod coordinate;
mod hit_and_run;
mod hmc;
mod random_walk;
mod rounding;

pub(crate) use billiard::BilliardKernel;
pub use billiard::{REFLECTIONS_PER_DIM, TAU_PER_CHORD};

/// Coordinate hit-and-run rounds (onto the burn-in's principal axes) only
/// where the held-out spread of the burn-in (`walk/rounding.rs`) is at least
/// this. Chosen on 12 frames (`benches/rounding`): synthetic 5 × 43, 13 × 92
/// and 30 × 300, full and radius, read 1.2-2.5 and rotating lost 1.1-17×
/// there; the middle frames of gait10dof18musc, gait2392 and Rajagopal's
/// right leg, full and radius, read 2.8-22 and rotating won 1.3-7×. On 34
/// frames it did not see, every chain kept its basis on the 10 synthetic
/// ones (1.4-6.1× always rotating) and rotated on 23 of the 24 real ones;
/// on the last, read 2.5-2.9, half the chains rotated (0.62× always).
pub const ROUND_MIN_SPREAD: f64 = 2.6;
pub(crate) use coordinate::CoordinateKernel;
pub(crate) use hit_and_run::HitAndRunKernel;
pub(crate) use hmc::HmcKernel;
pub(crate) use random_walk::RandomWalkKernel;

use crate::rng::Xoshiro256PlusPlus;
use crate::{Basis, FrameProblem};

/// Step size of the Gaussian random walk, in z-units (= activation units,
/// `N` being orthonormal).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepSize {
    /// Fixed `s`.
    Fixed(f64),
    /// Robbins–Monro adaptation of `log s` toward `target_acceptance` during
    /// burn-in only; frozen afterwards (adapting after burn-in would break
    /// detailed balance). Starts at `2.38 · max(r0, 0.01 · w) / √d`, with `r0`
    /// the inscribed radius at the start point and `w` the widest box side.
    Tuned {
        /// Target acceptance rate in (0, 1), e.g. 0.234–0.3.
        target_acceptance: f64,
    },
}

impl StepSize {
    /// A fixed step must be finite and > 0, a target acceptance in (0, 1).
    pub fn validate(&self) -> Result<(), &'static str> {
        match *self {
            StepSize::Fixed(s) if !(s.is_finite() && s > 0.0) => {
                Err("random-walk step size must be finite and > 0")
            }
            StepSize::Tuned {
                target_acceptance: t,
            } if !(t > 0.0 && t < 1.0) => Err("random-walk target acceptance must be in (0, 1)"),
            _ => Ok(()),
        }
    }
}

/// Which kernel a chain runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Walk {
    /// Bounded Gaussian random walk.
    RandomWalk {
        /// Step size.
        step: StepSize,
    },
    /// Hit-and-run with isotropic directions in `ker A`.
    HitAndRun {
        /// Draw directions isotropic in the coordinates rounded by the
        /// burn-in covariance (fixed from the end of burn-in; see
        /// `walk/rounding.rs`).
        rounding: bool,
    },
    /// Coordinate hit-and-run along columns of `N`.
    CoordinateHitAndRun {
        /// Rotate the directions onto the principal axes of the burn-in
        /// covariance of `z` at the end of burn-in (see `walk/coordinate.rs`).
        rounding: bool,
    },
    /// Billiard walk: trajectories of exponential length with specular
    /// reflections at the bounds.
    Billiard {
        /// Reflect with columns of `N Nᵀ` (O(m) per reflection) instead of
        /// recomputing `N w` (O(m·d)); same chain up to round-off.
        accelerated: bool,
        /// Run in the coordinates rounded by the covariance of the first
        /// half of burn-in (`walk/billiard.rs`).
        rounding: bool,
    },
    /// Exact HMC of a tilted target (`ChainConfig::tilt` with β > 0 and P
    /// positive definite on the null space): harmonic trajectories of time
    /// π/2 with reflections at the bounds, each trajectory a draw.
    ExactHmc,
}

/// A Markov kernel with its private state `z` (the chain driver owns `x`).
pub(crate) trait Kernel {
    /// One transition; returns `true` if the state moved.
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool;
    /// `x = a_p + N z`, clamped to the box (drift control).
    fn refresh(&mut self, x: &mut [f64]);
    /// Called after each burn-in step `k` of `burn_in`, with the state `x`.
    fn adapt(&mut self, _k: u64, _burn_in: u64, _moved: bool, _x: &[f64]) {}
    /// End of burn-in: freeze adaptation (may change coordinates, not `x`).
    fn finish_burn_in(&mut self) {}
    /// Current step size (random walk only).
    fn step_size(&self) -> Option<f64> {
        None
    }
    /// Whether rounding was applied.
    fn rounded(&self) -> bool {
        false
    }
    /// Mean trajectory length (billiard walk only).
    fn trajectory_length(&self) -> Option<f64> {
        None
    }
    /// Travel time per step (exact HMC only).
    fn travel_time(&self) -> Option<f64> {
        None
    }
    /// The burn-in's held-out spread the rounding rule decided on
    /// (coordinate hit-and-run with a rule only).
    fn round_spread(&self) -> Option<f64> {
        None
    }
}

/// Shared read-only geometry of one frame.
pub(crate) struct Geometry<'a> {
    pub m: usize,
    pub d: usize,
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub a_p: &'a [f64],
    /// Indices of free muscles.
    pub free: Vec<usize>,
}

impl<'a> Geometry<'a> {
    pub fn new(problem: &'a FrameProblem, basis: &'a Basis) -> Self {
        let free = (0..problem.n_cols).filter(|&i| basis.is_free(i)).collect();
        Geometry {
            m: problem.n_cols,
            d: basis.dim,
            lo: &problem.lo,
            hi: &problem.hi,
            a_p: &basis.a_p,
            free,
        }
    }

    /// Exact chord `{t : lo ≤ x + t u ≤ hi}` over free muscles; contains 0
    /// when `x` is feasible.
    #[inline]
    pub fn chord(&self, x: &[f64], u: &[f64]) -> (f64, f64) {
        let (mut t_lo, mut t_hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for &i in &self.free {
            let ui = u[i];
            if ui != 0.0 {
                let r = 1.0 / ui;
                let a = (self.lo[i] - x[i]) * r;
                let b = (self.hi[i] - x[i]) * r;
                t_lo = t_lo.max(a.min(b));
                t_hi = t_hi.min(a.max(b));
            }
        }
        (t_lo.min(0.0), t_hi.max(0.0))
    }

    /// `x += t u`, clamped into the box (as `f64::clamp` on finite numbers,
    /// without its per-element `lo ≤ hi` assertion, which kept the loop from
    /// vectorising; `FrameProblem::validate` checks the bounds once).
    #[inline]
    pub fn move_along(&self, x: &mut [f64], u: &[f64], t: f64) {
        for (((xi, &ui), &l), &h) in x.iter_mut().zip(u).zip(self.lo).zip(self.hi) {
            let v = *xi + t * ui;
            let v = if v > l { v } else { l };
            *xi = if v < h { v } else { h };
        }
    }

    /// `x = a_p + dirs · z` (dirs column-major m × d), clamped.
    pub fn recompute(&self, dirs: &[f64], z: &[f64], x: &mut [f64]) {
        x.copy_from_slice(self.a_p);
        for (col, &zj) in dirs.chunks_exact(self.m).zip(z) {
            for (xi, &nij) in x.iter_mut().zip(col) {
                *xi += nij * zj;
            }
        }
        for ((xi, &l), &h) in x.iter_mut().zip(self.lo).zip(self.hi) {
            *xi = xi.clamp(l, h);
        }
    }
}

/// `out = dirs · v` (dirs column-major m × d). With AVX2 where the CPU has
/// it: the same operations in the same order (no fused multiply-add), so the
/// result does not depend on the CPU.
#[inline]
pub(crate) fn mat_vec(dirs: &[f64], m: usize, v: &[f64], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { mat_vec_avx2(dirs, m, v, out) };
    }
    mat_vec_lanes(dirs, m, v, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
unsafe fn mat_vec_avx2(dirs: &[f64], m: usize, v: &[f64], out: &mut [f64]) {
    mat_vec_lanes(dirs, m, v, out)
}

#[inline(always)]
fn mat_vec_lanes(dirs: &[f64], m: usize, v: &[f64], out: &mut [f64]) {
    out.iter_mut().for_each(|o| *o = 0.0);
    for (col, &vj) in dirs.chunks_exact(m).zip(v) {
        for (o, &nij) in out.iter_mut().zip(col) {
            *o += nij * vj;
        }
    }
}
