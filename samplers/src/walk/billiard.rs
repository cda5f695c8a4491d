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
/// CPU-second of the whole run, after the hit search became dense) at 2, 3,
/// 4 and 6: against 2, 4 gives 1.25× and 1.47× at 30 × 300 (full, radius),
/// 1.04-1.17× and 1.16× at 13 × 92, 0.94-1.04× and 1.44× at 5 × 43,
/// 0.98-1.14× on gait2392's and Rajagopal's right leg, and 0.90-0.93× on
/// gait10dof18musc (d = 18); it is the shortest at which the ESS per draw
/// passes the accelerated billiard walk of volesti at all three sizes.
pub const TAU_PER_CHORD: f64 = 4.0;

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
    /// The box with ±∞ for fixed muscles (they never bound a trajectory).
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Scratch: each muscle's time to its bound.
    hits: Vec<f64>,
    /// The CPU has AVX2 (run-time check).
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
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
            lo: vec![f64::NEG_INFINITY; m],
            hi: vec![f64::INFINITY; m],
            hits: vec![0.0; m],
            #[cfg(target_arch = "x86_64")]
            avx2: std::arch::is_x86_feature_detected!("avx2"),
            tau: 0.0,
            tuning: true,
            max_reflections: REFLECTIONS_PER_DIM * d.max(1),
        };
        for &i in &k.geo.free {
            (k.lo[i], k.hi[i]) = (k.geo.lo[i], k.geo.hi[i]);
        }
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

    /// Time to the first bound along `v` and its index (the lowest index
    /// among equal times). The bound just reflected at is not special: `v`
    /// now leaves it, so only its opposite bound counts (skipping the muscle
    /// would let it overshoot that one).
    #[inline(always)]
    fn first_hit(&mut self, x: &[f64]) -> (f64, usize) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU has AVX2 (`self.avx2` is its run-time check).
            return unsafe { first_hit_avx2(x, &self.v, &self.lo, &self.hi, &mut self.hits) };
        }
        first_hit(x, &self.v, &self.lo, &self.hi, &mut self.hits)
    }

    /// Accelerated form: `x += t v` (clamped) and the reflection of `v` at
    /// bound `i`, in one pass over the muscles.
    #[inline(always)]
    fn advance_and_reflect(&mut self, x: &mut [f64], t: f64, i: usize) {
        let m = self.geo.m;
        let c = 2.0 * self.v[i] / self.norm2[i];
        let (p, lo, hi) = (&self.proj[i * m..(i + 1) * m], self.geo.lo, self.geo.hi);
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: the CPU has AVX2 (`self.avx2` is its run-time check).
            return unsafe { advance_and_reflect_avx2(x, &mut self.v, p, c, t, lo, hi) };
        }
        advance_and_reflect(x, &mut self.v, p, c, t, lo, hi);
    }

    #[inline(always)]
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

    /// One step: a direction, a length, the trajectory with its reflections.
    #[inline(always)]
    fn trajectory(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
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
            // On the bound exactly: round-off must not leave it inside or out.
            let bound = if self.v[i] > 0.0 {
                self.geo.hi[i]
            } else {
                self.geo.lo[i]
            };
            if self.accelerated {
                self.advance_and_reflect(x, t, i);
            } else {
                self.geo.move_along(x, &self.v, t);
                self.reflect(i);
            }
            x[i] = bound;
            left -= t;
        }
        x.copy_from_slice(&self.x0);
        false
    }

    /// A uniform direction `w` and `v = N w`; false when `w` is 0.
    #[inline(always)]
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
        self.trajectory(x, rng)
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

