//! Models with coupled and locked coordinates (Rajagopal 2016 with the
//! gait2392 walk): plain configs from the bundle and from OpenSim's own files
//! against OpenSim's StaticOptimization, and the errors for bad constraints.

use crate::fixtures::{bundle_config, config, fixture, npy};
use musclespace::commands::solve::solve;
use musclespace::progress::ProgressMode;
use musclespace::static_opt::FrameStatus;
use std::path::{Path, PathBuf};
use std::process::Command;

const RAJ: &str = "rajagopal2016_gait2392motion";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// The OpenSim-files config of the fixture, with `model` replaceable.
fn files_config(dir: &Path, model: &Path, kinematics: Option<&Path>) -> String {
    let o = dir.join("opensim");
    let mut t = format!(
        "schema_version = 1\n[inputs]\nmodel = \"{}\"\ninverse_dynamics = \"{}\"\nmoment_arms = \"{}\"\n",
        model.display(),
        o.join("id_tool.sto").display(),
        o.join("muscle_analysis").display()
    );
    if let Some(k) = kinematics {
        t.push_str(&format!("kinematics = \"{}\"\n", k.display()));
    }
    t
}

/// Every frame optimal, |J_act − SO| ≤ 2e-3 everywhere and ≤ 1e-3 at the 99th percentile.
fn check_so(dir: &Path, out: &musclespace::commands::solve::SolveOutcome, label: &str) {
    let (shape, so) = npy(dir, "so_activation.npy");
    let m_all = shape[1];
    let spec = &out.spec;
    let mut diffs = Vec::new();
    for (k, s) in out.solutions.iter().enumerate() {
        assert_eq!(
            s.status,
            FrameStatus::Optimal,
            "{label}: frame {k} is {:?}",
            s.status
        );
        let f = spec.frames[k];
        for (j, &mi) in spec.muscle_idx.iter().enumerate() {
            let d = (s.activation[j] - so[f * m_all + mi]).abs();
            assert!(
                d <= 2e-3,
                "{label}: frame {f} muscle {}: J_act {} vs OpenSim SO {} (diff {d:.2e})",
                spec.muscle_names[j],
                s.activation[j],
                so[f * m_all + mi]
            );
            diffs.push(d);
        }
    }
    diffs.sort_by(f64::total_cmp);
    let p99 = diffs[(diffs.len() as f64 * 0.99) as usize];
    eprintln!(
        "{label}: |J_act - SO| max {:.2e}, p99 {p99:.2e}",
        diffs.last().unwrap()
    );
    assert!(p99 <= 1e-3, "{label}: 99th percentile {p99:.2e} > 1e-3");
    assert_eq!(
        spec.coord_names,
        [
            "hip_flexion_r",
            "hip_adduction_r",
            "hip_rotation_r",
            "knee_angle_r",
            "ankle_angle_r",
            "hip_flexion_l",
            "hip_adduction_l",
            "hip_rotation_l",
            "knee_angle_l",
            "ankle_angle_l"
        ],
        "{label}: the equilibrium rows are the muscle DoFs"
    );
}

#[test]
fn plain_bundle_config_matches_opensim_so() {
    let Some(dir) = fixture(RAJ) else { return };
    let out = solve(&bundle_config(&dir, ""), ProgressMode::None).expect("solve runs");
    check_so(&dir, &out, "bundle");
    let notes = out.inputs.notes.join("\n");
    assert!(
        notes.contains("knee_angle_r_beta") && notes.contains("subtalar_angle_r"),
        "{notes}"
    );
}

