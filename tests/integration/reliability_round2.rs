//! Reliability round 2: one test per item of the probe (duplicate shard
//! runs are in `campaign.rs`, `item01_…`). Each runs the command a user
//! would and checks the exit status and what was (not) written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// A config on the built-in example with `extra` appended.
fn example_config(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n{extra}"),
    )
    .unwrap();
    p
}

fn run(cfg: &Path, out: &Path) -> Output {
    bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(out)
        .arg(cfg)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Item 4: two draws in one chain are not "converged": the frames say
/// `not_converged`, the last line says NOT converged and why (exit 0, as
/// for any unconverged run: README "Exit codes"); fewer
/// draws than chains is refused before anything is written (exit 2).
#[test]
fn item04_one_or_two_draws_never_converge() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = example_config(
        tmp.path(),
        "two",
        "[frames]\nstride = 25\n[sampling]\nseed = 1\nsamples_per_frame = 2\nchains_per_frame = 1\n",
    );
    let out = tmp.path().join("o");
    let o = run(&cfg, &out);
    let all = text(&o);
    assert_eq!(o.status.code(), Some(0), "{all}");
    assert!(
        all.contains("NOT converged on 3 of 3 sampled frames"),
        "{all}"
    );
    assert!(all.contains("fewer than 4 draws per chain"), "{all}");
    let diag = std::fs::read_to_string(out.join("diagnostics.csv")).unwrap();
    let header: Vec<&str> = diag.lines().next().unwrap().split(',').collect();
    let status = header.iter().position(|&h| h == "status").unwrap();
    let rows: Vec<&str> = diag.lines().skip(1).collect();
    assert!(!rows.is_empty());
    for r in rows {
        assert_eq!(r.split(',').nth(status), Some("not_converged"), "{r}");
    }

    let cfg = example_config(
        tmp.path(),
        "fewer",
        "[sampling]\nseed = 1\nsamples_per_frame = 3\nchains_per_frame = 4\n",
    );
    let out = tmp.path().join("o2");
    let o = run(&cfg, &out);
    let all = text(&o);
    assert_eq!(o.status.code(), Some(2), "{all}");
    assert!(all.contains("sampling.samples_per_frame"), "{all}");
    assert!(!out.join("diagnostics.csv").exists());
    let check = bin().args(["config", "check"]).arg(&cfg).output().unwrap();
    assert_eq!(check.status.code(), Some(2), "{}", text(&check));
}

fn config_check(cfg: &Path) -> Output {
    bin().args(["config", "check"]).arg(cfg).output().unwrap()
}

/// Item 9: activation bounds outside [0, 1] and a bounds list of three
/// numbers are refused by `config check` and `run`, naming the key.
#[test]
fn item09_muscle_bounds_outside_zero_one_or_not_a_pair_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, bounds, says) in [
        ("wide", "[-1.0, 2.0]", "leaves [0, 1]"),
        ("above", "[0.0, 1.5]", "leaves [0, 1]"),
        ("three", "[0.0, 0.5, 1.0]", "two numbers; got 3"),
        ("one", "[0.5]", "two numbers; got 1"),
    ] {
        let cfg = example_config(
            tmp.path(),
            name,
            &format!("[actuators]\nmuscle_bounds = {bounds}\n[sampling]\nseed = 1\n"),
        );
        for o in [config_check(&cfg), run(&cfg, &tmp.path().join(name))] {
            let all = text(&o);
            assert_eq!(o.status.code(), Some(2), "{name}: {all}");
            assert!(
                all.contains("actuators.muscle_bounds") && all.contains(says),
                "{name}: {all}"
            );
        }
        assert!(!tmp.path().join(name).join("diagnostics.csv").exists());
    }
    let cfg = example_config(
        tmp.path(),
        "reserve",
        "[actuators]\nreserve_control_bounds = [-1.0, 0.0, 1.0]\n[sampling]\nseed = 1\n",
    );
    let o = config_check(&cfg);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("actuators.reserve_control_bounds"));
}

