//! The binary end to end: exit codes, files, messages.

use crate::closed_form::tiny_bundle;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

#[test]
fn template_prints_a_valid_config() {
    let out = bin().args(["config", "template"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text, musclespace::config::TEMPLATE);
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("t.toml");
    std::fs::write(&p, &text).unwrap();
    let check = bin().args(["config", "check"]).arg(&p).output().unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(String::from_utf8_lossy(&check.stdout).contains("18 muscles"));
}

#[test]
fn example_runs_and_writes_every_table() {
    let tmp = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["example", "--progress", "log", "--out"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "j_act.csv",
        "j_act_force_n.csv",
        "range_min.csv",
        "range_max.csv",
        "solve_summary.json",
        "diagnostics.csv",
    ] {
        assert!(tmp.path().join(f).is_file(), "{f} missing");
    }
    let diag = std::fs::read_to_string(tmp.path().join("diagnostics.csv")).unwrap();
    assert!(diag.starts_with(
        "frame,time,muscle,mean,mcse_mean,min,max,ess_bulk,ess_tail,rhat,acceptance,diag_stride,frame_max_residual,frame_max_bound_violation,status,walk,stop,frame_draws,stop_rounds,stop_criteria,stop_last_muscles,frame_mean_j,frame_mean_distance_j_act\n"
    ));
    // 51 frames × 24 actuators + header.
    assert_eq!(diag.lines().count(), 51 * 24 + 1);
    // The defaults converge, and the last line says so; `auto` names the
    // walk it chose (billiard: every frame has d >= 2).
    assert!(
        diag.lines()
            .skip(1)
            .all(|l| l.contains(",sampled,billiard,fixed,")),
        "a frame did not converge, or auto did not run the billiard walk"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or("");
    assert!(
        last.starts_with("converged on all 51 sampled frames"),
        "{last}"
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("sample: 51/51 frames"),
        "log-line progress"
    );
    // The default checkpoints lie within the default draws: every prefix of
    // the convergence table is complete, the last is all of a frame's draws,
    // and the verdict has a change to report for every muscle.
    let conv = std::fs::read_to_string(tmp.path().join("reduced/convergence.csv")).unwrap();
    let header: Vec<&str> = conv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (n_col, draws_col, complete_col) = (col("checkpoint_n"), col("n_draws"), col("complete"));
    let mut sizes = std::collections::BTreeSet::new();
    for line in conv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[complete_col], "1", "{line}");
        assert_eq!(
            f[draws_col], f[n_col],
            "a complete prefix holds N draws: {line}"
        );
        sizes.insert(f[n_col].parse::<u64>().unwrap());
    }
    assert!(sizes.len() >= 2, "{sizes:?}");
    assert_eq!(sizes.last(), Some(&20000));
    let verdict =
        std::fs::read_to_string(tmp.path().join("reduced/convergence_verdict.csv")).unwrap();
    for line in verdict.lines().skip(1) {
        let change: f64 = line.split(',').nth(1).unwrap().parse().unwrap();
        assert!(change.is_finite(), "{line}");
    }
}

#[test]
fn exit_codes_for_bad_config_and_infeasible_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        "schema_version = 1\n[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nstrde = 2\n",
    )
    .unwrap();
    let out = bin().args(["solve"]).arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("strde"), "{err}");

    tiny_bundle(
        &tmp.path().join("b"),
        &[0.05, 0.04],
        &[1000.0, 1000.0],
        &[30.0, 150.0],
    );
    let cfg = tmp.path().join("b/c.toml");
    std::fs::write(
        &cfg,
        "schema_version = 1\n[inputs]\nbundle = \".\"\n[actuators]\nreserves = \"none\"\n",
    )
    .unwrap();
    let out = bin()
        .args(["solve", "--out"])
        .arg(tmp.path().join("o"))
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(4), "partial result");
    assert!(String::from_utf8_lossy(&out.stderr).contains("infeasible"));
    assert!(
        tmp.path().join("o/j_act.csv").is_file(),
        "results of the good frames are written"
    );

    let missing = tmp.path().join("m.toml");
    std::fs::write(
        &missing,
        "schema_version = 1\n[inputs]\nbundle = \"nowhere\"\n",
    )
    .unwrap();
    let out = bin().args(["solve"]).arg(&missing).output().unwrap();
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
}
