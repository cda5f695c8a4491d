//! `campaign submit`: sbatch scripts (an array over the not-done shards,
//! `SLURM_ARRAY_TASK_ID` → shard) and a merge job with
//! `--dependency=afterok:<array> --kill-on-invalid-dep=yes`, so a failed
//! task cancels the merge instead of leaving it pending forever.
//! Re-submitting submits only the shards that are not done.

use super::plan::Manifest;
use super::shard::states;
use super::Layout;
use crate::bail;
use crate::error::{Context, Result};
use crate::output::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

/// sbatch options of `campaign submit`.
#[derive(Debug, Clone, Default)]
pub struct SubmitOptions {
    pub partition: Option<String>,
    pub time: Option<String>,
    pub mem: Option<String>,
    /// Array throttle (`--array=...%K`).
    pub max_parallel: Option<usize>,
    /// CPUs per array task (the shard's rayon threads).
    pub cpus_per_task: usize,
    /// The `musclespace` binary the jobs run (default: this executable).
    pub exe: Option<PathBuf>,
}

/// One submission, appended to `slurm/jobs.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Submission {
    /// `None` when every shard was already done (merge only).
    pub array_job: Option<String>,
    pub merge_job: String,
    pub indices: Vec<usize>,
    pub array_spec: String,
    /// `--time` of the jobs: given, from the plan's estimate, or none.
    #[serde(default)]
    pub time: Option<String>,
}

