//! J_Fj and J_Fmatch: equilibrium, bounds, minimality, a closed form, and a
//! reachable / unreachable constructed target.

use crate::fixtures::{bundle_config, config, fixture};
use musclespace::commands::solve::solve;
use musclespace::inputs::npy::to_bytes;
use musclespace::joint_force::{j_f, j_fmatch, joint_map, LoadStatus};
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
                    jo.joint(joint).unwrap().magnitude(&jo.solutions[0], k),
                    jo.joint(joint).unwrap().magnitude(s, k),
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
        let f = jo.joint("knee").unwrap().magnitude(&jo.solutions[1], k);
        assert!((f - (100.0 + s + 2.0 * f2)).abs() < 1e-3, "frame {k}: {f}");
        // J_act splits equally (equal arms), so its force is higher.
        assert!(jo.joint("knee").unwrap().magnitude(&jo.solutions[0], k) > f + 1.0);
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
    let opts = musclespace::pipeline::SolveSpec::new(&lc).options;
    let (spec, inputs) = (&out.spec, &out.inputs);
    let mut worst = 0.0f64;
    let mut reached = 0;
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
        // The target is reachable (the midpoint reaches it), so it is never
        // "out of reach"; the solution is at least as good as the midpoint
        // under Eq 5.1, and within 1 % of the target unless w2·R outweighs it.
        let obj = |v: &[f64]| musclespace::joint_force::j_fmatch_objective(spec, &map, target, v);
        assert!(
            obj(&x) <= obj(&mid) * (1.0 + 1e-9),
            "frame {k}: objective {} above the midpoint's {}",
            obj(&x),
            obj(&mid)
        );
        match status {
            LoadStatus::Optimal => {
                assert!((got - target).abs() <= 0.01 * target);
                reached += 1;
            }
            LoadStatus::TargetNotReached { achieved_n } => assert!((achieved_n - got).abs() < 1e-9),
            s => panic!("frame {k}: target {target} N, got {got} N: {s:?}"),
        }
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
        "J_Fmatch on {} frames: {reached} within 1 %, worst relative miss {worst:.2e}",
        spec.frames.len()
    );
    assert!(
        2 * reached >= spec.frames.len(),
        "only {reached} frames within 1 %"
    );
}