/// The first bound along `v` from `x`: its time and index, the lowest index
/// among equal times (∞, `usize::MAX` if none). `lo`/`hi` are ±∞ for fixed
/// muscles, and a muscle with `v_i = 0` never hits. `x` is in the box
/// (clamped), so every time is ≥ 0. `hits` is scratch (every muscle's time).
/// Dense and branch-free in lanes of four, so it vectorises: this is most of
/// a reflection's cost.
#[inline(always)]
fn first_hit(x: &[f64], v: &[f64], lo: &[f64], hi: &[f64], hits: &mut [f64]) -> (f64, usize) {
    const LANES: usize = 4;
    #[inline(always)]
    fn time(x: f64, v: f64, lo: f64, hi: f64) -> f64 {
        // Both differences, then a bitwise select: a plain `if` on the
        // bound compiles to a per-lane choice of address (a gather).
        let up = 0u64.wrapping_sub((v > 0.0) as u64);
        let num = f64::from_bits(((hi - x).to_bits() & up) | ((lo - x).to_bits() & !up));
        let t = num / v;
        // Exactly 0 only: it divides to ±∞ or NaN; a tiny v gives the huge
        // finite time it should.
        if v != 0.0 {
            t
        } else {
            f64::INFINITY
        }
    }
    let n = hits.len();
    let (x, v, lo, hi) = (&x[..n], &v[..n], &lo[..n], &hi[..n]);
    let mut best = [f64::INFINITY; LANES];
    let lanes = hits
        .chunks_exact_mut(LANES)
        .zip(x.chunks_exact(LANES).zip(v.chunks_exact(LANES)))
        .zip(lo.chunks_exact(LANES).zip(hi.chunks_exact(LANES)));
    for ((h4, (x4, v4)), (lo4, hi4)) in lanes {
        for l in 0..LANES {
            let t = time(x4[l], v4[l], lo4[l], hi4[l]);
            h4[l] = t;
            best[l] = if t < best[l] { t } else { best[l] };
        }
    }
    for k in n / LANES * LANES..n {
        let t = time(x[k], v[k], lo[k], hi[k]);
        hits[k] = t;
        best[0] = if t < best[0] { t } else { best[0] };
    }
    let t_min = best
        .iter()
        .fold(f64::INFINITY, |m, &b| if b < m { b } else { m });
    if !(t_min < f64::INFINITY) {
        return (f64::INFINITY, usize::MAX);
    }
    // The first lane of four holding the minimum, then the muscle in it.
    let start = hits
        .chunks_exact(LANES)
        .position(|c| (c[0] == t_min) | (c[1] == t_min) | (c[2] == t_min) | (c[3] == t_min))
        .map_or(n / LANES * LANES, |c| c * LANES);
    let at = start + hits[start..].iter().position(|&t| t == t_min).unwrap_or(0);
    (hits[at], at)
}

/// [`first_hit`] compiled for AVX2: the same IEEE operations in the same
/// order (no fused multiply-add), twice as wide, so the draws do not depend
/// on the CPU. Kept out of line: inlined into the trajectory loop, the
/// compiler turns the lanes back into branches.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
unsafe fn first_hit_avx2(
    x: &[f64],
    v: &[f64],
    lo: &[f64],
    hi: &[f64],
    hits: &mut [f64],
) -> (f64, usize) {
    first_hit(x, v, lo, hi, hits)
}

/// `x += t v` clamped into `[lo, hi]` (as [`Geometry::move_along`]), then
/// `v -= c p`.
#[inline(always)]
fn advance_and_reflect(
    x: &mut [f64],
    v: &mut [f64],
    p: &[f64],
    c: f64,
    t: f64,
    lo: &[f64],
    hi: &[f64],
) {
    let n = x.len();
    let (v, p, lo, hi) = (&mut v[..n], &p[..n], &lo[..n], &hi[..n]);
    for ((xk, vk), ((&pk, &l), &h)) in x.iter_mut().zip(v.iter_mut()).zip(p.iter().zip(lo).zip(hi))
    {
        let y = *xk + t * *vk;
        let y = if y > l { y } else { l };
        *xk = if y < h { y } else { h };
        *vk -= c * pk;
    }
}

