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
            // No stored samples: A is long without needing disk for them (the
            // run's size check would refuse a 5e6-draw sample file on a small disk).
            format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = {seed}\nsamples_per_frame = {n}\n[output]\nstore_samples = false\n"),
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
    // A was killed: its folder says the run is partial.
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(m["status"], "partial");
}

/// Stale `.partial` entries that are symlinks are replaced, never followed.
#[test]
fn temporary_files_never_write_through_an_existing_symlink() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let cfg = tmp.path().join("c.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 400\n",
    )
    .unwrap();
    // A first run makes the folder a run's own; the symlinks are planted after it.
    let first = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(&out)
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(first.status.success());
    let precious = tmp.path().join("precious.txt");
    std::fs::write(&precious, "keep me").unwrap();
    for name in [
        "j_act.csv.partial",
        "samples.mcap.partial",
        "diagnostics.csv.partial",
    ] {
        std::os::unix::fs::symlink(&precious, out.join(name)).unwrap();
    }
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

/// A chain that never moves (a random-walk step far larger than the
/// polytope) is a status with no ESS, never "ESS = N, converged".
#[test]
fn a_chain_that_never_moves_is_stuck_not_converged() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("c.toml");
    std::fs::write(
        &p,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.65\n[sampling]\nseed = 1\nwalk = \"random-walk\"\nstep_size = 1000.0\nsamples_per_frame = 400\n",
    )
    .unwrap();
    let out = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("o"))
        .arg(&p)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let diag = std::fs::read_to_string(tmp.path().join("o/diagnostics.csv")).unwrap();
    for line in diag.lines().skip(1) {
        assert!(line.contains(",stuck,random-walk,fixed,400,1,"), "{line}");
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(
            (f[7], f[8], f[9]),
            ("NaN", "NaN", "NaN"),
            "ESS/R-hat of a stuck frame: {line}"
        );
    }
    assert!(
        stdout.lines().last().unwrap().starts_with("NOT converged"),
        "{stdout}"
    );
}

