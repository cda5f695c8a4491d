//! Joint contact forces and the joint-load solutions (science.md §2-3).
//!
//! The reaction a joint transmits to its child body is affine in the muscle
//! forces: F_j = f0 + G·F (N). With x the actuator activations, F_j(x) =
//! f0 + G'·x where G' = G·diag(Fmax) on the selected muscles (reserves do not
//! load joints: their columns are 0).
//!
//! - J_Fj (Eq 4.4-4.5): min w1·‖F_j(x)‖/‖F_j(x_act)‖ + w2·R(x), R = Σ over
//!   actuators not spanning j of x_i² / m, a second-order-cone program.
//!   "Spans j" is [`crate::inputs::JointMaps::spans`]: |G| above [`crate::inputs::SPAN_RTOL`] of the joint's largest
//!   entry, so round-off in exported maps does not count. Reserves count as
//!   not spanning, so the load is not moved onto them; the spanning
//!   actuators get a small regulariser weight ([`TIE_BREAK`]).
//! - J_Fmatch (Eq 5.1): min w1·((F_exp − ‖F_j(x)‖)/F_exp)² + w2·R(x), non-convex;
//!   solved locally by sequential convex programming from a zero start, with
//!   step rejection (no accepted step raises the objective). Whether a missed
//!   target is out of reach is decided by [`force_bounds`].

