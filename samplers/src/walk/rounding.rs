//! Burn-in rounding shared by the walks. Positions `z` are recorded on a
//! stride over a window `[from, to)` of burn-in steps (about `20 d` of
//! them); with at least `2d`, the centred snapshot matrix is factored
//! `Z = U Σ Vᵀ`: the columns of `V` are the principal axes of the burn-in
//! covariance and `σ_j / √(k−1)` its spreads. A walk then moves along
//! `N V` (coordinate hit-and-run: axes only, a move's length being free)
//! or along `N V diag(σ/σ_max)` (hit-and-run, billiard: directions uniform
//! in the rounded coordinates `w = diag(σ_max/σ) Vᵀ z`). Either is an
//! affine change of variables inside `ker A` with constant Jacobian, fixed
//! before the first emitted draw, so the target stays uniform.

use crate::basis::svd_seq;
use faer::MatRef;

pub(crate) struct Snapshots {
    d: usize,
    stride: u64,
    data: Vec<f64>,
}

/// Principal axes (`v[(l, j)]`: component `l` of axis `j`) and the
/// singular values of the centred snapshots, largest first.
pub(crate) struct Axes {
    pub v: faer::Mat<f64>,
    pub sigma: Vec<f64>,
}

impl Snapshots {
    pub fn new(d: usize) -> Self {
        Snapshots {
            d,
            stride: 0,
            data: Vec::new(),
        }
    }

    /// Records `z` at burn-in step `k` if `k` is on the window's stride.
    pub fn record(&mut self, k: u64, from: u64, to: u64, z: &[f64]) {
        if k < from || k >= to {
            return;
        }
        if self.stride == 0 {
            self.stride = ((to - from) / (20 * self.d as u64)).max(1);
        }
        if (k - from).is_multiple_of(self.stride) {
            self.data.extend_from_slice(z);
        }
    }

    /// The axes, or `None` with fewer than `2d` snapshots or no SVD.
    pub fn axes(&self) -> Option<Axes> {
        axes_of(&self.data, self.d)
    }

    /// How anisotropic the body looks, tested on data that did not choose
    /// the axes: the principal axes of the window's first half, the spreads
    /// of its second half along them, and the ratio (in sd) of the mean of
    /// the largest twentieth of those variances to the smallest twentieth.
    /// The principal spreads of one sample are inflated by noise (at d = 270
    /// an isotropic body read 7-9 from a burn-in); the held-out spreads are
    /// not. `None` with fewer than `2d` snapshots per half.
    pub fn held_out_spread(&self) -> Option<f64> {
        let d = self.d;
        let half = (self.data.len() / d / 2) * d;
        let (first, second) = (&self.data[..half], &self.data[half..2 * half]);
        let axes = axes_of(first, d)?;
        let k = second.len() / d;
        let centred = centre(second, d);
        let mut var: Vec<f64> = (0..d)
            .map(|j| {
                let col = axes.v.col(j);
                let ss: f64 = centred
                    .chunks_exact(d)
                    .map(|row| {
                        row.iter()
                            .zip(col.iter())
                            .map(|(a, b)| a * b)
                            .sum::<f64>()
                            .powi(2)
                    })
                    .sum();
                ss / (k - 1) as f64
            })
            .collect();
        var.sort_by(f64::total_cmp);
        let q = (d / 20).max(1);
        let lo: f64 = var[..q].iter().sum();
        let hi: f64 = var[d - q..].iter().sum();
        (lo > 0.0).then(|| (hi / lo).sqrt())
    }
}

/// Rows of `data` (`d` wide) minus their mean.
fn centre(data: &[f64], d: usize) -> Vec<f64> {
    let k = data.len() / d;
    let mut mean = vec![0.0; d];
    for row in data.chunks_exact(d) {
        mean.iter_mut()
            .zip(row)
            .for_each(|(a, &v)| *a += v / k as f64);
    }
    data.chunks_exact(d)
        .flat_map(|row| row.iter().zip(&mean).map(|(v, mu)| v - mu))
        .collect()
}