/// Exported maps carry round-off (about 1e-13 N/N) for muscles that do not
/// cross the joint: it must not make them "spanning". Three muscles: m0
/// crosses the knee only (G = 1), m1 the knee and the hip (G = 3), m2 the hip
/// only (G = 0 or round-off). J_Fj with the round-off map equals J_Fj with
/// exact zeros, and the spanning set is {m0, m1}.
#[test]
fn round_off_in_the_reaction_map_does_not_make_a_muscle_span() {
    let solve_with = |g2: f64| {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let meta = serde_json::json!({
            "coord_names": ["pelvis_tx", "knee_angle", "hip_flexion"], "coord_is_root": [true, false, false],
            "muscle_names": ["m0", "m1", "m2"], "body_mass_kg": 70.0,
            "joints": [{"joint": "knee", "child_body": "tibia", "parent_body": "femur"}],
        });
        std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
        let t = 2;
        let (mut b, mut tau, mut f0, mut g) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for f in 0..t {
            // Rows: pelvis, knee, hip; columns m0, m1, m2 (m).
            b.extend([0.0, 0.0, 0.0, 0.04, 0.03, 0.0, 0.0, 0.05, 0.05]);
            tau.extend([0.0, 20.0 + 5.0 * f as f64, 30.0]);
            f0.extend([0.0, 100.0, 0.0, 0.0, 0.0, 0.0]);
            // Row y carries the load; every other entry of m2 is round-off too.
            let mut gf = vec![g2; 18];
            gf[0] = 0.0;
            gf[1] = 0.0;
            gf[3] = 1.0;
            gf[4] = 3.0;
            for i in [6, 7, 9, 10, 12, 13, 15, 16] {
                gf[i] = 0.0;
            }
            g.extend(gf);
        }
        let times = [0.0, 0.01];
        std::fs::write(dir.join("times.npy"), to_bytes(&[t], &times)).unwrap();
        std::fs::write(dir.join("B.npy"), to_bytes(&[t, 3, 3], &b)).unwrap();
        std::fs::write(dir.join("tau.npy"), to_bytes(&[t, 3], &tau)).unwrap();
        std::fs::write(
            dir.join("Fmax.npy"),
            to_bytes(&[3], &[1000.0, 1000.0, 1000.0]),
        )
        .unwrap();
        std::fs::write(dir.join("reaction_f0.npy"), to_bytes(&[t, 1, 6], &f0)).unwrap();
        std::fs::write(dir.join("reaction_G.npy"), to_bytes(&[t, 1, 6, 3], &g)).unwrap();
        let lc = config(
            "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n[joint_load]\njoints = [\"knee\"]\n",
            dir,
        );
        let out = solve(&lc, ProgressMode::None).unwrap();
        let map = joint_map(&out.inputs, &out.spec, 0, "knee").unwrap();
        let jo = out.joint_load.unwrap();
        (map.spans, jo.solutions[1].x.clone())
    };
    let (spans_exact, x_exact) = solve_with(0.0);
    let (spans_noisy, x_noisy) = solve_with(1.3e-13);
    assert_eq!(spans_exact, [true, true, false]);
    assert_eq!(
        spans_noisy,
        [true, true, false],
        "round-off made m2 span the knee"
    );
    for (a, b) in x_exact.iter().zip(&x_noisy) {
        for (u, v) in a.iter().zip(b) {
            assert!(
                (u - v).abs() < 1e-7,
                "J_Fj moved by round-off: {a:?} vs {b:?}"
            );
        }
    }
}

