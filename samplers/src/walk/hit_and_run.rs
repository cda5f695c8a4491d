//! Hit-and-run (Smith 1984): direction `u = N w / ‖w‖`, `w ~ N(0, I_d)` (uniform
//! on the unit sphere of `ker A`, since `N` is orthonormal), exact chord
//! `[t_lo, t_hi]`, `t ~ U(t_lo, t_hi)`. Every step moves. Cost O(m·d) for `N w`.
//!
//! Rounding (`rounding: true`, `walk/rounding.rs`): from the second half of
//! burn-in the directions become `N V diag(σ/σ_max)`, so `w` is uniform on
//! the sphere of the rounded coordinates (an even direction law: the chain
//! stays reversible for the uniform target).

use super::rounding::Snapshots;
use super::{mat_vec, Geometry, Kernel};
use crate::rng::Xoshiro256PlusPlus;
use rand::RngExt;
use rand_distr::StandardNormal;

pub(crate) struct HitAndRunKernel<'a> {
    geo: Geometry<'a>,
    dirs: Vec<f64>,
    z: Vec<f64>,
    w: Vec<f64>,
    u: Vec<f64>,
    snapshots: Option<Snapshots>,
    rounded: bool,
}

impl<'a> HitAndRunKernel<'a> {
    pub fn new(geo: Geometry<'a>, null: &[f64], z0: Vec<f64>, rounding: bool) -> Self {
        let (m, d) = (geo.m, geo.d);
        HitAndRunKernel {
            geo,
            dirs: null.to_vec(),
            z: z0,
            w: vec![0.0; d],
            u: vec![0.0; m],
            snapshots: rounding.then(|| Snapshots::new(d)),
            rounded: false,
        }
    }
}

impl Kernel for HitAndRunKernel<'_> {
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        let mut norm2 = 0.0;
        for wj in self.w.iter_mut() {
            *wj = rng.sample(StandardNormal);
            norm2 += *wj * *wj;
        }
        if norm2 == 0.0 {
            return false;
        }
        let inv = 1.0 / norm2.sqrt();
        self.w.iter_mut().for_each(|wj| *wj *= inv);
        mat_vec(&self.dirs, self.geo.m, &self.w, &mut self.u);
        let (t_lo, t_hi) = self.geo.chord(x, &self.u);
        if t_hi <= t_lo || !(t_hi - t_lo).is_finite() {
            return false;
        }
        let t = t_lo + rng.random::<f64>() * (t_hi - t_lo);
        self.geo.move_along(x, &self.u, t);
        for (zj, &wj) in self.z.iter_mut().zip(&self.w) {
            *zj += t * wj;
        }
        true
    }

    fn refresh(&mut self, x: &mut [f64]) {
        self.geo.recompute(&self.dirs, &self.z, x);
    }

    fn adapt(&mut self, k: u64, burn_in: u64, _moved: bool, _x: &[f64]) {
        if let Some(snaps) = self.snapshots.as_mut() {
            snaps.record(k, burn_in / 2, burn_in, &self.z);
        }
    }

    fn finish_burn_in(&mut self) {
        let Some(axes) = self.snapshots.take().and_then(|s| s.axes()) else {
            return;
        };
        let r = axes.rotate(&self.dirs, self.geo.m, &axes.scales(), Some(&self.z));
        self.dirs = r.dirs;
        self.z = r.z;
        self.rounded = true;
    }

    fn rounded(&self) -> bool {
        self.rounded
    }
}