/// `config check` on the example with `reduce.measured = file` (`unit`).
fn check_measured(dir: &Path, name: &str, body: &str, unit: &str) -> Output {
    let file = dir.join(name);
    std::fs::write(&file, body).unwrap();
    measured_config_check(dir, &file, unit)
}

fn measured_config_check(dir: &Path, file: &Path, unit: &str) -> Output {
    let stem = file
        .file_name()
        .unwrap()
        .to_string_lossy()
        .replace('.', "_");
    let cfg = example_config(
        dir,
        &format!("m_{stem}"),
        &format!(
            "[sampling]\nseed = 1\n[reduce]\nmeasured = \"{}\"\nmeasured_unit = \"{unit}\"\n",
            file.display()
        ),
    );
    config_check(&cfg)
}

/// Item 8: the measured-force reader needs a header, one force column (the
/// only one or one named `force`), magnitudes >= 0 and a plausible unit;
/// each refusal is exit 3 naming the file. The example's body weight is
/// 712 N, its knee forces 1-4 BW.
#[test]
fn item08_the_measured_force_reader_refuses_what_it_cannot_read_as_a_force() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (name, body, unit, says) in [
        (
            "headerless.csv",
            "0.6,1500\n1.0,1800\n1.5,1400\n",
            "N",
            "not a header",
        ),
        (
            "components.csv",
            "time,fx,fy,fz\n0.6,-300,1500,20\n1.9,-200,1400,10\n",
            "N",
            "which is the force magnitude",
        ),
        (
            "notime.csv",
            "frame,force\n0,1500\n1,1400\n",
            "N",
            "not time",
        ),
        (
            "negative.csv",
            "time,force\n0.6,1500\n1.0,-37.97\n1.9,1400\n",
            "N",
            "is negative",
        ),
        (
            "newtons_as_bw.csv",
            "time,force\n0.6,2000\n1.9,1800\n",
            "BW",
            "is it in N",
        ),
        (
            "bw_as_newtons.csv",
            "time,force\n0.6,2.5\n1.9,1.8\n",
            "N",
            "is it in BW",
        ),
        (
            "named_n_as_bw.csv",
            "time,force_n\n0.6,2.5\n1.9,1.8\n",
            "BW",
            "named in N",
        ),
    ] {
        let o = check_measured(d, name, body, unit);
        let all = text(&o);
        assert_eq!(o.status.code(), Some(3), "{name}: {all}");
        assert!(all.contains(name) && all.contains(says), "{name}: {all}");
    }
    for (name, body, unit) in [
        ("plain.csv", "time,force\n0.6,1500\n1.9,1400\n", "N"),
        (
            "named.csv",
            "time,fx,force\n0.6,-300,1500\n1.9,-200,1400\n",
            "N",
        ),
        ("in_bw.csv", "time,force_bw\n0.6,2.1\n1.9,1.9\n", "BW"),
    ] {
        let o = check_measured(d, name, body, unit);
        assert_eq!(o.status.code(), Some(0), "{name}: {}", text(&o));
    }
    // An OpenSim JointReaction file: signed components of every joint.
    let Some(fx) = crate::fixtures::fixture("gait10dof18musc_walk") else {
        return;
    };
    let jr = fx.join("opensim/jr_JointReaction_ReactionLoads.sto");
    let o = measured_config_check(d, &jr, "N");
    let all = text(&o);
    assert_eq!(o.status.code(), Some(3), "{all}");
    assert!(all.contains("which is the force magnitude"), "{all}");
}

