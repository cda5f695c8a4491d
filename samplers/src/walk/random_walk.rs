//! Bounded Gaussian random walk (Metabolica, Heino et al. 2007): propose
//! `z' = z + s ξ`, `ξ ~ N(0, I_d)`; accept iff `lo ≤ a_p + N z' ≤ hi` (the
//! Metropolis ratio of a uniform target with a symmetric proposal is 1 inside
//! and 0 outside). A rejected proposal repeats the current state.
//!
//! [`StepSize::Tuned`]: during burn-in only,
//! `log s ← log s + (k + 1)^(−0.6) · (accepted − target)` (Robbins–Monro);
//! frozen at the end of burn-in.

use super::{mat_vec, Geometry, Kernel, StepSize};
use crate::rng::Xoshiro256PlusPlus;
use rand::RngExt;
use rand_distr::StandardNormal;

pub(crate) struct RandomWalkKernel<'a> {
    geo: Geometry<'a>,
    dirs: &'a [f64],
    z: Vec<f64>,
    xi: Vec<f64>,
    u: Vec<f64>,
    log_s: f64,
    target: Option<f64>,
}

impl<'a> RandomWalkKernel<'a> {
    /// `r0`: inscribed radius at the start (z-units), used by `Tuned`.
    pub fn new(geo: Geometry<'a>, dirs: &'a [f64], z0: Vec<f64>, step: StepSize, r0: f64) -> Self {
        let (m, d) = (geo.m, geo.d);
        let (s, target) = match step {
            StepSize::Fixed(s) => (s, None),
            StepSize::Tuned { target_acceptance } => {
                let w = geo
                    .free
                    .iter()
                    .map(|&i| geo.hi[i] - geo.lo[i])
                    .fold(0.0f64, f64::max);
                (
                    2.38 * r0.max(0.01 * w) / (d as f64).sqrt(),
                    Some(target_acceptance),
                )
            }
        };
        RandomWalkKernel {
            geo,
            dirs,
            z: z0,
            xi: vec![0.0; d],
            u: vec![0.0; m],
            log_s: s.ln(),
            target,
        }
    }
}

impl Kernel for RandomWalkKernel<'_> {
    fn step(&mut self, x: &mut [f64], rng: &mut Xoshiro256PlusPlus) -> bool {
        let s = self.log_s.exp();
        for v in self.xi.iter_mut() {
            *v = s * rng.sample::<f64, _>(StandardNormal);
        }
        mat_vec(self.dirs, self.geo.m, &self.xi, &mut self.u);
        let inside = self.geo.free.iter().all(|&i| {
            let v = x[i] + self.u[i];
            self.geo.lo[i] <= v && v <= self.geo.hi[i]
        });
        if !inside {
            return false;
        }
        self.geo.move_along(x, &self.u, 1.0);
        for (zj, &v) in self.z.iter_mut().zip(&self.xi) {
            *zj += v;
        }
        true
    }

    fn refresh(&mut self, x: &mut [f64]) {
        self.geo.recompute(self.dirs, &self.z, x);
    }

    fn adapt(&mut self, k: u64, _burn_in: u64, moved: bool, _x: &[f64]) {
        if let Some(target) = self.target {
            let gain = ((k + 1) as f64).powf(-0.6);
            self.log_s += gain * (f64::from(u8::from(moved)) - target);
        }
    }

    fn finish_burn_in(&mut self) {
        self.target = None;
    }

    fn step_size(&self) -> Option<f64> {
        Some(self.log_s.exp())
    }
}
