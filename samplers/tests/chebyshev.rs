//! The Chebyshev centre against an independent reference: the same LP
//! posed in activation space (x, r) with the equalities A x = b kept as
//! constraints, solved by Clarabel, where the engine solves it in
//! null-space coordinates with its own dense interior-point method.

mod common;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use common::*;
use musclespace_samplers::*;

/// max r s.t. A x = b, lo_i + r‖N_i‖ ≤ x_i ≤ hi_i − r‖N_i‖ (free muscles),
/// lo_i ≤ x_i ≤ hi_i (fixed ones); returns r*.
fn reference_radius(p: &FrameProblem, basis: &Basis) -> f64 {
    let (m, n) = (p.n_cols, p.n_rows);
    let (mut ri, mut ci, mut v, mut h) = (vec![], vec![], vec![], vec![]);
    for i in 0..n {
        for j in 0..m {
            ri.push(i);
            ci.push(j);
            v.push(p.a[i * m + j]);
        }
        h.push(p.b[i]);
    }
    let mut row = n;
    for i in 0..m {
        let rho = if basis.is_free(i) {
            basis.row_norms[i]
        } else {
            0.0
        };
        for (sign, limit) in [(1.0, p.hi[i]), (-1.0, -p.lo[i])] {
            ri.extend([row, row]);
            ci.extend([i, m]);
            v.extend([sign, rho]);
            h.push(limit);
            row += 1;
        }
    }
    let g = CscMatrix::new_from_triplets(row, m + 1, ri, ci, v);
    let mut q = vec![0.0; m + 1];
    q[m] = -1.0;
    let cones = [
        SupportedConeT::ZeroConeT(n),
        SupportedConeT::NonnegativeConeT(row - n),
    ];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .build()
        .unwrap();
    let pm = CscMatrix::<f64>::zeros((m + 1, m + 1));
    let mut s = DefaultSolver::new(&pm, &q, &g, &h, &cones, settings).unwrap();
    s.solve();
    s.solution.x[m]
}

/// Random frames (n 1-13, m 8-92, A scaled by 1 to 1e4 like moment arms
/// times forces; the full box or a radius box around an interior point):
/// the engine's radius is the reference's, and its centre is inside by it,
/// up to 1e-6 relative (both solvers stop near 1e-10).
#[test]
fn the_centre_has_the_reference_lps_radius() {
    for seed in 0..120u64 {
        let (n, m) = (1 + seed as usize % 13, 8 + (seed as usize * 7) % 85);
        if n + 2 >= m {
            continue;
        }
        let (mut p, x0) = random_problem(seed, n, m);
        let scale = 10f64.powi((seed % 5) as i32);
        p.a.iter_mut().for_each(|v| *v *= scale);
        p.b.iter_mut().for_each(|v| *v *= scale);
        if seed % 2 == 1 {
            // Radius boxes of half-widths 0.02-0.1, unequal per muscle.
            for (i, x) in x0.iter().enumerate() {
                let w = 0.02 + 0.08 * ((i * 37 + seed as usize) % 11) as f64 / 10.0;
                (p.lo[i], p.hi[i]) = ((x - w).max(0.0), (x + w).min(1.0));
            }
        }
        let basis = Basis::new(&p).unwrap();
        let (x, r) = chebyshev_centre(&p, &basis).unwrap();
        let want = reference_radius(&p, &basis);
        let tol = 1e-6 * want;
        assert!(
            (r - want).abs() <= tol,
            "seed {seed} ({n}x{m}): r {r} vs {want}"
        );
        assert!(p.is_feasible(&x), "seed {seed}");
        assert!(
            inscribed_radius(&p, &basis, &x) >= want - tol,
            "seed {seed}"
        );
    }
}

/// The simplex {x ≥ 0, Σx = 1}: the centre is unique (x = 1/m by
/// symmetry) and its radius (1/m) / sqrt(1 − 1/m).
#[test]
fn the_simplex_centre_is_its_barycentre() {
    for d in [2usize, 9, 39] {
        let p = simplex(d);
        let m = d + 1;
        let basis = Basis::new(&p).unwrap();
        let (x, r) = chebyshev_centre(&p, &basis).unwrap();
        let want = (1.0 / m as f64) / (1.0 - 1.0 / m as f64).sqrt();
        assert!((r - want).abs() <= 1e-9 * want, "m {m}: r {r} vs {want}");
        for xi in x {
            assert!((xi - 1.0 / m as f64).abs() <= 1e-8, "m {m}: x_i {xi}");
        }
    }
}

/// A frame no activation satisfies: the optimum is a negative radius, the
/// reference's, reported as infeasible.
#[test]
fn an_infeasible_frame_reports_the_reference_radius() {
    let (mut p, _) = random_problem(7, 3, 12);
    let cap: f64 = p.a[..12].iter().map(|v| v.abs()).sum();
    p.b[0] = 3.0 * cap;
    let basis = Basis::new(&p).unwrap();
    let want = reference_radius(&p, &basis);
    assert!(want < 0.0, "reference {want}");
    match chebyshev_centre(&p, &basis) {
        Err(InteriorError::Infeasible { radius }) => {
            assert!(
                (radius - want).abs() <= 1e-6 * want.abs(),
                "{radius} vs {want}"
            )
        }
        other => panic!("{other:?}"),
    }
}
