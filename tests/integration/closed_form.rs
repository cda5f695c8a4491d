//! Hand-made problems with closed-form J_act and LP ranges, built as tiny
//! bundles on disk so the whole reader → solver → CSV path runs.

use crate::fixtures::config;
use musclespace::commands::solve::solve;
use musclespace::files::solve::write;
use musclespace::inputs::npy::to_bytes;
use musclespace::progress::ProgressMode;
use musclespace::static_opt::FrameStatus;
use std::path::Path;

/// Writes a bundle with one root coordinate (`pelvis_tx`, zero moment arms)
/// and one joint coordinate, `arms_m[k]` per muscle, `tau[f]` per frame.
pub fn tiny_bundle(dir: &Path, arms_m: &[f64], fmax_n: &[f64], tau: &[f64]) {
    std::fs::create_dir_all(dir).unwrap();
    let m = arms_m.len();
    let t = tau.len();
    let names: Vec<String> = (0..m).map(|i| format!("mus{i}")).collect();
    let meta = serde_json::json!({
        "coord_names": ["pelvis_tx", "knee_angle"],
        "coord_is_root": [true, false],
        "muscle_names": names,
        "muscle_class": vec!["Millard2012EquilibriumMuscle"; m],
        "body_mass_kg": 70.0,
    });
    std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
    let times: Vec<f64> = (0..t).map(|i| 0.01 * i as f64).collect();
    let mut b = Vec::new();
    let mut tau2 = Vec::new();
    for &tf in tau {
        b.extend(std::iter::repeat_n(0.0, m));
        b.extend_from_slice(arms_m);
        tau2.extend([5.0, tf]);
    }
    std::fs::write(dir.join("times.npy"), to_bytes(&[t], &times)).unwrap();
    std::fs::write(dir.join("B.npy"), to_bytes(&[t, 2, m], &b)).unwrap();
    std::fs::write(dir.join("tau.npy"), to_bytes(&[t, 2], &tau2)).unwrap();
    std::fs::write(dir.join("Fmax.npy"), to_bytes(&[m], fmax_n)).unwrap();
}

/// Closed-form range of x_i on one row c·x = tau over the box [0,1]^m.
fn range_1row(c: &[f64], tau: f64, i: usize) -> (f64, f64) {
    let m = c.len();
    range_1row_box(c, tau, &vec![0.0; m], &vec![1.0; m], i)
}

/// Closed-form range of x_i on one row c·x = tau over the box lo ≤ x ≤ hi:
/// the others' sum c_j x_j spans [Σ min(c_j lo_j, c_j hi_j), Σ max(...)].
fn range_1row_box(c: &[f64], tau: f64, lo: &[f64], hi: &[f64], i: usize) -> (f64, f64) {
    let others = |f: fn(f64, f64) -> f64| -> f64 {
        (0..c.len())
            .filter(|&j| j != i)
            .map(|j| f(c[j] * lo[j], c[j] * hi[j]))
            .sum()
    };
    let (others_max, others_min) = (others(f64::max), others(f64::min));
    let (a, b) = ((tau - others_max) / c[i], (tau - others_min) / c[i]);
    let (l, h) = if c[i] > 0.0 { (a, b) } else { (b, a) };
    (l.max(lo[i]), h.min(hi[i]))
}

#[test]
fn two_and_three_muscles_match_closed_forms() {
    let tmp = tempfile::tempdir().unwrap();
    // (moment arms m, Fmax N, tau N·m); the third case has an antagonist.
    let cases: [(&[f64], &[f64], f64); 3] = [
        (&[0.05, 0.03], &[1000.0, 2000.0], 40.0),
        (&[0.04, 0.02, 0.01], &[1500.0, 1000.0, 3000.0], 30.0),
        (&[0.05, 0.04, -0.03], &[1000.0, 1000.0, 1000.0], 20.0),
    ];
    for (n, (arms, fmax, tau)) in cases.iter().enumerate() {
        let dir = tmp.path().join(format!("case{n}"));
        tiny_bundle(&dir, arms, fmax, &[*tau]);
        let lc = config(
            "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n",
            &dir,
        );
        let out = solve(&lc, ProgressMode::None).unwrap();
        let s = &out.solutions[0];
        assert_eq!(s.status, FrameStatus::Optimal);
        let c: Vec<f64> = arms.iter().zip(*fmax).map(|(r, f)| r * f).collect();
        // J_act: minimum-norm solution on the muscles that are not at 0
        // (KKT: x = λ c on the free set; antagonists with c < 0 sit at 0).
        let free: Vec<usize> = (0..c.len()).filter(|&i| c[i] > 0.0).collect();
        let cc: f64 = free.iter().map(|&i| c[i] * c[i]).sum();
        for i in 0..c.len() {
            let expect = if c[i] > 0.0 { tau * c[i] / cc } else { 0.0 };
            assert!(
                (s.activation[i] - expect).abs() < 1e-7,
                "case {n} muscle {i}: {} vs {expect}",
                s.activation[i]
            );
            let (lo, hi) = range_1row(&c, *tau, i);
            assert!(
                (s.range_min[i] - lo).abs() < 1e-7,
                "case {n} muscle {i} min {} vs {lo}",
                s.range_min[i]
            );
            assert!(
                (s.range_max[i] - hi).abs() < 1e-7,
                "case {n} muscle {i} max {} vs {hi}",
                s.range_max[i]
            );
        }
        // The root residual is reported: tau_root − 0.
        assert!((s.root_residuals[0] - 5.0).abs() < 1e-12);
        write(&out, &lc, &dir.join("out")).unwrap();
        let (names, times, rows) =
            musclespace::output::read_frame_table(&dir.join("out/j_act.csv")).unwrap();
        assert_eq!(names.len(), c.len());
        assert_eq!(times, vec![0.0]);
        assert_eq!(
            rows[0],
            s.activation[..c.len()].to_vec(),
            "CSV round-trips exactly"
        );
    }
}

#[test]
fn activation_radius_box_bounds_the_lp_ranges() {
    let tmp = tempfile::tempdir().unwrap();
    tiny_bundle(
        tmp.path(),
        &[0.05, 0.03, 0.02],
        &[1000.0, 1000.0, 1000.0],
        &[30.0],
    );
    let lc = config(
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 10\nseed = 1\nradius = 0.1\n",
        tmp.path(),
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let s = &out.solutions[0];
    for i in 0..3 {
        let a = s.activation[i];
        assert!((s.lo[i] - (a - 0.1).max(0.0)).abs() < 1e-15);
        assert!((s.hi[i] - (a + 0.1).min(1.0)).abs() < 1e-15);
        // The LP range over the radius box equals its closed form (one row).
        let c: Vec<f64> = [0.05, 0.03, 0.02].iter().map(|r| r * 1000.0).collect();
        let (lo, hi) = range_1row_box(&c, 30.0, &s.lo[..3], &s.hi[..3], i);
        assert!(
            (s.range_min[i] - lo).abs() < 1e-7 && (s.range_max[i] - hi).abs() < 1e-7,
            "muscle {i}: LP range [{}, {}] vs closed form [{lo}, {hi}]",
            s.range_min[i],
            s.range_max[i]
        );
        assert!(
            s.range_max[i] - s.range_min[i] > 1e-3,
            "muscle {i} has room to move"
        );
    }
}