/// Compresses sorted indices to sbatch's `0-3,5,7-9`.
pub fn array_spec(idx: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && idx[j + 1] == idx[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            idx[i].to_string()
        } else {
            format!("{}-{}", idx[i], idx[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The two batch scripts (array task, merge).
pub fn scripts(m: &Manifest, dir: &Path, o: &SubmitOptions, exe: &Path) -> (String, String) {
    let logs = Layout::new(dir).slurm_dir().join("logs");
    let mut common = String::new();
    for (k, v) in [
        ("partition", &o.partition),
        ("time", &o.time),
        ("mem", &o.mem),
    ] {
        if let Some(v) = v {
            common.push_str(&format!("#SBATCH --{k}={v}\n"));
        }
    }
    let exe = sh_quote(&exe.to_string_lossy());
    let d = sh_quote(&dir.to_string_lossy());
    let shard = format!(
        "#!/bin/bash\n\
         # musclespace campaign '{name}': one array task per shard (SLURM_ARRAY_TASK_ID = shard index).\n\
         # Submitted by `musclespace campaign submit`, which passes --array (the not-done shards).\n\
         #SBATCH --job-name=ms-{name}\n\
         #SBATCH --output={logs}/shard-%a-job%A.out\n\
         #SBATCH --cpus-per-task={cpus}\n\
         {common}set -euo pipefail\n\
         exec {exe} --progress log --threads \"${{SLURM_CPUS_PER_TASK:-{cpus}}}\" shard run {d} --index \"$SLURM_ARRAY_TASK_ID\"\n",
        name = m.name,
        logs = logs.display(),
        cpus = o.cpus_per_task.max(1),
    );
    let merge = format!(
        "#!/bin/bash\n\
         # musclespace campaign '{name}': merge, after every array task succeeded\n\
         # (submitted with --dependency=afterok:<array> --kill-on-invalid-dep=yes).\n\
         #SBATCH --job-name=ms-{name}-merge\n\
         #SBATCH --output={logs}/merge-job%j.out\n\
         #SBATCH --cpus-per-task=1\n\
         {common}set -euo pipefail\n\
         exec {exe} --progress log campaign merge {d}\n",
        name = m.name,
        logs = logs.display(),
    );
    (shard, merge)
}

fn sbatch(args: &[String]) -> Result<String> {
    let out = Command::new("sbatch")
        .args(args)
        .output()
        .context("running sbatch (is Slurm installed and SLURM_CONF set?)")?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let s = String::from_utf8_lossy(&out.stdout);
    // --parsable prints `jobid[;cluster]`.
    Ok(s.trim().split(';').next().unwrap_or("").to_string())
}

/// Writes the scripts and submits the not-done shards and the merge.
pub fn submit(dir: &Path, o: &SubmitOptions) -> Result<Submission> {
    let dir = std::fs::canonicalize(dir).with_context(|| format!("resolving {}", dir.display()))?;
    let m = Manifest::load(&dir)?;
    let l = Layout::new(&dir);
    let exe = match &o.exe {
        Some(e) => e.clone(),
        None => std::env::current_exe().context("locating the musclespace binary")?,
    };
    // Without --time, the plan's estimate sets it (with its margin).
    let mut o = o.clone();
    if o.time.is_none() {
        o.time = std::fs::read_to_string(l.estimate())
            .ok()
            .and_then(|t| serde_json::from_str::<super::plan::Estimate>(&t).ok())
            .map(|e| e.slurm_time);
    }
    let (shard, merge) = scripts(&m, &dir, &o, &exe);
    let sd = l.slurm_dir();
    std::fs::create_dir_all(sd.join("logs"))?;
    let shard_script = sd.join("shard.sbatch");
    let merge_script = sd.join("merge.sbatch");
    write_atomic(&shard_script, shard.as_bytes())?;
    write_atomic(&merge_script, merge.as_bytes())?;
    let pending: Vec<usize> = states(&m, &dir)
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.is_done())
        .map(|(k, _)| k)
        .collect();
    let spec = array_spec(&pending);
    let chdir = format!("--chdir={}", dir.display());
    let (array_job, merge_job) = if pending.is_empty() {
        let mj = sbatch(&[
            "--parsable".into(),
            chdir,
            merge_script.to_string_lossy().into(),
        ])?;
        (None, mj)
    } else {
        let arr = match o.max_parallel {
            Some(k) => format!("--array={spec}%{k}"),
            None => format!("--array={spec}"),
        };
        let aj = sbatch(&[
            "--parsable".into(),
            chdir.clone(),
            arr,
            shard_script.to_string_lossy().into(),
        ])?;
        let mj = sbatch(&[
            "--parsable".into(),
            chdir,
            format!("--dependency=afterok:{aj}"),
            "--kill-on-invalid-dep=yes".into(),
            merge_script.to_string_lossy().into(),
        ])?;
        (Some(aj), mj)
    };
    let sub = Submission {
        array_job,
        merge_job,
        indices: pending,
        array_spec: spec,
        time: o.time.clone(),
    };
    let jobs_path = sd.join("jobs.json");
    let mut all: Vec<Submission> = std::fs::read_to_string(&jobs_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    all.push(sub.clone());
    write_atomic(&jobs_path, serde_json::to_string_pretty(&all)?.as_bytes())?;
    Ok(sub)
}

/// The submissions recorded in `slurm/jobs.json`.
pub fn submissions(dir: &Path) -> Vec<Submission> {
    std::fs::read_to_string(Layout::new(dir).slurm_dir().join("jobs.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// `squeue` lines (`jobid state reason`) for the recorded jobs still known
/// to Slurm; `None` when squeue is unavailable.
pub fn squeue(dir: &Path) -> Option<Vec<String>> {
    let ids: Vec<String> = submissions(dir)
        .into_iter()
        .flat_map(|s| s.array_job.into_iter().chain([s.merge_job]))
        .collect();
    if ids.is_empty() {
        return Some(Vec::new());
    }
    let out = Command::new("squeue")
        .args(["-h", "-j", &ids.join(","), "-o", "%i %j %T %r"])
        .output()
        .ok()?;
    if !out.status.success() {
        // Jobs purged from the controller make squeue fail: say so.
        return Some(vec![format!(
            "squeue: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        )]);
    }
    Some(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(String::from)
            .collect(),
    )
}