/// Principal axes of the rows of `data`, `None` with fewer than `2d` rows.
fn axes_of(data: &[f64], d: usize) -> Option<Axes> {
    let k = data.len() / d;
    if d == 0 || k < 2 * d {
        return None;
    }
    let centred = centre(data, d);
    let (_, sigma, v) = svd_seq(MatRef::from_row_major_slice(&centred, k, d), false)?;
    Some(Axes { v, sigma })
}

impl Axes {
    /// Spreads relative to the largest, each floored at `1e-6` so a
    /// direction the burn-in never explored keeps a usable length.
    pub fn scales(&self) -> Vec<f64> {
        let top = self.sigma.first().copied().unwrap_or(0.0);
        if !(top > 0.0) {
            return vec![1.0; self.v.ncols()];
        }
        (0..self.v.ncols())
            .map(|j| (self.sigma.get(j).copied().unwrap_or(0.0) / top).max(1e-6))
            .collect()
    }

    /// `dirs · V · diag(scale)` (column-major m × d) and, when `z` is given,
    /// the coordinates `Vᵀ z / scale` of the same point in the new directions.
    pub fn rotate(&self, dirs: &[f64], m: usize, scale: &[f64], z: Option<&[f64]>) -> RotatedDirs {
        let d = self.v.nrows();
        let mut out = vec![0.0; m * d];
        let mut zr = vec![0.0; d];
        for j in 0..d {
            let col = &mut out[j * m..(j + 1) * m];
            for l in 0..d {
                let vlj = self.v[(l, j)];
                if let Some(z) = z {
                    zr[j] += vlj * z[l];
                }
                for (o, &n) in col.iter_mut().zip(&dirs[l * m..(l + 1) * m]) {
                    *o += n * vlj;
                }
            }
            if scale[j] != 1.0 {
                col.iter_mut().for_each(|o| *o *= scale[j]);
                zr[j] /= scale[j];
            }
        }
        RotatedDirs { dirs: out, z: zr }
    }
}

pub(crate) struct RotatedDirs {
    pub dirs: Vec<f64>,
    pub z: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::Snapshots;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// Snapshots of iid normal draws with these sds, as a burn-in records
    /// them (20 d of them).
    fn snapshots(sd: &[f64], seed: u64) -> Snapshots {
        let d = sd.len();
        let mut rng = crate::rng::Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut s = Snapshots::new(d);
        let to = 20 * d as u64;
        for k in 0..to {
            let z: Vec<f64> = sd
                .iter()
                .map(|&v| {
                    let g: f64 = StandardNormal.sample(&mut rng);
                    v * g
                })
                .collect();
            s.record(k, 0, to, &z);
        }
        s
    }

    /// An isotropic cloud at d = 50 reads close to 1 held out, although its
    /// own principal sds spread by about 1.6 (noise); sds 1-5 read about 5
    /// (the top and bottom twentieths: 4.8 and 1.1 on average).
    #[test]
    fn held_out_spread_sees_anisotropy_not_noise() {
        let d = 50;
        for seed in 0..5 {
            let round = snapshots(&vec![1.0; d], seed);
            let sigma = round.axes().unwrap().sigma;
            let own = sigma[0] / sigma[d - 1];
            let held = round.held_out_spread().unwrap();
            assert!(
                own > 1.4 && held < 1.35,
                "seed {seed}: own {own}, held out {held}"
            );
            let sd: Vec<f64> = (0..d)
                .map(|j| 1.0 + 4.0 * j as f64 / (d - 1) as f64)
                .collect();
            let held = snapshots(&sd, seed).held_out_spread().unwrap();
            assert!(
                (3.8..5.2).contains(&held),
                "seed {seed}: long body read {held}"
            );
        }
        assert!(Snapshots::new(3).held_out_spread().is_none());
    }
}
