//! `sampling.tilt = { effort = β, joint_load = { joint = γ } }`: a zero load
//! weight is the effort tilt draw for draw, a positive one lowers the joint's
//! load where the draws sit (and the run reports each term's mean), and bad
//! weights or inputs without what the term needs are refused naming the key.

use musclespace::stream::SampleReader;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// The built-in example over its first 0.3 s, 600 draws per frame, with
/// `tilt` as the `[sampling]` line.
pub(crate) fn config(dir: &Path, name: &str, tilt: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.92\n\
             [sampling]\nseed = 7\nsamples_per_frame = 600\n{tilt}\n"
        ),
    )
    .unwrap();
    p
}

fn run(cfg: &Path, out: &Path) -> String {
    let o = bin()
        .args(["run", "--progress", "none"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    // Exit 4 (not converged at this draw count) still writes everything.
    assert!(
        matches!(o.status.code(), Some(0 | 4)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn draws(out: &Path) -> Vec<Vec<u64>> {
    let r = SampleReader::open(&out.join("samples.mcap")).unwrap();
    r.frames()
        .into_iter()
        .map(|f| {
            r.frame_batches(f)
                .unwrap()
                .iter()
                .flat_map(|b| b.samples.iter().map(|v| v.to_bits()))
                .collect()
        })
        .collect()
}

/// `diagnostics.csv` rows as maps (one row per frame and actuator).
fn diagnostics(out: &Path) -> Vec<std::collections::HashMap<String, String>> {
    crate::calibrate::csv_rows(&out.join("diagnostics.csv"))
}

/// One value per frame of a per-frame column.
fn per_frame(rows: &[std::collections::HashMap<String, String>], col: &str) -> Vec<f64> {
    let mut seen = std::collections::BTreeMap::new();
    for r in rows {
        seen.insert(
            r["frame"].parse::<usize>().unwrap(),
            r[col].parse::<f64>().unwrap(),
        );
    }
    seen.into_values().collect()
}

#[test]
fn zero_joint_load_weight_is_the_effort_tilt_draw_for_draw() {
    let tmp = tempfile::tempdir().unwrap();
    let effort = config(tmp.path(), "effort.toml", "tilt = 30");
    let zero = config(
        tmp.path(),
        "zero.toml",
        "tilt = { effort = 30, joint_load = { knee_r = 0.0 } }",
    );
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    run(&effort, &a);
    run(&zero, &b);
    let (da, db) = (draws(&a), draws(&b));
    assert!(!da.is_empty() && da.iter().all(|f| !f.is_empty()));
    assert_eq!(da, db, "the draws differ");
    // The effort-only run's tables carry no load column; the zero-weight
    // run reports the term's mean all the same.
    let (ra, rb) = (diagnostics(&a), diagnostics(&b));
    assert!(!ra[0].contains_key("frame_mean_load_sq_bw2_knee_r"));
    assert!(per_frame(&rb, "frame_mean_load_sq_bw2_knee_r")
        .iter()
        .all(|v| *v > 0.0));
    assert_eq!(
        per_frame(&ra, "frame_mean_j"),
        per_frame(&rb, "frame_mean_j")
    );
}

/// γ = 5 on the knee lowers the mean (‖F_knee‖/BW)² on every frame (against
/// γ = 0, same seed); both terms' means are reported.
/// Measured over the whole cycle at 2000 draws per frame: the load term's
/// mean over frames falls from 7.18 to 4.41 (−39 %), far outside the
/// draws' Monte Carlo error (a few %).
#[test]
fn joint_load_weight_lowers_the_joint_load_and_reports_both_terms() {
    let tmp = tempfile::tempdir().unwrap();
    let zero = config(
        tmp.path(),
        "zero.toml",
        "tilt = { effort = 30, joint_load = { knee_r = 0 } }",
    );
    let five = config(
        tmp.path(),
        "five.toml",
        "tilt = { effort = 30, joint_load = { knee_r = 5 } }",
    );
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    run(&zero, &a);
    let stdout = run(&five, &b);
    assert!(stdout.contains("mean (|F_knee_r|/BW)^2="), "{stdout}");
    assert!(stdout.contains("mean J="), "{stdout}");
    let (ra, rb) = (diagnostics(&a), diagnostics(&b));
    let col = "frame_mean_load_sq_bw2_knee_r";
    let (la, lb) = (per_frame(&ra, col), per_frame(&rb, col));
    assert!(!la.is_empty());
    for (f, (x, y)) in la.iter().zip(&lb).enumerate() {
        assert!(
            *y < 0.9 * x,
            "frame {f}: load term {y} at gamma 5 vs {x} at 0"
        );
    }
    assert!(per_frame(&rb, "frame_mean_j")
        .iter()
        .all(|j| j.is_finite() && *j > 0.0));
}

/// The exit code and stderr of `musclespace config check CONFIG`.
fn check(cfg: &Path) -> (Option<i32>, String) {
    let o = bin().args(["config", "check"]).arg(cfg).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A copy of the built-in example's bundle with `edit` applied, and a
/// config tilting its knee.
fn edited_bundle(dir: &Path, edit: impl Fn(&Path)) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gait10dof18musc_walk");
    let b = dir.join("bundle");
    crate::fixtures::copy_dir(&src, &b, |_| true);
    edit(&b);
    let cfg = dir.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "[inputs]\nbundle = \"{}\"\n[sampling]\nseed = 1\ntilt = {{ effort = 3, joint_load = {{ knee_r = 1 }} }}\n",
            b.display()
        ),
    )
    .unwrap();
    cfg
}

#[test]
fn a_joint_load_term_needs_reaction_maps_and_the_body_weight() {
    let tmp = tempfile::tempdir().unwrap();
    let no_maps = edited_bundle(&tmp.path().join("a"), |b| {
        std::fs::remove_file(b.join("reaction_G.npy")).unwrap();
        std::fs::remove_file(b.join("reaction_f0.npy")).unwrap();
    });
    let (code, err) = check(&no_maps);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("'sampling.tilt.joint_load.knee_r'") && err.contains("no joint-reaction maps"),
        "{err}"
    );
    let no_mass = edited_bundle(&tmp.path().join("b"), |b| {
        let p = b.join("meta.json");
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("body_mass_kg");
        std::fs::write(&p, v.to_string()).unwrap();
    });
    let (code, err) = check(&no_mass);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("body_mass_kg"), "{err}");
    // `run` refuses it too, before writing any table.
    let out = tmp.path().join("out");
    let o = bin()
        .arg("run")
        .arg(&no_mass)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(!out.join("j_act.csv").exists());
    // OpenSim's own files carry no maps: refused from the config alone.
    let model = tmp.path().join("m.toml");
    std::fs::write(
        &model,
        "[inputs]\nmodel = \"m.osim\"\ninverse_dynamics = \"id.sto\"\nmoment_arms = \"ma\"\n\
         [sampling]\nseed = 1\ntilt = { effort = 3, joint_load = { knee_r = 1 } }\n",
    )
    .unwrap();
    let (code, err) = check(&model);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("'sampling.tilt.joint_load'"), "{err}");
}