#[test]
fn plain_opensim_files_config_matches_opensim_so_and_the_bundle() {
    let Some(dir) = fixture(RAJ) else { return };
    let o = dir.join("opensim");
    let text = files_config(
        &dir,
        &o.join("so_model.osim"),
        Some(&o.join("coords_dense.sto")),
    );
    let out = solve(&config(&text, &dir), ProgressMode::None).expect("solve runs");
    check_so(&dir, &out, "opensim files");
    // MuscleAnalysis moment arms about the independent knee already include the
    // coupled patella motion: they equal computeMomentArm's B (the bundle).
    let bundle = musclespace::load::inputs(&bundle_config(&dir, "")).unwrap();
    let files = &out.inputs;
    let (n_b, m) = (bundle.n_coords(), bundle.n_muscles());
    assert_eq!(files.muscles.len(), m);
    let mut worst_b = 0.0f64;
    let mut worst_tau = 0.0f64;
    for (ci, name) in out.spec.coord_names.iter().enumerate() {
        let cb = bundle.coord_names.iter().position(|c| c == name).unwrap();
        let cf = out.spec.coord_idx[ci];
        let scale = (0..bundle.n_frames()).fold(0.0f64, |a, f| a.max(bundle.tau(f, cb).abs()));
        for f in 0..bundle.n_frames() {
            for i in 0..m {
                worst_b =
                    worst_b.max((bundle.moment_arm(f, cb, i) - files.moment_arm(f, cf, i)).abs());
            }
            worst_tau = worst_tau.max((bundle.tau(f, cb) - files.tau(f, cf)).abs() / scale);
        }
    }
    assert!(n_b == files.n_coords());
    eprintln!("files vs bundle: B max {worst_b:.1e} m, tau max {worst_tau:.1e} of the coordinate's max |tau|");
    // MuscleAnalysis wrote 10 decimals; the fixture README measured 1.35e-10 m.
    assert!(worst_b <= 1e-9, "moment arms differ by {worst_b:e} m");
    // The ID file has rows every 1 ms of unfiltered 1 kHz kinematics; frames
    // between rows are linearly interpolated (the last one extrapolated by
    // 0.3 ms), which costs up to 0.17 N·m against the exporter's exact tau.
    assert!(
        worst_tau <= 5e-3,
        "tau differs by {worst_tau:e} of its scale"
    );
}

/// A temporary copy of the fixture model with one text replacement.
fn edited_model(dir: &Path, tmp: &Path, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(dir.join("opensim/so_model.osim")).unwrap();
    assert!(text.contains(from), "fixture model lacks '{from}'");
    let p = tmp.join("model.osim");
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
    p
}

fn solve_cli(cfg_text: &str, tmp: &Path) -> (i32, String) {
    let cfg = tmp.join("c.toml");
    std::fs::write(&cfg, cfg_text).unwrap();
    let out = bin()
        .args(["solve", "--progress", "none", "--force", "--out"])
        .arg(tmp.join("out"))
        .arg(&cfg)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const LINEAR_R: &str = "<LinearFunction>\n\t\t\t\t\t\t\t<coefficients> 1 0</coefficients>\n\t\t\t\t\t\t</LinearFunction>";

#[test]
fn unsupported_coupler_function_is_an_input_error_naming_the_constraint() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let model = edited_model(
        &dir,
        tmp.path(),
        LINEAR_R,
        "<StepFunction><start_time>0</start_time><end_time>1</end_time></StepFunction>",
    );
    let (code, err) = solve_cli(&files_config(&dir, &model, None), tmp.path());
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("model.osim")
            && err.contains("patellofemoral_knee_angle_r_con")
            && err.contains("StepFunction"),
        "{err}"
    );
}

#[test]
fn coupler_naming_an_unknown_coordinate_is_an_input_error() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let model = edited_model(
        &dir,
        tmp.path(),
        "<dependent_coordinate_name>knee_angle_r_beta</dependent_coordinate_name>",
        "<dependent_coordinate_name>knee_angle_r_gamma</dependent_coordinate_name>",
    );
    let (code, err) = solve_cli(&files_config(&dir, &model, None), tmp.path());
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("model.osim")
            && err.contains("patellofemoral_knee_angle_r_con")
            && err.contains("knee_angle_r_gamma"),
        "{err}"
    );
}

