//! Billiard walk (Polyak & Gryazina 2014) in the null-space form. A step
//! draws a uniform direction `v = N w` (`w` uniform on the unit sphere) and
//! a length `L ~ Exp(mean τ)`, then travels `L` in the polytope, reflecting
//! specularly at every bound it meets; past `max_reflections` the step is
//! rejected (the chain stays). The trajectory map preserves volume and is
//! time-reversible, so the uniform distribution is stationary (the rejection
//! is symmetric: the reversed path meets the same bounds).
//!
//! Reflection at bound `i` of activation `x_i`: the bound's normal in `z`
//! is row `N_i`, so `w ← w − 2 (N_i·w / ‖N_i‖²) N_iᵀ`; in activation space,
//! with `P = N Nᵀ`, `v ← v − 2 (v_i / P_ii) P_{:,i}`. The accelerated form
//! keeps `v` in activation space and reflects with a column of `P`: O(m) per
//! reflection instead of O(m·d) for recomputing `N w` (the plain form).
//!
//! `τ` is the largest chord length seen (a diameter estimate): from the start
//! point (and [`crate::ChainConfig::chord_point`], if given) along every
//! basis column, then along every burn-in direction; at the end of burn-in
//! it is frozen at [`TAU_PER_CHORD`] times that.
//!
//! Rounding (`rounding: true`, `walk/rounding.rs`): positions are recorded
//! over the first half of burn-in; at its midpoint the directions become
//! `T = N V diag(σ/σ_max)` (the walk then runs in the rounded coordinates,
//! with `P = T Tᵀ` in the reflections and `τ` measured again, in those
//! coordinates, over the second half).

use super::rounding::Snapshots;
use super::{mat_vec, Geometry, Kernel};
use crate::rng::Xoshiro256PlusPlus;
use rand::RngExt;
use rand_distr::StandardNormal;

/// The frozen mean trajectory length per longest chord seen in burn-in.
/// Measured with `benches/peers` (1e5 draws, 4 chains, min bulk ESS per
/// CPU-second against 1×): 2× gains 32 % and 81 % at 5 × 43 (full, radius),
/// 53 % and 89 % at 13 × 92, 13-80 % on the three real frames; 3× is worse
/// at m = 43 and on gait2392, 0.5× loses 40-70 %.
pub const TAU_PER_CHORD: f64 = 2.0;

/// Reflections per step before the step is rejected, per dimension.
pub const REFLECTIONS_PER_DIM: usize = 50;

pub(crate) struct BilliardKernel<'a> {
    geo: Geometry<'a>,
    /// `N` (orthonormal): the projection in `refresh`.
    null: &'a [f64],
    /// Directions: `N`, or `T` once rounded.
    dirs: Vec<f64>,
    accelerated: bool,
    snapshots: Option<Snapshots>,
    rounded: bool,
    /// Columns `P_{:,i}` of `N Nᵀ` for free `i` (m × m, column-major;
    /// accelerated form only).
    proj: Vec<f64>,
    /// `‖N_i‖² = P_ii`.
    norm2: Vec<f64>,
    w: Vec<f64>,
    v: Vec<f64>,
    x0: Vec<f64>,
    tau: f64,
    tuning: bool,
    max_reflections: usize,
}

impl<'a> BilliardKernel<'a> {
    pub fn new(
        geo: Geometry<'a>,
        null: &'a [f64],
        x: &[f64],
        accelerated: bool,
        rounding: bool,
        chord_point: Option<&[f64]>,
    ) -> Self {
        let (m, d) = (geo.m, geo.d);
        let mut k = BilliardKernel {
            geo,
            null,
            dirs: null.to_vec(),
            accelerated,
            snapshots: rounding.then(|| Snapshots::new(d)),
            rounded: false,
            proj: Vec::new(),
            norm2: Vec::new(),
            w: vec![0.0; d],
            v: vec![0.0; m],
            x0: vec![0.0; m],
            tau: 0.0,
            tuning: true,
            max_reflections: REFLECTIONS_PER_DIM * d.max(1),
        };
        k.build_reflections();
        k.tau = k.basis_chord(x);
        if let Some(c) = chord_point {
            k.tau = k.tau.max(k.basis_chord(c));
        }
        k
    }

    /// `‖T_i‖²` per row and, accelerated, the columns of `P = T Tᵀ`.
    fn build_reflections(&mut self) {
        let (m, d) = (self.geo.m, self.geo.d);
        let dirs = &self.dirs;
        let row = |i: usize| (0..d).map(move |j| dirs[j * m + i]);
        self.norm2 = (0..m).map(|i| row(i).map(|v| v * v).sum()).collect();
        if self.accelerated {
            // P_{:,i} = Σ_j T_ij T_{:,j}: contiguous columns, so it vectorises.
            let mut proj = vec![0.0; m * m];
            for &i in &self.geo.free {
                let col = &mut proj[i * m..(i + 1) * m];
                for (j, nj) in dirs.chunks_exact(m).enumerate() {
                    let nij = dirs[j * m + i];
                    col.iter_mut().zip(nj).for_each(|(p, &n)| *p += nij * n);
                }
                // The reflection divides by the P_ii it subtracts: v_i flips exactly.
                self.norm2[i] = col[i];
            }
            self.proj = proj;
        }
    }

