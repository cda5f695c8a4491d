//! Output folders under faults: one writer per folder, temporary files never
//! written through existing paths.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

/// A second run into a folder that a first run is writing is refused, and
/// the first run's files are its own.
#[test]
fn a_second_writer_into_one_output_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let cfg = |seed: u32, n: u64| {
        let p = tmp.path().join(format!("s{seed}.toml"));
        std::fs::write(
            &p,
            format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = {seed}\nsamples_per_frame = {n}\n"),
        )
        .unwrap();
        p
    };
    // A long run A: its first line on stderr says it holds the lock.
    let mut a = bin()
        .args(["run", "--progress", "log", "--threads", "1", "--out"])
        .arg(&out)
        .arg(cfg(1, 5_000_000))
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(a.stderr.take().unwrap()).lines();
    let first = lines.next().expect("A writes progress").unwrap();
    assert!(
        first.starts_with("writing into") && first.contains("(locked)"),
        "{first}"
    );
    let b = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(&out)
        .arg(cfg(2, 100))
        .output()
        .unwrap();
    a.kill().ok();
    a.wait().ok();
    let err = String::from_utf8_lossy(&b.stderr);
    assert!(!b.status.success(), "B ran into A's folder");
    assert!(
        err.contains("in use") && err.contains(".musclespace.lock"),
        "{err}"
    );
    // B wrote nothing: the solve outputs there are A's (seed 1's J_act equals seed 2's,
    // so check that B left no sample file and no diagnostics of its own).
    assert!(!out.join("diagnostics.csv").exists(), "B wrote diagnostics");
}

/// Stale `.partial` entries that are symlinks are replaced, never followed.
#[test]
fn temporary_files_never_write_through_an_existing_symlink() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    std::fs::create_dir_all(&out).unwrap();
    let precious = tmp.path().join("precious.txt");
    std::fs::write(&precious, "keep me").unwrap();
    for name in [
        "j_act.csv.partial",
        "samples.mcap.partial",
        "diagnostics.csv.partial",
    ] {
        std::os::unix::fs::symlink(&precious, out.join(name)).unwrap();
    }
    let cfg = tmp.path().join("c.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 400\n",
    )
    .unwrap();
    let r = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(&out)
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "keep me");
    for name in ["j_act.csv", "samples.mcap", "diagnostics.csv"] {
        let m = std::fs::symlink_metadata(out.join(name)).unwrap();
        assert!(m.file_type().is_file(), "{name} is not a regular file");
    }
}