/// A target far above anything the muscles can produce is out of reach by
/// the force bounds, not by a missed local solve.
#[test]
fn j_fmatch_far_above_the_maximum_is_out_of_reach_by_its_bounds() {
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    let lc = bundle_config(
        &dir,
        "[frames]\nstride = 50\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n[joint_load]\njoints = [\"knee_r\"]\n",
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let opts = musclespace::pipeline::SolveSpec::new(&lc).options;
    let (spec, inputs) = (&out.spec, &out.inputs);
    for k in 0..spec.frames.len() {
        let map = joint_map(inputs, spec, k, "knee_r").unwrap();
        let fd = spec.frame(inputs, k);
        let (lo, hi) = musclespace::joint_force::force_bounds(spec, &fd, &map, &opts).unwrap();
        let f_act = map.magnitude(&out.solutions[k].activation);
        assert!(
            lo <= f_act * (1.0 + 1e-6) && f_act <= hi * (1.0 + 1e-9),
            "frame {k}: J_act {f_act} outside [{lo}, {hi}]"
        );
        let (_, st) = j_fmatch(spec, &fd, &map, 3.0 * hi, &opts);
        match st {
            LoadStatus::TargetOutOfReach { max_bound_n, .. } => {
                assert!((max_bound_n - hi).abs() < 1e-6 * hi)
            }
            s => panic!("frame {k}: {s:?}"),
        }
    }
}

/// TIE_BREAK (0.01·Σa²/m on the actuators that span the targeted joint) is a
/// regulariser: against J_Fj without it, the peaks of every joint in every
/// J_Fj move by less than the stated bound (right leg of gait2392, 101 frames).
#[test]
fn tie_break_moves_the_peaks_by_less_than_its_stated_bound() {
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    let joints = ["hip_r", "knee_r", "ankle_r"];
    let lc = bundle_config(
        &dir,
        "[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n[actuators]\nmuscle_bounds = [0.0, 1.0]\n",
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let opts = musclespace::pipeline::SolveSpec::new(&lc).options;
    let (spec, inputs) = (&out.spec, &out.inputs);
    let mut worst = [0.0f64; 2];
    for target in joints {
        let mut peaks = [[0.0f64; 3]; 2];
        for k in 0..spec.frames.len() {
            let fd = spec.frame(inputs, k);
            let tmap = joint_map(inputs, spec, k, target).unwrap();
            for (v, tb) in [musclespace::joint_force::TIE_BREAK, 0.0]
                .iter()
                .enumerate()
            {
                let (x, _) = musclespace::joint_force::j_f_with(
                    spec,
                    &fd,
                    &tmap,
                    &out.solutions[k].activation,
                    &opts,
                    *tb,
                );
                for (j, name) in joints.iter().enumerate() {
                    let m = joint_map(inputs, spec, k, name).unwrap().magnitude(&x);
                    peaks[v][j] = peaks[v][j].max(m);
                }
            }
        }
        for (j, name) in joints.iter().enumerate() {
            let rel = (peaks[0][j] - peaks[1][j]).abs() / peaks[1][j];
            let w = usize::from(*name != target);
            worst[w] = worst[w].max(rel);
            eprintln!(
                "J_F {target}: {name} peak {:.1} N with the tie-break, {:.1} N without ({:+.2} %)",
                peaks[0][j],
                peaks[1][j],
                100.0 * (peaks[0][j] / peaks[1][j] - 1.0)
            );
        }
    }
    eprintln!(
        "tie-break: targeted peaks move by at most {:.2} %, non-targeted by {:.2} %",
        100.0 * worst[0],
        100.0 * worst[1]
    );
    // Stated bound (src/joint_force.rs TIE_BREAK): 0.1 % targeted, 1 % non-targeted.
    assert!(
        worst[0] < 0.001,
        "targeted peaks move by {:.2} %",
        100.0 * worst[0]
    );
    assert!(
        worst[1] < 0.01,
        "non-targeted peaks move by {:.2} %",
        100.0 * worst[1]
    );
}

/// The SCP loop's settings are validated, and a tighter reach tolerance
/// changes the verdict the way it must (never "reached" beyond it).
#[test]
fn scp_settings_are_validated_and_govern_the_verdict() {
    use musclespace::joint_force::{j_fmatch_with, ScpSettings};
    let d = ScpSettings::default();
    assert!(d.validate().is_ok());
    let bad = [
        ScpSettings {
            max_steps: 0,
            ..d.clone()
        },
        ScpSettings {
            rho_start: 0.0,
            ..d.clone()
        },
        ScpSettings {
            rho_grow: 1.0,
            ..d.clone()
        },
        ScpSettings {
            rho_shrink: 1.5,
            ..d.clone()
        },
        ScpSettings {
            step_tol: f64::NAN,
            ..d.clone()
        },
        ScpSettings {
            rho_min: 1.0,
            rho_start: 0.1,
            ..d.clone()
        },
    ];
    for s in &bad {
        assert!(s.validate().is_err(), "{s:?}");
    }
    let Some(dir) = fixture("gait2392_walk") else {
        return;
    };
    let lc = bundle_config(
        &dir,
        "[frames]\nstride = 25\n[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n",
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    let opts = musclespace::pipeline::SolveSpec::new(&lc).options;
    let (spec, inputs) = (&out.spec, &out.inputs);
    let map = joint_map(inputs, spec, 1, "knee_r").unwrap();
    let fd = spec.frame(inputs, 1);
    let target = 1.2 * map.magnitude(&out.solutions[1].activation);
    let (_, st) = j_fmatch_with(spec, &fd, &map, target, &opts, &bad[0]);
    assert!(
        matches!(st, LoadStatus::Failed(ref m) if m.contains("settings")),
        "{st:?}"
    );
    for rtol in [0.01, 1e-6] {
        let s = ScpSettings {
            reach_rtol: rtol,
            ..d.clone()
        };
        let (x, st) = j_fmatch_with(spec, &fd, &map, target, &opts, &s);
        let err = (map.magnitude(&x) - target).abs() / target;
        if matches!(st, LoadStatus::Optimal) {
            assert!(err <= rtol, "reached with error {err} > {rtol}");
        }
    }
}
