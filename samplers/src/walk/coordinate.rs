//! Coordinate hit-and-run: direction = column `j` of the direction matrix
//! (initially `N`), `j = 0, 1, …, d − 1` in turn (a cyclic scan: each
//! sweep of `d` steps moves along every direction once, where a random
//! scan leaves about a third of them out; each step leaves the target
//! invariant, so their fixed sequence does too); exact chord from
//! precomputed reciprocals `1/N_ij` of the nonzero entries of free rows;
//! `x += t N_j` and `z_j += t`, O(m) per step.
//!
//! Rounding (`rounding: true`, `walk/rounding.rs`): positions `z` are
//! recorded over the second half of burn-in `B`; the directions become `N V`
//! (coordinates `z ← Vᵀ z`), the principal axes of the burn-in covariance. Since a hit-and-run move is
//! invariant to the length of its direction, this equals coordinate
//! hit-and-run in the rounded coordinates `w = Λ^{-1/2} Vᵀ z` (the affine
//! map `Σ^{-1/2}`), an affine change of variables inside `ker A` with
//! constant Jacobian: the target stays uniform. The rotation is fixed at the
//! end of burn-in; all emitted draws use one fixed kernel. With
//! `ChainConfig::round_min_spread` > 0 the chain rotates only where the
//! burn-in's held-out spread (`Snapshots::held_out_spread`) reaches it: `N`'s
//! columns are close to single-muscle moves, whose chords end at few
//! bounds, so on a body about as wide every way they mix better than the
//! dense principal axes (1.1-17× per draw on synthetic boxes), while on
//! strongly elongated bodies (real frames) the axes win. The decision is
//! made from the chain's own burn-in, before the first draw, so the chain
//! stays one fixed kernel.
//!
//! Tilt (`ChainConfig::tilt`, target `∝ exp(−β J)`, `J = ½ xᵀPx + qᵀx`):
//! along direction `u_j` the target restricted to the chord is the normal
//! `exp(−β (s_j t + ½ G_jj t²))`, `s = Dᵀ(P x + q)`, `G = Dᵀ P D` (`D` the
//! directions), drawn exactly ([`crate::truncnorm`]); `s += t G_{:,j}` keeps
//! it in O(d) per step and the refresh recomputes it from `x`. The cyclic
//! scan of exact conditional draws is a systematic-scan Gibbs sampler of
//! the tilted target.

use super::rounding::Snapshots;
use super::{Geometry, Kernel};
use crate::rng::Xoshiro256PlusPlus;
use crate::tilt::Tilt;
use crate::truncnorm::{truncated_exponential, truncated_normal};
use rand::RngExt;

pub(crate) struct CoordinateKernel<'a> {
    geo: Geometry<'a>,
    dirs: Vec<f64>,
    z: Vec<f64>,
    idx: Vec<u32>,
    recip: Vec<f64>,
    off: Vec<usize>,
    /// Column `j` lists every muscle (`idx[off[j]..off[j+1]] = 0..m`): its
    /// chord reads `x`, `lo`, `hi` contiguously.
    dense: Vec<bool>,
    /// Burn-in positions, while collecting.
    snapshots: Option<Snapshots>,
    rounded: bool,
    tilt: Option<TiltState>,
    /// The direction of the next step (a cyclic scan).
    next: usize,
    /// Round only at a held-out spread at least this (0: always).
    min_spread: f64,
    /// The held-out spread the rule read.
    spread: Option<f64>,
}

/// The tilt in the kernel's directions: `G = Dᵀ P D` (`d × d`) and the
/// directional derivatives `s = Dᵀ (P x + q)` at the current `x`.
struct TiltState {
    tilt: Tilt,
    g: Vec<f64>,
    s: Vec<f64>,
}

impl TiltState {
    fn new(tilt: &Tilt, dirs: &[f64], m: usize, x: &[f64]) -> Self {
        let d = dirs.len() / m;
        let pd: Vec<f64> = dirs
            .chunks_exact(m)
            .flat_map(|u| mat_vec(&tilt.p, u))
            .collect();
        let mut g = vec![0.0; d * d];
        for (j, u) in dirs.chunks_exact(m).enumerate() {
            for (k, pu) in pd.chunks_exact(m).enumerate() {
                g[j * d + k] = dot(u, pu);
            }
        }
        let mut st = TiltState {
            tilt: tilt.clone(),
            g,
            s: vec![0.0; d],
        };
        st.resync(dirs, m, x);
        st
    }