/// A nonlinear (spline) coupler needs q at each frame: without a kinematics
/// file, and with one that stops before the last frame, the errors name the
/// constraint, the coordinate and the file.
#[test]
fn nonlinear_coupler_needs_kinematics_covering_the_frames() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let spline =
        "<SimmSpline><x>-0.5 0 0.5 1 1.5 2.1</x><y>-0.5 0 0.52 1.01 1.5 2.12</y></SimmSpline>";
    let model = edited_model(&dir, tmp.path(), LINEAR_R, spline);
    let (code, err) = solve_cli(&files_config(&dir, &model, None), tmp.path());
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("patellofemoral_knee_angle_r_con") && err.contains("inputs.kinematics"),
        "{err}"
    );
    // Kinematics cut at 1.5 s: frames after it are not covered.
    let dense = std::fs::read_to_string(dir.join("opensim/coords_dense.sto")).unwrap();
    let mut cut = String::new();
    let mut body = false;
    for line in dense.lines() {
        if body {
            let t: f64 = line.split_whitespace().next().unwrap().parse().unwrap();
            if t > 1.5 {
                continue;
            }
        }
        if line.starts_with("time") {
            body = true;
        }
        cut.push_str(line);
        cut.push('\n');
    }
    let nrows = cut
        .lines()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .count();
    let cut = cut.replacen("nRows=671", &format!("nRows={nrows}"), 1);
    let kin = tmp.path().join("short_ik.sto");
    std::fs::write(&kin, cut).unwrap();
    let (code, err) = solve_cli(&files_config(&dir, &model, Some(&kin)), tmp.path());
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("short_ik.sto")
            && err.contains("knee_angle_r")
            && err.contains("patellofemoral_knee_angle_r_con"),
        "{err}"
    );
    // Covering kinematics: the spline coupler solves (its slope is about 1).
    let (code, err) = solve_cli(
        &files_config(&dir, &model, Some(&dir.join("opensim/coords_dense.sto"))),
        tmp.path(),
    );
    assert_eq!(code, 0, "{err}");
}

#[test]
fn reserves_on_locked_or_dependent_coordinates_are_ignored_with_a_note() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let extra = "<CoordinateActuator name=\"reserve_subtalar_angle_r\"><coordinate>subtalar_angle_r</coordinate><optimal_force>1</optimal_force></CoordinateActuator>\n\
                 <CoordinateActuator name=\"reserve_beta_r\"><coordinate>knee_angle_r_beta</coordinate><optimal_force>1</optimal_force></CoordinateActuator>\n";
    let model = edited_model(
        &dir,
        tmp.path(),
        "<ForceSet name=\"forceset\">\n\t\t\t<objects>",
        &format!("<ForceSet name=\"forceset\">\n\t\t\t<objects>{extra}"),
    );
    let o = dir.join("opensim");
    let (code, err) = solve_cli(
        &files_config(&dir, &model, Some(&o.join("coords_dense.sto"))),
        tmp.path(),
    );
    assert_eq!(code, 0, "{err}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("out/solve_summary.json")).unwrap())
            .unwrap();
    let notes = summary["input_notes"].to_string();
    assert!(
        notes.contains("reserve_subtalar_angle_r")
            && notes.contains("locked")
            && notes.contains("reserve_beta_r")
            && notes.contains("dependent"),
        "{notes}"
    );
    let reserves = summary["reserves"].to_string();
    assert!(
        !reserves.contains("subtalar") && !reserves.contains("beta"),
        "{reserves}"
    );
    assert!(
        err.contains("note: CoordinateActuator 'reserve_subtalar_angle_r'"),
        "{err}"
    );
}

/// A copy of the fixture bundle with meta.json edited by `edit`.
fn edited_bundle(dir: &Path, tmp: &Path, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let b = tmp.join("bundle");
    crate::fixtures::copy_dir(&dir.join("bundle"), &b, |_| true);
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(b.join("meta.json")).unwrap()).unwrap();
    edit(&mut meta);
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&meta).unwrap()).unwrap();
    b
}