/// [`advance_and_reflect`] compiled for AVX2 (same operations, same order).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
unsafe fn advance_and_reflect_avx2(
    x: &mut [f64],
    v: &mut [f64],
    p: &[f64],
    c: f64,
    t: f64,
    lo: &[f64],
    hi: &[f64],
) {
    advance_and_reflect(x, v, p, c, t, lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The plain scan the dense form replaces: free muscles in order, the
    /// first strictly smaller time wins, `v_i = 0` skipped.
    fn scan(x: &[f64], v: &[f64], lo: &[f64], hi: &[f64], free: &[bool]) -> (f64, usize) {
        let (mut t_min, mut at) = (f64::INFINITY, usize::MAX);
        for i in (0..x.len()).filter(|&i| free[i]) {
            let t = if v[i] > 0.0 {
                (hi[i] - x[i]) / v[i]
            } else if v[i] < 0.0 {
                (lo[i] - x[i]) / v[i]
            } else {
                continue;
            };
            if t < t_min {
                (t_min, at) = (t, i);
            }
        }
        (t_min, at)
    }

    /// Random states with the cases that matter: points on a bound, zero
    /// and tiny velocities, fixed muscles, exact ties, every length mod 4.
    fn case(rng: &mut Xoshiro256PlusPlus, m: usize) -> [Vec<f64>; 4] {
        let mut x = vec![0.0; m];
        let mut v = vec![0.0; m];
        let (mut lo, mut hi) = (vec![0.0; m], vec![1.0; m]);
        for i in 0..m {
            x[i] = match rng.random_range(0..5) {
                0 => 0.0,
                1 => 1.0,
                _ => rng.random::<f64>(),
            };
            v[i] = match rng.random_range(0..8) {
                0 => 0.0,
                1 => -0.0,
                2 => 1e-300 * (rng.random::<f64>() - 0.5),
                _ => rng.random::<f64>() * 2.0 - 1.0,
            };
            if rng.random_range(0..6) == 0 {
                (lo[i], hi[i]) = (f64::NEG_INFINITY, f64::INFINITY);
            }
        }
        if m >= 3 && rng.random::<bool>() {
            // Two muscles with the same time to the same bound.
            (x[m - 1], v[m - 1], lo[m - 1], hi[m - 1]) = (x[1], v[1], lo[1], hi[1]);
        }
        [x, v, lo, hi]
    }

    #[test]
    fn dense_first_hit_is_the_plain_scan_to_the_bit() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut hits_found = 0;
        for trial in 0..20_000 {
            let m = 1 + trial % 23;
            let [x, v, lo, hi] = case(&mut rng, m);
            let free: Vec<bool> = lo.iter().map(|l| l.is_finite()).collect();
            let (t0, i0) = scan(&x, &v, &lo, &hi, &free);
            let mut hits = vec![0.0; m];
            let (t1, i1) = first_hit(&x, &v, &lo, &hi, &mut hits);
            assert_eq!(
                (t0.to_bits(), i0),
                (t1.to_bits(), i1),
                "m = {m}, trial {trial}"
            );
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: checked just above.
                let (t2, i2) = unsafe { first_hit_avx2(&x, &v, &lo, &hi, &mut hits) };
                assert_eq!((t0.to_bits(), i0), (t2.to_bits(), i2), "AVX2, m = {m}");
            }
            hits_found += usize::from(i0 != usize::MAX);
        }
        assert!(hits_found > 15_000, "the cases rarely hit: {hits_found}");
    }

    #[test]
    fn advance_and_reflect_is_the_same_on_every_cpu() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        for trial in 0..2000 {
            let m = 1 + trial % 37;
            let [x, v, lo, hi] = case(&mut rng, m);
            let (lo, hi): (Vec<f64>, Vec<f64>) = (
                lo.iter().map(|l| l.max(0.0)).collect(),
                hi.iter().map(|h| h.min(1.0)).collect(),
            );
            let p: Vec<f64> = (0..m).map(|_| rng.random::<f64>() - 0.5).collect();
            let (c, t) = (rng.random::<f64>() * 3.0, rng.random::<f64>());
            let (mut x1, mut v1) = (x.clone(), v.clone());
            advance_and_reflect(&mut x1, &mut v1, &p, c, t, &lo, &hi);
            for k in 0..m {
                let y = (x[k] + t * v[k]).clamp(lo[k], hi[k]);
                assert_eq!(x1[k].to_bits(), y.to_bits());
                assert_eq!(v1[k].to_bits(), (v[k] - c * p[k]).to_bits());
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let (mut x2, mut v2) = (x.clone(), v.clone());
                // SAFETY: checked just above.
                unsafe { advance_and_reflect_avx2(&mut x2, &mut v2, &p, c, t, &lo, &hi) };
                assert!(x1.iter().zip(&x2).all(|(a, b)| a.to_bits() == b.to_bits()));
                assert!(v1.iter().zip(&v2).all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }
    }

    #[test]
    fn mat_vec_is_the_same_on_every_cpu() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        for (m, d) in [(1, 1), (5, 3), (43, 38), (92, 79), (7, 11)] {
            let dirs: Vec<f64> = (0..m * d).map(|_| rng.random::<f64>() - 0.5).collect();
            let w: Vec<f64> = (0..d).map(|_| rng.random::<f64>() - 0.5).collect();
            let mut out = vec![0.0; m];
            super::super::mat_vec_lanes(&dirs, m, &w, &mut out);
            for (i, o) in out.iter().enumerate() {
                let want = (0..d).fold(0.0, |acc, j| acc + dirs[j * m + i] * w[j]);
                assert_eq!(o.to_bits(), want.to_bits(), "m = {m}, row {i}");
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                let mut out2 = vec![0.0; m];
                // SAFETY: checked just above.
                unsafe { super::super::mat_vec_avx2(&dirs, m, &w, &mut out2) };
                assert!(out
                    .iter()
                    .zip(&out2)
                    .all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }
    }
}