    /// `s = Dᵀ (P x + q)` from `x` (drift control).
    fn resync(&mut self, dirs: &[f64], m: usize, x: &[f64]) {
        let mut r = mat_vec(&self.tilt.p, x);
        for (ri, qi) in r.iter_mut().zip(&self.tilt.q) {
            *ri += qi;
        }
        for (sj, u) in self.s.iter_mut().zip(dirs.chunks_exact(m)) {
            *sj = dot(u, &r);
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `P v` for row-major square `P`.
fn mat_vec(p: &[f64], v: &[f64]) -> Vec<f64> {
    p.chunks_exact(v.len()).map(|row| dot(row, v)).collect()
}

impl<'a> CoordinateKernel<'a> {
    pub fn new(
        geo: Geometry<'a>,
        null: &[f64],
        z0: Vec<f64>,
        rounding: bool,
        tilt: Option<&Tilt>,
    ) -> Self {
        let d = geo.d;
        let mut k = CoordinateKernel {
            geo,
            dirs: null.to_vec(),
            z: z0,
            idx: Vec::new(),
            recip: Vec::new(),
            off: Vec::new(),
            dense: Vec::new(),
            snapshots: rounding.then(|| Snapshots::new(d)),
            rounded: false,
            tilt: None,
            next: 0,
            min_spread: 0.0,
            spread: None,
        };
        k.build_lists();
        if let Some(t) = tilt {
            let mut x = vec![0.0; k.geo.m];
            k.geo.recompute(&k.dirs, &k.z, &mut x);
            k.tilt = Some(TiltState::new(t, &k.dirs, k.geo.m, &x));
        }
        k
    }

    /// Rounds only where the burn-in's held-out spread is at least
    /// `min_spread` (0: always).
    pub fn rounding_above(mut self, min_spread: f64) -> Self {
        self.min_spread = min_spread;
        self
    }

    fn build_lists(&mut self) {
        let m = self.geo.m;
        self.idx.clear();
        self.recip.clear();
        self.off.clear();
        self.dense.clear();
        self.off.push(0);
        for col in self.dirs.chunks_exact(m) {
            // Only an exact 0 has no reciprocal; a tiny entry gives a huge,
            // harmless chord bound.
            for &i in &self.geo.free {
                if col[i] != 0.0 {
                    self.idx.push(i as u32);
                    self.recip.push(1.0 / col[i]);
                }
            }
            let start = *self.off.last().unwrap_or(&0);
            self.dense.push(self.idx.len() - start == m);
            self.off.push(self.idx.len());
        }
    }

    fn apply_rounding(&mut self, snaps: &Snapshots) {
        let Some(axes) = snaps.axes() else {
            return;
        };
        if self.min_spread > 0.0 {
            // A body about as wide every way: the basis columns, close to
            // single-muscle moves, give longer chords than dense axes.
            self.spread = snaps.held_out_spread();
            if !self.spread.is_some_and(|s| s >= self.min_spread) {
                return;
            }
        }
        // Axes only: a coordinate move's length is drawn on the chord.
        let r = axes.rotate(
            &self.dirs,
            self.geo.m,
            &vec![1.0; self.geo.d],
            Some(&self.z),
        );
        self.dirs = r.dirs;
        self.z = r.z;
        self.build_lists();
        self.rounded = true;
        if let Some(t) = self.tilt.take() {
            let mut x = vec![0.0; self.geo.m];
            self.geo.recompute(&self.dirs, &self.z, &mut x);
            self.tilt = Some(TiltState::new(&t.tilt, &self.dirs, self.geo.m, &x));
        }
    }
}

/// Lanes of the chord's running min/max: independent accumulators break the
/// loop-carried latency of one max per muscle (the result is the same: min
/// and max are exact and order-free on finite numbers).
const LANES: usize = 4;

#[inline(always)]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// Folds muscle `i`'s chord bounds `(lo_i − x_i)/u_i`, `(hi_i − x_i)/u_i`
/// (`r = 1/u_i`, all finite) into lane `(t_lo, t_hi)`.
#[inline(always)]
fn fold(t: &mut (f64, f64), lo: f64, hi: f64, x: f64, r: f64) {
    let p = (lo - x) * r;
    let q = (hi - x) * r;
    t.0 = fmax(t.0, fmin(p, q));
    t.1 = fmin(t.1, fmax(p, q));
}

#[inline(always)]
fn reduce(lanes: [(f64, f64); LANES]) -> (f64, f64) {
    lanes
        .iter()
        .fold((f64::NEG_INFINITY, f64::INFINITY), |(a, b), &(l, h)| {
            (fmax(a, l), fmin(b, h))
        })
}

/// The chord when every muscle bounds it (`recip` has length m). Lanes
/// as separate arrays of lower and upper bounds, so the compiler can pack
/// them into vector min/max.
#[inline(always)]
fn chord_dense(recip: &[f64], x: &[f64], lo: &[f64], hi: &[f64]) -> (f64, f64) {
    let mut tl = [f64::NEG_INFINITY; LANES];
    let mut th = [f64::INFINITY; LANES];
    let n = recip.len() / LANES * LANES;
    let chunks = recip[..n]
        .chunks_exact(LANES)
        .zip(x[..n].chunks_exact(LANES))
        .zip(lo[..n].chunks_exact(LANES).zip(hi[..n].chunks_exact(LANES)));
    for ((r, xs), (l, h)) in chunks {
        let mut p = [0.0; LANES];
        let mut q = [0.0; LANES];
        for k in 0..LANES {
            p[k] = (l[k] - xs[k]) * r[k];
            q[k] = (h[k] - xs[k]) * r[k];
        }
        for k in 0..LANES {
            tl[k] = fmax(tl[k], fmin(p[k], q[k]));
            th[k] = fmin(th[k], fmax(p[k], q[k]));
        }
    }
    let mut lanes = [(f64::NEG_INFINITY, f64::INFINITY); LANES];
    for k in 0..LANES {
        lanes[k] = (tl[k], th[k]);
    }
    for i in n..recip.len() {
        fold(&mut lanes[0], lo[i], hi[i], x[i], recip[i]);
    }
    reduce(lanes)
}

/// The chord over the listed muscles `idx` (free, nonzero entry).
#[inline(always)]
fn chord_listed(idx: &[u32], recip: &[f64], x: &[f64], lo: &[f64], hi: &[f64]) -> (f64, f64) {
    let mut lanes = [(f64::NEG_INFINITY, f64::INFINITY); LANES];
    let n = idx.len() / LANES * LANES;
    for (is, r) in idx[..n]
        .chunks_exact(LANES)
        .zip(recip[..n].chunks_exact(LANES))
    {
        for k in 0..LANES {
            let i = is[k] as usize;
            fold(&mut lanes[k], lo[i], hi[i], x[i], r[k]);
        }
    }
    for (&i, &r) in idx[n..].iter().zip(&recip[n..]) {
        let i = i as usize;
        fold(&mut lanes[0], lo[i], hi[i], x[i], r);
    }
    reduce(lanes)
}

impl Kernel for CoordinateKernel<'_> {
    #[inline]
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        let m = self.geo.m;
        let j = self.next;
        self.next = if j + 1 < self.geo.d { j + 1 } else { 0 };
        let (a, b) = (self.off[j], self.off[j + 1]);
        let (lo, hi) = (self.geo.lo, self.geo.hi);
        let (t_lo, t_hi) = if self.dense[j] {
            chord_dense(&self.recip[a..b], x, lo, hi)
        } else {
            chord_listed(&self.idx[a..b], &self.recip[a..b], x, lo, hi)
        };
        let (t_lo, t_hi) = (t_lo.min(0.0), t_hi.max(0.0));
        if t_hi <= t_lo || !(t_hi - t_lo).is_finite() {
            return false;
        }
        let t = match &mut self.tilt {
            None => t_lo + rng.random::<f64>() * (t_hi - t_lo),
            Some(ts) => {
                let d = self.geo.d;
                let (beta, gjj, sj) = (ts.tilt.beta, ts.g[j * d + j], ts.s[j]);
                // No curvature along this chord (P only semidefinite): the
                // quadratic term changes the density by < e^{1e-12} across
                // it, so the conditional is the exponential of the slope.
                let flat = !(beta * gjj * (t_hi - t_lo) * (t_hi - t_lo) > 1e-12);
                let t = if flat {
                    truncated_exponential(beta * sj, t_lo, t_hi, rng)
                } else {
                    let sigma = 1.0 / (beta * gjj).sqrt();
                    truncated_normal(-sj / gjj, sigma, t_lo, t_hi, rng)
                };
                for (sk, gk) in ts.s.iter_mut().zip(&ts.g[j * d..(j + 1) * d]) {
                    *sk += t * gk;
                }
                t
            }
        };
        self.geo.move_along(x, &self.dirs[j * m..(j + 1) * m], t);
        self.z[j] += t;
        true
    }

    fn refresh(&mut self, x: &mut [f64]) {
        self.geo.recompute(&self.dirs, &self.z, x);
        if let Some(ts) = &mut self.tilt {
            ts.resync(&self.dirs, self.geo.m, x);
        }
    }

    fn adapt(&mut self, k: u64, burn_in: u64, _moved: bool, _x: &[f64]) {
        if let Some(snaps) = self.snapshots.as_mut() {
            snaps.record(k, burn_in / 2, burn_in, &self.z);
        }
    }

    fn finish_burn_in(&mut self) {
        if let Some(snaps) = self.snapshots.take() {
            self.apply_rounding(&snaps);
        }
    }

    fn rounded(&self) -> bool {
        self.rounded
    }

    fn round_spread(&self) -> Option<f64> {
        self.spread
    }
}
