//! Input checks (`src/checks.rs`) on Rajagopal's walk: the correct bundle
//! passes every check; copies with a foot's ground force missing, an ankle
//! moment no muscle can make, or a failed check recorded by the exporter
//! fail the check that explains them, and `solve` exits 4 saying so.

use crate::fixtures::{copy_dir, fixture};
use musclespace::inputs::npy;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const RAJ: &str = "rajagopal2016_gait2392motion";

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// A copy of the fixture's bundle in `dir/bundle`.
fn bundle_copy(fx: &Path, dir: &Path) -> PathBuf {
    let b = dir.join("bundle");
    copy_dir(&fx.join("bundle"), &b, |_| true);
    b
}

fn meta(bundle: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(bundle.join("meta.json")).unwrap()).unwrap()
}

/// Rewrites `tau.npy` through `edit(tau, n_coords, meta)`.
fn edit_tau(bundle: &Path, edit: impl FnOnce(&mut [f64], usize, &Value)) {
    let p = bundle.join("tau.npy");
    let mut a = npy::parse(&std::fs::read(&p).unwrap(), &p).unwrap();
    edit(&mut a.data, a.shape[1], &meta(bundle));
    std::fs::write(&p, npy::to_bytes(&a.shape, &a.data)).unwrap();
}

fn coord(meta: &Value, name: &str) -> usize {
    meta["coord_names"]
        .as_array()
        .unwrap()
        .iter()
        .position(|v| v == name)
        .unwrap()
}

/// `solve` of the right leg on `bundle` (+ `extra` config lines): exit
/// code, `solve_summary.json`, stdout + stderr.
fn solve(bundle: &Path, extra: &str) -> (i32, Value, String) {
    let dir = bundle.parent().unwrap();
    let cfg = dir.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "schema_version = 1\n[inputs]\nbundle = \"bundle\"\n[problem]\nmuscles = [\"*_r\"]\n{extra}"
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let r = bin()
        .args(["--progress", "none", "--force", "solve"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&r.stdout),
        String::from_utf8_lossy(&r.stderr)
    );
    let summary = std::fs::read(out.join("solve_summary.json"))
        .map(|b| serde_json::from_slice(&b).unwrap())
        .unwrap_or(Value::Null);
    (r.status.code().unwrap(), summary, text)
}

fn check<'a>(summary: &'a Value, name: &str) -> &'a Value {
    summary["input_checks"]
        .as_array()
        .expect("input_checks")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no check {name} in {}", summary["input_checks"]))
}

