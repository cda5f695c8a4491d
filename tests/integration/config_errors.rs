//! Config validation, in one file: every key out of range, unknown,
//! misspelt or unpaired is refused naming the file and the key, and a
//! config key error exits 2 from every command, wherever it is found: in
//! validation, in the checks before a run, or deep in the pipeline
//! (through the library, whose errors carry their kind).

use musclespace::config::LoadedConfig;
use musclespace::exit::Exit;
use std::path::Path;
use std::process::Command;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_musclespace"));
    c.args(["--progress", "none"]);
    c
}

const BASE: &str = "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n";
const SAMPLING: &str = "[sampling]\nseed = 1\nsamples_per_frame = 400\n";

/// Exit code and stderr of `args` with the config at `cfg`, output in `out`.
fn exit_of(args: &[&str], cfg: &Path, out: &Path) -> (Option<i32>, String) {
    let o = bin()
        .args(args)
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into())
}

/// Keys out of range, unknown, or naming a joint the inputs lack, each
/// found at a different stage, from `config check`, `solve`, `run` and
/// `calibrate`: exit 2 naming the key, and nothing written.
#[test]
fn a_config_key_error_exits_2_from_every_command() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("sampling.thin", format!("{BASE}{SAMPLING}thin = 0\n")),
        ("sampling.wakl", format!("{BASE}{SAMPLING}wakl = 1\n")),
        (
            "reduce.joints[0]",
            format!("{BASE}{SAMPLING}[reduce]\njoints = [\"elbow\"]\n"),
        ),
        (
            "joint_load.joints[0]",
            format!("{BASE}{SAMPLING}[joint_load]\njoints = [\"elbow\"]\n"),
        ),
        (
            "reduce.met_joint",
            format!("{BASE}{SAMPLING}[reduce]\njoints = [\"knee_r\"]\nmet_joint = \"hip_r\"\n"),
        ),
    ];
    for (i, (key, text)) in cases.iter().enumerate() {
        let cfg = tmp.path().join(format!("c{i}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let commands: [&[&str]; 4] = [
            &["config", "check"],
            &["solve"],
            &["run"],
            &["calibrate", "--joint", "knee_r", "--simulate", "10"],
        ];
        for args in commands {
            // `solve` does not read [sampling]: its errors are not solve's.
            if args == ["solve"] && key.starts_with("sampling.") {
                continue;
            }
            let out = tmp.path().join(format!("out{i}_{}", args[0]));
            let (code, err) = exit_of(args, &cfg, &out);
            assert_eq!(code, Some(Exit::Config as i32), "{args:?} {key}: {err}");
            assert!(
                err.contains(key),
                "{args:?}: the message names {key}: {err}"
            );
            assert!(!out.exists(), "{args:?} {key}: wrote {}", out.display());
        }
    }
}

/// The reducer contexts refuse a joint the inputs lack as a config key
/// error even when called past the checks `run` makes first (the library
/// path the Python package and campaigns take).
#[test]
fn pipeline_key_errors_keep_their_kind_through_the_library() {
    let tmp = tempfile::tempdir().unwrap();
    let good = LoadedConfig::from_str(
        &format!("{BASE}{SAMPLING}"),
        &tmp.path().join("g.toml"),
        tmp.path(),
    )
    .unwrap();
    let solved =
        musclespace::commands::solve::solve(&good, musclespace::progress::ProgressMode::None)
            .unwrap();
    for (key, extra) in [
        (
            "reduce.joints[1]",
            "[reduce]\njoints = [\"knee_r\", \"elbow\"]\n",
        ),
        (
            "reduce.met_joint",
            "[reduce]\njoints = [\"knee_r\"]\nmet_joint = \"ankle_r\"\n",
        ),
    ] {
        let path = tmp.path().join("b.toml");
        let bad =
            LoadedConfig::from_str(&format!("{BASE}{SAMPLING}{extra}"), &path, tmp.path()).unwrap();
        let rs = musclespace::pipeline::ReduceSpec::new(&bad);
        let err = musclespace::pipeline::reduce::contexts(&solved, &rs, &[0]).unwrap_err();
        assert_eq!(Exit::of_error(&err), Exit::Config, "{err:#}");
        let msg = format!("{err:#}");
        assert!(msg.contains(key) && msg.contains("b.toml"), "{msg}");
        // Context on the way up keeps the kind.
        let wrapped = err.context("reducing");
        assert_eq!(Exit::of_error(&wrapped), Exit::Config);
        assert!(
            format!("{wrapped:#}").starts_with("reducing: "),
            "{wrapped:#}"
        );
    }
}

