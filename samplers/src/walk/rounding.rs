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
        let d = self.d;
        let k = self.data.len() / d;
        if k < 2 * d {
            return None;
        }
        let mut mean = vec![0.0; d];
        for row in self.data.chunks_exact(d) {
            mean.iter_mut()
                .zip(row)
                .for_each(|(a, &v)| *a += v / k as f64);
        }
        let centred: Vec<f64> = self
            .data
            .chunks_exact(d)
            .flat_map(|row| row.iter().zip(&mean).map(|(v, mu)| v - mu))
            .collect();
        let (_, sigma, v) = svd_seq(MatRef::from_row_major_slice(&centred, k, d), false)?;
        Some(Axes { v, sigma })
    }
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