#[test]
fn correct_bundle_passes_every_check_with_the_residuals_computed_from_tau() {
    let Some(fx) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle_copy(&fx, tmp.path());
    let (code, s, text) = solve(&b, "");
    assert_eq!(code, 0, "{text}");
    for c in s["input_checks"].as_array().unwrap() {
        assert_eq!(c["status"], "ok", "{c}");
    }
    // The peak translational residual, from tau's root rows (muscles do not
    // span the root), over body weight.
    let m = meta(&b);
    let p = b.join("tau.npy");
    let tau = npy::parse(&std::fs::read(&p).unwrap(), &p).unwrap();
    let n = tau.shape[1];
    let rows: Vec<usize> = ["pelvis_tx", "pelvis_ty", "pelvis_tz"]
        .iter()
        .map(|c| coord(&m, c))
        .collect();
    let bw = m["body_mass_kg"].as_f64().unwrap() * 9.81;
    let peak = (0..tau.shape[0])
        .map(|t| {
            rows.iter()
                .map(|&r| tau.data[t * n + r].powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max)
        / bw;
    let got = check(&s, "root_residual_force")["value"].as_f64().unwrap();
    // The solve's residual differs from tau's by the QP's equilibrium
    // tolerance, far below 1e-6 of a residual of about 40 N.
    assert!((got - peak).abs() <= 1e-6 * peak, "{got} vs {peak}");
    assert!(peak > 0.01 && peak < 0.1, "{peak}");
}

/// The left foot's plate lost: its vertical ground force (about a body
/// weight in the left stance, frames 8-14 of 21) is missing from the
/// pelvis' balance, as when a plate's columns are zero.
#[test]
fn missing_ground_force_fails_the_residual_check() {
    let Some(fx) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle_copy(&fx, tmp.path());
    let m = meta(&b);
    let bw = m["body_mass_kg"].as_f64().unwrap() * 9.81;
    let ty = coord(&m, "pelvis_ty");
    edit_tau(&b, |tau, n, _| {
        for t in 8..=14 {
            tau[t * n + ty] += 0.9 * bw;
        }
    });
    let (code, s, text) = solve(&b, "");
    assert_eq!(code, 4, "{text}");
    let c = check(&s, "root_residual_force");
    assert_eq!(c["status"], "fail", "{c}");
    assert!(c["value"].as_f64().unwrap() > 0.8, "{c}");
    assert_eq!(c["frames"].as_array().unwrap().len(), 7, "{c}");
    assert!(
        text.contains("input checks failed: root_residual_force"),
        "{text}"
    );
    assert_eq!(check(&s, "muscle_capacity")["status"], "ok");
}

/// An ankle moment eight times the measured one in stance: infeasible at
/// the default reserve bounds (the advice names the failed check, not the
/// reserve bounds), and with `[-inf, inf]` reserves every frame is
/// "optimal" but the reserve's frames are warned.
#[test]
fn impossible_ankle_moment_fails_capacity_and_unbounded_reserves_warn() {
    let Some(fx) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle_copy(&fx, tmp.path());
    let m = meta(&b);
    let ankle = coord(&m, "ankle_angle_r");
    edit_tau(&b, |tau, n, _| {
        for t in 3..=8 {
            tau[t * n + ankle] *= 8.0;
        }
    });
    let (code, s, text) = solve(&b, "");
    assert_eq!(code, 4, "{text}");
    let c = check(&s, "muscle_capacity");
    assert_eq!(c["status"], "fail", "{c}");
    assert!(
        c["message"].as_str().unwrap().contains("ankle_angle_r"),
        "{c}"
    );
    assert!(
        text.contains("input checks failed: muscle_capacity"),
        "{text}"
    );
    // No other check explains it: the advice is the reserve bounds, and says
    // what widening them leads to.
    assert!(
        text.contains("actuators.reserve_control_bounds") && text.contains("reserve_share"),
        "{text}"
    );
    // A failed check that explains the frames is named instead.
    let mut m2 = meta(&b);
    m2["input_checks"] = serde_json::json!([{"name": "external_loads.cop_distance", "status": "fail",
        "value": 0.55, "limit": 0.2, "unit": "m", "message": "plate under the other foot"}]);
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&m2).unwrap()).unwrap();
    let (code, _, text) = solve(&b, "");
    assert_eq!(code, 4, "{text}");
    assert!(
        text.contains("the input check external_loads.cop_distance failed"),
        "{text}"
    );
    assert!(!text.contains("leaves reserves unbounded"), "{text}");
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&m).unwrap()).unwrap();

    let (code, s, text) = solve(&b, "[actuators]\nreserve_control_bounds = [-inf, inf]\n");
    assert_eq!(s["counts"]["optimal"], 21, "{text}");
    let c = check(&s, "reserve_share");
    assert_eq!(c["status"], "warn", "{c}");
    assert!(c["value"].as_f64().unwrap() > 0.05, "{c}");
    let flagged: Vec<u64> = c["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(
        !flagged.is_empty() && flagged.iter().all(|f| (3..=8).contains(f)),
        "{c}"
    );
    for f in s["frames"].as_array().unwrap() {
        let warned = f.get("check_warnings").is_some();
        assert_eq!(
            warned,
            flagged.contains(&f["frame"].as_u64().unwrap()),
            "{f}"
        );
    }
    assert!(
        text.contains("warning: input check warn reserve_share"),
        "{text}"
    );
    assert_eq!(code, 0, "a warning alone leaves the exit code: {text}");
}

/// Checks the exporter recorded in meta.json come through (source
/// `bundle`); a malformed entry is an input error naming its key.
#[test]
fn recorded_checks_are_reported_and_type_checked() {
    let Some(fx) = fixture(RAJ) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let b = bundle_copy(&fx, tmp.path());
    let mut m = meta(&b);
    m["input_checks"] = serde_json::json!([{
        "name": "external_loads.assignment", "status": "fail", "value": 2.0, "limit": 1.0,
        "unit": "force sets", "message": "two force sets on calcn_r"
    }]);
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let (code, s, text) = solve(&b, "");
    assert_eq!(code, 4, "{text}");
    let c = check(&s, "external_loads.assignment");
    assert_eq!(
        (c["status"].as_str(), c["source"].as_str()),
        (Some("fail"), Some("bundle"))
    );
    assert!(text.contains("external_loads.assignment"), "{text}");

    m["input_checks"][0]["status"] = "fine".into();
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let (code, _, text) = solve(&b, "");
    assert_eq!(code, 3, "{text}");
    assert!(
        text.contains("input_checks[0].status") && text.contains("meta.json"),
        "{text}"
    );
}
