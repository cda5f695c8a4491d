//! The tilted target of `ChainConfig::tilt`.

/// A Gaussian tilt of the uniform target: density `∝ exp(−β J(x))` on the
/// polytope, `J(x) = ½ xᵀ P x + qᵀ x` with `P` symmetric positive
/// semidefinite (`m × m`, row-major; `P = 0` is a linear tilt) — the
/// static-optimization objective is one (definite).
#[derive(Clone, Debug, PartialEq)]
pub struct Tilt {
    /// β ≥ 0 (0: uniform).
    pub beta: f64,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
}

impl Tilt {
    /// `J(x)`.
    pub fn objective(&self, x: &[f64]) -> f64 {
        let m = x.len();
        let mut j = 0.0;
        for (i, row) in self.p.chunks_exact(m).enumerate() {
            let px: f64 = row.iter().zip(x).map(|(a, b)| a * b).sum();
            j += x[i] * (0.5 * px + self.q[i]);
        }
        j
    }
}
