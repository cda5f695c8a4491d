//! `shard run DIR --index K`: one shard, written atomically, and the status
//! of every shard read back from the files.
//!
//! A shard writes into `shards/.<K>.tmp-<host>-<pid>/`, renames it to
//! `shards/<K>/`, then writes `shards/<K>/DONE`. Without `DONE` a shard is
//! not done, whatever else exists; its leftovers are removed when it runs
//! again. A process runs shard `K` only while it holds the OS lock
//! `shards/.<K>.lock`: a second process (a requeued Slurm task, a second
//! `campaign submit` or `campaign run`) skips the shard instead of removing
//! the first one's files, and a shard with a valid `DONE` is never removed.

use super::plan::{Manifest, ShardSpec};
use super::{Layout, FAIL_ENV, PAUSE_ENV};
use crate::bail;
use crate::error::{Context, Result};
use crate::output::write_atomic;
use crate::pipeline::RunPlan;
use crate::progress::ProgressMode;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// `shard.json` (also the content of `DONE`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardRecord {
    pub index: usize,
    pub run: String,
    pub frames: [usize; 2],
    pub chains: [u32; 2],
    pub host: String,
    pub threads: usize,
    pub started_unix_s: f64,
    pub wall_s: f64,
    /// CPU time of the process (user + system) while the shard ran, s.
    pub core_s: f64,
    pub frames_sampled: usize,
    pub frames_skipped: usize,
    /// `output::config_hash` of the run config the shard sampled; a shard
    /// of another config (the campaign was re-planned) is not done.
    #[serde(default)]
    pub config_hash: String,
    /// Size and CRC-32 of every file the shard wrote (in `DONE` only):
    /// a damaged or truncated file makes the shard not done.
    #[serde(default)]
    pub files: std::collections::BTreeMap<String, FileCheck>,
}

/// What `DONE` records of one file of a shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileCheck {
    pub bytes: u64,
    /// CRC-32 as 8 hex digits; absent for `samples.mcap`, whose chunks
    /// carry their own CRCs (a full pass over a large file would make
    /// `campaign status` slow).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crc32: Option<String>,
}

/// Files of a shard folder checked by size only.
const SIZE_ONLY: &[&str] = &["samples.mcap"];

fn file_check(path: &Path, name: &str) -> Result<FileCheck> {
    if SIZE_ONLY.contains(&name) {
        let bytes = std::fs::metadata(path)
            .with_context(|| format!("reading {}", path.display()))?
            .len();
        return Ok(FileCheck { bytes, crc32: None });
    }
    let data = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(FileCheck {
        bytes: data.len() as u64,
        crc32: Some(format!("{:08x}", crc32fast::hash(&data))),
    })
}

/// Checks of every file in a finished shard folder.
fn file_checks(dir: &Path) -> Result<std::collections::BTreeMap<String, FileCheck>> {
    let mut out = std::collections::BTreeMap::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name == "DONE" || !e.file_type()?.is_file() {
            continue;
        }
        out.insert(name.clone(), file_check(&e.path(), &name)?);
    }
    Ok(out)
}

/// Why a `DONE` record does not describe the shard folder, if it does not.
fn verify_done(rec: &ShardRecord, shard_dir: &Path, config_hash: &str) -> Option<String> {
    if rec.files.is_empty() || rec.config_hash.is_empty() {
        return Some("DONE has no file checks (an older version wrote it)".into());
    }
    if rec.config_hash != config_hash {
        return Some(format!(
            "DONE is for config {} but the campaign's run config is {config_hash} (re-planned)",
            rec.config_hash
        ));
    }
    for (name, want) in &rec.files {
        let path = shard_dir.join(name);
        match file_check(&path, name) {
            Ok(have) if have == *want => {}
            Ok(have) => {
                return Some(format!(
                    "{} is damaged: {} bytes{}, DONE recorded {} bytes{}",
                    path.display(),
                    have.bytes,
                    have.crc32
                        .map(|c| format!(" crc32 {c}"))
                        .unwrap_or_default(),
                    want.bytes,
                    want.crc32
                        .as_ref()
                        .map(|c| format!(" crc32 {c}"))
                        .unwrap_or_default()
                ))
            }
            Err(e) => return Some(format!("{e:#}")),
        }
    }
    None
}

/// What `run_shard` did.
#[derive(Debug)]
pub enum ShardOutcome {
    Ran(ShardRecord),
    AlreadyDone,
    /// Another process holds the shard's lock (is running it): skipped.
    Busy,
}

pub fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "localhost".into())
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Whether `shard` is listed in `$MUSCLESPACE_FAIL_SHARD`.
fn injected_fault(k: usize) -> bool {
    std::env::var(FAIL_ENV).is_ok_and(|v| {
        v.split(',')
            .filter_map(|x| x.trim().parse::<usize>().ok())
            .any(|x| x == k)
    })
}

