//! Bad input gets a clear error naming the file, column and frame; an
//! infeasible frame is a reported status and the run goes on.

use crate::closed_form::tiny_bundle;
use crate::fixtures::config;
use musclespace::commands::solve::solve;
use musclespace::progress::ProgressMode;
use musclespace::static_opt::FrameStatus;
use std::path::Path;

const MODEL: &str = r#"<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="tiny">
<JointSet><objects>
 <CustomJoint name="ground_pelvis">
  <socket_parent_frame>ground_offset</socket_parent_frame>
  <coordinates><Coordinate name="pelvis_tx"><locked>false</locked></Coordinate></coordinates>
  <frames><PhysicalOffsetFrame name="ground_offset"><socket_parent>/ground</socket_parent></PhysicalOffsetFrame></frames>
 </CustomJoint>
 <PinJoint name="knee">
  <socket_parent_frame>pelvis_offset</socket_parent_frame>
  <coordinates><Coordinate name="knee_angle"><locked>false</locked></Coordinate></coordinates>
  <frames><PhysicalOffsetFrame name="pelvis_offset"><socket_parent>/bodyset/pelvis</socket_parent></PhysicalOffsetFrame></frames>
 </PinJoint>
</objects></JointSet>
<ForceSet><objects>
 <Millard2012EquilibriumMuscle name="vas"><max_isometric_force>1000</max_isometric_force></Millard2012EquilibriumMuscle>
 <Thelen2003Muscle name="rf"><min_control>0</min_control><max_isometric_force>800</max_isometric_force></Thelen2003Muscle>
 <CoordinateActuator name="res_knee"><coordinate>knee_angle</coordinate><optimal_force>1</optimal_force></CoordinateActuator>
</objects></ForceSet>
</Model></OpenSimDocument>
"#;

fn sto(title: &str, labels: &[&str], rows: &[Vec<f64>]) -> String {
    let mut s = format!(
        "{title}\nversion=1\nnRows={}\nnColumns={}\ninDegrees=no\nendheader\ntime",
        rows.len(),
        labels.len() + 1
    );
    for l in labels {
        s.push('\t');
        s.push_str(l);
    }
    s.push('\n');
    for r in rows {
        let cells: Vec<String> = r.iter().map(|v| format!("{v}")).collect();
        s.push_str(&cells.join("\t"));
        s.push('\n');
    }
    s
}

/// A valid OpenSim-file set in `dir`; `edit` may break one piece.
fn write_set(dir: &Path, edit: impl Fn(&str, String) -> Option<String>) {
    std::fs::create_dir_all(dir.join("ma")).unwrap();
    let times = [0.0, 0.01, 0.02];
    let put = |name: &str, text: String| {
        if let Some(t) = edit(name, text) {
            std::fs::write(dir.join(name), t).unwrap();
        }
    };
    put("model.osim", MODEL.to_string());
    let knee: Vec<Vec<f64>> = times.iter().map(|&t| vec![t, 0.04, 0.05]).collect();
    put(
        "ma/trial_MuscleAnalysis_MomentArm_knee_angle.sto",
        sto("MomentArm_knee_angle", &["vas", "rf"], &knee),
    );
    let pelvis: Vec<Vec<f64>> = times.iter().map(|&t| vec![t, 0.0, 0.0]).collect();
    put(
        "ma/trial_MuscleAnalysis_MomentArm_pelvis_tx.sto",
        sto("MomentArm_pelvis_tx", &["vas", "rf"], &pelvis),
    );
    let id: Vec<Vec<f64>> = [-0.01, 0.005, 0.015, 0.03]
        .iter()
        .map(|&t| vec![t, 3.0, 20.0 + 100.0 * t])
        .collect();
    put(
        "id.sto",
        sto(
            "Inverse Dynamics",
            &["pelvis_tx_force", "knee_angle_moment"],
            &id,
        ),
    );
}

const CFG: &str = "schema_version = 1\n[inputs]\nmodel = \"model.osim\"\ninverse_dynamics = \"id.sto\"\nmoment_arms = \"ma\"\n";