use crate::inputs::{Inputs, JointMaps};
use crate::problem::{FrameData, ProblemSpec};
use crate::static_opt::{csc, settings, SolveOptions};
use clarabel::solver::{DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// Gravity used for body weight, as in the thesis (BW = mass · 9.81 N).
pub const G_BW: f64 = 9.81;

/// A joint's force map for one frame in the form the optimizations need:
/// the one [`crate::inputs::JointMap`] scaled to N per unit activation over the problem's
/// actuators (reserve columns 0), with the spanning flags.
#[derive(Debug, Clone)]
pub struct ActuatorMap {
    pub name: String,
    pub f0: [f64; 3],
    /// 3 × n_actuators, row-major, N per unit activation.
    pub g: Vec<f64>,
    /// Actuators whose activation changes this joint's force ([`crate::inputs::JointMaps::spans`]).
    pub spans: Vec<bool>,
}

impl ActuatorMap {
    /// `f0 + g·x`, summed as the reducers sum it (one kernel, so a solve's
    /// force and a draw's force at the same point round alike).
    pub fn force(&self, x: &[f64]) -> [f64; 3] {
        crate::reducers::joint_force_kernel(&self.f0, &self.g, x)
    }
    pub fn magnitude(&self, x: &[f64]) -> f64 {
        norm3(self.force(x))
    }
}

pub fn norm3(f: [f64; 3]) -> f64 {
    (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
}

/// The map of joint `name` at problem frame `k`, or None without reaction
/// maps or without that joint.
pub fn joint_map(inputs: &Inputs, spec: &ProblemSpec, k: usize, name: &str) -> Option<ActuatorMap> {
    let jm = inputs.joints.as_ref()?;
    Some(actuator_map(inputs, jm, spec, k, jm.joint(name)?))
}

/// The map of joint index `j` of `jm` (the inputs' reaction maps) at problem frame `k`.
pub fn actuator_map(
    inputs: &Inputs,
    jm: &JointMaps,
    spec: &ProblemSpec,
    k: usize,
    j: usize,
) -> ActuatorMap {
    let (m_all, f, na) = (inputs.n_muscles(), spec.frames[k], spec.n_actuators());
    let map = jm.frame_map(f, j, m_all, &spec.muscle_idx);
    let m = spec.muscle_idx.len();
    let mut g = vec![0.0; 3 * na];
    for r in 0..3 {
        for (c, &mi) in spec.muscle_idx.iter().enumerate() {
            g[r * na + c] = map.g[r * m + c] * inputs.muscles[mi].max_force_n;
        }
    }
    ActuatorMap {
        spans: jm.spans(f, j, m_all, &spec.muscle_idx, na),
        name: map.name,
        f0: map.f0,
        g,
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum LoadStatus {
    Optimal,
    /// ‖F_j(J_act)‖ = 0 (swing): J_act stands in.
    SkippedZeroLoad,
    /// J_act was not optimal, nothing to do.
    NoReference,
    /// The target lies outside what the polytope can produce: below the
    /// minimum ‖F_j‖ (an SOCP) or above an upper bound of the maximum (the
    /// norm of the per-component LP extremes; the maximum of a norm over a
    /// polytope is not a convex program).
    TargetOutOfReach {
        achieved_n: f64,
        min_n: f64,
        max_bound_n: f64,
    },
    /// The target lies within those bounds but the solution ended more than
    /// 1 % from it: at this (local) optimum of Eq 5.1 the w2·R term outweighs
    /// the match (J_Fmatch is a penalty form and non-convex).
    TargetNotReached {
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
    cone: Option<&ActuatorMap>,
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

/// Weights of R(x): 1/m for actuators that do not span the joint,
/// `tie_break`/m for those that do.
fn r_weights(map: &ActuatorMap, n_muscles: usize, tie_break: f64) -> Vec<f64> {
    map.spans
        .iter()
        .map(|&s| if s { tie_break } else { 1.0 } / n_muscles as f64)
        .collect()
}

/// Regulariser: weight of Σ a_i²/m over the actuators that DO span the joint.
/// Eq 4.5 leaves them unpenalised, so the optimum of Eq 4.4 can be a face
/// when they are redundant; this small weight picks one point of it
/// (deterministic, smooth over frames). Stated bound, tested on gait2392's
/// right leg (`tie_break_moves_the_peaks_by_less_than_its_stated_bound`): it
/// moves targeted peaks by < 0.1 % and non-targeted ones by < 1 % (measured:
/// 0.00 % and 0.02 %).
pub const TIE_BREAK: f64 = 1e-2;

pub const W1: f64 = 10.0;
pub const W2: f64 = 1.0;

/// J_Fj for one frame, given J_act's activations.
pub fn j_f(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    x_act: &[f64],
    opts: &SolveOptions,
) -> (Vec<f64>, LoadStatus) {
    j_f_with(spec, fd, map, x_act, opts, TIE_BREAK)
}

/// [`j_f`] with the regularisation weight of the spanning actuators given.
pub fn j_f_with(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    x_act: &[f64],
    opts: &SolveOptions,
    tie_break: f64,
) -> (Vec<f64>, LoadStatus) {
    let f_act = map.magnitude(x_act);
    if !(f_act > 0.0) {
        return (x_act.to_vec(), LoadStatus::SkippedZeroLoad);
    }
    let k = fd.n_cols;
    let w = r_weights(map, spec.n_muscles(), tie_break);
    let p_diag: Vec<f64> = w.iter().map(|wi| 2.0 * W2 * wi).collect();
    let mut q = vec![0.0; k + 1];
    q[k] = W1 / f_act;
    match solve_qp_cone(fd, &spec.lo, &spec.hi, &p_diag, None, &q, Some(map), opts) {
        Ok(x) => (x, LoadStatus::Optimal),
        Err(e) => (x_act.to_vec(), LoadStatus::Failed(format!("J_F SOCP: {e}"))),
    }
}

/// Settings of the J_Fmatch loop (sequential convex programming with a
/// proximal weight ρ and step rejection). The defaults are the values the
/// committed joint-load results were computed with.
#[derive(Clone, Debug, PartialEq)]
pub struct ScpSettings {
    /// Convex steps at most.
    pub max_steps: usize,
    /// Proximal weight of the first step.
    pub rho_start: f64,
    /// Factor on ρ after a rejected step; the loop stops above `rho_max`.
    pub rho_grow: f64,
    pub rho_max: f64,
    /// Factor on ρ after an accepted step, floored at `rho_min`.
    pub rho_shrink: f64,
    pub rho_min: f64,
    /// Converged: objective decrease ≤ `objective_rtol`·max(1, objective)
    /// and the largest activation change < `step_tol`.
    pub objective_rtol: f64,
    pub step_tol: f64,
    /// The target counts as reached within this fraction of it.
    pub reach_rtol: f64,
}

impl Default for ScpSettings {
    fn default() -> Self {
        ScpSettings {
            max_steps: 100,
            rho_start: 1e-2,
            rho_grow: 4.0,
            rho_max: 1e8,
            rho_shrink: 0.5,
            rho_min: 1e-8,
            objective_rtol: 1e-12,
            step_tol: 1e-7,
            reach_rtol: 0.01,
        }
    }
}

impl ScpSettings {
    /// Why these settings cannot run the loop, if they cannot.
    pub fn validate(&self) -> Result<(), String> {
        let pos = [
            ("rho_start", self.rho_start),
            ("rho_max", self.rho_max),
            ("rho_min", self.rho_min),
            ("objective_rtol", self.objective_rtol),
            ("step_tol", self.step_tol),
            ("reach_rtol", self.reach_rtol),
        ];
        if let Some((k, v)) = pos.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("{k} = {v}: must be a finite number > 0"));
        }
        if self.max_steps == 0 {
            return Err("max_steps must be ≥ 1".into());
        }
        if !(self.rho_grow > 1.0 && self.rho_shrink > 0.0 && self.rho_shrink < 1.0) {
            return Err(format!(
                "rho_grow = {} must be > 1 and rho_shrink = {} in (0, 1)",
                self.rho_grow, self.rho_shrink
            ));
        }
        if self.rho_min > self.rho_start || self.rho_start > self.rho_max {
            return Err("need rho_min ≤ rho_start ≤ rho_max".into());
        }
        Ok(())
    }
}

/// J_Fmatch for one frame with the default [`ScpSettings`].
pub fn j_fmatch(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    target_n: f64,
    opts: &SolveOptions,
) -> (Vec<f64>, LoadStatus) {
    j_fmatch_with(spec, fd, map, target_n, opts, &ScpSettings::default())
}

/// J_Fmatch for one frame: sequential convex programming from x = 0, then
/// the verdict (reached, out of reach, or not reached).
pub fn j_fmatch_with(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    target_n: f64,
    opts: &SolveOptions,
    scp: &ScpSettings,
) -> (Vec<f64>, LoadStatus) {
    if let Err(e) = scp.validate() {
        return (
            vec![0.0; fd.n_cols],
            LoadStatus::Failed(format!("J_Fmatch settings: {e}")),
        );
    }
    let x = match scp_descend(spec, fd, map, target_n, opts, scp) {
        Ok(x) => x,
        Err((x, e)) => return (x, LoadStatus::Failed(format!("J_Fmatch QP: {e}"))),
    };
    let achieved = map.magnitude(&x);
    if (achieved - target_n).abs() <= scp.reach_rtol * target_n {
        return (x, LoadStatus::Optimal);
    }
    let (min_n, max_bound_n) = match force_bounds(spec, fd, map, opts) {
        Ok(b) => b,
        Err(e) => return (x, LoadStatus::Failed(format!("J_Fmatch bounds: {e}"))),
    };
    // The same slack on either side as the reach criterion above.
    let r = scp.reach_rtol;
    let status = if target_n < (1.0 - r) * min_n || target_n > (1.0 + r) * max_bound_n {
        LoadStatus::TargetOutOfReach {
            achieved_n: achieved,
            min_n,
            max_bound_n,
        }
    } else {
        LoadStatus::TargetNotReached {
            achieved_n: achieved,
        }
    };
    (x, status)
}

/// The SCP loop. Each step linearises ‖F(x)‖ at x_k and solves the convex QP
/// w1·((F_exp − ‖F_k‖ − u_kᵀG'(x − x_k))/F_exp)² + w2·R(x) + ρ‖x − x_k‖²,
/// with a proximal weight ρ that shrinks as the iterates settle. On a solver
/// error, the last iterate and the error.
fn scp_descend(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    target_n: f64,
    opts: &SolveOptions,
    scp: &ScpSettings,
) -> Result<Vec<f64>, (Vec<f64>, String)> {
    let k = fd.n_cols;
    let w = r_weights(map, spec.n_muscles(), TIE_BREAK);
    let mut x = vec![0.0; k];
    let mut rho = scp.rho_start;
    let objective = |x: &[f64]| j_fmatch_objective(spec, map, target_n, x);
    // x = 0 is off A x = b: the first step (onto the polytope) is always taken.
    let mut obj_x = f64::INFINITY;
    for _ in 0..scp.max_steps {
        let (p, q, p_diag) = scp_qp(map, &w, &x, target_n, rho);
        let next = match solve_qp_cone(fd, &spec.lo, &spec.hi, &p_diag, Some(&p), &q, None, opts) {
            Ok(v) => v,
            Err(e) => return Err((x, e.to_string())),
        };
        let obj = objective(&next);
        let step = next
            .iter()
            .zip(&x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // Step rejection: a step that raises the objective is never taken;
        // the proximal weight grows until steps are short enough to descend.
        if obj > obj_x {
            rho *= scp.rho_grow;
            if rho > scp.rho_max {
                break;
            }
            continue;
        }
        let converged = (obj_x - obj) <= scp.objective_rtol * obj_x.max(1.0) && step < scp.step_tol;
        x = next;
        obj_x = obj;
        if converged {
            break;
        }
        rho = (rho * scp.rho_shrink).max(scp.rho_min);
    }
    Ok(x)
}

/// The QP of one SCP step at `x`: dense P, linear term q and the diagonal
/// (regulariser and proximal weights).
fn scp_qp(
    map: &ActuatorMap,
    w: &[f64],
    x: &[f64],
    target_n: f64,
    rho: f64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let k = x.len();
    let f = map.force(x);
    let fm = norm3(f).max(1e-9);
    let u = [f[0] / fm, f[1] / fm, f[2] / fm];
    // c = u_kᵀG' (gradient of ‖F‖), residual e(x) = (F_exp − fm + cᵀx_k − cᵀx)/F_exp.
    let c: Vec<f64> = (0..k)
        .map(|i| (0..3).map(|r| u[r] * map.g[r * k + i]).sum())
        .collect();
    let e0 = (target_n - fm + c.iter().zip(x).map(|(a, b)| a * b).sum::<f64>()) / target_n;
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
    (p, q, p_diag)
}

/// The J_Fmatch objective (Eq 5.1): w1·((F_exp − ‖F_j(x)‖)/F_exp)² + w2·R(x).
pub fn j_fmatch_objective(spec: &ProblemSpec, map: &ActuatorMap, target_n: f64, x: &[f64]) -> f64 {
    let w = r_weights(map, spec.n_muscles(), TIE_BREAK);
    let e = (target_n - map.magnitude(x)) / target_n;
    W1 * e * e + W2 * w.iter().zip(x).map(|(wi, xi)| wi * xi * xi).sum::<f64>()
}

/// Bounds on ‖F_j‖ over the polytope: the exact minimum (SOCP) and an upper
/// bound of the maximum, ‖(max |F_x|, max |F_y|, max |F_z|)‖ from 6 LPs.
pub fn force_bounds(
    spec: &ProblemSpec,
    fd: &FrameData,
    map: &ActuatorMap,
    opts: &SolveOptions,
) -> Result<(f64, f64), String> {
    let k = fd.n_cols;
    let zero = vec![0.0; k];
    let mut q = vec![0.0; k + 1];
    q[k] = 1.0;
    let x_min = solve_qp_cone(fd, &spec.lo, &spec.hi, &zero, None, &q, Some(map), opts)?;
    let mut ub2 = 0.0;
    for r in 0..3 {
        let mut ext = 0.0f64;
        for sign in [1.0, -1.0] {
            let q: Vec<f64> = (0..k).map(|i| sign * map.g[r * k + i]).collect();
            let x = solve_qp_cone(fd, &spec.lo, &spec.hi, &zero, None, &q, None, opts)?;
            ext = ext.max(map.force(&x)[r].abs());
        }
        ub2 += ext * ext;
    }
    Ok((map.magnitude(&x_min), f64::sqrt(ub2)))
}