fn bundle_err(b: &Path) -> String {
    let lc = config(
        &format!(
            "schema_version = 1\n[inputs]\nbundle = \"{}\"\n",
            b.display()
        ),
        b,
    );
    match musclespace::load::problem(&lc) {
        Ok(_) => panic!("bundle {} accepted", b.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bundle_constraint_keys_are_checked() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let b = edited_bundle(&dir, &tmp.path().join("a"), |m| {
        m["tau_projected_onto_independent_coords"] = false.into();
    });
    let e = bundle_err(&b);
    assert!(
        e.contains("meta.json") && e.contains("tau_projected_onto_independent_coords"),
        "{e}"
    );
    let b = edited_bundle(&dir, &tmp.path().join("b"), |m| {
        m["ignored_constraints"] = serde_json::json!(["some_weld"]);
    });
    let lc = config(
        &format!(
            "schema_version = 1\n[inputs]\nbundle = \"{}\"\n",
            b.display()
        ),
        &b,
    );
    let notes = musclespace::load::inputs(&lc).unwrap().notes.join("\n");
    assert!(
        notes.contains("ignored_constraints") && notes.contains("some_weld"),
        "{notes}"
    );
    let b = edited_bundle(&dir, &tmp.path().join("b2"), |m| {
        m["ignored_constraints"] = serde_json::json!([{"name": 3}]);
    });
    let e = bundle_err(&b);
    assert!(e.contains("ignored_constraints"), "{e}");
    let b = edited_bundle(&dir, &tmp.path().join("c"), |m| {
        m["muscle_dofs"] = serde_json::json!([6, 7, 8, 9, 10, 11, 14, 15, 16, 17, 19]);
    });
    let e = bundle_err(&b);
    assert!(
        e.contains("muscle_dofs") && e.contains("knee_angle_r_beta"),
        "{e}"
    );
    let b = edited_bundle(&dir, &tmp.path().join("d"), |m| {
        m["coupler_constraints"][0]["dependent"] = "no_such_coord".into();
    });
    let e = bundle_err(&b);
    assert!(
        e.contains("coupler_constraints[0]") && e.contains("no_such_coord"),
        "{e}"
    );
}

/// Without the constraint keys a bundle keeps the old behaviour: every
/// non-root crossed coordinate is a row (so the coupled model is infeasible,
/// the beta row having no reserve), and the unconstrained fixtures solve as before.
#[test]
fn bundle_without_constraint_keys_keeps_every_crossed_coordinate() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let strip = |m: &mut serde_json::Value| {
        let o = m.as_object_mut().unwrap();
        for k in [
            "coord_locked",
            "coord_constrained",
            "coupler_constraints",
            "tau_projected_onto_independent_coords",
            "ignored_constraints",
            "muscle_dofs",
        ] {
            o.remove(k);
        }
    };
    let b = edited_bundle(&dir, tmp.path(), strip);
    let lc = config(
        &format!(
            "schema_version = 1\n[inputs]\nbundle = \"{}\"\n",
            b.display()
        ),
        &b,
    );
    let (_, spec) = musclespace::load::problem(&lc).unwrap();
    assert!(spec.coord_names.iter().any(|c| c == "knee_angle_r_beta"));
    assert!(spec.coord_names.iter().any(|c| c == "subtalar_angle_r"));
}

#[test]
fn coordinates_list_naming_a_dependent_coordinate_is_refused() {
    let Some(dir) = fixture(RAJ) else { return };
    let lc = bundle_config(
        &dir,
        "[problem]\ncoordinates = [\"knee_angle_r\", \"knee_angle_r_beta\"]\n",
    );
    let e = musclespace::load::problem(&lc)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("problem.coordinates[1]") && e.contains("dependent"),
        "{e}"
    );
}

/// Right leg, r = 0.1, 1e4 samples (half the default), J_Fj of the walker
/// knee: every frame sampled.
#[test]
fn right_leg_run_and_walker_knee_joint_load() {
    let Some((cfg, _)) = crate::fixtures::shipped_config("rajagopal2016_right_leg.toml") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let cfg = cfg.replace("[sampling]\n", "[sampling]\nsamples_per_frame = 10000\n");
    let p = tmp.path().join("c.toml");
    std::fs::write(&p, cfg).unwrap();
    let out = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("out"))
        .arg(&p)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("sampled 21 of 21 frames"), "{stdout}");
    let contact = std::fs::read_to_string(tmp.path().join("out/contact_forces.csv")).unwrap();
    let jfj_rows = contact
        .lines()
        .filter(|l| l.contains(",j_f_walker_knee_r,walker_knee_r,") && l.ends_with(",optimal"))
        .count();
    assert_eq!(jfj_rows, 21, "{contact}");
}