/// A copy of the built-in example's bundle (data/gait10dof18musc_walk) with
/// one edit; returns the loader's error text.
fn bundle_error(edit: impl Fn(&std::path::Path)) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gait10dof18musc_walk");
    let b = tmp.path().join("bundle");
    crate::fixtures::copy_dir(&src, &b, |_| true);
    edit(&b);
    let cfg = tmp.path().join("c.toml");
    std::fs::write(&cfg, format!("[inputs]\nbundle = \"{}\"\n", b.display())).unwrap();
    let out = bin().args(["config", "check"]).arg(&cfg).output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn edit_meta(b: &std::path::Path, f: impl Fn(&mut serde_json::Value)) {
    let p = b.join("meta.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, v.to_string()).unwrap();
}

fn edit_times(b: &std::path::Path, f: impl Fn(&mut Vec<f64>)) {
    let p = b.join("times.npy");
    let a = musclespace::inputs::npy::parse(&std::fs::read(&p).unwrap(), &p).unwrap();
    let mut t = a.data;
    f(&mut t);
    std::fs::write(&p, musclespace::inputs::npy::to_bytes(&[t.len()], &t)).unwrap();
}

#[test]
fn bad_bundles_are_input_errors_naming_file_and_element() {
    let e = bundle_error(|b| edit_times(b, |t| t[3] = f64::NAN));
    assert!(e.contains("times.npy") && e.contains("frame 3"), "{e}");
    let e = bundle_error(|b| edit_times(b, |t| t[5] = t[4]));
    assert!(
        e.contains("times.npy") && e.contains("strictly increasing") && e.contains("frame 5"),
        "{e}"
    );
    let e = bundle_error(|b| {
        edit_meta(b, |m| {
            let first = m["muscle_names"][0].clone();
            m["muscle_names"][1] = first;
        })
    });
    assert!(
        e.contains("meta.json") && e.contains("muscle_names") && e.contains("twice"),
        "{e}"
    );
    let e = bundle_error(|b| edit_meta(b, |m| m["body_mass_kg"] = serde_json::json!(-72.6)));
    assert!(e.contains("meta.json") && e.contains("body_mass_kg"), "{e}");
    let e = bundle_error(|b| edit_meta(b, |m| m["body_mass_kg"] = serde_json::json!("heavy")));
    assert!(e.contains("meta.json") && e.contains("body_mass_kg"), "{e}");
}

#[test]
fn a_muscle_without_max_isometric_force_is_an_error_not_dropped() {
    let xml = r#"<OpenSimDocument Version="40000"><Model name="m">
      <ForceSet><objects>
        <Thelen2003Muscle name="ok"><max_isometric_force>100</max_isometric_force></Thelen2003Muscle>
        <Millard2012EquilibriumMuscle name="no_fmax"><min_control>0</min_control></Millard2012EquilibriumMuscle>
      </objects></ForceSet></Model></OpenSimDocument>"#;
    let e = musclespace::inputs::osim::OsimModel::parse(xml, std::path::Path::new("m.osim"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("m.osim") && e.contains("no_fmax") && e.contains("max_isometric_force"),
        "{e}"
    );
}

/// Fmax.npy is indexed by muscle, so its message says "muscle", not "frame".
#[test]
fn a_nan_max_force_names_the_muscle_index() {
    let Some(dir) = crate::fixtures::fixture("gait10dof18musc_walk") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let b = tmp.path().join("bundle");
    crate::fixtures::copy_dir(&dir.join("bundle"), &b, |_| true);
    let p = b.join("Fmax.npy");
    let mut a = musclespace::inputs::npy::parse(&std::fs::read(&p).unwrap(), &p)
        .unwrap()
        .data;
    a[2] = f64::NAN;
    std::fs::write(&p, musclespace::inputs::npy::to_bytes(&[a.len()], &a)).unwrap();
    let lc = crate::fixtures::config(&format!("[inputs]\nbundle = \"{}\"\n", b.display()), &b);
    let e = musclespace::load::inputs(&lc)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("Fmax.npy") && e.contains("muscle 2") && !e.contains("frame"),
        "{e}"
    );
}

/// `reduce` merges disjoint shards of one run: the same file twice, two
/// copies of one run, or runs with different seeds are refused.
#[test]
fn reduce_refuses_duplicates_and_files_of_different_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: u32| {
        let cfg = tmp.path().join(format!("{name}.toml"));
        std::fs::write(
            &cfg,
            format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = {seed}\nsamples_per_frame = 400\n"),
        )
        .unwrap();
        let out = bin()
            .args(["run", "--progress", "none", "--out"])
            .arg(tmp.path().join(name))
            .arg(&cfg)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        tmp.path().join(name).join("samples.mcap")
    };
    let (a, a2, b) = (run("a", 1), run("a2", 1), run("b", 2));
    let reduce = |files: &[&std::path::Path]| {
        let out = bin()
            .arg("reduce")
            .args(files)
            .arg("--out")
            .arg(tmp.path().join("red"))
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, err) = reduce(&[&a, &a]);
    assert!(!ok && err.contains("same file"), "{err}");
    let (ok, err) = reduce(&[&a, &a2]);
    assert!(
        !ok && err.contains("in both") && err.contains("disjoint"),
        "{err}"
    );
    let (ok, err) = reduce(&[&a, &b]);
    assert!(
        !ok && err.contains("seed 1") && err.contains("seed 2"),
        "{err}"
    );
    let (ok, err) = reduce(&[&a]);
    assert!(ok, "{err}");
}

mod corruption {
    use musclespace::commands::reduce::reduce_files;
    use proptest::prelude::*;
    use std::sync::OnceLock;