/// A selection the config's keys make that the inputs cannot meet (a
/// frame window outside the trial, a pattern matching no muscle, an
/// unknown coordinate) is the config's to fix: exit 2 naming the key.
#[test]
fn a_selection_that_selects_nothing_exits_2() {
    let tmp = tempfile::tempdir().unwrap();
    let ex = "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n";
    for (i, (key, text)) in [
        ("frames.start_s", format!("{ex}[frames]\nstart_s = 50.0\n")),
        (
            "problem.muscles",
            format!("{ex}[problem]\nmuscles = [\"deltoid*\"]\n"),
        ),
        (
            "problem.coordinates[0]",
            format!("{ex}[problem]\ncoordinates = [\"elbow_flexion\"]\n"),
        ),
    ]
    .iter()
    .enumerate()
    {
        let cfg = tmp.path().join(format!("s{i}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let o = bin().args(["config", "check"]).arg(&cfg).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(Exit::Config as i32), "{key}: {err}");
        assert!(err.contains(key), "{key}: {err}");
    }
}

/// A run config given to `campaign plan` says that it is one (exit 2).
#[test]
fn a_run_config_given_to_campaign_plan_is_named_as_one() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("run.toml");
    std::fs::write(&cfg, format!("{BASE}{SAMPLING}")).unwrap();
    let out = tmp.path().join("c");
    let o = bin()
        .args(["campaign", "plan"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(Exit::Config as i32), "{err}");
    assert!(
        err.contains("looks like a run config") && err.contains("musclespace run"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Exit code and stderr of `config check` on `cfg`.
fn config_check(cfg: &Path) -> (Option<i32>, String) {
    let o = bin().args(["config", "check"]).arg(cfg).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn misspelt_config_key_names_the_key_path() {
    let tmp = tempfile::tempdir().unwrap();
    let err = musclespace::config::LoadedConfig::from_str(
        "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[problem]\nmusles = [\"*\"]\n",
        &tmp.path().join("c.toml"),
        tmp.path(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("c.toml") && err.contains("problem") && err.contains("musles"),
        "{err}"
    );
    let err = musclespace::config::LoadedConfig::from_str(
        "schema_version = 1\n[inputs]\nbuiltin = \"x\"\n[sampling]\nwalk = \"hit-and-runn\"\nsamples_per_frame = 1\nseed = 1\n",
        &tmp.path().join("c.toml"),
        tmp.path(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("sampling.walk"), "{err}");
}

/// Every numeric key with a bad value is a config error up front (exit 2),
/// naming the key and its valid range; `config check` says so too.
#[test]
fn every_bad_numeric_value_is_a_config_error_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: &[(&str, &str, &str)] = &[
        (
            "[sampling]\nseed = 1\nwalk = \"random-walk\"\nstep_size = 0.0\n",
            "",
            "sampling.step_size",
        ),
        (
            "[sampling]\nseed = 1\nwalk = \"random-walk\"\nstep_size = -0.1\n",
            "",
            "sampling.step_size",
        ),
        (
            "[sampling]\nseed = 1\nwalk = \"random-walk\"\nstep_size = nan\n",
            "",
            "sampling.step_size",
        ),
        (
            "[sampling]\nseed = 1\ntarget_acceptance = 2.0\n",
            "",
            "sampling.target_acceptance",
        ),
        (
            "[sampling]\nseed = 1\nstart_nudge = -1.0\n",
            "",
            "sampling.start_nudge",
        ),
        (
            "[sampling]\nseed = 1\nchains_per_frame = 100000000\nsamples_per_frame = 100000000\n",
            "",
            "sampling.chains_per_frame",
        ),
        (
            "[problem]\ncrossing_threshold_m = -1.0\n",
            "",
            "problem.crossing_threshold_m",
        ),
        (
            "[actuators]\nreserve_optimal_force = -1.0\n",
            "",
            "actuators.reserve_optimal_force",
        ),
        (
            "[actuators]\nreserve_control_bounds = [0.0, 0.0]\n",
            "",
            "actuators.reserve_control_bounds",
        ),
        ("[solver]\ntolerance = -1.0\n", "", "solver.tolerance"),
        (
            "[solver]\nmax_iterations = 0\n",
            "",
            "solver.max_iterations",
        ),
        (
            "[residuals]\noptimal_force = 0.0\n",
            "",
            "residuals.optimal_force",
        ),
        ("[reduce]\nforce_bins = 0\n", "", "reduce.force_bins"),
        ("[reduce]\nforce_max_bw = -1.0\n", "", "reduce.force_max_bw"),
        ("[reduce]\ncheckpoints = [0]\n", "", "reduce.checkpoints"),
        (
            "[reduce]\nmet_tolerance = -0.5\n",
            "",
            "reduce.met_tolerance",
        ),
        ("", "body_mass_kg = 0.0\n", "inputs.body_mass_kg"),
        ("", "body_mass_kg = -70.0\n", "inputs.body_mass_kg"),
    ];
    for (k, (tables, input_keys, key)) in cases.iter().enumerate() {
        let p = tmp.path().join(format!("c{k}.toml"));
        std::fs::write(
            &p,
            format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n{input_keys}{tables}"),
        )
        .unwrap();
        let out = bin().args(["config", "check"]).arg(&p).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "case {k} ({key}) exit {:?}: {err}",
            out.status.code()
        );
        assert!(
            err.contains(key),
            "case {k}: the message does not name {key}: {err}"
        );
        assert!(!err.contains("panicked"), "case {k}: {err}");
    }
}

#[test]
fn bad_tilt_weights_are_refused_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        (
            "tilt = { effort = 30, joint_load = { knee_r = -1 } }",
            "sampling.tilt.joint_load.knee_r",
        ),
        (
            "tilt = { effort = 30, joint_load = { knee_r = nan } }",
            "sampling.tilt.joint_load.knee_r",
        ),
        (
            "tilt = { effort = -2, joint_load = { knee_r = 1 } }",
            "sampling.tilt.effort",
        ),
        (
            "tilt = { effort = 30, joints = { knee_r = 1 } }",
            "sampling.tilt.joints",
        ),
        (
            "tilt = { effort = 30, joint_load = { knee_x = 1 } }",
            "sampling.tilt.joint_load.knee_x",
        ),
        ("tilt = \"strong\"", "sampling.tilt"),
        (
            "tilt = { joint_load = { knee_r = 1 } }\nwalk = \"exact-hmc\"",
            "sampling.tilt.effort",
        ),
        (
            "tilt = { effort = 1, joint_load = { knee_r = 1 } }\nwalk = \"billiard\"",
            "sampling.tilt",
        ),
    ];
    for (k, (tilt, key)) in cases.iter().enumerate() {
        let cfg = crate::two_term_tilt::config(tmp.path(), &format!("c{k}.toml"), tilt);
        let (code, err) = config_check(&cfg);
        assert_eq!(code, Some(2), "{tilt}: {err}");
        assert!(err.contains(&format!("'{key}'")), "{tilt}: {err}");
    }
    // The joint's name is listed among those the inputs have.
    let cfg = crate::two_term_tilt::config(tmp.path(), "x.toml", cases[4].0);
    assert!(config_check(&cfg).1.contains("knee_r, hip_r"));
}

#[test]
fn bad_warm_start_keys_are_refused_with_the_key() {
    for (extra, key, want) in [
        (
            "warm_start = { segment_frames = 0 }",
            "sampling.warm_start.segment_frames",
            "at least 1",
        ),
        (
            "warm_start = { margin = 0.0 }",
            "sampling.warm_start.margin",
            "0 < margin < 1",
        ),
        (
            "warm_start = { margin = 1.5 }",
            "sampling.warm_start.margin",
            "0 < margin < 1",
        ),
        (
            "burn_in = 100\nwarm_start = { burn_in = 200 }",
            "sampling.warm_start.burn_in",
            "at most sampling.burn_in (100)",
        ),
        (
            "start = \"metabolica\"\nwarm_start = {}",
            "sampling.warm_start",
            "metabolica",
        ),
        ("warm_start = { segments = 3 }", "segments", "unknown field"),
    ] {
        let text = format!("schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nwalk = \"coordinate-hit-and-run\"\nsamples_per_frame = 2000\nchains_per_frame = 3\nseed = 21\n{extra}\n");
        let err = LoadedConfig::from_str(&text, Path::new("w.toml"), Path::new("."))
            .and_then(|lc| lc.validate().map(|_| lc))
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains(key) && err.contains(want), "{extra}: {err}");
        assert!(err.contains("w.toml"), "{extra}: names the file: {err}");
    }
}

/// The OpenSim-files input has no joint-reaction maps: `config check`
/// refuses what needs them (exit 2, naming the key and the way out).
#[test]
fn opensim_files_input_refuses_joint_load_keys() {
    let tmp = tempfile::tempdir().unwrap();
    for (extra, key) in [
        ("[joint_load]\njoints = [\"knee_r\"]\n", "joint_load"),
        ("[reduce]\njoints = [\"knee_r\"]\n", "reduce.joints"),
    ] {
        let cfg = tmp.path().join("c.toml");
        std::fs::write(
            &cfg,
            format!("schema_version = 1\n[inputs]\nmodel = \"m.osim\"\ninverse_dynamics = \"id.sto\"\nmoment_arms = \"ma\"\n{extra}"),
        )
        .unwrap();
        let r = bin().args(["config", "check"]).arg(&cfg).output().unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&format!("key '{key}'")) && err.contains("inputs.bundle"),
            "{err}"
        );
    }
}
