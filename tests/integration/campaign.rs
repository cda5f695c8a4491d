//! Campaigns: the shard plan (property test), local runs equal direct runs
//! bit for bit, faults (an injected failure blocks the merge and only that
//! shard is retried; a shard killed mid-write is not done and is redone),
//! and a real Slurm array + afterok merge (skips without Slurm unless CI=true).

use musclespace::campaign::plan::{plan, plan_shards, Manifest, RunShape};
use musclespace::campaign::shard::{shard_state, ShardState};
use musclespace::campaign::spec::{CampaignFile, ShardSize};
use musclespace::campaign::{run_all, Layout, FAIL_ENV, PAUSE_ENV};
use musclespace::commands::run::run_to_dir;
use musclespace::progress::ProgressMode;
use proptest::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_musclespace"))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn shard_plan_covers_every_run_frame_chain_exactly_once(
        runs in proptest::collection::vec((1usize..40, 1u32..9, proptest::bool::ANY, 1usize..6), 1..6),
        frames in 1usize..12,
        chains in 1u32..7,
    ) {
        let shapes: Vec<RunShape> = runs
            .iter()
            .map(|&(n_frames, chains, split_chains, segment_frames)| RunShape {
                n_frames,
                chains,
                split_chains,
                segment_frames,
            })
            .collect();
        let shards = plan_shards(&shapes, ShardSize { frames, chains });
        let mut seen: BTreeMap<(usize, usize, u32), usize> = BTreeMap::new();
        for (i, s) in shards.iter().enumerate() {
            prop_assert_eq!(s.index, i);
            // Whole warm-start segments: the size rounded up to them.
            let l = runs[s.run].3;
            prop_assert!(s.frames[0] < s.frames[1] && s.frames[1] - s.frames[0] <= frames.div_ceil(l) * l);
            prop_assert_eq!(s.frames[0] % l, 0);
            prop_assert!(s.chains[0] < s.chains[1]);
            if runs[s.run].2 {
                prop_assert!(s.chains[1] - s.chains[0] <= chains);
            } else {
                // A stop rule's run keeps all chains of a frame together.
                prop_assert_eq!(s.chains, [0, runs[s.run].1]);
            }
            for f in s.frames[0]..s.frames[1] {
                for c in s.chains[0]..s.chains[1] {
                    *seen.entry((s.run, f, c)).or_default() += 1;
                }
            }
        }
        let total: usize = runs.iter().map(|&(f, c, _, _)| f * c as usize).sum();
        prop_assert_eq!(seen.len(), total);
        prop_assert!(seen.values().all(|&n| n == 1));
        for (&(r, f, c), _) in &seen {
            prop_assert!(f < runs[r].0 && c < runs[r].1);
        }
        // Deterministic.
        prop_assert_eq!(plan_shards(&shapes, ShardSize { frames, chains }), shards);
    }
}

#[test]
fn shipped_campaign_files_parse_and_expand() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/campaigns");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        let c = CampaignFile::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let runs = c.expand(&p, p.parent().unwrap()).unwrap();
        assert!(!runs.is_empty());
        n += 1;
    }
    assert!(n >= 1);
}

/// Every file under `dir` (relative path → bytes), except timing-dependent
/// ones and plots (PNG; derived from the CSVs).
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_string_lossy().to_string();
                let skip = rel.ends_with(".png")
                    || rel == "summary.csv"
                    || rel == "summary.json"
                    || rel.ends_with("manifest.json");
                if !skip {
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
    }
    let mut m = BTreeMap::new();
    walk(dir, dir, &mut m);
    m
}