/// What `run_shard` does when another process holds the shard's lock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WhenBusy {
    /// Return [`ShardOutcome::Busy`] at once (`campaign run`: other shards
    /// can go on).
    Skip,
    /// Wait until the lock is free, then run the shard unless it is done
    /// (`shard run`: a second task of the same shard ends with the first).
    Wait,
}

/// Runs shard `k` of the campaign in `dir` (skips it when done).
pub fn run_shard(
    dir: &Path,
    k: usize,
    progress: ProgressMode,
    busy: WhenBusy,
) -> Result<ShardOutcome> {
    let m = Manifest::load(dir)?;
    let Some(sh) = m.shards.get(k).copied() else {
        bail!(
            "shard {k}: the campaign in {} has {} shards (0..{})",
            dir.display(),
            m.shards.len(),
            m.shards.len().saturating_sub(1)
        );
    };
    let l = Layout::new(dir);
    std::fs::create_dir_all(l.shards_dir())
        .with_context(|| format!("creating {}", l.shards_dir().display()))?;
    // Held until this function returns: the lock is the shard's ownership.
    let _lock = match crate::output::try_lock_file(&l.shard_lock(k))? {
        Some(f) => f,
        None if busy == WhenBusy::Skip => return Ok(ShardOutcome::Busy),
        None => wait_for_lock(&l.shard_lock(k), k)?,
    };
    if shard_state(&m, &l, k).is_done() {
        return Ok(ShardOutcome::AlreadyDone);
    }
    // A DONE that does not match its folder (damaged, another config) goes too.
    let _ = std::fs::remove_file(l.done_marker(k));
    remove_leftovers(&l, k)?;
    let tmp = l.shards_dir().join(format!(
        "{}{}-{}",
        l.tmp_prefix(k),
        host(),
        std::process::id()
    ));
    let result = (|| {
        if injected_fault(k) {
            bail!("shard {k}: injected fault ({FAIL_ENV})");
        }
        let rec = compute(&m, dir, &sh, &tmp, progress)?;
        if let Some(ms) = std::env::var(PAUSE_ENV).ok().and_then(|v| v.parse().ok()) {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        let fin = l.shard(k);
        if fin.exists() {
            std::fs::remove_dir_all(&fin)?;
        }
        std::fs::rename(&tmp, &fin)
            .with_context(|| format!("renaming {} to {}", tmp.display(), fin.display()))?;
        let rec = ShardRecord {
            files: file_checks(&fin)?,
            ..rec
        };
        let mut json = serde_json::to_string_pretty(&rec)?;
        json.push('\n');
        crate::output::flush_written();
        crate::output::write_durable(&l.done_marker(k), json.as_bytes())?;
        Ok(rec)
    })();
    match result {
        Ok(rec) => {
            let _ = std::fs::remove_file(l.failed_marker(k));
            Ok(ShardOutcome::Ran(rec))
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            let note = serde_json::json!({
                "index": k,
                "host": host(),
                "unix_s": unix_now(),
                "error": format!("{e:#}"),
            });
            let _ = crate::output::write_json(&l.failed_marker(k), &note);
            Err(e)
        }
    }
}

fn wait_for_lock(path: &Path, k: usize) -> Result<std::fs::File> {
    eprintln!(
        "shard {k}: another process is running it (it holds {}); waiting for it to end",
        path.display()
    );
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .with_context(|| format!("opening the lock file {}", path.display()))?;
    f.lock()
        .with_context(|| format!("locking {}", path.display()))?;
    Ok(f)
}

/// Removes a not-done `shards/<K>/` and the temporary folders of shard `k`.
fn remove_leftovers(l: &Layout, k: usize) -> Result<()> {
    let fin = l.shard(k);
    if fin.exists() {
        std::fs::remove_dir_all(&fin).with_context(|| format!("removing {}", fin.display()))?;
    }
    for t in tmp_dirs(l, k) {
        std::fs::remove_dir_all(&t).with_context(|| format!("removing {}", t.display()))?;
    }
    Ok(())
}

fn tmp_dirs(l: &Layout, k: usize) -> Vec<PathBuf> {
    let prefix = l.tmp_prefix(k);
    let Ok(rd) = std::fs::read_dir(l.shards_dir()) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

/// Solves, samples and reduces the shard into `tmp`.
fn compute(
    m: &Manifest,
    dir: &Path,
    sh: &ShardSpec,
    tmp: &Path,
    progress: ProgressMode,
) -> Result<ShardRecord> {
    let started = Instant::now();
    let started_unix = unix_now();
    let cpu0 = crate::resources::process_cpu_s();
    let run = &m.runs[sh.run];
    let lc = m.run_config(dir, sh.run)?;
    let spec = RunPlan::from_config(&lc, &Default::default())?;
    let samples = run.store_samples;
    let out = crate::files::run::compute_into(
        &spec,
        sh.frames[0]..sh.frames[1],
        sh.chains[0]..sh.chains[1],
        samples,
        tmp,
        progress,
    )?;
    let skipped = out
        .frames
        .iter()
        .filter(|f| matches!(f, crate::pipeline::sample::FrameRun::Skipped(_)))
        .count();
    let rec = ShardRecord {
        index: sh.index,
        run: run.entry.id.clone(),
        frames: sh.frames,
        chains: sh.chains,
        host: host(),
        threads: rayon::current_num_threads(),
        started_unix_s: started_unix,
        wall_s: started.elapsed().as_secs_f64(),
        core_s: crate::resources::process_cpu_s() - cpu0,
        frames_sampled: out.frames.len() - skipped,
        frames_skipped: skipped,
        config_hash: crate::output::config_hash(&run.entry.config_toml),
        files: Default::default(),
    };
    let mut json = serde_json::to_string_pretty(&rec)?;
    json.push('\n');
    write_atomic(&tmp.join("shard.json"), json.as_bytes())?;
    Ok(rec)
}

/// A shard's state as seen from the files.
#[derive(Debug, Clone, PartialEq)]
pub enum ShardState {
    Done(Box<ShardRecord>),
    /// A temporary folder of a live process on this host (or of another host).
    Running(String),
    /// Left by a process that is gone (killed or preempted): redone on the next run.
    Interrupted(String),
    Failed(String),
    /// `DONE` exists but does not match the folder (a truncated or changed
    /// file, another config): redone on the next run.
    Damaged(String),
    Missing,
}

impl ShardState {
    pub fn name(&self) -> &'static str {
        match self {
            ShardState::Done(_) => "done",
            ShardState::Running(_) => "running",
            ShardState::Interrupted(_) => "interrupted",
            ShardState::Failed(_) => "failed",
            ShardState::Damaged(_) => "damaged",
            ShardState::Missing => "missing",
        }
    }
    pub fn is_done(&self) -> bool {
        matches!(self, ShardState::Done(_))
    }
}

fn pid_alive(pid: u32) -> bool {
    // A zombie counts as dead.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .and_then(|x| x.1.split_whitespace().next())
            .is_some_and(|st| st != "Z" && st != "X")
    })
}

