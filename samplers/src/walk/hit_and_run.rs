//! Hit-and-run (Smith 1984): direction `u = N w / ‖w‖`, `w ~ N(0, I_d)` (uniform
//! on the unit sphere of `ker A`, since `N` is orthonormal), exact chord
//! `[t_lo, t_hi]`, `t ~ U(t_lo, t_hi)`. Every step moves. Cost O(m·d) for `N w`.

use super::{mat_vec, Geometry, Kernel};
use crate::rng::Xoshiro256PlusPlus;
use rand::RngExt;
use rand_distr::StandardNormal;

pub(crate) struct HitAndRunKernel<'a> {
    geo: Geometry<'a>,
    dirs: &'a [f64],
    z: Vec<f64>,
    w: Vec<f64>,
    u: Vec<f64>,
}

impl<'a> HitAndRunKernel<'a> {
    pub fn new(geo: Geometry<'a>, dirs: &'a [f64], z0: Vec<f64>) -> Self {
        let (m, d) = (geo.m, geo.d);
        HitAndRunKernel {
            geo,
            dirs,
            z: z0,
            w: vec![0.0; d],
            u: vec![0.0; m],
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
        mat_vec(self.dirs, self.geo.m, &self.w, &mut self.u);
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
        self.geo.recompute(self.dirs, &self.z, x);
    }
}
