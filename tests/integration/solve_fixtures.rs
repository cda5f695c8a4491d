//! J_act and LP ranges on the real OpenSim fixtures, checked against
//! OpenSim's own StaticOptimization.

use crate::fixtures::{bundle_config, config, fixture, npy};
use musclespace::commands::solve::solve;
use musclespace::progress::ProgressMode;
use musclespace::static_opt::FrameStatus;

/// Solves the whole gait cycle and checks J_act against the fixture's SO
/// activations (`tol` per muscle and frame), equilibrium (1e-6·‖τ‖∞) for
/// J_act and every LP solution, and J_act inside its LP range.
fn check_against_opensim(name: &str, extra: &str, tol: f64) {
    let Some(dir) = fixture(name) else { return };
    let lc = bundle_config(&dir, extra);
    let out = solve(&lc, ProgressMode::None).expect("solve runs");
    let (shape, so) = npy(&dir, "so_activation.npy");
    let m_all = shape[1];
    let spec = &out.spec;
    let mut worst = 0.0f64;
    let mut report = Vec::new();
    for (k, s) in out.solutions.iter().enumerate() {
        assert_eq!(s.status, FrameStatus::Optimal, "{name} frame {k}");
        let f = spec.frames[k];
        let mut frame_max = 0.0f64;
        for (j, &mi) in spec.muscle_idx.iter().enumerate() {
            let d = (s.activation[j] - so[f * m_all + mi]).abs();
            frame_max = frame_max.max(d);
            assert!(
                d <= tol,
                "{name} frame {f} (t={}) muscle {}: J_act {} vs OpenSim SO {} (diff {d:.2e} > {tol:e})",
                s.time_s,
                spec.muscle_names[j],
                s.activation[j],
                so[f * m_all + mi]
            );
        }
        worst = worst.max(frame_max);
        report.push(format!("{:.4}:{frame_max:.1e}", s.time_s));
        let fd = spec.frame(&out.inputs, k);
        let tau_inf = fd.tau_inf();
        assert!(
            s.equilibrium_error <= 1e-6 * tau_inf,
            "J_act equilibrium {} at frame {f}",
            s.equilibrium_error
        );
        assert!(
            s.range_equilibrium_error <= 1e-6 * tau_inf,
            "LP equilibrium {} at frame {f}",
            s.range_equilibrium_error
        );
        for j in 0..spec.n_muscles() {
            let a = s.activation[j];
            assert!(
                s.range_min[j] <= a + 1e-7 && a <= s.range_max[j] + 1e-7,
                "frame {f} muscle {}: J_act {a} outside LP range [{}, {}]",
                spec.muscle_names[j],
                s.range_min[j],
                s.range_max[j]
            );
        }
    }
    eprintln!(
        "{name}: max |J_act - OpenSim SO| over {} muscles = {worst:.2e} (tolerance {tol:e}); per frame {}",
        spec.n_muscles(),
        report.join(" ")
    );
}

#[test]
fn gait10dof18musc_j_act_matches_opensim_so() {
    check_against_opensim("gait10dof18musc_walk", "", 1e-3);
}

#[test]
fn gait2392_j_act_matches_opensim_so_all_92_muscles() {
    check_against_opensim("gait2392_walk", "", 5e-3);
}

#[test]
fn gait2392_right_leg_selection_has_43_muscles_and_matches_so() {
    let extra =
        "[problem]\nmuscles = [\"*_r\"]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n";
    if let Some(dir) = fixture("gait2392_walk") {
        let lc = bundle_config(&dir, extra);
        let (_, spec) = musclespace::load::problem(&lc).unwrap();
        assert_eq!(spec.n_muscles(), 43);
        assert_eq!(
            spec.coord_names,
            [
                "hip_flexion_r",
                "hip_adduction_r",
                "hip_rotation_r",
                "knee_angle_r",
                "ankle_angle_r",
                "subtalar_angle_r",
                "mtp_angle_r"
            ]
        );
    }
    check_against_opensim("gait2392_walk", extra, 5e-3);
}

/// The OpenSim-file path (model + ID + MuscleAnalysis) yields the same
/// moment arms, muscles and bounds as the bundle.
#[test]
fn opensim_files_agree_with_bundle() {
    for (name, ma_tol) in [("gait10dof18musc_walk", 1e-12), ("gait2392_walk", 1e-10)] {
        let Some(dir) = fixture(name) else { return };
        let os = dir.join("opensim");
        let lc = config(
            "schema_version = 1\n[inputs]\nmodel = \"opensim/so_model.osim\"\ninverse_dynamics = \"opensim/id_tool.sto\"\nmoment_arms = \"opensim/muscle_analysis\"\n[frames]\nend_s = 1.845\n",
            &dir,
        );
        let from_files = musclespace::load::inputs(&lc).expect("reads OpenSim files");
        let from_bundle = musclespace::load::inputs(&bundle_config(&dir, "")).unwrap();
        assert!(os.is_dir());
        let names = |i: &musclespace::inputs::Inputs| {
            i.muscles.iter().map(|m| m.name.clone()).collect::<Vec<_>>()
        };
        assert_eq!(names(&from_files), names(&from_bundle));
        // gait10dof18musc's ID file ends at 1.850 s, before the last frame (1.853 s).
        assert_eq!(from_files.n_frames(), from_bundle.n_frames() - 1);
        for (a, b) in from_files.muscles.iter().zip(&from_bundle.muscles) {
            assert!((a.max_force_n - b.max_force_n).abs() < 1e-9, "{}", a.name);
            assert_eq!(a.min_activation, b.min_activation, "{} lower bound", a.name);
        }
        let mut worst = 0.0f64;
        for (ci, c) in from_files.coord_names.iter().enumerate() {
            let bi = from_bundle
                .coord_names
                .iter()
                .position(|x| x == c)
                .expect("same coordinates");
            assert_eq!(
                from_files.coord_is_root[ci], from_bundle.coord_is_root[bi],
                "{c} root flag"
            );
            if !from_files.coord_has_moment_arms[ci] {
                continue;
            }
            for f in 0..from_files.n_frames() {
                for mi in 0..from_files.n_muscles() {
                    worst = worst.max(
                        (from_files.moment_arm(f, ci, mi) - from_bundle.moment_arm(f, bi, mi))
                            .abs(),
                    );
                }
            }
        }
        assert!(worst <= ma_tol, "{name}: moment arms differ by {worst}");
        // Inverse dynamics interpolated from OpenSim's ID tool vs the bundle's
        // spline tau: close, not equal (different differentiation and grids).
        let mut tau_gap = 0.0f64;
        for (ci, c) in from_files.coord_names.iter().enumerate() {
            let bi = from_bundle.coord_names.iter().position(|x| x == c).unwrap();
            for f in 0..from_files.n_frames() {
                tau_gap = tau_gap.max((from_files.tau(f, ci) - from_bundle.tau(f, bi)).abs());
            }
        }
        eprintln!("{name}: OpenSim files vs bundle: moment arms max diff {worst:.1e} m, tau max diff {tau_gap:.3} N·m or N");
        let res_files: Vec<_> = from_files
            .reserves
            .iter()
            .map(|r| (r.coord_idx, r.optimal_force))
            .collect();
        assert_eq!(
            res_files.len(),
            from_bundle.reserves.len(),
            "{name}: reserves"
        );
    }
}