#[test]
fn every_muscle_class_is_an_actuator_and_unknown_classes_are_listed() {
    let xml = r#"<OpenSimDocument Version="40000"><Model name="m">
      <BodySet><objects><Body name="a"/><Body name="b"/></objects></BodySet>
      <JointSet><objects>
        <PinJoint name="j"><socket_parent_frame>/bodyset/a</socket_parent_frame><socket_child_frame>/bodyset/b</socket_child_frame>
          <coordinates><Coordinate name="q"/></coordinates></PinJoint>
      </objects></JointSet>
      <ForceSet><objects>
        <Thelen2003Muscle name="thelen"><max_isometric_force>100</max_isometric_force></Thelen2003Muscle>
        <Millard2012EquilibriumMuscle name="millard"><max_isometric_force>200</max_isometric_force></Millard2012EquilibriumMuscle>
        <DeGrooteFregly2016Muscle name="degroote"><max_isometric_force>300</max_isometric_force></DeGrooteFregly2016Muscle>
        <McLeanMuscle name="mclean"><max_isometric_force>400</max_isometric_force></McLeanMuscle>
        <PathActuator name="pa"><optimal_force>50</optimal_force><min_control>0</min_control><max_control>1</max_control></PathActuator>
        <TorqueActuator name="torque"/>
        <CoordinateLimitForce name="limit"/>
        <FancyNewForce name="fancy"/>
      </objects></ForceSet></Model></OpenSimDocument>"#;
    let m = musclespace::inputs::osim::OsimModel::parse(xml, Path::new("test.osim")).unwrap();
    let names: Vec<(&str, f64)> = m
        .muscles
        .iter()
        .map(|mu| (mu.name.as_str(), mu.max_isometric_force_n))
        .collect();
    assert_eq!(
        names,
        [
            ("thelen", 100.0),
            ("millard", 200.0),
            ("degroote", 300.0),
            ("mclean", 400.0),
            ("pa", 50.0)
        ]
    );
    assert_eq!(m.other_actuators, ["torque (TorqueActuator)"]);
    assert_eq!(m.unrecognised_forces, ["fancy (FancyNewForce)"]);
}

#[test]
fn muscle_spanning_comes_from_the_path_bodies() {
    let Some(dir) = fixture(RAJ) else { return };
    let m = musclespace::inputs::osim::OsimModel::read(&dir.join("opensim/so_model.osim")).unwrap();
    let knee = m.muscles_spanning("knee_angle_r").unwrap();
    for mu in ["bflh_r", "vasmed_r", "gasmed_r", "recfem_r"] {
        assert!(
            knee.iter().any(|k| k == mu),
            "{mu} spans the knee: {knee:?}"
        );
    }
    assert!(
        !knee.iter().any(|k| k == "soleus_r" || k.ends_with("_l")),
        "{knee:?}"
    );
    assert!(m.muscles_spanning("lumbar_extension").unwrap().is_empty());
    assert!(m.muscles_spanning("arm_flex_r").unwrap().is_empty());
}

/// A coordinate that muscles span needs its moment-arm file; one that none
/// spans (lumbar, arms) does not, and is noted.
#[test]
fn missing_moment_arm_file_of_a_spanned_coordinate_names_the_muscles() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let ma = tmp.path().join("ma");
    crate::fixtures::copy_dir(&dir.join("opensim/muscle_analysis"), &ma, |p| {
        !p.to_string_lossy().ends_with("_MomentArm_knee_angle_r.sto")
    });
    let o = dir.join("opensim");
    let text = files_config(&dir, &o.join("so_model.osim"), None).replace(
        &o.join("muscle_analysis").display().to_string(),
        &ma.display().to_string(),
    );
    let (code, err) = solve_cli(&text, tmp.path());
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("knee_angle_r") && err.contains("vasmed_r") && err.contains("walker_knee_r"),
        "{err}"
    );
    let (code, err) = solve_cli(
        &files_config(&dir, &o.join("so_model.osim"), None),
        tmp.path(),
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("note: coordinate 'lumbar_extension': no moment-arm file"),
        "{err}"
    );
}

