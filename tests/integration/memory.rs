//! Bounded memory: stored draws stream to the writer, so a run's peak memory
//! does not grow with `samples_per_frame`; `config check` prints the plan and
//! refuses what cannot fit; a killed run's file holds every chain's draws up
//! to about one batch.

use std::process::{Command, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

fn write_cfg(dir: &std::path::Path, name: &str, body: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!("[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n{body}"),
    )
    .unwrap();
    p
}

/// `peak memory: X MiB (planned at most Y MiB)` from a run's stderr.
fn peak_and_plan(stderr: &str) -> (f64, f64) {
    let line = stderr
        .lines()
        .find(|l| l.starts_with("peak memory:"))
        .unwrap_or_else(|| panic!("no peak memory line in {stderr}"));
    let nums: Vec<f64> = line
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|t| t.parse().ok())
        .collect();
    (nums[0], nums[1])
}

/// Ten times the draws, stored as f64: the old per-group buffer held
/// 4 × 100 000 × 24 × 8 B = 77 MB per frame group at the large size, so a
/// growth under 12 MiB shows the stream is bounded; both peaks stay under
/// the plan, which is the same for both sizes.
#[test]
fn peak_memory_does_not_grow_with_samples_per_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let mut peaks = Vec::new();
    for n in [40_000u64, 400_000] {
        let cfg = write_cfg(
            tmp.path(),
            &format!("c{n}.toml"),
            &format!(
                "[frames]\nend_s = 0.66\n[sampling]\nseed = 1\nsamples_per_frame = {n}\n[output]\nprecision = \"f64\"\n"
            ),
        );
        let out = bin()
            .args(["run", "--progress", "none", "--threads", "2", "--out"])
            .arg(tmp.path().join(format!("o{n}")))
            .arg(&cfg)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let (peak, plan) = peak_and_plan(&err);
        eprintln!("N = {n}: peak {peak:.1} MiB, planned at most {plan:.1} MiB");
        assert!(
            peak <= plan,
            "N = {n}: peak {peak} MiB above the plan {plan} MiB"
        );
        let size = std::fs::metadata(tmp.path().join(format!("o{n}/samples.mcap")))
            .unwrap()
            .len();
        assert!(size as f64 > n as f64 * 24.0 * 8.0, "the draws were stored");
        peaks.push((peak, plan));
    }
    assert_eq!(peaks[0].1, peaks[1].1, "the memory plan depends on N");
    assert!(
        peaks[1].0 - peaks[0].0 < 12.0,
        "peak grew from {:.1} to {:.1} MiB with 10x the draws",
        peaks[0].0,
        peaks[1].0
    );
}

/// `config check` prints both plans; memory is the same for 1e5 and 1e12
/// draws without storage; stored 1e12 draws do not fit on any disk and a
/// tiny memory limit refuses the run, both as config errors (exit 2) before
/// an output folder exists.
#[test]
fn config_check_prints_plans_and_refuses_what_cannot_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let check = |name: &str, body: &str| {
        let cfg = write_cfg(tmp.path(), name, body);
        let out = bin()
            .args(["config", "check", "--out"])
            .arg(tmp.path().join("o"))
            .arg(&cfg)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let memory_line = |stdout: &str| -> String {
        stdout
            .lines()
            .find(|l| l.starts_with("planned memory:"))
            .unwrap_or_else(|| panic!("no memory plan in {stdout}"))
            .to_string()
    };
    let (code, small, _) = check(
        "a.toml",
        "[sampling]\nseed = 1\nsamples_per_frame = 100000\n[output]\nstore_samples = false\n",
    );
    assert_eq!(code, Some(0));
    assert!(small.contains("planned disk:"), "{small}");
    let (code, huge, _) = check(
        "b.toml",
        "[sampling]\nseed = 1\nsamples_per_frame = 1000000000000\n[output]\nstore_samples = false\n",
    );
    assert_eq!(code, Some(0));
    assert_eq!(memory_line(&small), memory_line(&huge));
    let (code, _, err) = check(
        "c.toml",
        "[sampling]\nseed = 1\nsamples_per_frame = 1000000000000\n",
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("free") && err.contains("store_samples"),
        "{err}"
    );
    let (code, _, err) = check(
        "d.toml",
        "[sampling]\nseed = 1\nchains_per_frame = 64\n[output]\nmax_memory_mib = 50\n",
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("output.max_memory_mib"), "{err}");
    // `run` refuses the same plans before it creates its folder.
    let cfg = write_cfg(
        tmp.path(),
        "e.toml",
        "[sampling]\nseed = 1\nsamples_per_frame = 1000000000000\n",
    );
    let run = bin()
        .args(["run", "--progress", "none", "--out"])
        .arg(tmp.path().join("never"))
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    assert!(!tmp.path().join("never").exists());
}