    /// A small valid run's sample file and its reduction, made once.
    fn valid() -> &'static (tempfile::TempDir, Vec<u8>, String) {
        static V: OnceLock<(tempfile::TempDir, Vec<u8>, String)> = OnceLock::new();
        V.get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let cfg = tmp.path().join("c.toml");
            std::fs::write(
                &cfg,
                "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 3\nsamples_per_frame = 400\n",
            )
            .unwrap();
            let out = super::bin()
                .args(["run", "--progress", "none", "--out"])
                .arg(tmp.path().join("r"))
                .arg(&cfg)
                .output()
                .unwrap();
            assert!(out.status.success());
            let p = tmp.path().join("r/samples.mcap");
            let (t, notes) = reduce_files(&[p.clone()], None).unwrap();
            assert!(notes.is_empty());
            let bytes = std::fs::read(&p).unwrap();
            (tmp, bytes, format!("{t:?}"))
        })
    }

    proptest! {
        // A fixed seed: the same 128 corruptions in every run.
        #![proptest_config(ProptestConfig {
            cases: 128,
            rng_seed: proptest::test_runner::RngSeed::Fixed(2026),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]
        /// Any single corruption (a flipped bit, an overwritten byte, a cut)
        /// gives a clean error or a flagged partial reduction (notes, exit 4),
        /// never an abort and never different tables reported as complete.
        #[test]
        fn corrupted_sample_files_fail_cleanly_or_say_they_are_partial(
            pos in 0.0f64..1.0, kind in 0u8..3, val in any::<u8>(), case in any::<u32>()
        ) {
            let (tmp, bytes, want) = valid();
            let mut b = bytes.clone();
            let i = ((b.len() - 1) as f64 * pos) as usize;
            match kind {
                0 => b[i] ^= 1 << (val % 8),
                1 => b[i] = val,
                _ => b.truncate(i),
            }
            let p = tmp.path().join(format!("x{case}.mcap"));
            std::fs::write(&p, &b).unwrap();
            let r = reduce_files(&[p.clone()], None);
            std::fs::remove_file(&p).ok();
            if let Ok((t, notes)) = r {
                prop_assert!(
                    !notes.is_empty() || format!("{t:?}") == *want,
                    "corruption kind {kind} at byte {i} changed the tables without a note"
                );
            }
        }
    }
}

/// Small things a careful user meets: a TOML syntax error names the line,
/// a bad glob is a config error (exit 2) that does not echo a huge pattern,
/// and a dangling `--out` symlink says what it points at.
#[test]
fn syntax_errors_bad_patterns_and_dangling_out_say_where() {
    let tmp = tempfile::tempdir().unwrap();
    let check = |name: &str, text: &str| {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).unwrap();
        let out = bin().args(["config", "check"]).arg(&p).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = check(
        "s.toml",
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling\nseed = 1\n",
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("line 3"), "{err}");
    let huge = format!("[{}", "a".repeat(1 << 20));
    let (code, err) = check(
        "g.toml",
        &format!(
            "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[problem]\nmuscles = [\"{huge}\"]\n"
        ),
    );
    assert_eq!(code, Some(2), "{}", &err[..err.len().min(300)]);
    assert!(
        err.contains("problem.muscles[0]") && err.len() < 1000,
        "{} bytes",
        err.len()
    );
    let link = tmp.path().join("out");
    std::os::unix::fs::symlink(tmp.path().join("missing"), &link).unwrap();
    let cfg = tmp.path().join("c.toml");
    std::fs::write(&cfg, "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n").unwrap();
    let out = bin()
        .args(["solve", "--progress", "none", "--out"])
        .arg(&link)
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("symlink") && err.contains("missing"),
        "{err}"
    );
}