fn error_for(edit: impl Fn(&str, String) -> Option<String>) -> String {
    let tmp = tempfile::tempdir().unwrap();
    write_set(tmp.path(), edit);
    let lc = config(CFG, tmp.path());
    match solve(&lc, ProgressMode::None) {
        Ok(_) => panic!("expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn valid_set_solves_with_interpolated_inverse_dynamics() {
    let tmp = tempfile::tempdir().unwrap();
    write_set(tmp.path(), |_, t| Some(t));
    let out = solve(&config(CFG, tmp.path()), ProgressMode::None).unwrap();
    assert_eq!(out.spec.muscle_names, ["vas", "rf"]);
    assert_eq!(out.spec.coord_names, ["knee_angle"]);
    assert_eq!(out.spec.root_names, ["pelvis_tx"]);
    // Thelen floor: min_control 0 is raised to minimum_activation 0.01.
    assert_eq!(out.spec.lo[..2], [0.0, 0.01]);
    // tau(0.01) interpolated between rows at 0.005 and 0.015: 20 + 100·0.01 = 21.
    let fd = out.spec.frame(&out.inputs, 1);
    assert!((fd.b[0] - 21.0).abs() < 1e-12, "{}", fd.b[0]);
    assert!(out
        .solutions
        .iter()
        .all(|s| s.status == FrameStatus::Optimal));
}

#[test]
fn nan_moment_arm_names_file_column_and_time() {
    let e = error_for(|n, t| {
        Some(if n.contains("knee_angle.sto") {
            t.replace("0.01\t0.04\t0.05", "0.01\t0.04\tNaN")
        } else {
            t
        })
    });
    assert!(
        e.contains("MomentArm_knee_angle.sto") && e.contains("'rf'") && e.contains("time 0.01"),
        "{e}"
    );
}

#[test]
fn missing_coordinate_file_is_named() {
    let e = error_for(|n, t| (!n.contains("knee_angle.sto")).then_some(t));
    assert!(e.contains("knee_angle") && e.contains("missing"), "{e}");
}

#[test]
fn muscle_missing_from_moment_arms_is_named() {
    let e = error_for(|n, t| {
        Some(if n.contains("knee_angle.sto") {
            t.replace("\trf", "\trf_typo")
        } else {
            t
        })
    });
    assert!(
        e.contains("'rf'") && e.contains("model") && e.contains("MomentArm_knee_angle.sto"),
        "{e}"
    );
}

#[test]
fn non_overlapping_time_ranges_are_refused() {
    let e = error_for(|n, t| {
        Some(if n == "id.sto" {
            sto(
                "Inverse Dynamics",
                &["pelvis_tx_force", "knee_angle_moment"],
                &[vec![5.0, 1.0, 2.0], vec![6.0, 1.0, 2.0]],
            )
        } else {
            t
        })
    });
    assert!(
        e.contains("do not overlap") && e.contains("id.sto") && e.contains("5"),
        "{e}"
    );
}

#[test]
fn truncated_storage_file_is_named() {
    let e = error_for(|n, t| {
        Some(if n == "id.sto" {
            t[..t.len() - 4].to_string()
        } else {
            t
        })
    });
    assert!(e.contains("id.sto") && e.contains("truncated"), "{e}");
}

#[test]
fn infeasible_frame_is_reported_and_the_run_continues() {
    let tmp = tempfile::tempdir().unwrap();
    // Max moment 0.05·1000 + 0.04·1000 = 90 N·m; the middle frame asks 150.
    tiny_bundle(
        tmp.path(),
        &[0.05, 0.04],
        &[1000.0, 1000.0],
        &[30.0, 150.0, 40.0],
    );
    let lc = config(
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nmuscle_bounds = [0.0, 1.0]\nreserves = \"none\"\n",
        tmp.path(),
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    assert_eq!(out.solutions[0].status, FrameStatus::Optimal);
    assert_eq!(out.solutions[2].status, FrameStatus::Optimal);
    match &out.solutions[1].status {
        FrameStatus::Infeasible { unbalanced, .. } => {
            assert_eq!(unbalanced.len(), 1);
            assert_eq!(unbalanced[0].coordinate, "knee_angle");
            assert!(
                (unbalanced[0].shortfall - 60.0).abs() < 1e-4,
                "{:?}",
                unbalanced
            );
        }
        s => panic!("expected infeasible, got {s:?}"),
    }
    musclespace::files::solve::write(&out, &lc, &tmp.path().join("out")).unwrap();
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("out/solve_summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(summary["counts"]["infeasible"], 1);
    assert_eq!(summary["frames"][1]["status"], "infeasible");
    assert_eq!(
        summary["frames"][1]["unbalanced"][0]["coordinate"],
        "knee_angle"
    );
    let lines = musclespace::commands::solve::report_problems(&out);
    assert!(
        lines[0].contains("frame 1") && lines[0].contains("knee_angle"),
        "{lines:?}"
    );
}
