//! Exact Hamiltonian Monte Carlo for the tilted target (Pakman & Paninski
//! 2014): the density `∝ exp(−β J)` restricted to the polytope's affine hull
//! is a Gaussian, so in whitened null-space coordinates `w ~ N(0, I)` the
//! Hamiltonian flow is exact: `w(t) = w₀ cos t + v sin t`, a fresh velocity
//! `v ~ N(0, I_d)` per step, travel time `T` (π/2 for the untruncated
//! Gaussian gives `w(T) = v`, an independent draw). Where the truncation
//! makes trajectories reflect many times a shorter `T` mixes more per unit
//! of work, so the second quarter of burn-in tries `T = π/2, π/4, π/8, π/16`
//! in turn and the rest of the chain keeps the one with the largest squared
//! jump per unit of work in its worst coordinate ([`TravelTune`]); any
//! fixed `T` in (0, π) leaves the target stationary, so the chain stays
//! exact. At a bound the velocity
//! reflects specularly. The flow preserves volume and the Hamiltonian, and
//! the reflections keep it reversible, so the truncated Gaussian is exactly
//! stationary; no step size, no rejection (but past `max_reflections`, where
//! the step is rejected symmetrically, as in the billiard walk).
//!
//! In activation space: `J(a_p + N z) = ½ zᵀ G z + sᵀ z + const` with
//! `G = Nᵀ P N`, `s = Nᵀ (P a_p + q)`; `β G = L Lᵀ` (Cholesky: `G` must be
//! positive definite on the null space, as the static-optimization
//! objective is), centre `c = a_p − N G⁻¹ s` and `M = N L⁻ᵀ`, so
//! `x = c + M w`. A trajectory is `x(t) = c + p cos t + q sin t` with
//! `p = x₀ − c`, `q = M v`; the hit time of each bound is closed-form
//! (`acos`), and the reflection at bound `i` is `V ← V − 2 (V_i / K_ii)
//! K_{:,i}` with `K = M Mᵀ`: O(m) per reflection, O(m·d) per step for `q`.

use super::{mat_vec, Geometry, Kernel, REFLECTIONS_PER_DIM};
use crate::rng::Xoshiro256PlusPlus;
use crate::tilt::Tilt;
use rand::RngExt;
use rand_distr::StandardNormal;
use std::f64::consts::{FRAC_PI_2, TAU};

/// A hit closer than this (in time) to the bound just reflected at is the
/// reflection itself, not a new hit.
const SAME_BOUND_DT: f64 = 1e-10;

/// Travel times tried in burn-in, longest first (ties keep the longest).
const TRAVEL: [f64; 4] = [FRAC_PI_2, FRAC_PI_2 / 2.0, FRAC_PI_2 / 4.0, FRAC_PI_2 / 8.0];

/// Work of a reflection against a step's velocity draw (`d` units: one
/// O(m·d) product): a hit search and an update, each O(m).
const REFLECTION_WORK: f64 = 2.0;