impl PartialEq for ShardRecord {
    fn eq(&self, o: &Self) -> bool {
        self.index == o.index && self.started_unix_s == o.started_unix_s
    }
}

/// The state of shard `k` from the files in `dir`. A `DONE` marker counts
/// only when it parses, names the campaign's run config and every file it
/// lists has its recorded size (and CRC); otherwise the shard is damaged.
pub fn shard_state(m: &Manifest, l: &Layout, k: usize) -> ShardState {
    if let Ok(text) = std::fs::read_to_string(l.done_marker(k)) {
        let why = match serde_json::from_str::<ShardRecord>(&text) {
            Ok(rec) => {
                let hash = m
                    .shards
                    .get(k)
                    .and_then(|sh| m.runs.get(sh.run))
                    .map(|r| crate::output::config_hash(&r.entry.config_toml))
                    .unwrap_or_default();
                match verify_done(&rec, &l.shard(k), &hash) {
                    None => return ShardState::Done(Box::new(rec)),
                    Some(why) => why,
                }
            }
            Err(e) => format!("{} is not a valid record: {e}", l.done_marker(k).display()),
        };
        return ShardState::Damaged(why);
    }
    let me = host();
    for t in tmp_dirs(l, k) {
        let name = t
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let owner = name.trim_start_matches(&l.tmp_prefix(k)).to_string();
        if let Some((h, pid)) = owner.rsplit_once('-') {
            let alive = h != me || pid.parse().is_ok_and(pid_alive);
            return if alive {
                ShardState::Running(owner)
            } else {
                ShardState::Interrupted(owner)
            };
        }
    }
    if l.shard(k).exists() {
        return ShardState::Interrupted("renamed, no DONE marker".into());
    }
    if let Ok(text) = std::fs::read_to_string(l.failed_marker(k)) {
        let msg = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["error"].as_str().map(String::from))
            .unwrap_or(text);
        return ShardState::Failed(msg);
    }
    ShardState::Missing
}

/// States of every shard of the manifest.
pub fn states(m: &Manifest, dir: &Path) -> Vec<ShardState> {
    let l = Layout::new(dir);
    (0..m.shards.len()).map(|k| shard_state(m, &l, k)).collect()
}