/// Item 11: what `run` would refuse after writing its solve outputs,
/// `config check` refuses too, and `run` refuses it before `--out` exists.
#[test]
fn item11_config_check_runs_every_check_run_would() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (name, extra, code, says) in [
        (
            "missing",
            "[reduce]\nmeasured = \"nowhere.csv\"\n",
            3,
            "nowhere.csv",
        ),
        (
            "joint",
            "[reduce]\njoints = [\"knee_r\", \"knee_x\"]\n",
            2,
            "reduce.joints[1]",
        ),
        (
            "met",
            "[reduce]\njoints = [\"knee_r\"]\nmet_joint = \"hip_r\"\n",
            2,
            "reduce.met_joint",
        ),
        (
            "jl",
            "[joint_load]\njoints = [\"knee_q\"]\n",
            2,
            "joint_load.joints[0]",
        ),
        (
            "report",
            "[joint_load]\njoints = [\"knee_r\"]\nreport = [\"hip_z\"]\n",
            2,
            "joint_load.report[0]",
        ),
    ] {
        let cfg = example_config(d, name, &format!("[sampling]\nseed = 1\n{extra}"));
        let out = d.join(format!("out_{name}"));
        for o in [config_check(&cfg), run(&cfg, &out)] {
            let all = text(&o);
            assert_eq!(o.status.code(), Some(code), "{name}: {all}");
            assert!(all.contains(says), "{name}: {all}");
        }
        assert!(!out.exists(), "{name}: run created {}", out.display());
    }
}

/// Item 12: files are created with the umask's mode (0644 under 022, 0600
/// under 077), tables and `samples.mcap` alike.
#[cfg(unix)]
#[test]
fn item12_files_are_created_with_the_umask_mode() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let cfg = example_config(
        tmp.path(),
        "modes",
        "[frames]\nstride = 25\n[sampling]\nseed = 1\nsamples_per_frame = 400\n",
    );
    for (umask, want) in [("022", 0o644), ("077", 0o600)] {
        let out = tmp.path().join(format!("o{umask}"));
        let o = Command::new("sh")
            .arg("-c")
            .arg(format!(
                "umask {umask} && exec \"$0\" run --progress none --out \"$1\" \"$2\""
            ))
            .arg(env!("CARGO_BIN_EXE_musclespace"))
            .arg(&out)
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let mut seen = 0;
        let mut dirs = vec![out.clone()];
        while let Some(dir) = dirs.pop() {
            for e in std::fs::read_dir(&dir).unwrap() {
                let e = e.unwrap();
                if e.file_type().unwrap().is_dir() {
                    dirs.push(e.path());
                    continue;
                }
                let mode = e.metadata().unwrap().permissions().mode() & 0o777;
                assert_eq!(
                    mode,
                    want,
                    "umask {umask}: {:?} has mode {mode:o}",
                    e.path()
                );
                seen += 1;
            }
        }
        assert!(out.join("samples.mcap").exists() && out.join("diagnostics.csv").exists());
        assert!(seen > 10, "{seen} files");
    }
}

/// Item 3: `reduce` refuses sample files of different runs even when their
/// frames are disjoint (exit 3, naming the file), and still merges shards of
/// one run by frames (configs equal but for `[frames]`).
#[test]
fn item03_reduce_refuses_files_of_different_runs_whatever_their_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let sampling = "[sampling]\nseed = 3\nsamples_per_frame = 400\n";
    let early = example_config(
        d,
        "early",
        &format!("[frames]\nstride = 25\nend_s = 1.0\n{sampling}"),
    );
    let late = example_config(
        d,
        "late",
        &format!("[frames]\nstride = 25\nstart_s = 1.2\n{sampling}"),
    );
    let other = example_config(
        d,
        "other",
        &format!("[frames]\nstride = 25\nstart_s = 1.2\n{sampling}radius = 0.1\n"),
    );
    for (cfg, out) in [(&early, "early"), (&late, "late"), (&other, "other")] {
        let o = run(cfg, &d.join(out));
        assert!(o.status.success(), "{}", text(&o));
    }
    let reduce = |a: &str, b: &str, out: &str| {
        bin()
            .args(["reduce", "--progress", "none"])
            .arg(d.join(a).join("samples.mcap"))
            .arg(d.join(b).join("samples.mcap"))
            .arg("--out")
            .arg(d.join(out))
            .output()
            .unwrap()
    };
    let o = reduce("early", "other", "mixed");
    let all = text(&o);
    assert_eq!(o.status.code(), Some(3), "{all}");
    assert!(
        all.contains("other/samples.mcap") && all.contains("another run"),
        "{all}"
    );
    assert!(!d.join("mixed/reduced").exists());
    let o = reduce("early", "late", "shards");
    assert!(o.status.success(), "{}", text(&o));
}