/// Burn-in statistics of each travel time in [`TRAVEL`]: per coordinate,
/// the summed squared jumps; the summed work; and the coordinates'
/// variances over the tuning steps (Welford).
struct TravelTune {
    jump: Vec<f64>,
    work: [f64; TRAVEL.len()],
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl TravelTune {
    fn new(m: usize) -> Self {
        TravelTune {
            jump: vec![0.0; TRAVEL.len() * m],
            work: [0.0; TRAVEL.len()],
            n: 0,
            mean: vec![0.0; m],
            m2: vec![0.0; m],
        }
    }

    /// A step with travel time `TRAVEL[j]` from `x0` to `x` and `r`
    /// reflections, in dimension `d`.
    fn record(&mut self, j: usize, x0: &[f64], x: &[f64], r: u64, d: usize) {
        let m = x.len();
        for (i, (a, b)) in x0.iter().zip(x).enumerate() {
            self.jump[j * m + i] += (b - a) * (b - a);
        }
        self.work[j] += d as f64 + REFLECTION_WORK * r as f64;
        self.n += 1;
        let n = self.n as f64;
        for ((mu, s), v) in self.mean.iter_mut().zip(self.m2.iter_mut()).zip(x) {
            let delta = v - *mu;
            *mu += delta / n;
            *s += delta * (v - *mu);
        }
    }

    /// The index of the travel time with the largest squared jump per unit
    /// of work in its worst free coordinate (relative to its variance).
    fn best(&self, free: &[usize]) -> usize {
        let m = self.mean.len();
        let score = |j: usize| {
            free.iter()
                .filter(|&&i| self.m2[i] > 0.0)
                .map(|&i| self.jump[j * m + i] / self.m2[i])
                .fold(f64::INFINITY, f64::min)
                / self.work[j]
        };
        let mut best = 0;
        for j in 1..TRAVEL.len() {
            if score(j) > score(best) {
                best = j;
            }
        }
        best
    }
}

pub(crate) struct HmcKernel<'a> {
    geo: Geometry<'a>,
    null: &'a [f64],
    /// `c`: the unconstrained Gaussian's mean in activation space.
    c: Vec<f64>,
    /// `hi − c` and `lo − c`: the bounds relative to the centre.
    up: Vec<f64>,
    down: Vec<f64>,
    /// `M = N L⁻ᵀ`, column-major m × d.
    mdirs: Vec<f64>,
    /// Columns `K_{:,i}` of `M Mᵀ` for free `i` (m × m).
    k: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    v: Vec<f64>,
    z: Vec<f64>,
    x0: Vec<f64>,
    max_reflections: usize,
    /// Index into [`TRAVEL`] of the travel time of the next step.
    travel: usize,
    /// Reflections of the last step.
    reflections: u64,
    tune: Option<TravelTune>,
}

/// Why the exact HMC kernel cannot be built.
pub(crate) const NOT_DEFINITE: &str =
    "exact HMC needs a tilt with β > 0 whose P is positive definite on the polytope's affine hull";

