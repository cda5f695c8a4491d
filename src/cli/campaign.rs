//! `musclespace campaign …` and `shard run`.

use crate::error::Result;
use crate::exit::Exit;
use crate::progress::ProgressMode;
use std::path::Path;

/// `shard run`: one shard of a campaign, unless it is done.
pub fn shard_run(dir: &Path, index: usize, progress: ProgressMode) -> Result<Exit> {
    use crate::campaign::shard::{run_shard, ShardOutcome, WhenBusy};
    match run_shard(dir, index, progress, WhenBusy::Wait)? {
        ShardOutcome::AlreadyDone => println!("shard {index}: already done"),
        ShardOutcome::Busy => println!(
            "shard {index}: another process is running it (it holds {}); skipped",
            crate::campaign::Layout::new(dir).shard_lock(index).display()
        ),
        ShardOutcome::Ran(r) => println!(
            "shard {index} ({}: frames {}..{}, chains {}..{}): {} frames sampled, {} skipped, {:.2} s wall, {:.2} s core",
            r.run, r.frames[0], r.frames[1], r.chains[0], r.chains[1],
            r.frames_sampled, r.frames_skipped, r.wall_s, r.core_s
        ),
    }
    Ok(Exit::Success)
}

/// `campaign plan`: the shard manifest and, calibrated, the cost estimate.
pub fn plan(campaign: &Path, out: &Path, no_calibrate: bool) -> Result<Exit> {
    use crate::campaign::plan;
    let p = plan::plan(campaign, out, !no_calibrate)?;
    let m = &p.manifest;
    println!(
        "{}: {} runs, {} shards ({} frames x {} chains per shard) in {}",
        m.name,
        m.runs.len(),
        m.shards.len(),
        m.shard_size.frames,
        m.shard_size.chains,
        out.display()
    );
    if let Some(e) = &p.estimate {
        println!(
            "estimated {:.4} core-hours ({:.0} core-s; stated range {:.0}-{:.0} core-s: the spread of {} timings per calibration point, widened {}x for the cost model's error); costliest shard about {:.1} core-s (its wall time on one thread; more threads shorten it); campaign submit's default --time {}",
            e.core_hours,
            e.core_hours * 3600.0,
            e.core_hours_range[0] * 3600.0,
            e.core_hours_range[1] * 3600.0,
            crate::campaign::plan::CALIBRATION_REPEATS,
            crate::campaign::plan::MODEL_ERROR,
            e.max_shard_core_s_high,
            e.slurm_time
        );
    }
    Ok(Exit::Success)
}

/// `campaign run`: every shard that is not done, here, then the merge.
pub fn run(dir: &Path, no_merge: bool, progress: ProgressMode) -> Result<Exit> {
    use crate::campaign::run_all;
    let o = run_all(dir, progress, !no_merge)?;
    for (k, s) in &o.ran {
        println!("shard {k}: done in {s:.2} s");
    }
    for (k, e) in &o.failed {
        eprintln!("shard {k}: failed: {e}");
    }
    for k in &o.busy {
        eprintln!("shard {k}: another process is running it; skipped");
    }
    let busy = if o.busy.is_empty() {
        String::new()
    } else {
        format!(", {} running elsewhere (not merged)", o.busy.len())
    };
    println!(
        "{} shards run, {} already done, {} failed{busy}{}",
        o.ran.len(),
        o.already_done,
        o.failed.len(),
        if o.merged.is_some() {
            format!("; merged into {}", dir.join("results").display())
        } else {
            String::new()
        }
    );
    Ok(if !o.failed.is_empty() {
        Exit::Other
    } else {
        Exit::partial_unless(o.busy.is_empty())
    })
}

/// `campaign status`: every shard's state from the files, and the queue.
pub fn status(dir: &Path) -> Result<Exit> {
    use crate::campaign::{plan, shard, slurm};
    let m = plan::Manifest::load(dir)?;
    let st = shard::states(&m, dir);
    let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
    for (k, s) in st.iter().enumerate() {
        *counts.entry(s.name()).or_default() += 1;
        let sh = &m.shards[k];
        let detail = match s {
            shard::ShardState::Done(r) => {
                format!(
                    "{:.2} s wall, {:.2} s core on {}",
                    r.wall_s, r.core_s, r.host
                )
            }
            shard::ShardState::Running(o) | shard::ShardState::Interrupted(o) => o.clone(),
            shard::ShardState::Failed(e) | shard::ShardState::Damaged(e) => e.clone(),
            shard::ShardState::Missing => String::new(),
        };
        println!(
            "shard {k:4} {} frames {}..{} chains {}..{}: {} {detail}",
            m.runs[sh.run].entry.id,
            sh.frames[0],
            sh.frames[1],
            sh.chains[0],
            sh.chains[1],
            s.name()
        );
    }
    let c: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("{} shards: {}", st.len(), c.join(", "));
    match slurm::squeue(dir) {
        None => println!("squeue: not available"),
        Some(lines) if lines.is_empty() => println!("squeue: no recorded jobs queued"),
        Some(lines) => {
            for l in lines {
                println!("squeue: {l}");
            }
        }
    }
    // Failed or damaged shards make the status a partial result (exit 4), for scripts.
    let failed = st.iter().any(|s| {
        matches!(
            s,
            shard::ShardState::Failed(_) | shard::ShardState::Damaged(_)
        )
    });
    Ok(Exit::partial_unless(!failed))
}

/// `campaign submit`: the array of shards that are not done and the merge job.
pub fn submit(dir: &Path, o: &crate::campaign::slurm::SubmitOptions) -> Result<Exit> {
    let s = crate::campaign::slurm::submit(dir, o)?;
    match &s.array_job {
        Some(a) => println!(
            "submitted array job {a} (shards {}) and merge job {} (afterok:{a})",
            s.array_spec, s.merge_job
        ),
        None => println!("every shard is done; submitted merge job {}", s.merge_job),
    }
    match (&s.time, &o.time) {
        (Some(t), None) => println!("--time {t} per job, from the plan's estimate (estimate.json)"),
        (None, _) => println!("no --time: the plan has no estimate (planned with --no-calibrate)"),
        _ => {}
    }
    Ok(Exit::Success)
}

/// `campaign merge`: every run's results from its shards.
pub fn merge(dir: &Path) -> Result<Exit> {
    let o = crate::campaign::merge::merge(dir)?;
    println!(
        "merged {} runs into {}; per-shard summary in summary.csv",
        o.runs.len(),
        dir.join("results").display()
    );
    Ok(Exit::Success)
}