/// A copy of the built-in example's bundle with `meta.json` edited.
fn edited_bundle(dir: &Path, name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gait10dof18musc_walk");
    let b = dir.join(name);
    std::fs::create_dir_all(&b).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, b.join(p.file_name().unwrap())).unwrap();
    }
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(b.join("meta.json")).unwrap()).unwrap();
    edit(&mut meta);
    std::fs::write(b.join("meta.json"), serde_json::to_vec(&meta).unwrap()).unwrap();
    b
}

fn bundle_check(dir: &Path, bundle: &Path) -> Output {
    let cfg = dir.join(format!(
        "{}.toml",
        bundle.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(
        &cfg,
        format!(
            "[inputs]\nbundle = \"{}\"\n[sampling]\nseed = 1\n",
            bundle.display()
        ),
    )
    .unwrap();
    config_check(&cfg)
}

/// Item 6: every `meta.json` key the engine reads is type-checked (exit 3
/// naming the key), names are unique and CSV-safe, and joint maps are both
/// there or refused.
#[test]
fn item06_bundle_metadata_of_the_wrong_type_is_refused_naming_the_key() {
    use serde_json::json;
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "root_ints",
            Box::new(|m| m["coord_is_root"] = json!([1, 1, 1, 0, 0, 0, 0, 0, 0, 0])),
            "coord_is_root",
        ),
        (
            "root_strings",
            Box::new(|m| {
                m["coord_is_root"] = json!([
                    "true", "true", "true", "false", "false", "false", "false", "false", "false",
                    "false"
                ])
            }),
            "coord_is_root",
        ),
        (
            "lower_string",
            Box::new(|m| {
                m["static_optimization"]["reserves"]["activation_lower_bound"] = json!("0")
            }),
            "activation_lower_bound",
        ),
        (
            "lower_null",
            Box::new(|m| {
                m["static_optimization"]["reserves"]["activation_lower_bound"] = json!(null)
            }),
            "activation_lower_bound",
        ),
        (
            "lower_entry",
            Box::new(|m| {
                m["static_optimization"]["reserves"]["activation_lower_bound"][3] = json!("0.1")
            }),
            "activation_lower_bound'[3]",
        ),
        (
            "comma",
            Box::new(|m| m["muscle_names"][0] = json!("hamstrings,r")),
            "muscle_names'[0]",
        ),
        (
            "newline",
            Box::new(|m| m["muscle_names"][2] = json!("glut\nmax_r")),
            "muscle_names'[2]",
        ),
        (
            "joints_twice",
            Box::new(|m| m["joints"][3]["joint"] = json!("knee_r")),
            "'knee_r' appears twice",
        ),
        (
            "joint_unnamed",
            Box::new(|m| m["joints"][1] = json!({"child_body": "femur_r"})),
            "joints'[1].joint",
        ),
    ];
    for (name, edit, says) in cases {
        let b = edited_bundle(d, name, edit);
        let o = bundle_check(d, &b);
        let all = text(&o);
        assert_eq!(o.status.code(), Some(3), "{name}: {all}");
        assert!(
            all.contains("meta.json") && all.contains(says),
            "{name}: {all}"
        );
    }
    let b = edited_bundle(d, "no_f0", |_| {});
    std::fs::remove_file(b.join("reaction_f0.npy")).unwrap();
    let o = bundle_check(d, &b);
    let all = text(&o);
    assert_eq!(o.status.code(), Some(3), "{all}");
    assert!(
        all.contains("reaction_f0.npy") && all.contains("missing"),
        "{all}"
    );
    let b = edited_bundle(d, "unchanged", |_| {});
    let o = bundle_check(d, &b);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
}

