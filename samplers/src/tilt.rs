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

/// A squared-norm term `γ ‖f0 + M x‖²` of a tilted target (a joint's load:
/// `M` its reaction map per unit activation, `f0` the force at x = 0, both
/// scaled to the unit the weight is given in).
#[derive(Clone, Debug, PartialEq)]
pub struct NormTerm {
    /// γ ≥ 0.
    pub weight: f64,
    /// `f0.len() × m`, row-major.
    pub m: Vec<f64>,
    pub f0: Vec<f64>,
}

impl NormTerm {
    /// `‖f0 + M x‖²`.
    pub fn value(&self, x: &[f64]) -> f64 {
        self.m
            .chunks_exact(x.len())
            .zip(&self.f0)
            .map(|(row, f)| {
                let r = f + row.iter().zip(x).map(|(a, b)| a * b).sum::<f64>();
                r * r
            })
            .sum()
    }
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

    /// The target `exp(−β J − Σ γ_k ‖f0_k + M_k x‖²)` as one quadratic tilt:
    /// each term is `½ xᵀ(2γ MᵀM)x + (2γ Mᵀf0)ᵀx` up to a constant. Without a
    /// term of positive weight this is `effort` itself, so a zero weight
    /// changes no draw; otherwise β = 1 and `P`, `q` carry the weights.
    pub fn with_norm_terms(effort: Tilt, terms: &[NormTerm]) -> Tilt {
        let live: Vec<&NormTerm> = terms.iter().filter(|t| t.weight > 0.0).collect();
        if live.is_empty() {
            return effort;
        }
        let m = effort.q.len();
        let b = effort.beta;
        let mut p: Vec<f64> = effort.p.iter().map(|v| b * v).collect();
        let mut q: Vec<f64> = effort.q.iter().map(|v| b * v).collect();
        for t in live {
            let w = 2.0 * t.weight;
            for (row, f) in t.m.chunks_exact(m).zip(&t.f0) {
                for (i, ri) in row.iter().enumerate() {
                    q[i] += w * ri * f;
                    for (j, rj) in row.iter().enumerate() {
                        p[i * m + j] += w * ri * rj;
                    }
                }
            }
        }
        Tilt { beta: 1.0, p, q }
    }
}