/// A frame the reserves cannot balance within their bounds names the bound
/// and the config key; [-inf, inf] (OpenSim's SO) solves it, and `run`
/// refuses the unbounded polytope unless a radius boxes it.
#[test]
fn weak_model_names_reserve_bounds_and_unbounded_reserves_are_refused_by_run() {
    let tmp = tempfile::tempdir().unwrap();
    let weak =
        "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n\
                [actuators]\nmuscle_bounds = [0.0, 0.02]\nreserve_optimal_force = 1.0\n";
    let (code, err) = solve_cli(weak, tmp.path());
    assert_eq!(code, 4, "{err}");
    assert!(
        err.contains("reserves at their control bound")
            && err.contains("actuators.reserve_control_bounds"),
        "{err}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("out/solve_summary.json")).unwrap())
            .unwrap();
    let f0 = &summary["frames"][0];
    assert_eq!(f0["status"], "infeasible");
    assert!(
        !f0["reserves_at_bound"].as_array().unwrap().is_empty(),
        "{f0}"
    );
    let unbounded = format!("{weak}reserve_control_bounds = [-inf, inf]\n");
    let (code, err) = solve_cli(&unbounded, tmp.path());
    assert_eq!(code, 0, "{err}");
    let sampling =
        "[sampling]\nwalk = \"hit-and-run\"\nsamples_per_frame = 100\nseed = 1\nburn_in = 100\n";
    let cfg = tmp.path().join("r.toml");
    std::fs::write(&cfg, format!("{unbounded}{sampling}")).unwrap();
    let out = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("run"))
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("actuators.reserve_control_bounds") && err.contains("bounded polytope"),
        "{err}"
    );
    assert!(!tmp.path().join("run/samples.mcap").exists());
    std::fs::write(&cfg, format!("{unbounded}{sampling}radius = 0.1\n")).unwrap();
    let out = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("run2"))
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `tools/coupler_case` (OpenSim as the reference) written once per test run:
/// the fixture model with nonlinear SimmSpline knee couplers (scale 0.9 on
/// the left), its ID, moment arms, IK, OpenSim's constrained forward-dynamics
/// ID, and OpenSim's value/derivative of every coupler function type.
fn coupler_case() -> Option<&'static Path> {
    static CASE: std::sync::OnceLock<Option<tempfile::TempDir>> = std::sync::OnceLock::new();
    CASE.get_or_init(|| {
        let dir = fixture(RAJ)?;
        if !crate::exporter::opensim_available() {
            return None;
        }
        let tmp = tempfile::tempdir().unwrap();
        let out = Command::new("python3")
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .arg("tools/coupler_case/make_case.py")
            .arg("--fixture")
            .arg(&dir)
            .arg("--out")
            .arg(tmp.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "make_case.py: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Some(tmp)
    })
    .as_ref()
    .map(|t| t.path())
}

#[test]
fn every_coupler_function_matches_opensim_value_and_derivative() {
    let Some(case) = coupler_case() else { return };
    let f: serde_json::Value =
        serde_json::from_slice(&std::fs::read(case.join("functions.json")).unwrap()).unwrap();
    let mut types = std::collections::BTreeSet::new();
    for e in f["functions"].as_array().unwrap() {
        let key = e["key"].as_str().unwrap();
        let xml = e["xml"].as_str().unwrap();
        let doc = roxmltree::Document::parse(xml).unwrap();
        let func = musclespace::inputs::functions::Function::parse(doc.root_element())
            .unwrap_or_else(|err| panic!("{key}: {err}"));
        types.insert(e["type"].as_str().unwrap().to_string());
        let mut worst = 0.0f64;
        for p in e["points"].as_array().unwrap() {
            let x = p["x"].as_f64().unwrap();
            let (v, d1) = (p["value"].as_f64().unwrap(), p["d1"].as_f64().unwrap());
            // OpenSim and this evaluator run the same algorithms in double precision.
            let (ev, ed) = (func.value(x) - v, func.derivative(x) - d1);
            worst = worst
                .max(ev.abs() / (1.0 + v.abs()))
                .max(ed.abs() / (1.0 + d1.abs()));
            assert!(
                ev.abs() <= 1e-11 * (1.0 + v.abs()),
                "{key} at x = {x}: value {} vs OpenSim {v}",
                func.value(x)
            );
            assert!(
                ed.abs() <= 1e-11 * (1.0 + d1.abs()),
                "{key} at x = {x}: derivative {} vs OpenSim {d1}",
                func.derivative(x)
            );
        }
        eprintln!("{key}: worst relative gap to OpenSim {worst:.1e}");
    }
    for t in [
        "LinearFunction",
        "Constant",
        "SimmSpline",
        "GCVSpline",
        "PiecewiseLinearFunction",
        "PolynomialFunction",
        "MultiplierFunction",
    ] {
        assert!(types.contains(t), "functions.json lacks {t}: {types:?}");
    }
}