fn assert_same_tree(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    assert_eq!(
        ta.keys().collect::<Vec<_>>(),
        tb.keys().collect::<Vec<_>>(),
        "{} and {} hold different files",
        a.display(),
        b.display()
    );
    for (k, v) in &ta {
        assert!(
            *v == tb[k],
            "{k} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// A campaign over the built-in example: 2 seeds, a prefix/independent
/// study, samples stored, 3 frames x 2 chains per shard.
fn builtin_campaign(dir: &Path) -> PathBuf {
    let p = dir.join("builtin.toml");
    std::fs::write(
        &p,
        "schema_version = 1\nname = \"builtin\"\n\
         [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [grid]\nwalk = [\"coordinate-hit-and-run\"]\nseed = [3]\nradius = [0.1]\n\
         [convergence]\nn = [600, 1200]\nmode = \"both\"\n\
         [shards]\nframes = 3\nchains = 2\n\
         [run.frames]\nstride = 10\n\
         [run.sampling]\nchains_per_frame = 3\nthin = 2\nburn_in = 300\n\
         [run.reduce]\njoints = [\"knee_r\"]\n\
         [run.output]\nstore_samples = true\n",
    )
    .unwrap();
    p
}

#[test]
fn local_campaign_equals_direct_runs_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let file = builtin_campaign(t);
    let dir = t.join("c");
    let p = plan(&file, &dir, true).unwrap();
    // 6 frames (stride 10 of 51) → 2 frame groups × 2 chain groups, 3 runs.
    assert_eq!(p.manifest.runs.len(), 3);
    assert_eq!(p.manifest.shards.len(), 12);
    let e = p.estimate.unwrap();
    assert!(e.core_hours > 0.0);
    assert!(e.core_hours_range[0] <= e.core_hours && e.core_hours <= e.core_hours_range[1]);
    assert_eq!(e.calibrations.len(), 1, "one (input, walk, radius)");
    assert!(e.max_shard_core_s_high > 0.0 && e.max_shard_core_s_high < e.core_hours * 3600.0);
    assert_eq!(musclespace::campaign::plan::slurm_time(61.0), "0:02:00");
    assert_eq!(musclespace::campaign::plan::slurm_time(3600.0), "1:00:00");
    assert_eq!(
        e.slurm_time, "0:10:00",
        "a small campaign gets the 10-minute floor"
    );
    // Planning again is idempotent; a different plan into the same folder is refused.
    plan(&file, &dir, false).unwrap();
    let text = std::fs::read_to_string(&file)
        .unwrap()
        .replace("seed = [3]", "seed = [4]");
    std::fs::write(&file, text).unwrap();
    assert!(plan(&file, &dir, false).is_err());

    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert_eq!(o.ran.len(), 12);
    assert!(o.failed.is_empty());
    let m = Manifest::load(&dir).unwrap();
    for (i, r) in m.runs.iter().enumerate() {
        let lc = m.run_config(&dir, i).unwrap();
        let direct = t.join(format!("direct_{}", r.entry.id));
        run_to_dir(&lc, &direct, ProgressMode::None).unwrap();
        let merged = dir.join("results").join(&r.entry.id);
        std::fs::remove_file(merged.join("config.toml")).unwrap();
        assert_same_tree(&merged, &direct.join("reduced"));
        // The shards' stored samples reduce to the same tables too.
        let files: Vec<PathBuf> = m
            .shards
            .iter()
            .filter(|s| s.run == i)
            .map(|s| Layout::new(&dir).shard(s.index).join("samples.mcap"))
            .collect();
        let (tables, notes) = musclespace::commands::reduce::reduce_files(&files, None).unwrap();
        assert!(notes.is_empty());
        musclespace::files::tables::write_tables(&tables, &t.join("offline")).unwrap();
        assert_same_tree(&t.join("offline"), &direct.join("reduced"));
        std::fs::remove_dir_all(t.join("offline")).unwrap();
    }
    let conv = std::fs::read_to_string(dir.join("results/convergence.csv")).unwrap();
    assert!(conv.starts_with("input,walk,radius,tilt,seed,muscle,n,prefix_r_lp,independent_r_lp\n"));
    // Rows for both sample sizes (a header alone would pass the check below).
    let n_of = |l: &str| l.split(',').nth(6).unwrap_or("").to_string();
    let ns: BTreeSet<String> = conv.lines().skip(1).map(n_of).collect();
    assert_eq!(ns, BTreeSet::from(["600".into(), "1200".into()]), "{conv}");
    assert!(conv.lines().skip(1).all(|l| !l.ends_with("NaN,NaN")));
    // The study's plot: prefixes and independent runs against N.
    let png = std::fs::read(dir.join("results/convergence.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 3000);
    // The band study: prefix and independent widths per joint and N.
    let bands = std::fs::read_to_string(dir.join("results/convergence_joint_force.csv")).unwrap();
    assert!(bands.starts_with("input,walk,radius,tilt,seed,joint,n,prefix_q05_q95_bw,prefix_min_max_bw,independent_q05_q95_bw,independent_min_max_bw\n"));
    let ns: BTreeSet<String> = bands.lines().skip(1).map(n_of).collect();
    assert_eq!(ns, BTreeSet::from(["600".into(), "1200".into()]), "{bands}");
    for l in bands.lines().skip(1) {
        let v: Vec<f64> = l.split(',').skip(7).map(|x| x.parse().unwrap()).collect();
        assert!(v.iter().all(|w| w.is_finite() && *w > 0.0), "{l}");
        assert!(
            v[0] <= v[1] && v[2] <= v[3],
            "q05-q95 wider than min-max: {l}"
        );
    }
    assert!(dir.join("results/convergence_joint_force.png").is_file());
    let summary = std::fs::read_to_string(dir.join("results/summary.csv")).unwrap();
    assert_eq!(summary.lines().filter(|l| l.contains(",done,")).count(), 12);
    // Everything done: running again does nothing.
    let again = run_all(&dir, ProgressMode::None, false).unwrap();
    assert_eq!((again.ran.len(), again.already_done), (0, 12));
}

/// A small builtin campaign planned into `dir`, without samples.
fn small_campaign(t: &Path, dir: &Path) {
    let file = t.join("small.toml");
    std::fs::write(
        &file,
        "schema_version = 1\n[[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [shards]\nframes = 2\nchains = 1\n\
         [run.frames]\nstride = 17\n\
         [run.sampling]\nwalk = \"hit-and-run\"\nseed = 5\nsamples_per_frame = 1500\nchains_per_frame = 2\nthin = 2\nburn_in = 300\nradius = 0.1\n\
         [run.output]\nstore_samples = false\n",
    )
    .unwrap();
    plan(&file, dir, false).unwrap();
}

/// `t/c` planned and `t/ref`, the same campaign, run to its merged results.
fn planned_with_reference(t: &Path) -> (PathBuf, PathBuf) {
    let (dir, reference) = (t.join("c"), t.join("ref"));
    small_campaign(t, &dir);
    small_campaign(t, &reference);
    run_all(&reference, ProgressMode::None, true).unwrap();
    (dir, reference)
}

#[test]
fn injected_failure_blocks_merge_and_only_that_shard_is_retried() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (dir, reference) = (t.join("c"), t.join("ref"));
    small_campaign(t, &dir);
    small_campaign(t, &reference);
    let o = run_all(&reference, ProgressMode::None, true).unwrap();
    assert!(o.failed.is_empty() && o.ran.len() == 4, "{:?}", o.failed);

    let out = bin()
        .args(["--progress", "none", "campaign", "run"])
        .arg(&dir)
        .env(FAIL_ENV, "2")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("injected fault"));
    assert!(
        !dir.join("results").exists(),
        "merge ran despite a failed shard"
    );
    let l = Layout::new(&dir);
    assert!(matches!(
        shard_state(&Manifest::load(&dir).unwrap(), &l, 2),
        ShardState::Failed(_)
    ));
    let merge = bin()
        .args(["campaign", "merge"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!merge.status.success());
    assert!(String::from_utf8_lossy(&merge.stderr).contains("2 (failed)"));
    let status = bin()
        .args(["campaign", "status"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(status.status.code(), Some(4), "failed shards: exit 4");
    let status = String::from_utf8_lossy(&status.stdout).to_string();
    assert!(status.contains("3 done, 1 failed"), "{status}");

    let before: Vec<Vec<u8>> = [0, 1, 3]
        .iter()
        .map(|&k| std::fs::read(l.done_marker(k)).unwrap())
        .collect();
    let out = bin()
        .args(["--progress", "none", "campaign", "run"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("1 shards run, 3 already done, 0 failed"),
        "{stdout}"
    );
    let after: Vec<Vec<u8>> = [0, 1, 3]
        .iter()
        .map(|&k| std::fs::read(l.done_marker(k)).unwrap())
        .collect();
    assert_eq!(before, after, "finished shards were touched");
    assert!(!l.failed_marker(2).exists());
    assert_same_tree(&dir.join("results"), &reference.join("results"));
}

#[test]
fn shard_killed_mid_write_is_not_done_and_is_redone() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, reference) = planned_with_reference(tmp.path());
    let l = Layout::new(&dir);

    // A real process, killed after it wrote its files into the temporary folder.
    let mut child = bin()
        .args(["--progress", "none", "shard", "run"])
        .arg(&dir)
        .args(["--index", "1"])
        .env(PAUSE_ENV, "60000")
        .spawn()
        .unwrap();
    let tmp_dir = l.shards_dir().join(format!(
        "{}{}-{}",
        l.tmp_prefix(1),
        musclespace::campaign::shard::host(),
        child.id()
    ));
    let end = Instant::now() + Duration::from_secs(60);
    while !tmp_dir.join("shard.json").exists() {
        assert!(
            Instant::now() < end,
            "shard never wrote {}",
            tmp_dir.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(matches!(
        shard_state(&Manifest::load(&dir).unwrap(), &l, 1),
        ShardState::Running(_)
    ));
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(tmp_dir.join("state.json").exists());
    assert!(matches!(
        shard_state(&Manifest::load(&dir).unwrap(), &l, 1),
        ShardState::Interrupted(_)
    ));
    assert!(!l.done_marker(1).exists());

    // Simulated: shard 3 renamed but killed before its DONE marker.
    std::fs::create_dir_all(l.shard(3)).unwrap();
    std::fs::write(l.shard(3).join("state.json"), "{ truncated").unwrap();
    assert!(matches!(
        shard_state(&Manifest::load(&dir).unwrap(), &l, 3),
        ShardState::Interrupted(_)
    ));
    assert!(musclespace::campaign::merge::merge(&dir).is_err());

    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert_eq!(
        o.ran.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    assert!(!tmp_dir.exists(), "leftover temporary folder");
    assert_same_tree(&dir.join("results"), &reference.join("results"));
}

/// A done shard whose `state.json` was cut, or whose `DONE` names another
/// config, is "damaged": `campaign status` exits 4, merge refuses, and the
/// next `campaign run` redoes exactly that shard, giving the same results.
#[test]
fn damaged_done_shards_are_not_done_and_are_redone() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let dir = t.join("c");
    small_campaign(t, &dir);
    run_all(&dir, ProgressMode::None, true).unwrap();
    let reference = tree(&dir.join("results"));
    let l = Layout::new(&dir);
    let m = Manifest::load(&dir).unwrap();
    // Cut state.json to half (as a full disk or a bad copy would).
    let state = l.shard(1).join("state.json");
    let full = std::fs::read(&state).unwrap();
    std::fs::write(&state, &full[..full.len() / 2]).unwrap();
    let st = shard_state(&m, &l, 1);
    assert!(
        matches!(&st, ShardState::Damaged(why) if why.contains("state.json")),
        "{st:?}"
    );
    // DONE of another config (the campaign was re-planned under it).
    let done = std::fs::read_to_string(l.done_marker(2)).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&done).unwrap();
    v["config_hash"] = "fnv1a64:0000000000000000".into();
    std::fs::write(l.done_marker(2), v.to_string()).unwrap();
    assert!(matches!(shard_state(&m, &l, 2), ShardState::Damaged(w) if w.contains("re-planned")));
    let status = bin()
        .args(["campaign", "status"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(status.status.code(), Some(4));
    let text = String::from_utf8_lossy(&status.stdout).to_string();
    assert!(text.contains("2 damaged"), "{text}");
    assert!(musclespace::campaign::merge::merge(&dir).is_err());
    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert_eq!(o.ran.iter().map(|r| r.0).collect::<Vec<_>>(), vec![1, 2]);
    assert_eq!(tree(&dir.join("results")).len(), reference.len());
    assert_same_tree(&dir.join("results"), &{
        let p = t.join("ref_results");
        for (name, bytes) in &reference {
            let f = p.join(name);
            std::fs::create_dir_all(f.parent().unwrap()).unwrap();
            std::fs::write(f, bytes).unwrap();
        }
        p
    });
}

/// `campaign merge` on a full disk fails without leaving a mix: the
/// previous results stay as they were and no staging folder remains; with
/// space again the merge gives the same results. Needs a tmpfs mount
/// (skipped, saying so, where the test cannot mount one).
#[test]
fn merge_on_a_full_disk_keeps_the_previous_results_whole() {
    let Some(fs) = crate::disk::Tmpfs::mount(16 << 20) else {
        return;
    };
    let dir = fs.path().join("c");
    small_campaign(fs.path(), &dir);
    run_all(&dir, ProgressMode::None, true).unwrap();
    let before = tree(&dir.join("results"));
    fs.fill_leaving(8 << 10);
    let err = musclespace::campaign::merge::merge(&dir)
        .err()
        .expect("merge on a full disk failed");
    let msg = format!("{err:#}");
    assert!(msg.contains("No space left"), "{msg}");
    assert_eq!(tree(&dir.join("results")), before, "results changed");
    let leftovers: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".results"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    fs.unfill();
    musclespace::campaign::merge::merge(&dir).unwrap();
    assert_eq!(tree(&dir.join("results")), before);
}

/// Whether a Slurm cluster is reachable; `None` with the reason otherwise.
fn slurm_available() -> Result<(), String> {
    if std::env::var_os("SLURM_CONF").is_none() && !Path::new("/etc/slurm/slurm.conf").exists() {
        return Err("SLURM_CONF is not set and /etc/slurm/slurm.conf is absent".into());
    }
    match Command::new("sinfo").args(["-h", "-o", "%T"]).output() {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "sinfo failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Err(format!("no sinfo/sbatch on PATH ({e})")),
    }
}

fn wait_for_jobs(ids: &[String], timeout: Duration) {
    let end = Instant::now() + timeout;
    loop {
        let out = Command::new("squeue")
            .args(["-h", "-j", &ids.join(","), "-o", "%i %T %r"])
            .output()
            .unwrap();
        let listed = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if listed.is_empty() {
            return;
        }
        assert!(
            Instant::now() < end,
            "jobs still queued after {timeout:?}:\n{listed}"
        );
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// `(array job, merge job)` from `campaign submit`'s output.
/// Without `time`, the plan's estimate sets `--time`.
fn submit(dir: &Path, fail: Option<&str>, time: Option<&str>) -> (String, String) {
    let mut c = bin();
    c.args(["campaign", "submit"])
        .arg(dir)
        .args(["--max-parallel", "2"]);
    if let Some(t) = time {
        c.args(["--time", t]);
    }
    match fail {
        Some(k) => c.env(FAIL_ENV, k),
        None => c.env_remove(FAIL_ENV),
    };
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "submit: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let subs = musclespace::campaign::slurm::submissions(dir);
    let s = subs.last().unwrap();
    (s.array_job.clone().unwrap(), s.merge_job.clone())
}

fn job_state(id: &str) -> String {
    let out = Command::new("scontrol")
        .args(["show", "job", id])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let mut states: Vec<String> = text
        .split_whitespace()
        .filter_map(|w| w.strip_prefix("JobState=").map(String::from))
        .collect();
    states.sort();
    states.dedup();
    states.join(" ")
}

#[test]
fn slurm_array_campaign_with_a_fault_equals_single_process() {
    if let Err(why) = slurm_available() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but Slurm is unavailable: {why} (.ci/run starts it with ci/slurm/start-slurm.sh)");
        }
        eprintln!("SKIP slurm_array_campaign: {why}; start one with ci/slurm/start-slurm.sh and export SLURM_CONF");
        return;
    }
    let (Some(a), Some(b)) = (
        crate::fixtures::fixture("gait10dof18musc_walk"),
        crate::fixtures::fixture("gait2392_walk"),
    ) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let file = t.join("fixtures.toml");
    std::fs::write(
        &file,
        format!(
            "schema_version = 1\nname = \"ci\"\n\
             [[inputs]]\nname = \"gait10dof18musc\"\nbundle = \"{}\"\n\
             [[inputs]]\nname = \"gait2392\"\nbundle = \"{}\"\n\
             [inputs.run.problem]\nexclude = [\"ercspn_r\", \"intobl_r\", \"extobl_r\"]\n\
             [grid]\nwalk = [\"hit-and-run\"]\nseed = [7]\nradius = [0.1]\nsamples_per_frame = [2000]\n\
             [shards]\nframes = 3\nchains = 2\n\
             [run.frames]\nstride = 20\n\
             [run.problem]\nmuscles = [\"*_r\"]\n\
             [run.actuators]\nmuscle_bounds = [0.0, 1.0]\n\
             [run.sampling]\nchains_per_frame = 4\nthin = 2\nburn_in = 500\n\
             [run.output]\nstore_samples = false\n",
            a.join("bundle").display(),
            b.join("bundle").display()
        ),
    )
    .unwrap();
    let (dir, local) = (t.join("slurm"), t.join("local"));
    let p = plan(&file, &dir, true).unwrap();
    plan(&file, &local, false).unwrap();
    assert!(
        p.manifest.shards.len() >= 8,
        "{} shards",
        p.manifest.shards.len()
    );
    let started = Instant::now();
    let o = run_all(&local, ProgressMode::None, true).unwrap();
    assert!(o.failed.is_empty(), "{:?}", o.failed);
    eprintln!("single process: {:.1} s", started.elapsed().as_secs_f64());

    // 1. Shard 3 fails: the array finishes, the merge is cancelled and never runs.
    let started = Instant::now();
    let (arr, merge) = submit(&dir, Some("3"), Some("00:10:00"));
    wait_for_jobs(&[arr.clone(), merge.clone()], Duration::from_secs(300));
    assert!(
        !dir.join("results").exists(),
        "merge ran although shard 3 failed"
    );
    assert_eq!(job_state(&merge), "CANCELLED", "merge job");
    assert!(
        job_state(&arr).contains("FAILED"),
        "array: {}",
        job_state(&arr)
    );
    let l = Layout::new(&dir);
    let m = Manifest::load(&dir).unwrap();
    for k in 0..m.shards.len() {
        let st = shard_state(&m, &l, k);
        assert_eq!(
            st.name(),
            if k == 3 { "failed" } else { "done" },
            "shard {k}"
        );
    }
    eprintln!(
        "slurm pass 1 (with fault): {:.1} s",
        started.elapsed().as_secs_f64()
    );

    // 2. Resubmission runs only shard 3, then the merge.
    let started = Instant::now();
    let done_before = std::fs::read(l.done_marker(0)).unwrap();
    let (arr, merge) = submit(&dir, None, None);
    // Not given: --time is the estimate's (3x its costliest shard, >= 10 min).
    let est: musclespace::campaign::plan::Estimate =
        serde_json::from_str(&std::fs::read_to_string(dir.join("estimate.json")).unwrap()).unwrap();
    let script = std::fs::read_to_string(dir.join("slurm/shard.sbatch")).unwrap();
    assert!(
        script.contains(&format!("#SBATCH --time={}\n", est.slurm_time)),
        "{script}"
    );
    assert_eq!(
        musclespace::campaign::slurm::submissions(&dir)
            .last()
            .unwrap()
            .time,
        Some(est.slurm_time.clone())
    );
    let subs = musclespace::campaign::slurm::submissions(&dir);
    assert_eq!(subs.last().unwrap().indices, vec![3]);
    assert_eq!(subs.last().unwrap().array_spec, "3");
    wait_for_jobs(&[arr.clone(), merge.clone()], Duration::from_secs(300));
    assert_eq!(job_state(&arr), "COMPLETED");
    assert_eq!(job_state(&merge), "COMPLETED");
    assert_eq!(std::fs::read(l.done_marker(0)).unwrap(), done_before);
    eprintln!(
        "slurm pass 2 (retry + merge): {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(dir.join("slurm/shard.sbatch").exists());
    let logs = std::fs::read_dir(dir.join("slurm/logs")).unwrap().count();
    assert!(logs >= m.shards.len() + 1, "{logs} log files");

    // Bit for bit: the Slurm campaign's merged results equal the single-process run.
    assert_same_tree(&dir.join("results"), &local.join("results"));
    let summary = std::fs::read_to_string(dir.join("results/summary.csv")).unwrap();
    assert_eq!(
        summary.lines().filter(|l| l.contains(",done,")).count(),
        m.shards.len()
    );
    let status = bin()
        .args(["campaign", "status"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&status.stdout).contains(&format!(
        "{} shards: {} done",
        m.shards.len(),
        m.shards.len()
    )));
}

/// `grid.tilt` sweeps β in one campaign: one run per tilt (labelled `/b<β>`,
/// `sampling.tilt` in its config, exact HMC under `auto`), a cost
/// calibration per tilt, and `results/grid.csv` / `tilt.png` with the band
/// and the mean distance to J_act per β (the distance falls with β, the
/// band narrows). A negative tilt is refused naming the key.
#[test]
fn tilt_grid_sweeps_beta_in_one_campaign() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let text = "schema_version = 1\nname = \"tilt\"\n\
         [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [grid]\ntilt = [0.0, 10.0, 100.0]\nseed = [2]\n\
         [shards]\nframes = 2\nchains = 2\n\
         [run.frames]\nstride = 17\n\
         [run.sampling]\nsamples_per_frame = 1000\nchains_per_frame = 2\n\
         [run.reduce]\njoints = [\"knee_r\"]\n\
         [run.output]\nstore_samples = false\nplots = false\n";
    let file = t.join("tilt.toml");
    std::fs::write(&file, text).unwrap();
    let dir = t.join("c");
    let p = plan(&file, &dir, true).unwrap();
    let m = Manifest::load(&dir).unwrap();
    let labels: Vec<&str> = m.runs.iter().map(|r| r.entry.label.as_str()).collect();
    assert_eq!(labels.len(), 3);
    assert!(
        labels[0].contains("/b0/") && labels[2].contains("/b100/"),
        "{labels:?}"
    );
    assert!(m.runs[1].entry.config_toml.contains("tilt = 10.0"));
    let e = p.estimate.unwrap();
    assert_eq!(e.calibrations.len(), 3, "one cost calibration per tilt");
    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert!(o.failed.is_empty(), "{:?}", o.failed);
    let sh = m.shards.iter().find(|s| s.run == 1).unwrap().index;
    let diag =
        std::fs::read_to_string(Layout::new(&dir).shard(sh).join("diagnostics.csv")).unwrap();
    assert!(diag.contains(",exact-hmc,"), "{diag}");
    let grid = std::fs::read_to_string(dir.join("results/grid.csv")).unwrap();
    let head: Vec<&str> = grid.lines().next().unwrap().split(',').collect();
    let col = |k: &str| head.iter().position(|h| *h == k).unwrap();
    let rows: Vec<Vec<&str>> = grid
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 3, "{grid}");
    let val = |r: &Vec<&str>, k: &str| -> f64 { r[col(k)].parse().unwrap() };
    let tilts: Vec<f64> = rows.iter().map(|r| val(r, "tilt")).collect();
    assert_eq!(tilts, vec![0.0, 10.0, 100.0]);
    for w in rows.windows(2) {
        assert!(
            val(&w[1], "mean_distance_j_act") < val(&w[0], "mean_distance_j_act"),
            "{grid}"
        );
        assert!(
            val(&w[1], "mean_q05_q95_width_bw") < val(&w[0], "mean_q05_q95_width_bw"),
            "{grid}"
        );
    }
    let png = std::fs::read(dir.join("results/tilt.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 5000);
    let runs = std::fs::read_to_string(dir.join("results/runs.csv")).unwrap();
    assert!(runs.starts_with("run,label,input,walk,radius,tilt,"));
    let bad = text.replace("tilt = [0.0, 10.0, 100.0]", "tilt = [-1.0]");
    let e = CampaignFile::parse(&bad, &file).err().unwrap().to_string();
    assert!(e.contains("grid.tilt"), "{e}");
}

/// With warm starts a shard holds whole segments (3 frames asked, segments
/// of 2: shards of 4), chains still split; the merged results and every
/// shard's stored samples equal a direct run's, and each shard keeps its
/// `starts.csv`.
#[test]
fn warm_start_campaign_equals_the_direct_run_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let file = t.join("warm.toml");
    std::fs::write(
        &file,
        "schema_version = 1\nname = \"warm\"\n\
         [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [shards]\nframes = 3\nchains = 2\n\
         [run.frames]\nstride = 5\n\
         [run.sampling]\nwalk = \"coordinate-hit-and-run\"\nseed = 9\nsamples_per_frame = 900\nchains_per_frame = 3\nburn_in = 400\nwarm_start = { segment_frames = 2, burn_in = 40 }\n\
         [run.reduce]\njoints = [\"knee_r\"]\n\
         [run.output]\nstore_samples = true\n",
    )
    .unwrap();
    let dir = t.join("c");
    let p = plan(&file, &dir, false).unwrap();
    // 11 frames (stride 5 of 51) in shards of 4, 4, 3 frames × chains 0..2, 2..3.
    let frames: Vec<[usize; 2]> = p.manifest.shards.iter().map(|s| s.frames).collect();
    assert_eq!(frames, [[0, 4], [0, 4], [4, 8], [4, 8], [8, 11], [8, 11]]);
    let o = run_all(&dir, ProgressMode::None, true).unwrap();
    assert!(o.failed.is_empty() && o.ran.len() == 6);
    let m = Manifest::load(&dir).unwrap();
    let lc = m.run_config(&dir, 0).unwrap();
    let direct = t.join("direct");
    run_to_dir(&lc, &direct, ProgressMode::None).unwrap();
    let merged = dir.join("results").join(&m.runs[0].entry.id);
    std::fs::remove_file(merged.join("config.toml")).unwrap();
    assert_same_tree(&merged, &direct.join("reduced"));
    let files: Vec<PathBuf> = (0..6)
        .map(|i| Layout::new(&dir).shard(i).join("samples.mcap"))
        .collect();
    let (tables, notes) = musclespace::commands::reduce::reduce_files(&files, None).unwrap();
    assert!(notes.is_empty());
    musclespace::files::tables::write_tables(&tables, &t.join("offline")).unwrap();
    assert_same_tree(&t.join("offline"), &direct.join("reduced"));
    // Each shard's starts are the direct run's rows for its frames and chains.
    let direct_starts = std::fs::read_to_string(direct.join("starts.csv")).unwrap();
    let mut rows: Vec<String> = Vec::new();
    for i in 0..6 {
        let s = std::fs::read_to_string(Layout::new(&dir).shard(i).join("starts.csv")).unwrap();
        rows.extend(s.lines().skip(1).map(String::from));
    }
    let mut want: Vec<String> = direct_starts.lines().skip(1).map(String::from).collect();
    rows.sort();
    want.sort();
    assert_eq!(rows, want);
    assert!(want.iter().any(|r| r.contains(",warm,")));
}

/// A run config whose tilt has joint-load terms is refused by a campaign
/// (its grid, labels and tables sweep β alone), naming the key.
#[test]
fn a_two_term_tilt_is_refused_by_a_campaign() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let file = t.join("two.toml");
    std::fs::write(
        &file,
        "schema_version = 1\n[[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
         [shards]\nframes = 2\nchains = 1\n\
         [run.sampling]\nseed = 5\nsamples_per_frame = 100\n\
         tilt = { effort = 10, joint_load = { knee_r = 1 } }\n",
    )
    .unwrap();
    let Err(e) = plan(&file, &t.join("c"), true) else {
        panic!("a two-term tilt was planned");
    };
    let msg = format!("{e:#}");
    assert!(
        msg.contains("run.sampling.tilt") && msg.contains("joint_load"),
        "{msg}"
    );
    assert_eq!(
        musclespace::exit::Exit::of_error(&e),
        musclespace::exit::Exit::Config
    );
}

/// Waits until `path` exists (a child process got that far), at most 60 s.
fn wait_for_file(path: &Path) {
    let end = Instant::now() + Duration::from_secs(60);
    while !path.exists() {
        assert!(Instant::now() < end, "{} never appeared", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Reliability round 2, item 1: a second `shard run` of a shard that is
/// running (a requeued task, a second submit) waits for the first instead
/// of deleting its folder, then finds the shard done; the shard equals an
/// undisturbed run's. A `campaign run` meanwhile skips the running shard,
/// runs the others and does not merge (exit 4); a second `campaign run`
/// while one holds the campaign is refused naming the lock, and a second
/// `campaign merge` waits for it.
#[test]
fn item01_two_runs_of_one_shard_at_once_keep_the_finished_shard() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, reference) = planned_with_reference(tmp.path());
    let l = Layout::new(&dir);
    let shard_run = || {
        let mut c = bin();
        c.args(["--progress", "none", "shard", "run"])
            .arg(&dir)
            .args(["--index", "0"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        c
    };

    let first = shard_run().env(PAUSE_ENV, "8000").spawn().unwrap();
    let first_tmp = l.shards_dir().join(format!(
        "{}{}-{}",
        l.tmp_prefix(0),
        musclespace::campaign::shard::host(),
        first.id()
    ));
    wait_for_file(&first_tmp.join("shard.json"));
    let second = shard_run().spawn().unwrap();

    // A campaign run meanwhile: shard 0 skipped, the rest run, no merge.
    let run = bin()
        .args(["--progress", "none", "campaign", "run"])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert_eq!(run.status.code(), Some(4), "{stdout}");
    assert!(
        stdout.contains("3 shards run, 0 already done, 0 failed, 1 running elsewhere"),
        "{stdout}"
    );
    assert!(!dir.join("results").exists(), "merged with a shard running");
    assert!(
        first_tmp.join("shard.json").exists(),
        "the running shard's folder was touched"
    );

    // One process holds the campaign: a second run is refused, a merge waits.
    let held = musclespace::campaign::CampaignLock::acquire(&dir, "test").unwrap();
    let o = bin()
        .args(["--progress", "none", "campaign", "run"])
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(stderr.contains(".campaign.lock"), "{stderr}");

    let first = first.wait_with_output().unwrap();
    assert!(first.status.success(), "{first:?}");
    let second = second.wait_with_output().unwrap();
    let (out2, err2) = (
        String::from_utf8_lossy(&second.stdout),
        String::from_utf8_lossy(&second.stderr),
    );
    assert!(second.status.success(), "{out2}{err2}");
    assert!(err2.contains("waiting for it to end"), "{err2}");
    assert!(out2.contains("shard 0: already done"), "{out2}");
    assert!(matches!(
        shard_state(&Manifest::load(&dir).unwrap(), &l, 0),
        ShardState::Done(_)
    ));
    assert!(!l.failed_marker(0).exists());
    assert!(!first_tmp.exists());

    let mut merge = bin()
        .args(["--progress", "none", "campaign", "merge"])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The merge says it waits for the lock, and does not merge until it is free.
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = merge.stderr.take().unwrap();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line);
        }
    });
    let line = rx.recv_timeout(Duration::from_secs(60)).unwrap();
    assert!(line.contains("waiting for it to end"), "{line}");
    assert!(!dir.join("results").exists(), "merged under another's lock");
    drop(held);
    assert!(merge.wait().unwrap().success());
    assert_same_tree(&dir.join("results"), &reference.join("results"));
}

/// Reliability round 2, item 1 under a real Slurm: a running shard task is
/// requeued (`scontrol requeue`, as a preemption or node failure does); Slurm
/// kills it and runs it again, the rerun finds the killed run's folder
/// (its process gone) and redoes the shard, the merge runs, and the results
/// equal a single process's bit for bit.
#[test]
fn item01_slurm_requeue_of_a_running_shard_task_leaves_the_campaign_whole() {
    if let Err(why) = slurm_available() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but Slurm is unavailable: {why} (.ci/run starts it with ci/slurm/start-slurm.sh)");
        }
        eprintln!("SKIP slurm requeue: {why}; start one with ci/slurm/start-slurm.sh and export SLURM_CONF");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let (dir, reference) = planned_with_reference(tmp.path());
    let l = Layout::new(&dir);
    let out = bin()
        .args(["campaign", "submit"])
        .arg(&dir)
        .args(["--max-parallel", "2", "--time", "00:10:00"])
        .env(PAUSE_ENV, "15000")
        .env_remove(FAIL_ENV)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "submit: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sub = musclespace::campaign::slurm::submissions(&dir)
        .pop()
        .unwrap();
    let (arr, merge) = (sub.array_job.unwrap(), sub.merge_job);
    // Shard 0's task has computed and is paused before its rename.
    let end = Instant::now() + Duration::from_secs(300);
    let running = || {
        std::fs::read_dir(l.shards_dir()).ok().is_some_and(|rd| {
            rd.filter_map(|e| e.ok()).any(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with(&l.tmp_prefix(0))
                    && e.path().join("shard.json").exists()
            })
        })
    };
    while !running() {
        assert!(
            Instant::now() < end,
            "shard 0 never ran: {}",
            job_state(&arr)
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let rq = Command::new("scontrol")
        .args(["requeue", &format!("{arr}_0")])
        .output()
        .unwrap();
    assert!(
        rq.status.success(),
        "requeue: {}",
        String::from_utf8_lossy(&rq.stderr)
    );
    wait_for_jobs(&[arr.clone(), merge.clone()], Duration::from_secs(900));
    assert_eq!(job_state(&merge), "COMPLETED", "merge job");
    let m = Manifest::load(&dir).unwrap();
    for k in 0..m.shards.len() {
        assert_eq!(shard_state(&m, &l, k).name(), "done", "shard {k}");
    }
    assert!(!running(), "a temporary folder of shard 0 was left");
    assert_same_tree(&dir.join("results"), &reference.join("results"));
}

/// A campaign whose run has frames that cannot be sampled (muscles capped
/// at 0.4, no reserves: some frames of the example cannot be balanced)
/// merges to the same files as the run itself: the unsampled frames keep
/// their NaN rows, with the run's plot setting (both settings checked).
#[test]
fn a_campaign_with_infeasible_frames_merges_to_the_single_run() {
    for plots in [true, false] {
        let tmp = tempfile::tempdir().unwrap();
        let t = tmp.path();
        let file = t.join("infeasible.toml");
        std::fs::write(
            &file,
            format!(
                "schema_version = 1\nname = \"infeasible\"\n\
                 [[inputs]]\nname = \"example\"\nbuiltin = \"gait10dof18musc_walk\"\n\
                 [grid]\nwalk = [\"hit-and-run\"]\nseed = [3]\n\
                 [shards]\nframes = 2\nchains = 2\n\
                 [run.frames]\nstride = 10\n\
                 [run.actuators]\nmuscle_bounds = [0.0, 0.4]\nreserves = \"none\"\n\
                 [run.sampling]\nchains_per_frame = 2\nsamples_per_frame = 400\n\
                 [run.reduce]\njoints = [\"knee_r\"]\n\
                 [run.output]\nplots = {plots}\n"
            ),
        )
        .unwrap();
        let dir = t.join("c");
        plan(&file, &dir, false).unwrap();
        let o = run_all(&dir, ProgressMode::None, true).unwrap();
        assert!(o.failed.is_empty());
        let m = Manifest::load(&dir).unwrap();
        let lc = m.run_config(&dir, 0).unwrap();
        let direct = t.join("direct");
        let out = run_to_dir(&lc, &direct, ProgressMode::None).unwrap();
        let skipped = out
            .frames
            .iter()
            .filter(|f| matches!(f, musclespace::pipeline::sample::FrameRun::Skipped(_)))
            .count();
        assert!(
            skipped > 0 && skipped < out.frames.len(),
            "the test needs sampled and unsampled frames: {skipped} of {}",
            out.frames.len()
        );
        let merged = dir.join("results").join(&m.runs[0].entry.id);
        std::fs::remove_file(merged.join("config.toml")).unwrap();
        assert_same_tree(&merged, &direct.join("reduced"));
        // One row per frame of the run, sampled or not.
        let rr = std::fs::read_to_string(merged.join("range_ratio_lp.csv")).unwrap();
        assert_eq!(rr.lines().count(), out.frames.len() + 1, "{rr}");
        let nan_rows = rr
            .lines()
            .skip(1)
            .filter(|l| l.split(',').skip(1).all(|v| v == "NaN"))
            .count();
        assert_eq!(nan_rows, skipped, "{rr}");
        let pngs = std::fs::read_dir(&merged)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "png")
            })
            .count();
        assert_eq!(pngs > 0, plots, "plots = {plots}: {pngs} figures");
    }
}