/// Killed while writing: the recovered `.partial` holds, for every frame,
/// the chains' batches interleaved in order, so any two chains of a frame
/// differ by at most one batch (what was lost is the chunk in progress).
#[test]
fn a_killed_run_keeps_every_chain_up_to_one_batch() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_cfg(
        tmp.path(),
        "k.toml",
        "[frames]\nend_s = 0.66\n[sampling]\nseed = 3\nsamples_per_frame = 5000000\n",
    );
    let out = tmp.path().join("o");
    let mut child = bin()
        .args(["run", "--progress", "none", "--threads", "2", "--out"])
        .arg(&out)
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait (bounded) until some MiB of draws are on disk, then kill.
    let partial = out.join("samples.mcap.partial");
    let mut grown = false;
    for _ in 0..3000 {
        if std::fs::metadata(&partial).is_ok_and(|m| m.len() > 6 << 20) {
            grown = true;
            break;
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().ok();
    child.wait().ok();
    assert!(grown, "the run wrote no draws in time");
    let r = musclespace::stream::SampleReader::open(&out.join("samples.mcap")).unwrap();
    assert!(!r.is_complete());
    let frames = r.frames();
    assert!(!frames.is_empty());
    for f in frames {
        let mut per_chain = std::collections::BTreeMap::<usize, u64>::new();
        for b in r.frame_batches(f).unwrap() {
            *per_chain.entry(b.chain_idx).or_default() += 1;
        }
        let (lo, hi) = (
            per_chain.values().min().copied().unwrap_or(0),
            per_chain.values().max().copied().unwrap_or(0),
        );
        assert_eq!(per_chain.len(), 4, "frame {f}: chains {per_chain:?}");
        assert!(hi - lo <= 1, "frame {f}: batches per chain {per_chain:?}");
    }
}

/// Reliability round 2, item 5: the reducers' histograms are in the plan.
/// At the largest `reduce.force_bins` a run's measured peak stays under its
/// plan; past it (`1e8`, which took all of a 24 GiB node) the key is refused
/// before anything runs (exit 2).
#[test]
fn item05_the_memory_plan_covers_the_force_histograms() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_cfg(
        tmp.path(),
        "bins.toml",
        "[frames]\nend_s = 0.66\n[sampling]\nseed = 1\nsamples_per_frame = 4000\n[reduce]\nforce_bins = 100000\n[output]\nstore_samples = false\n",
    );
    let out = bin()
        .args(["run", "--progress", "none", "--threads", "2", "--out"])
        .arg(tmp.path().join("o"))
        .arg(&cfg)
        .output()
        .unwrap();
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{all}");
    let (peak, plan) = peak_and_plan(&all);
    eprintln!("force_bins 1e5: peak {peak:.1} MiB, planned at most {plan:.1} MiB");
    assert!(peak < plan, "peak {peak} MiB over the plan {plan} MiB");
    let cfg = write_cfg(
        tmp.path(),
        "huge.toml",
        "[sampling]\nseed = 1\n[reduce]\nforce_bins = 100000000\n",
    );
    let o = bin().args(["config", "check"]).arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("reduce.force_bins"), "{err}");
}