/// The engine's projected tau (ID of the independent coordinate plus
/// scale·f'(q)·ID of the dependent one) equals OpenSim's inverse dynamics
/// with the constraints enforced, to 1e-6 relative.
#[test]
fn nonlinear_coupler_projection_equals_opensim_constrained_inverse_dynamics() {
    let Some(case) = coupler_case() else { return };
    let text = format!(
        "schema_version = 1\n[inputs]\nmodel = \"{0}/model.osim\"\ninverse_dynamics = \"{0}/id.sto\"\nmoment_arms = \"{0}/moment_arms\"\nkinematics = \"{0}/ik.mot\"\n",
        case.display()
    );
    let lc = config(&text, case);
    let inputs = musclespace::load::inputs(&lc).expect("case loads");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(case.join("reference.json")).unwrap()).unwrap();
    let coords: Vec<&str> = r["coordinates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let times: Vec<f64> = r["times"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(inputs.n_frames(), times.len());
    let mut worst = 0.0f64;
    for (f, row) in r["tau_constrained"].as_array().unwrap().iter().enumerate() {
        assert!((inputs.times_s[f] - times[f]).abs() < 1e-9);
        let row: Vec<f64> = row
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let frame_max = row.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (k, name) in coords.iter().enumerate() {
            let c = inputs.coord_names.iter().position(|x| x == name).unwrap();
            let d = (inputs.tau(f, c) - row[k]).abs();
            // Knees (|tau| ≥ 1.56 N·m here) per element; the rest relative to the frame's largest.
            let scale = if name.starts_with("knee_angle") {
                row[k].abs()
            } else {
                frame_max
            };
            worst = worst.max(d / scale);
            assert!(
                d <= 1e-6 * scale,
                "frame {f} {name}: engine {} vs OpenSim constrained ID {}",
                inputs.tau(f, c),
                row[k]
            );
        }
    }
    eprintln!("projected tau vs OpenSim constrained ID: worst relative {worst:.1e}");
    // Without the projection the knees would be off by the (scaled) beta force:
    // the case is sensitive to it (tools/coupler_case/README.md: 0.0058-0.058 N·m).
    let beta = inputs
        .coord_names
        .iter()
        .position(|c| c == "knee_angle_l_beta")
        .unwrap();
    assert!(inputs.coord_constraint[beta]
        .as_deref()
        .is_some_and(|w| w.contains("knee_angle_l")));
}

/// Reliability round 2, item 7: the OpenSim readers refuse a muscle name
/// used twice in the model, a time row repeated in the inverse-dynamics
/// `.sto`, and coupler functions that are constants in disguise (a
/// one-coefficient polynomial) or malformed (a one-coefficient linear
/// function), each exit 3 naming the file.
#[test]
fn item07_opensim_readers_refuse_duplicates_and_degenerate_couplers() {
    let Some(dir) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cases = [
        ("name=\"addlong_r\"", "name=\"addbrev_r\"", "appears twice"),
        (
            LINEAR_R,
            "<LinearFunction><coefficients> 1</coefficients></LinearFunction>",
            "needs 2 values",
        ),
        (
            LINEAR_R,
            "<PolynomialFunction><coefficients> 0.5</coefficients></PolynomialFunction>",
            "Constant coupler",
        ),
    ];
    for (from, to, says) in cases {
        let model = edited_model(&dir, t, from, to);
        let (code, err) = solve_cli(&files_config(&dir, &model, None), t);
        assert_eq!(code, 3, "{to}: {err}");
        assert!(
            err.contains("model.osim") && err.contains(says),
            "{to}: {err}"
        );
    }
    // The inverse dynamics with its second row written twice.
    let id = dir.join("opensim/id_tool.sto");
    let text = std::fs::read_to_string(&id).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let first_row = lines.iter().position(|l| l.starts_with("time")).unwrap() + 2;
    lines.insert(first_row + 1, lines[first_row]);
    assert!(
        text.contains("nRows=1236"),
        "the fixture's row count changed"
    );
    let twice = t.join("id_twice.sto");
    let body = lines.join("\n").replace("nRows=1236", "nRows=1237");
    std::fs::write(&twice, body).unwrap();
    let model = dir.join("opensim/so_model.osim");
    let cfg = files_config(&dir, &model, None)
        .replace(&id.display().to_string(), &twice.display().to_string());
    let (code, err) = solve_cli(&cfg, t);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("id_twice.sto") && err.contains("repeats"),
        "{err}"
    );
}