impl<'a> HmcKernel<'a> {
    pub fn new(geo: Geometry<'a>, null: &'a [f64], tilt: &Tilt) -> Result<Self, &'static str> {
        let (m, d) = (geo.m, geo.d);
        // G = Nᵀ P N and s = Nᵀ (P a_p + q).
        let pn: Vec<f64> = null
            .chunks_exact(m)
            .flat_map(|u| p_times(tilt, u))
            .collect();
        let mut g = vec![0.0; d * d];
        for (j, u) in null.chunks_exact(m).enumerate() {
            for (l, pu) in pn.chunks_exact(m).enumerate() {
                g[j * d + l] = tilt.beta * dot(u, pu);
            }
        }
        let mut r = p_times(tilt, geo.a_p);
        r.iter_mut().zip(&tilt.q).for_each(|(ri, qi)| *ri += qi);
        let s: Vec<f64> = null
            .chunks_exact(m)
            .map(|u| tilt.beta * dot(u, &r))
            .collect();
        let l = cholesky(&g, d).ok_or(NOT_DEFINITE)?;
        // μ = −(βG)⁻¹ (β s): two triangular solves.
        let mut mu = forward(&l, d, &s);
        mu = backward_t(&l, d, &mu);
        mu.iter_mut().for_each(|v| *v = -*v);
        let mut c = geo.a_p.to_vec();
        for (col, &mj) in null.chunks_exact(m).zip(&mu) {
            c.iter_mut().zip(col).for_each(|(ci, n)| *ci += n * mj);
        }
        // Row i of M solves L y = N_iᵀ.
        let mut mdirs = vec![0.0; m * d];
        for i in 0..m {
            let row: Vec<f64> = (0..d).map(|j| null[j * m + i]).collect();
            for (j, y) in forward(&l, d, &row).into_iter().enumerate() {
                mdirs[j * m + i] = y;
            }
        }
        let mut k = vec![0.0; m * m];
        for &i in &geo.free {
            let col = &mut k[i * m..(i + 1) * m];
            for mj in mdirs.chunks_exact(m) {
                let mij = mj[i];
                col.iter_mut().zip(mj).for_each(|(kk, &v)| *kk += mij * v);
            }
        }
        let up = geo.hi.iter().zip(&c).map(|(h, ci)| h - ci).collect();
        let down = geo.lo.iter().zip(&c).map(|(l, ci)| l - ci).collect();
        Ok(HmcKernel {
            max_reflections: REFLECTIONS_PER_DIM * d.max(1),
            up,
            down,
            geo,
            null,
            c,
            mdirs,
            k,
            p: vec![0.0; m],
            q: vec![0.0; m],
            v: vec![0.0; d],
            z: vec![0.0; d],
            x0: vec![0.0; m],
            travel: 0,
            reflections: 0,
            tune: Some(TravelTune::new(m)),
        })
    }

    /// The earliest time in `(0, 2π)` at which `c + p cos t + q sin t`
    /// leaves the box through a bound of a free muscle, and that muscle,
    /// when that time is below `left` (≤ π/2, the time left in the step);
    /// otherwise some time ≥ `left` (or ∞), which the step never uses.
    /// `last` is the muscle just reflected at.
    fn first_hit(&self, last: usize, left: f64) -> (f64, usize) {
        // The window shrinks to the earliest hit found so far: a bound not
        // reachable within it cannot come first, so its trigonometry is
        // skipped (the result is the full search's wherever it is < left).
        let (mut win, (mut sl, mut cl)) = (left, left.sin_cos());
        let (mut t_min, mut at) = (f64::INFINITY, usize::MAX);
        for &i in &self.geo.free {
            let (pi, qi) = (self.p[i], self.q[i]);
            let r2 = pi * pi + qi * qi;
            if !(r2 > 0.0) {
                continue;
            }
            // Leaving through hi: moving up there, t − φ = −acos(k).
            let up = self.up[i];
            // Leaving through lo: moving down there, t − φ = +acos(k).
            let down = self.down[i];
            // The deviation's range over [0, win]: its end values, or ±r
            // where its derivative changes sign inside (once at most on an
            // interval shorter than π; the tests lean to ±r, compared
            // squared, and a slack far above round-off, from |p| + |q| ≥ r,
            // keeps every reachable bound in the search).
            let (end, vel_end) = (pi * cl + qi * sl, qi * cl - pi * sl);
            let slack = 1e-9 * (pi.abs() + qi.abs()) + 1e-12;
            let (u, l) = (up - slack, down + slack);
            let reach_up = if qi >= 0.0 && vel_end <= 0.0 {
                u <= 0.0 || u * u <= r2
            } else {
                pi.max(end) >= u
            };
            let reach_down = if qi <= 0.0 && vel_end >= 0.0 {
                l >= 0.0 || l * l <= r2
            } else {
                pi.min(end) <= l
            };
            if !reach_up && !reach_down {
                continue;
            }
            let r = r2.sqrt();
            let phi = qi.atan2(pi);
            for (b, sign, reach) in [(up, -1.0, reach_up), (down, 1.0, reach_down)] {
                if !reach || b * b >= r2 {
                    continue;
                }
                // φ ± acos lies in [−2π, 2π]: its remainder mod 2π, exactly.
                let v = phi + sign * (b / r).acos();
                let t = if v < 0.0 {
                    v + TAU
                } else if v >= TAU {
                    v - TAU
                } else {
                    v
                };
                if i == last && t < SAME_BOUND_DT {
                    continue;
                }
                if t < t_min {
                    (t_min, at) = (t, i);
                }
            }
            if t_min < win {
                win = t_min;
                (sl, cl) = win.sin_cos();
            }
        }
        (t_min, at)
    }

    /// Moves along the trajectory for time `t`: `p, q` rotate, `x = c + p`.
    fn advance(&mut self, x: &mut [f64], t: f64) {
        let (s, co) = t.sin_cos();
        for i in 0..self.geo.m {
            let (pi, qi) = (self.p[i], self.q[i]);
            self.p[i] = pi * co + qi * s;
            self.q[i] = qi * co - pi * s;
            let v = self.c[i] + self.p[i];
            let v = if v > self.geo.lo[i] {
                v
            } else {
                self.geo.lo[i]
            };
            x[i] = if v < self.geo.hi[i] {
                v
            } else {
                self.geo.hi[i]
            };
        }
    }
}

