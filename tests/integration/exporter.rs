//! The loop from an OpenSim trial to joint-load results: the Python exporter
//! (tools/opensim_export) writes a bundle, `solve` reads it and computes
//! J_act, J_Fj and J_Fmatch against a measured force.

use crate::fixtures::{config, fixture};
use musclespace::commands::solve::solve;
use musclespace::joint_force::LoadStatus;
use musclespace::progress::ProgressMode;
use std::process::Command;

pub fn opensim_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import opensim, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but the opensim package is missing (test.sh installs tools/requirements.txt)"
        );
        eprintln!(
            "SKIP: python3 cannot import opensim/numpy (pip install -r tools/requirements.txt)"
        );
    }
    ok
}

#[test]
fn exporter_bundle_feeds_solve_with_joint_load_and_fmatch() {
    let Some(dir) = fixture("gait10dof18musc_walk") else {
        return;
    };
    if !opensim_available() {
        return;
    }
    let os = dir.join("opensim");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bundle");
    let status = Command::new("python3")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["-m", "tools.opensim_export", "-q", "--model"])
        .arg(os.join("so_model.osim"))
        .arg("--coords")
        .arg(os.join("subject01_walk_IK.mot"))
        .arg("--external-loads")
        .arg(os.join("subject01_walk_grf.xml"))
        .args([
            "--cutoff",
            "6",
            "--t0",
            "0.6183",
            "--t1",
            "1.8533",
            "--n-frames",
            "11",
            "--joints",
            "knee_r",
            "hip_r",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success(), "exporter failed");
    // A reachable target: 1.1 × J_act's knee force, from a first solve.
    let base = "schema_version = 1\n[inputs]\nbundle = \"bundle\"\n[joint_load]\njoints = [\"knee_r\", \"hip_r\"]\n";
    let first = solve(&config(base, tmp.path()), ProgressMode::None).unwrap();
    let jo = first.joint_load.as_ref().unwrap();
    let mut meas = String::from("time,force\n");
    for k in 0..first.spec.frames.len() {
        let f = jo.joint("knee_r").unwrap().magnitude(&jo.solutions[0], k);
        meas.push_str(&format!("{:?},{:?}\n", first.solutions[k].time_s, 1.1 * f));
    }
    std::fs::write(tmp.path().join("knee.csv"), meas).unwrap();
    let lc = config(
        &format!("{base}measured = \"knee.csv\"\nmatch_joint = \"knee_r\"\n"),
        tmp.path(),
    );
    let out = solve(&lc, ProgressMode::None).unwrap();
    assert!(out.n_not_optimal() == 0);
    let jo = out.joint_load.as_ref().unwrap();
    let labels: Vec<&str> = jo.solutions.iter().map(|s| s.label.as_str()).collect();
    assert_eq!(labels, ["j_act", "j_f_knee_r", "j_f_hip_r", "j_fmatch"]);
    let fm = &jo.solutions[3];
    let mut reached = 0;
    for k in 0..out.spec.frames.len() {
        let target = jo.targets_n.as_ref().unwrap()[k].unwrap();
        let got = jo.joint("knee_r").unwrap().magnitude(fm, k);
        match &fm.status[k] {
            LoadStatus::Optimal => {
                assert!(
                    (got - target).abs() <= 0.01 * target,
                    "frame {k}: {got} vs {target}"
                );
                reached += 1;
            }
            LoadStatus::TargetOutOfReach { achieved_n, .. }
            | LoadStatus::TargetNotReached { achieved_n } => {
                assert!((achieved_n - got).abs() < 1e-6)
            }
            s => panic!("frame {k}: {s:?}"),
        }
    }
    assert!(
        reached >= out.spec.frames.len() / 2,
        "J_Fmatch reached only {reached} frames"
    );
    musclespace::files::solve::write(&out, &lc, &tmp.path().join("out")).unwrap();
    for f in [
        "j_f_knee_r.csv",
        "j_f_hip_r.csv",
        "j_fmatch.csv",
        "contact_forces.csv",
        "peak_contact_forces.csv",
        "contact_forces.png",
    ] {
        assert!(tmp.path().join("out").join(f).is_file(), "{f} missing");
    }
    let cf = std::fs::read_to_string(tmp.path().join("out/contact_forces.csv")).unwrap();
    assert!(cf.starts_with("time,solution,joint,fx,fy,fz,magnitude_n,magnitude_bw"));
    // 11 frames × 4 solutions × 2 joints + header.
    assert_eq!(cf.lines().count(), 11 * 4 * 2 + 1);
}
