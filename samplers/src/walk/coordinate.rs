//! Coordinate hit-and-run: direction = column `j` of the direction matrix
//! (initially `N`), `j ~ U{0..d}` each step (random scan); exact chord from
//! precomputed reciprocals `1/N_ij` of the nonzero entries of free rows;
//! `x += t N_j` and `z_j += t`, O(m) per step.
//!
//! Rounding (`rounding: true`): positions `z` are recorded every
//! `max(1, ⌊B/2⌋ / (20 d))` steps over the second half of burn-in `B`. If at
//! least `2d` were recorded, the centred snapshot matrix is factored
//! `Z = U Σ Vᵀ` and the directions become `N V` (coordinates `z ← Vᵀ z`):
//! the principal axes of the burn-in covariance. Since a hit-and-run move is
//! invariant to the length of its direction, this equals coordinate
//! hit-and-run in the rounded coordinates `w = Λ^{-1/2} Vᵀ z` (the affine
//! map `Σ^{-1/2}`), an affine change of variables inside `ker A` with
//! constant Jacobian: the target stays uniform. The rotation is fixed at the
//! end of burn-in; all emitted draws use one fixed kernel.

use super::{Geometry, Kernel};
use crate::basis::svd_seq;
use crate::rng::Xoshiro256PlusPlus;
use faer::MatRef;
use rand::RngExt;

pub(crate) struct CoordinateKernel<'a> {
    geo: Geometry<'a>,
    dirs: Vec<f64>,
    z: Vec<f64>,
    idx: Vec<u32>,
    recip: Vec<f64>,
    off: Vec<usize>,
    /// Snapshots (row-major k × d) and stride, while collecting.
    snapshots: Option<(Vec<f64>, u64)>,
    rounded: bool,
}

impl<'a> CoordinateKernel<'a> {
    pub fn new(geo: Geometry<'a>, null: &[f64], z0: Vec<f64>, rounding: bool) -> Self {
        let mut k = CoordinateKernel {
            geo,
            dirs: null.to_vec(),
            z: z0,
            idx: Vec::new(),
            recip: Vec::new(),
            off: Vec::new(),
            snapshots: rounding.then(|| (Vec::new(), 0)),
            rounded: false,
        };
        k.build_lists();
        k
    }

    fn build_lists(&mut self) {
        let m = self.geo.m;
        self.idx.clear();
        self.recip.clear();
        self.off.clear();
        self.off.push(0);
        for col in self.dirs.chunks_exact(m) {
            for &i in &self.geo.free {
                if col[i] != 0.0 {
                    self.idx.push(i as u32);
                    self.recip.push(1.0 / col[i]);
                }
            }
            self.off.push(self.idx.len());
        }
    }

    fn apply_rounding(&mut self, snaps: &[f64]) {
        let d = self.geo.d;
        let k = snaps.len() / d;
        if k < 2 * d {
            return;
        }
        let mut mean = vec![0.0; d];
        for row in snaps.chunks_exact(d) {
            mean.iter_mut()
                .zip(row)
                .for_each(|(a, &v)| *a += v / k as f64);
        }
        let centred: Vec<f64> = snaps
            .chunks_exact(d)
            .flat_map(|row| row.iter().zip(&mean).map(|(v, mu)| v - mu))
            .collect();
        let Some((_, _, v)) = svd_seq(MatRef::from_row_major_slice(&centred, k, d), false) else {
            return;
        };
        let m = self.geo.m;
        let mut dirs = vec![0.0; m * d];
        let mut z = vec![0.0; d];
        for j in 0..d {
            let out = &mut dirs[j * m..(j + 1) * m];
            for l in 0..d {
                let vlj = v[(l, j)];
                z[j] += vlj * self.z[l];
                for (o, &n) in out.iter_mut().zip(&self.dirs[l * m..(l + 1) * m]) {
                    *o += n * vlj;
                }
            }
        }
        self.dirs = dirs;
        self.z = z;
        self.build_lists();
        self.rounded = true;
    }
}

impl Kernel for CoordinateKernel<'_> {
    #[inline]
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        let m = self.geo.m;
        let j = rng.random_range(0..self.geo.d);
        let (a, b) = (self.off[j], self.off[j + 1]);
        let (mut t_lo, mut t_hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (&i, &r) in self.idx[a..b].iter().zip(&self.recip[a..b]) {
            let i = i as usize;
            let p = (self.geo.lo[i] - x[i]) * r;
            let q = (self.geo.hi[i] - x[i]) * r;
            t_lo = t_lo.max(p.min(q));
            t_hi = t_hi.min(p.max(q));
        }
        let (t_lo, t_hi) = (t_lo.min(0.0), t_hi.max(0.0));
        if t_hi <= t_lo || !(t_hi - t_lo).is_finite() {
            return false;
        }
        let t = t_lo + rng.random::<f64>() * (t_hi - t_lo);
        self.geo.move_along(x, &self.dirs[j * m..(j + 1) * m], t);
        self.z[j] += t;
        true
    }

    fn refresh(&mut self, x: &mut [f64]) {
        self.geo.recompute(&self.dirs, &self.z, x);
    }

    fn adapt(&mut self, k: u64, burn_in: u64, _moved: bool) {
        let d = self.geo.d as u64;
        let half = burn_in / 2;
        if let Some((snaps, stride)) = self.snapshots.as_mut() {
            if k < half {
                return;
            }
            if *stride == 0 {
                *stride = ((burn_in - half) / (20 * d)).max(1);
            }
            if (k - half).is_multiple_of(*stride) {
                snaps.extend_from_slice(&self.z);
            }
        }
    }

    fn finish_burn_in(&mut self) {
        if let Some((snaps, _)) = self.snapshots.take() {
            self.apply_rounding(&snaps);
        }
    }

    fn rounded(&self) -> bool {
        self.rounded
    }
}