/// Item 14: empty muscle or coordinate lists, a coordinate listed twice and
/// an impossible body mass are refused by `config check` naming the key
/// (exit 2); a campaign grid listing a seed twice is refused at plan time.
#[test]
fn item14_empty_or_repeated_selections_and_impossible_masses_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (name, extra, key) in [
        ("no_muscles", "[problem]\nmuscles = []\n", "problem.muscles"),
        (
            "no_coords",
            "[problem]\ncoordinates = []\n",
            "problem.coordinates",
        ),
        (
            "twice",
            "[problem]\ncoordinates = [\"knee_angle_r\", \"hip_flexion_r\", \"knee_angle_r\"]\n",
            "problem.coordinates[2]",
        ),
    ] {
        let cfg = example_config(d, name, &format!("{extra}[sampling]\nseed = 1\n"));
        let o = config_check(&cfg);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", text(&o));
        assert!(text(&o).contains(key), "{name}: {}", text(&o));
    }
    let cfg = d.join("mass.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbundle = \"bundle\"\nbody_mass_kg = 1e308\n[sampling]\nseed = 1\n",
    )
    .unwrap();
    let o = config_check(&cfg);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("inputs.body_mass_kg"), "{}", text(&o));

    let file = d.join("twice.toml");
    std::fs::write(
        &file,
        "schema_version = 1\n[[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [shards]\nframes = 10\nchains = 2\n[grid]\nseed = [1, 1]\n[run.sampling]\nsamples_per_frame = 400\n",
    )
    .unwrap();
    let o = bin()
        .args(["campaign", "plan"])
        .arg(&file)
        .arg("--out")
        .arg(d.join("c"))
        .args(["--no-calibrate"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("grid.seed") && text(&o).contains("twice"),
        "{}",
        text(&o)
    );
}

/// Item 10: `calibrate` owns its `--out` as `run` does: it refuses a folder
/// it did not write (a user's `calibration.csv`, a run's folder) unless
/// `--force` replaces a musclespace folder, and refuses non-finite or
/// absurd weights as config errors (exit 2) without writing anything.
#[test]
fn item10_calibrate_owns_its_output_folder_and_refuses_bad_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let cfg = example_config(
        d,
        "cal",
        "[frames]\nstride = 25\n[sampling]\nseed = 1\nsamples_per_frame = 400\n",
    );
    let meas = d.join("m.csv");
    std::fs::write(&meas, "time,force\n0.5,1500\n2.0,1500\n").unwrap();
    let calibrate = |out: &Path, extra: &[&str], force: bool| {
        let mut c = bin();
        if force {
            c.arg("--force");
        }
        c.args(["calibrate", "--joint", "knee_r", "--measured"])
            .arg(&meas)
            .args(extra)
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    // A user's own table is never written over.
    let mine = d.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("calibration.csv"), "my numbers\n").unwrap();
    let betas = ["--betas", "0,10"];
    for force in [false, true] {
        let o = calibrate(&mine, &betas, force);
        assert!(!o.status.success(), "{}", text(&o));
        assert!(text(&o).contains("run.json"), "{}", text(&o));
    }
    assert_eq!(
        std::fs::read_to_string(mine.join("calibration.csv")).unwrap(),
        "my numbers\n"
    );
    // A run's folder: refused, its files untouched; --force replaces it whole.
    let runs = d.join("run");
    assert!(run(&cfg, &runs).status.success());
    let diag = std::fs::read(runs.join("diagnostics.csv")).unwrap();
    let o = calibrate(&runs, &betas, false);
    assert!(
        !o.status.success() && text(&o).contains("--force"),
        "{}",
        text(&o)
    );
    assert_eq!(std::fs::read(runs.join("diagnostics.csv")).unwrap(), diag);
    assert!(!runs.join("calibration.csv").exists());
    let o = calibrate(&runs, &betas, true);
    assert!(o.status.success(), "{}", text(&o));
    let manifest = std::fs::read_to_string(runs.join("run.json")).unwrap();
    assert!(
        manifest.contains("\"calibrate\"") && manifest.contains("complete"),
        "{manifest}"
    );
    assert!(
        !runs.join("diagnostics.csv").exists(),
        "the run's files survived --force"
    );
    // Bad weights: exit 2, nothing written.
    for v in ["nan", "1e300", "inf"] {
        let out = d.join(format!("sim{v}"));
        let o = bin()
            .args(["calibrate", "--joint", "knee_r", "--simulate", v])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{v}: {}", text(&o));
        assert!(
            text(&o).contains("--simulate must be a finite weight"),
            "{v}: {}",
            text(&o)
        );
        assert!(!out.exists() || std::fs::read_dir(&out).unwrap().count() == 0);
    }
    let o = calibrate(&d.join("nanbeta"), &["--betas", "0,nan"], false);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--betas must be finite"), "{}", text(&o));
    assert!(!d.join("nanbeta/calibration.csv").exists());
}

