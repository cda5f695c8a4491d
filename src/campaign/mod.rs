//! Campaigns: many runs (inputs × parameter grid × sample-size study) split
//! into shards (run, frame range, chain range) that run as Slurm array tasks
//! or locally, with atomic shard outputs, exact merges and resume.
//!
//! - [`spec`]: the campaign file and its expansion into run configs.
//! - [`plan`]: the deterministic shard manifest and the core-hours estimate.
//! - [`shard`]: one shard (what a task runs), atomic outputs, shard status.
//! - [`merge`]: exact merge of reducer states per run, results, summary.
//! - [`slurm`]: sbatch scripts, array + afterok merge submission, squeue.
//!
//! **Invariant:** a shard counts as done only when `shards/<K>/DONE` exists;
//! it is written after its folder was renamed from a temporary name, so a
//! killed task never leaves a done shard. Chains keep their global (seed,
//! frame, chain) streams and the reducers their `chains_per_frame`, so any
//! shard split merges to exactly the single-process result.
//!
//! Campaign folder layout (see `docs/campaigns.md`): `campaign.toml`,
//! `manifest.json`, `estimate.json`, `runs/<id>/config.toml`,
//! `shards/<K>/{state.json,contexts.json,reduce_config.json,diagnostics.csv,
//! shard.json,samples.mcap,DONE}`, `shards/.<K>.tmp-<host>-<pid>/` (in
//! progress), `shards/<K>.failed`, `slurm/` (scripts, logs, jobs.json),
//! `results/<id>/` (tables, plots), `results/summary.{csv,json}`,
//! `results/runs.csv`, `results/convergence.csv`.

pub mod grid;
pub mod merge;
pub mod plan;
pub mod shard;
pub mod slurm;
pub mod spec;
pub mod study;

use std::path::{Path, PathBuf};

/// Test hook: a comma-separated list of shard indices that fail on purpose
/// (exit non-zero before writing anything).
pub const FAIL_ENV: &str = "MUSCLESPACE_FAIL_SHARD";
/// Test hook: milliseconds a shard sleeps after writing its files into the
/// temporary folder and before the rename (to kill it mid-write).
pub const PAUSE_ENV: &str = "MUSCLESPACE_SHARD_PAUSE_MS";

/// Paths inside a campaign folder.
#[derive(Debug, Clone)]
pub struct Layout {
    pub dir: PathBuf,
}

impl Layout {
    pub fn new(dir: &Path) -> Layout {
        Layout {
            dir: dir.to_path_buf(),
        }
    }
    pub fn manifest(&self) -> PathBuf {
        self.dir.join("manifest.json")
    }
    pub fn estimate(&self) -> PathBuf {
        self.dir.join("estimate.json")
    }
    pub fn run_config(&self, run_id: &str) -> PathBuf {
        self.dir.join("runs").join(run_id).join("config.toml")
    }
    pub fn shards_dir(&self) -> PathBuf {
        self.dir.join("shards")
    }
    pub fn shard(&self, k: usize) -> PathBuf {
        self.shards_dir().join(format!("{k:04}"))
    }
    pub fn done_marker(&self, k: usize) -> PathBuf {
        self.shard(k).join("DONE")
    }
    pub fn failed_marker(&self, k: usize) -> PathBuf {
        self.shards_dir().join(format!("{k:04}.failed"))
    }
    /// The OS lock a process holds while it runs shard `k`.
    pub fn shard_lock(&self, k: usize) -> PathBuf {
        self.shards_dir().join(format!(".{k:04}.lock"))
    }
    /// The OS lock `campaign run` and `campaign merge` hold.
    pub fn campaign_lock(&self) -> PathBuf {
        self.dir.join(".campaign.lock")
    }
    /// Prefix of the temporary folders of shard `k`.
    pub fn tmp_prefix(&self, k: usize) -> String {
        format!(".{k:04}.tmp-")
    }
    pub fn slurm_dir(&self) -> PathBuf {
        self.dir.join("slurm")
    }
    pub fn results(&self) -> PathBuf {
        self.dir.join("results")
    }
}

/// Result of `campaign run`.
pub struct LocalOutcome {
    /// Shards run now, with their wall time.
    pub ran: Vec<(usize, f64)>,
    pub already_done: usize,
    /// Shards another process was running (skipped here).
    pub busy: Vec<usize>,
    pub failed: Vec<(usize, String)>,
    pub merged: Option<merge::MergeOutcome>,
}

/// `campaign run`: every not-done shard in this process, one after the
/// other, each on the whole rayon pool (all cores: chains of a shard's
/// frames run in parallel); then the merge if every shard is done. A shard
/// another process is running (a Slurm task, `shard run`) is skipped, and
/// then there is no merge.
pub fn run_all(
    dir: &Path,
    progress: crate::progress::ProgressMode,
    do_merge: bool,
) -> crate::error::Result<LocalOutcome> {
    let m = plan::Manifest::load(dir)?;
    let _lock = CampaignLock::acquire(dir, "campaign run")?;
    let mut out = LocalOutcome {
        ran: Vec::new(),
        already_done: 0,
        busy: Vec::new(),
        failed: Vec::new(),
        merged: None,
    };
    for k in 0..m.shards.len() {
        let t = std::time::Instant::now();
        match shard::run_shard(dir, k, progress, shard::WhenBusy::Skip) {
            Ok(shard::ShardOutcome::AlreadyDone) => out.already_done += 1,
            Ok(shard::ShardOutcome::Busy) => out.busy.push(k),
            Ok(shard::ShardOutcome::Ran(_)) => out.ran.push((k, t.elapsed().as_secs_f64())),
            Err(e) => out.failed.push((k, format!("{e:#}"))),
        }
    }
    if do_merge && out.failed.is_empty() && out.busy.is_empty() {
        out.merged = Some(merge::merge_unlocked(dir)?);
    }
    Ok(out)
}

/// The campaign's OS lock, held by `campaign run` and `campaign merge`
/// until dropped: a second one is refused, naming the lock.
pub struct CampaignLock {
    _file: std::fs::File,
}

impl CampaignLock {
    /// Blocks until no other process holds the campaign (a second merge job
    /// waits for the first and merges again, to the same files).
    pub fn wait(dir: &Path, what: &str) -> crate::error::Result<CampaignLock> {
        use crate::error::Context;
        let path = Layout::new(dir).campaign_lock();
        if let Some(file) = crate::output::try_lock_file(&path)? {
            return Ok(CampaignLock { _file: file });
        }
        eprintln!(
            "{what}: another process holds {}; waiting for it to end",
            path.display()
        );
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
            .with_context(|| format!("opening the lock file {}", path.display()))?;
        file.lock()
            .with_context(|| format!("locking {}", path.display()))?;
        Ok(CampaignLock { _file: file })
    }

    /// Takes the campaign's lock or refuses, naming it.
    pub fn acquire(dir: &Path, what: &str) -> crate::error::Result<CampaignLock> {
        let path = Layout::new(dir).campaign_lock();
        match crate::output::try_lock_file(&path)? {
            Some(file) => Ok(CampaignLock { _file: file }),
            None => crate::bail!(
                "{what}: the campaign in {} is being run or merged by another process \
                 (it holds {}); wait for it to end (`campaign status` shows the shards)",
                dir.display(),
                path.display()
            ),
        }
    }
}

pub(crate) use crate::output::csv_field;
