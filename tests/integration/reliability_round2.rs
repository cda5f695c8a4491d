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