/// Item 13's command-line side: a thread count past the cap (the Python
/// package's `threads=10**6` hung spawning OS threads) is refused at once,
/// `--threads` and `sampling.threads` alike (exit 2).
#[test]
fn item13_absurd_thread_counts_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = example_config(tmp.path(), "t", "[sampling]\nseed = 1\n");
    let o = bin()
        .args(["--threads", "1000000", "config", "check"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--threads 1000000"), "{}", text(&o));
    let cfg = example_config(tmp.path(), "u", "[sampling]\nseed = 1\nthreads = 1000000\n");
    let o = config_check(&cfg);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("sampling.threads"), "{}", text(&o));
}

/// Item 14, the last part: a campaign file may leave `schema_version` out,
/// as a run config may (absent: this build's schema); a wrong one is still
/// refused naming the key.
#[test]
fn item14_campaign_files_need_no_schema_version_like_run_configs() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let body = "[[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
                [shards]\nframes = 10\nchains = 2\n[run.sampling]\nseed = 1\nsamples_per_frame = 400\n";
    let plan = |name: &str, text: &str| {
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        bin()
            .args(["campaign", "plan"])
            .arg(&file)
            .arg("--out")
            .arg(d.join(name))
            .arg("--no-calibrate")
            .output()
            .unwrap()
    };
    let o = plan("plain", body);
    assert!(o.status.success(), "{}", text(&o));
    let o = plan("wrong", &format!("schema_version = 7\n{body}"));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("schema_version"), "{}", text(&o));
}

/// Found by this round's own probe: a measured-force CSV saved by a
/// spreadsheet (a UTF-8 byte-order mark before the header, CRLF line ends)
/// reads like a plain one; excluding every muscle names the two keys.
#[test]
fn probe_spreadsheet_csvs_read_and_an_empty_muscle_selection_names_its_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let o = check_measured(
        d,
        "bom.csv",
        "\u{feff}time,force\r\n0.6,1500\r\n1.9,1400\r\n",
        "N",
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let cfg = example_config(
        d,
        "none",
        "[problem]\nexclude = [\"*\"]\n[sampling]\nseed = 1\n",
    );
    let o = config_check(&cfg);
    // The config's keys select nothing: a config error (exit 2).
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("problem.muscles") && text(&o).contains("problem.exclude"),
        "{}",
        text(&o)
    );
}

/// Found by the probe: a thin or burn-in so large that the run would never
/// end (after writing its solve outputs) is refused by `config check` and
/// `run`, naming the key (exit 2).
#[test]
fn probe_step_counts_a_run_cannot_take_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (name, extra, key) in [
        ("thin", "thin = 18446744073709551615\n", "sampling.thin"),
        ("burn", "burn_in = 9000000000000000\n", "sampling.burn_in"),
    ] {
        let cfg = example_config(d, name, &format!("[sampling]\nseed = 1\n{extra}"));
        let out = d.join(format!("o{name}"));
        for o in [config_check(&cfg), run(&cfg, &out)] {
            assert_eq!(o.status.code(), Some(2), "{name}: {}", text(&o));
            assert!(text(&o).contains(key), "{name}: {}", text(&o));
        }
        assert!(!out.exists());
    }
}
