//! J_Fj and J_Fmatch: equilibrium, bounds, minimality, a closed form, and a
//! reachable / unreachable constructed target.

use crate::fixtures::{bundle_config, config, fixture};
use musclespace::commands::joint_load::magnitude;
use musclespace::commands::solve::solve;
use musclespace::inputs::npy::to_bytes;
use musclespace::joint_load::{j_f, j_fmatch, joint_map, LoadStatus};
use musclespace::progress::ProgressMode;
use std::path::Path;

#[test]
fn gait2392_j_f_is_feasible_and_never_above_j_act() {
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    for side in ["r", "l"] {
        let lc = bundle_config(
            &dir,
            &format!(
                "[problem]\nmuscles = [\"*_{side}\"]\nexclude = [\"ercspn_{side}\", \"intobl_{side}\", \"extobl_{side}\"]\n[joint_load]\njoints = [\"hip_{side}\", \"knee_{side}\", \"ankle_{side}\"]\n"
            ),
        );
        let out = solve(&lc, ProgressMode::None).unwrap();
        let jo = out.joint_load.as_ref().unwrap();
        let spec = &out.spec;
        for s in &jo.solutions[1..] {
            let joint = s.label.trim_start_matches("j_f_");
            for k in 0..spec.frames.len() {
                let fd = spec.frame(&out.inputs, k);
                let x = &s.x[k];
                assert!(
                    matches!(
                        s.status[k],
                        LoadStatus::Optimal | LoadStatus::SkippedZeroLoad
                    ),
                    "{:?}",
                    s.status[k]
                );
                assert!(
                    fd.equilibrium_error(x) <= 1e-6 * fd.tau_inf(),
                    "{} frame {k}: equilibrium {}",
                    s.label,
                    fd.equilibrium_error(x)
                );
                for i in 0..x.len() {
                    assert!(
                        spec.lo[i] <= x[i] && x[i] <= spec.hi[i],
                        "{} frame {k} actuator {i} out of bounds",
                        s.label
                    );
                }
                let (fa, ff) = (
                    magnitude(&out, &jo.solutions[0], k, joint),
                    magnitude(&out, s, k, joint),
                );
                assert!(
                    ff <= fa * (1.0 + 1e-6) + 1e-6,
                    "{} frame {k}: {ff} N above J_act's {fa} N",
                    s.label
                );
            }
        }
    }
}

/// One coordinate, two equal-arm muscles; the knee force along y is
/// f0 + F1 + 3·F2 (muscle 2 loads the joint three times as much).
fn tiny_with_maps(dir: &Path, tau: &[f64]) {
    std::fs::create_dir_all(dir).unwrap();
    let t = tau.len();
    let meta = serde_json::json!({
        "coord_names": ["pelvis_tx", "knee_angle"], "coord_is_root": [true, false],
        "muscle_names": ["m0", "m1"], "body_mass_kg": 70.0,
        "joints": [{"joint": "knee", "child_body": "tibia", "parent_body": "femur"}],
    });
    std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
    let mut b = Vec::new();
    let (mut tau2, mut f0, mut g) = (Vec::new(), Vec::new(), Vec::new());
    for &tf in tau {
        b.extend([0.0, 0.0, 0.05, 0.05]);
        tau2.extend([0.0, tf]);
        f0.extend([0.0, 100.0, 0.0, 0.0, 0.0, 0.0]);
        g.extend([0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }
    let times: Vec<f64> = (0..t).map(|i| i as f64 * 0.01).collect();
    std::fs::write(dir.join("times.npy"), to_bytes(&[t], &times)).unwrap();
    std::fs::write(dir.join("B.npy"), to_bytes(&[t, 2, 2], &b)).unwrap();
    std::fs::write(dir.join("tau.npy"), to_bytes(&[t, 2], &tau2)).unwrap();
    std::fs::write(dir.join("Fmax.npy"), to_bytes(&[2], &[1000.0, 1000.0])).unwrap();
    std::fs::write(dir.join("reaction_f0.npy"), to_bytes(&[t, 1, 6], &f0)).unwrap();
    std::fs::write(dir.join("reaction_G.npy"), to_bytes(&[t, 1, 6, 2], &g)).unwrap();
}

#[test]
fn tiny_problem_has_the_closed_form_minimum() {
    let tmp = tempfile::tempdir().unwrap();
    // F1 + F2 = tau / 0.05 = S; force = 100 + S + 2·F2, minimal at F2 = max(0, S − 1000).
    tiny_with_maps(tmp.path(), &[30.0, 60.0]);
    let lc = config(
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[joint_load]\njoints = [\"knee\"]\n",
        tmp.path(),
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let jo = out.joint_load.as_ref().unwrap();
    for (k, tau) in [30.0, 60.0].iter().enumerate() {
        let s = tau / 0.05;
        let f2 = (s - 1000.0f64).max(0.0);
        let (a1, a2) = ((s - f2) / 1000.0, f2 / 1000.0);
        let x = &jo.solutions[1].x[k];
        assert!(
            (x[0] - a1).abs() < 1e-6 && (x[1] - a2).abs() < 1e-6,
            "frame {k}: {x:?} vs [{a1}, {a2}]"
        );
        let f = magnitude(&out, &jo.solutions[1], k, "knee");
        assert!((f - (100.0 + s + 2.0 * f2)).abs() < 1e-3, "frame {k}: {f}");
        // J_act splits equally (equal arms), so its force is higher.
        assert!(magnitude(&out, &jo.solutions[0], k, "knee") > f + 1.0);
    }
}

#[test]
fn j_fmatch_reaches_a_feasible_target_and_flags_an_unreachable_one() {
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    let lc = bundle_config(
        &dir,
        "[frames]\nstride = 10\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n[joint_load]\njoints = [\"knee_r\"]\n",
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let jo = out.joint_load.as_ref().unwrap();
    let opts = musclespace::commands::solve::options(&lc);
    let (spec, inputs) = (&out.spec, &out.inputs);
    let mut worst = 0.0f64;
    for k in 0..spec.frames.len() {
        let map = joint_map(inputs, spec, k, "knee_r").unwrap();
        let fd = spec.frame(inputs, k);
        // Halfway between J_act and J_F (a feasible point): its force is reachable.
        let mid: Vec<f64> = jo.solutions[0].x[k]
            .iter()
            .zip(&jo.solutions[1].x[k])
            .map(|(a, b)| 0.5 * (a + b))
            .collect();
        let target = map.magnitude(&mid);
        let (x, status) = j_fmatch(spec, &fd, &map, target, &opts);
        let got = map.magnitude(&x);
        worst = worst.max((got - target).abs() / target);
        assert_eq!(
            status,
            LoadStatus::Optimal,
            "frame {k}: target {target} N, got {got} N"
        );
        assert!((got - target).abs() <= 0.01 * target);
        assert!(fd.equilibrium_error(&x) <= 1e-6 * fd.tau_inf());
        // A tenth of the minimum force is out of reach, and says so.
        let (xmin, _) = j_f(spec, &fd, &map, &jo.solutions[0].x[k], &opts);
        let low = 0.1 * map.magnitude(&xmin);
        let (_, st) = j_fmatch(spec, &fd, &map, low, &opts);
        assert!(
            matches!(st, LoadStatus::TargetOutOfReach { .. }),
            "frame {k}: {st:?}"
        );
    }
    eprintln!(
        "J_Fmatch on {} frames: worst relative miss {worst:.2e}",
        spec.frames.len()
    );
}