impl Kernel for HmcKernel<'_> {
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        let m = self.geo.m;
        for vj in self.v.iter_mut() {
            *vj = rng.sample(StandardNormal);
        }
        mat_vec(&self.mdirs, m, &self.v, &mut self.q);
        for ((pi, xi), ci) in self.p.iter_mut().zip(x.iter()).zip(&self.c) {
            *pi = xi - ci;
        }
        self.x0.copy_from_slice(x);
        let (mut left, mut last) = (TRAVEL[self.travel], usize::MAX);
        for r in 0..=self.max_reflections {
            self.reflections = r as u64;
            let (t, i) = self.first_hit(last, left);
            if left <= t {
                self.advance(x, left);
                return true;
            }
            if r == self.max_reflections {
                break;
            }
            self.advance(x, t);
            // On the bound exactly, and the velocity turned back inside.
            let b = if self.q[i] > 0.0 {
                self.geo.hi[i]
            } else {
                self.geo.lo[i]
            };
            x[i] = b;
            self.p[i] = b - self.c[i];
            let f = 2.0 * self.q[i] / self.k[i * m + i];
            for (qk, &kk) in self.q.iter_mut().zip(&self.k[i * m..(i + 1) * m]) {
                *qk -= f * kk;
            }
            left -= t;
            last = i;
        }
        x.copy_from_slice(&self.x0);
        false
    }

    fn adapt(&mut self, k: u64, burn_in: u64, _moved: bool, x: &[f64]) {
        // The second quarter of burn-in tries each travel time in turn, at
        // least twice; the first, at π/2, carries the chain from its start
        // to the target, whose jumps would swamp the comparison. Shorter
        // burn-ins keep π/2.
        let (from, to) = (burn_in / 4, burn_in / 2);
        let Some(tune) = self.tune.as_mut() else {
            return;
        };
        if to - from < 2 * TRAVEL.len() as u64 {
            self.tune = None;
            return;
        }
        if k >= from {
            tune.record(
                self.travel,
                &self.x0,
                x,
                self.reflections,
                self.geo.d.max(1),
            );
        }
        if k + 1 < from {
            return;
        }
        if k + 1 < to {
            self.travel = ((k + 1 - from) % TRAVEL.len() as u64) as usize;
        } else {
            self.travel = tune.best(&self.geo.free);
            self.tune = None;
        }
    }

    fn travel_time(&self) -> Option<f64> {
        Some(TRAVEL[self.travel])
    }

    fn refresh(&mut self, x: &mut [f64]) {
        // The orthogonal projection onto A x = b (N orthonormal).
        let m = self.geo.m;
        for (zj, col) in self.z.iter_mut().zip(self.null.chunks_exact(m)) {
            *zj = col
                .iter()
                .zip(x.iter())
                .zip(self.geo.a_p)
                .map(|((n, xi), a)| n * (xi - a))
                .sum();
        }
        self.geo.recompute(self.null, &self.z, x);
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `P u` (P row-major m × m).
fn p_times(t: &Tilt, u: &[f64]) -> Vec<f64> {
    t.p.chunks_exact(u.len()).map(|row| dot(row, u)).collect()
}

/// Lower Cholesky factor of the symmetric `a` (d × d), or `None` when a
/// pivot is not above `1e-12` of the largest diagonal entry (not definite).
fn cholesky(a: &[f64], d: usize) -> Option<Vec<f64>> {
    let scale = (0..d).map(|i| a[i * d + i].abs()).fold(0.0, f64::max);
    let mut l = vec![0.0; d * d];
    for j in 0..d {
        let s: f64 = a[j * d + j] - (0..j).map(|k| l[j * d + k] * l[j * d + k]).sum::<f64>();
        if !(s > 1e-12 * scale) {
            return None;
        }
        let ljj = s.sqrt();
        l[j * d + j] = ljj;
        for i in j + 1..d {
            let s: f64 = a[i * d + j] - (0..j).map(|k| l[i * d + k] * l[j * d + k]).sum::<f64>();
            l[i * d + j] = s / ljj;
        }
    }
    Some(l)
}

/// Solves `L y = b` (L lower, row-major).
fn forward(l: &[f64], d: usize, b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; d];
    for i in 0..d {
        let s: f64 = (0..i).map(|k| l[i * d + k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i * d + i];
    }
    y
}

/// Solves `Lᵀ y = b`.
fn backward_t(l: &[f64], d: usize, b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; d];
    for i in (0..d).rev() {
        let s: f64 = (i + 1..d).map(|k| l[k * d + i] * y[k]).sum();
        y[i] = (b[i] - s) / l[i * d + i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::Basis;
    use crate::problem::FrameProblem;
    use rand::SeedableRng;

    /// The hit search without pruning: every bound's crossing, the earliest.
    fn brute(k: &HmcKernel, last: usize) -> (f64, usize) {
        let (mut t_min, mut at) = (f64::INFINITY, usize::MAX);
        for &i in &k.geo.free {
            let (pi, qi) = (k.p[i], k.q[i]);
            let r2 = pi * pi + qi * qi;
            if !(r2 > 0.0) {
                continue;
            }
            let (r, phi) = (r2.sqrt(), qi.atan2(pi));
            for (b, sign) in [(k.up[i], -1.0), (k.down[i], 1.0)] {
                if b * b >= r2 {
                    continue;
                }
                let t = (phi + sign * (b / r).acos()).rem_euclid(TAU);
                if !(i == last && t < SAME_BOUND_DT) && t < t_min {
                    (t_min, at) = (t, i);
                }
            }
        }
        (t_min, at)
    }

    /// Wherever the earliest hit comes before the time left, the pruned
    /// search returns it, to the bit; otherwise a time no earlier than the
    /// time left. States from the box, velocities at three scales, a
    /// Gaussian centred inside and far outside the box.
    #[test]
    fn the_pruned_hit_search_finds_the_full_search_hit() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        // Three dense rows through the box's centre (a = 0.5 solves them).
        let (n, m) = (3, 12);
        let a: Vec<f64> = (0..n * m).map(|k| ((k * 7 + 3) as f64).sin()).collect();
        let b = a
            .chunks_exact(m)
            .map(|row| 0.5 * row.iter().sum::<f64>())
            .collect();
        let problem = FrameProblem {
            n_rows: n,
            n_cols: m,
            a,
            b,
            lo: vec![0.0; m],
            hi: vec![1.0; m],
        };
        let basis = Basis::new(&problem).expect("basis");
        let mut identity = vec![0.0; m * m];
        (0..m).for_each(|i| identity[i * m + i] = 1.0);
        let (mut checked, mut before_left) = (0, 0);
        for centre in [0.5, -3.0] {
            let tilt = Tilt {
                beta: 20.0,
                p: identity.clone(),
                q: vec![-centre; m],
            };
            let geo = Geometry::new(&problem, &basis);
            let mut k = HmcKernel::new(geo, &basis.null, &tilt).expect("definite");
            for trial in 0..3000 {
                let scale = [0.01, 0.3, 3.0][trial % 3];
                for i in 0..m {
                    k.p[i] = rng.random::<f64>() - k.c[i];
                    k.q[i] = scale * rng.sample::<f64, _>(StandardNormal);
                }
                let last = if trial % 2 == 0 {
                    usize::MAX
                } else {
                    trial % m
                };
                let left = FRAC_PI_2 * (1.0 - rng.random::<f64>());
                let (t, i) = k.first_hit(last, left);
                let (tb, ib) = brute(&k, last);
                if tb < left {
                    assert_eq!((t.to_bits(), i), (tb.to_bits(), ib), "trial {trial}");
                    before_left += 1;
                } else {
                    assert!(t >= left, "trial {trial}: {t} before {left}, brute {tb}");
                }
                checked += 1;
            }
        }
        // Both outcomes occur often enough to be tested.
        assert!(before_left > checked / 10 && before_left < checked * 9 / 10);
    }
}
