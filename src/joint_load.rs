//! Joint contact forces and the joint-load solutions (science.md §2-3).
//!
//! The reaction a joint transmits to its child body is affine in the muscle
//! forces: F_j = f0 + G·F (N). With x the actuator activations, F_j(x) =
//! f0 + G'·x where G' = G·diag(Fmax) on the selected muscles (reserves do not
//! load joints: their columns are 0).
//!
//! - J_Fj (Eq 4.4-4.5): min w1·‖F_j(x)‖/‖F_j(x_act)‖ + w2·R(x), R = Σ over
//!   actuators not spanning j of x_i² / m, a second-order-cone program.
//!   Reserves count as not spanning, so the load is not moved onto them;
//!   the spanning actuators get a tiny tie-break weight ([`TIE_BREAK`]).
//! - J_Fmatch (Eq 5.1): min w1·((F_exp − ‖F_j(x)‖)/F_exp)² + w2·R(x), non-convex;
//!   solved locally by sequential convex programming from a zero start.

use crate::inputs::Inputs;
use crate::problem::{FrameData, ProblemSpec};
use crate::solve::{csc, settings, SolveOptions};
use clarabel::solver::{DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// Gravity used for body weight, as in the thesis (BW = mass · 9.81 N).
pub const G_BW: f64 = 9.81;

/// A joint's affine force map for one frame, over the problem's actuators.
#[derive(Debug, Clone)]
pub struct JointMap {
    pub name: String,
    pub f0: [f64; 3],
    /// 3 × n_actuators, row-major, N per unit activation.
    pub g: Vec<f64>,
    /// Actuators whose activation changes this joint's force.
    pub spans: Vec<bool>,
}

impl JointMap {
    pub fn force(&self, x: &[f64]) -> [f64; 3] {
        let k = x.len();
        let mut f = self.f0;
        for (r, fr) in f.iter_mut().enumerate() {
            *fr += self.g[r * k..(r + 1) * k]
                .iter()
                .zip(x)
                .map(|(g, x)| g * x)
                .sum::<f64>();
        }
        f
    }
    pub fn magnitude(&self, x: &[f64]) -> f64 {
        norm3(self.force(x))
    }
}

pub fn norm3(f: [f64; 3]) -> f64 {
    (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
}

/// The map of joint `name` at problem frame `k`, or None without reaction maps.
pub fn joint_map(inputs: &Inputs, spec: &ProblemSpec, k: usize, name: &str) -> Option<JointMap> {
    let jm = inputs.joints.as_ref()?;
    let j = jm.names.iter().position(|n| n == name)?;
    let (nj, m_all) = (jm.names.len(), inputs.n_muscles());
    let f = spec.frames[k];
    let base = (f * nj + j) * 6;
    let na = spec.n_actuators();
    let mut g = vec![0.0; 3 * na];
    for r in 0..3 {
        for (c, &mi) in spec.muscle_idx.iter().enumerate() {
            g[r * na + c] = jm.g[(base + r) * m_all + mi] * inputs.muscles[mi].max_force_n;
        }
    }
    let spans = (0..na)
        .map(|c| (0..3).any(|r| g[r * na + c] != 0.0))
        .collect();
    Some(JointMap {
        name: name.to_string(),
        f0: [jm.f0[base], jm.f0[base + 1], jm.f0[base + 2]],
        g,
        spans,
    })
}

#[derive(Debug, Clone, PartialEq)]
pub enum LoadStatus {
    Optimal,
    /// ‖F_j(J_act)‖ = 0 (swing): J_act stands in.
    SkippedZeroLoad,
    /// J_act was not optimal, nothing to do.
    NoReference,
    /// J_Fmatch ended more than 1 % from the target.
    TargetOutOfReach {
        achieved_n: f64,
    },
    Failed(String),
}

/// Solves min ½vᵀPv + qᵀv over v = [x; t] with A x = b, bounds, and
/// optionally the cone t ≥ ‖f0 + G' x‖ (`cone` = Some(map)).
fn solve_qp_cone(
    fd: &FrameData,
    lo: &[f64],
    hi: &[f64],
    p_diag: &[f64],
    p_dense: Option<&[f64]>,
    q: &[f64],
    cone: Option<&JointMap>,
    opts: &SolveOptions,
) -> Result<Vec<f64>, String> {
    let k = fd.n_cols;
    let nv = k + usize::from(cone.is_some());
    let p = csc(nv, nv, |i, j| {
        if i > j {
            return 0.0;
        }
        let d = if i == j && i < p_diag.len() {
            p_diag[i]
        } else {
            0.0
        };
        d + p_dense
            .filter(|_| i < k && j < k)
            .map_or(0.0, |pd| pd[i * k + j])
    });
    let lo_rows: Vec<usize> = (0..k).filter(|&i| lo[i].is_finite()).collect();
    let hi_rows: Vec<usize> = (0..k).filter(|&i| hi[i].is_finite()).collect();
    let (n, nl, nh) = (fd.n_rows, lo_rows.len(), hi_rows.len());
    let rows = n + nl + nh + if cone.is_some() { 4 } else { 0 };
    let a = csc(rows, nv, |i, j| {
        if i < n {
            return if j < k { fd.a[i * k + j] } else { 0.0 };
        }
        if i < n + nl {
            return if lo_rows[i - n] == j { -1.0 } else { 0.0 };
        }
        if i < n + nl + nh {
            return if hi_rows[i - n - nl] == j { 1.0 } else { 0.0 };
        }
        // Cone rows: s = [t; f0 + G'x] ⇒ -t + s0 = 0, -G'x + s_r = f0.
        let r = i - n - nl - nh;
        let map = cone.expect("cone rows only with a map");
        match (r, j == k) {
            (0, true) => -1.0,
            (0, false) => 0.0,
            (_, true) => 0.0,
            (_, false) => -map.g[(r - 1) * k + j],
        }
    });
    let mut b = fd.b.clone();
    b.extend(lo_rows.iter().map(|&i| -lo[i]));
    b.extend(hi_rows.iter().map(|&i| hi[i]));
    let mut cones = vec![
        SupportedConeT::ZeroConeT(n),
        SupportedConeT::NonnegativeConeT(nl + nh),
    ];
    if let Some(map) = cone {
        b.extend([0.0, map.f0[0], map.f0[1], map.f0[2]]);
        cones.push(SupportedConeT::SecondOrderConeT(4));
    }
    let mut solver = DefaultSolver::new(&p, q, &a, &b, &cones, settings(opts))
        .map_err(|e| format!("setup: {e}"))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let mut x = solver.solution.x[..k].to_vec();
            for i in 0..k {
                x[i] = x[i].clamp(lo[i], hi[i]);
            }
            Ok(x)
        }
        s => Err(format!("{s:?}")),
    }
}

