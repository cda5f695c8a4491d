//! A config key error exits 2 from every command, wherever it is found:
//! in validation, in the checks before a run, or deep in the pipeline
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