    /// A diameter estimate without randomness: the longest chord through
    /// `x` along the directions; the widest free box side if `x` gives none
    /// (a vertex start).
    fn basis_chord(&self, x: &[f64]) -> f64 {
        let geo = &self.geo;
        let mut tau = 0.0f64;
        for col in self.dirs.chunks_exact(geo.m) {
            let (lo, hi) = geo.chord(x, col);
            if (hi - lo).is_finite() {
                tau = tau.max(hi - lo);
            }
        }
        if !(tau > 0.0) {
            tau = geo
                .free
                .iter()
                .map(|&i| geo.hi[i] - geo.lo[i])
                .fold(0.0, f64::max);
        }
        tau
    }

    /// `w = Nᵀ (x − a_p)`: `x`'s null-space coordinates, into the scratch
    /// `w` (each step redraws it).
    fn z_into_w(&mut self, x: &[f64]) {
        let m = self.geo.m;
        for (wj, col) in self.w.iter_mut().zip(self.null.chunks_exact(m)) {
            *wj = col
                .iter()
                .zip(x)
                .zip(self.geo.a_p)
                .map(|((n, xi), a)| n * (xi - a))
                .sum();
        }
    }

    /// Midpoint of burn-in: switch to the rounded directions and measure
    /// `τ` again in their coordinates.
    fn apply_rounding(&mut self, x: &[f64]) {
        let Some(axes) = self.snapshots.take().and_then(|s| s.axes()) else {
            return;
        };
        let scales = axes.scales();
        self.dirs = axes.rotate(self.null, self.geo.m, &scales, None).dirs;
        self.build_reflections();
        self.tau = self.basis_chord(x);
        self.rounded = true;
    }

    /// Time to the first bound along `v` and its index. The bound just
    /// reflected at is not special: `v` now leaves it, so only its opposite
    /// bound counts (skipping the muscle would let it overshoot that one).
    fn first_hit(&self, x: &[f64]) -> (f64, usize) {
        let (mut t_min, mut at) = (f64::INFINITY, usize::MAX);
        for &i in &self.geo.free {
            let vi = self.v[i];
            let t = if vi > 0.0 {
                (self.geo.hi[i] - x[i]) / vi
            } else if vi < 0.0 {
                (self.geo.lo[i] - x[i]) / vi
            } else {
                continue;
            };
            // x is in the box (clamped), so t ≥ 0.
            if t < t_min {
                (t_min, at) = (t, i);
            }
        }
        (t_min, at)
    }

    fn reflect(&mut self, i: usize) {
        let m = self.geo.m;
        if self.accelerated {
            let c = 2.0 * self.v[i] / self.norm2[i];
            for (vk, &pk) in self.v.iter_mut().zip(&self.proj[i * m..(i + 1) * m]) {
                *vk -= c * pk;
            }
        } else {
            let dot: f64 = (0..self.geo.d)
                .map(|j| self.dirs[j * m + i] * self.w[j])
                .sum();
            let c = 2.0 * dot / self.norm2[i];
            for (j, wj) in self.w.iter_mut().enumerate() {
                *wj -= c * self.dirs[j * m + i];
            }
            mat_vec(&self.dirs, m, &self.w, &mut self.v);
        }
    }

    /// A uniform direction `w` and `v = N w`; false when `w` is 0.
    fn direction(&mut self, rng: &mut Xoshiro256PlusPlus) -> bool {
        let mut n2 = 0.0;
        for wj in self.w.iter_mut() {
            *wj = rng.sample(StandardNormal);
            n2 += *wj * *wj;
        }
        if !(n2 > 0.0) {
            return false;
        }
        let inv = 1.0 / n2.sqrt();
        self.w.iter_mut().for_each(|wj| *wj *= inv);
        mat_vec(&self.dirs, self.geo.m, &self.w, &mut self.v);
        true
    }
}

impl Kernel for BilliardKernel<'_> {
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        if !self.direction(rng) {
            return false;
        }
        if self.tuning {
            let (lo, hi) = self.geo.chord(x, &self.v);
            if (hi - lo).is_finite() {
                self.tau = self.tau.max(hi - lo);
            }
        }
        // 1 − U is in (0, 1], so the log is finite.
        let mut left = -self.tau * (1.0 - rng.random::<f64>()).ln();
        self.x0.copy_from_slice(x);
        for r in 0..=self.max_reflections {
            let (t, i) = self.first_hit(x);
            if left <= t {
                self.geo.move_along(x, &self.v, left);
                return true;
            }
            if r == self.max_reflections {
                break;
            }
            self.geo.move_along(x, &self.v, t);
            // On the bound exactly: round-off must not leave it inside or out.
            x[i] = if self.v[i] > 0.0 {
                self.geo.hi[i]
            } else {
                self.geo.lo[i]
            };
            left -= t;
            self.reflect(i);
        }
        x.copy_from_slice(&self.x0);
        false
    }

    fn refresh(&mut self, x: &mut [f64]) {
        // The orthogonal projection onto A x = b (N orthonormal).
        self.z_into_w(x);
        self.geo.recompute(self.null, &self.w, x);
    }

    fn adapt(&mut self, k: u64, burn_in: u64, _moved: bool, x: &[f64]) {
        let half = burn_in / 2;
        if self.snapshots.is_none() || k >= half {
            return;
        }
        self.z_into_w(x);
        if let Some(s) = self.snapshots.as_mut() {
            s.record(k, 0, half, &self.w);
        }
        if k + 1 == half {
            self.apply_rounding(x);
        }
    }

    fn finish_burn_in(&mut self) {
        self.tuning = false;
        self.tau *= TAU_PER_CHORD;
        self.snapshots = None;
    }

    fn rounded(&self) -> bool {
        self.rounded
    }

    fn trajectory_length(&self) -> Option<f64> {
        Some(self.tau)
    }
}