/// A run owns its folder: a re-run of the same config replaces it whole (no
/// stale files), another config needs --force, and a folder musclespace did
/// not write is refused even with --force; run.json says complete or partial.
#[test]
fn a_run_owns_its_output_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let cfg = |name: &str, extra: &str| {
        let p = tmp.path().join(name);
        std::fs::write(
            &p,
            format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 400\n{extra}"),
        )
        .unwrap();
        p
    };
    let run = |c: &std::path::Path, force: bool| {
        let mut cmd = bin();
        cmd.args(["run", "--progress", "none"]);
        if force {
            cmd.arg("--force");
        }
        cmd.arg("--out").arg(&out).arg(c).output().unwrap()
    };
    let manifest = || -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap()
    };
    let a = cfg("a.toml", "");
    assert!(run(&a, false).status.success());
    assert_eq!(manifest()["status"], "complete");
    assert!(out.join("samples.mcap").exists());
    // The same config without stored samples: the old sample file does not survive.
    let a_same = std::fs::read_to_string(&a).unwrap() + "[output]\nstore_samples = false\n";
    std::fs::write(&a, a_same).unwrap();
    let r = run(&a, false);
    assert!(!r.status.success(), "a changed config is another config");
    assert!(String::from_utf8_lossy(&r.stderr).contains("--force"));
    assert!(
        out.join("samples.mcap").exists(),
        "a refused run removed nothing"
    );
    assert!(run(&a, true).status.success());
    assert!(
        !out.join("samples.mcap").exists(),
        "stale samples.mcap survived a replacing run"
    );
    assert_eq!(manifest()["status"], "complete");
    // A folder with files musclespace did not write: refused, even with --force.
    let foreign = tmp.path().join("mine");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("thesis.tex"), "precious").unwrap();
    let r = bin()
        .args(["run", "--progress", "none", "--force", "--out"])
        .arg(&foreign)
        .arg(&a)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("thesis.tex"));
    assert_eq!(
        std::fs::read_to_string(foreign.join("thesis.tex")).unwrap(),
        "precious"
    );
}

/// `reduce` into a full file system fails with the OS's message, leaves no
/// temporary file behind and its `run.json` says partial; with space again
/// the same command completes. Needs a tmpfs (skipped where it cannot mount).
#[test]
fn reduce_on_a_full_disk_leaves_no_temporary_files() {
    let Some(fs) = crate::disk::Tmpfs::mount(8 << 20) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("c.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.8\n[sampling]\nseed = 1\nsamples_per_frame = 2000\n",
    )
    .unwrap();
    let run = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("o"))
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let out = fs.path().join("r");
    let reduce = || {
        bin()
            .args(["reduce", "--progress", "none"])
            .arg(tmp.path().join("o/samples.mcap"))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    fs.fill_leaving(24 << 10);
    let r = reduce();
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    assert!(!r.status.success());
    assert!(err.contains("No space left"), "{err}");
    let mut left = Vec::new();
    for e in walk(&out) {
        let name = e.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') && name != ".musclespace.lock" || name.ends_with(".partial") {
            left.push(name);
        }
    }
    assert!(left.is_empty(), "temporary files left: {left:?}");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(m["status"], "partial");
    fs.unfill();
    let r = reduce();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(out.join("reduced").exists() || out.join("manifest.json").exists());
}

fn walk(d: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        }
        v.push(p);
    }
    v
}

/// The disk fills (another process) while `run` writes its samples: the run
/// fails naming the cause, removes its incomplete `samples.mcap.partial`
/// (the space is given back), and its `run.json` says partial.
#[test]
fn run_on_a_disk_that_fills_removes_its_partial_sample_file() {
    let Some(fs) = crate::disk::Tmpfs::mount(96 << 20) else {
        return;
    };
    let cfg = fs.path().join("c.toml");
    std::fs::write(
        &cfg,
        "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nend_s = 0.7\n[sampling]\nseed = 1\nsamples_per_frame = 150000\n",
    )
    .unwrap();
    let out = fs.path().join("o");
    let child = bin()
        .args(["run", "--progress", "none", "--threads", "1", "--out"])
        .arg(&out)
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let partial = out.join("samples.mcap.partial");
    for _ in 0..3000 {
        if partial.exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(partial.exists(), "the run never started writing");
    fs.fill_leaving(64 << 10);
    let r = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    assert!(!r.status.success(), "the run did not notice the full disk");
    assert!(err.contains("No space left"), "{err}");
    assert!(err.contains("removed the incomplete"), "{err}");
    assert!(!partial.exists(), "the .partial file is still there");
    assert!(!out.join("samples.mcap").exists());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(m["status"], "partial");
}