/// Weights of R(x): 1/m for actuators that do not span the joint.
fn r_weights(map: &JointMap, n_muscles: usize) -> Vec<f64> {
    map.spans
        .iter()
        .map(|&s| if s { TIE_BREAK } else { 1.0 } / n_muscles as f64)
        .collect()
}

/// Weight of Σ a_i²/m over the actuators that DO span the joint. Eq 4.5
/// leaves them unpenalised, so the optimum of Eq 4.4 is a whole face when
/// they are redundant; this tiny weight picks its least-activation point
/// (deterministic, smooth over frames) without changing the trade-off.
pub const TIE_BREAK: f64 = 1e-2;

pub const W1: f64 = 10.0;
pub const W2: f64 = 1.0;

/// J_Fj for one frame, given J_act's activations.
pub fn j_f(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &JointMap,
    x_act: &[f64],
    opts: &SolveOptions,
) -> (Vec<f64>, LoadStatus) {
    let f_act = map.magnitude(x_act);
    if !(f_act > 0.0) {
        return (x_act.to_vec(), LoadStatus::SkippedZeroLoad);
    }
    let k = fd.n_cols;
    let w = r_weights(map, spec.n_muscles());
    let p_diag: Vec<f64> = w.iter().map(|wi| 2.0 * W2 * wi).collect();
    let mut q = vec![0.0; k + 1];
    q[k] = W1 / f_act;
    match solve_qp_cone(fd, &spec.lo, &spec.hi, &p_diag, None, &q, Some(map), opts) {
        Ok(x) => (x, LoadStatus::Optimal),
        Err(e) => (x_act.to_vec(), LoadStatus::Failed(format!("J_F SOCP: {e}"))),
    }
}

/// J_Fmatch for one frame: sequential convex programming from x = 0.
/// Each step linearises ‖F(x)‖ at x_k and solves the convex QP
/// w1·((F_exp − ‖F_k‖ − u_kᵀG'(x − x_k))/F_exp)² + w2·R(x) + ρ‖x − x_k‖²,
/// with a proximal weight ρ that shrinks as the iterates settle.
pub fn j_fmatch(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &JointMap,
    target_n: f64,
    opts: &SolveOptions,
) -> (Vec<f64>, LoadStatus) {
    let k = fd.n_cols;
    let w = r_weights(map, spec.n_muscles());
    let mut x = vec![0.0; k];
    let mut rho = 1e-2;
    let mut last_obj = f64::INFINITY;
    let objective = |x: &[f64]| {
        let e = (target_n - map.magnitude(x)) / target_n;
        W1 * e * e + W2 * w.iter().zip(x).map(|(wi, xi)| wi * xi * xi).sum::<f64>()
    };
    for _ in 0..100 {
        let f = map.force(&x);
        let fm = norm3(f).max(1e-9);
        let u = [f[0] / fm, f[1] / fm, f[2] / fm];
        // c = u_kᵀG' (gradient of ‖F‖), residual e(x) = (F_exp − fm + cᵀx_k − cᵀx)/F_exp.
        let c: Vec<f64> = (0..k)
            .map(|i| (0..3).map(|r| u[r] * map.g[r * k + i]).sum())
            .collect();
        let e0 = (target_n - fm + c.iter().zip(&x).map(|(a, b)| a * b).sum::<f64>()) / target_n;
        let s = 2.0 * W1 / (target_n * target_n);
        let mut p = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..k {
                p[i * k + j] = s * c[i] * c[j];
            }
        }
        let p_diag: Vec<f64> = w.iter().map(|wi| 2.0 * W2 * wi + 2.0 * rho).collect();
        let q: Vec<f64> = (0..k)
            .map(|i| -2.0 * W1 * e0 * c[i] / target_n - 2.0 * rho * x[i])
            .collect();
        let next = match solve_qp_cone(fd, &spec.lo, &spec.hi, &p_diag, Some(&p), &q, None, opts) {
            Ok(v) => v,
            Err(e) => return (x, LoadStatus::Failed(format!("J_Fmatch QP: {e}"))),
        };
        let obj = objective(&next);
        let step = next
            .iter()
            .zip(&x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        x = next;
        if (last_obj - obj).abs() <= 1e-12 * last_obj.max(1.0) && step < 1e-7 {
            break;
        }
        if obj < last_obj {
            rho = (rho * 0.5).max(1e-8);
        } else {
            rho *= 4.0;
        }
        last_obj = obj;
    }
    let achieved = map.magnitude(&x);
    if (achieved - target_n).abs() > 0.01 * target_n {
        (
            x,
            LoadStatus::TargetOutOfReach {
                achieved_n: achieved,
            },
        )
    } else {
        (x, LoadStatus::Optimal)
    }
}
