//! Reductions of a run's samples: the per-frame contexts built from the
//! solve (online, during `run`) and the finished tables and plots.

use crate::bail;
use crate::error::Result;
use crate::inputs::measured::Measured;
use crate::reducers::{FrameContext, FrameReducer, ReduceConfig, Reduction, Tables};
use std::path::{Path, PathBuf};

/// Every frame (index, time) of the runs in `paths` and their muscle names,
/// from the files' metadata (frames without samples included).
pub fn run_frames_of(paths: &[std::path::PathBuf]) -> Result<(Vec<(usize, f64)>, Vec<String>)> {
    let mut frames = std::collections::BTreeMap::new();
    let mut names = Vec::new();
    for p in paths {
        let r = crate::stream::SampleReader::open(p)?;
        let m = r.metadata();
        for (&f, &t) in m.frame_indices.iter().zip(&m.frame_times_s) {
            frames.insert(f, t);
        }
        names = m.actuator_names[..m.n_muscles].to_vec();
    }
    Ok((frames.into_iter().collect(), names))
}

/// A force trajectory file (`time,force`, N) resampled to the tables' frames,
/// for the RMSE/R² table.
pub fn supplied_trajectory(t: &Tables, name: &str, path: &Path) -> Result<(String, Vec<f64>)> {
    let m = Measured::read(path, crate::inputs::measured::ForceUnit::Newton, None)?;
    Ok((
        name.to_string(),
        t.times()
            .iter()
            .map(|&x| m.at(x).unwrap_or(f64::NAN))
            .collect(),
    ))
}

/// A measured force given on the command line of `reduce`.
pub struct MeasuredArg {
    pub path: std::path::PathBuf,
    pub unit: crate::inputs::measured::ForceUnit,
    pub joint: Option<String>,
    /// Label of the force in tables and plots (default "reference").
    pub label: Option<String>,
}

/// Offline reduction of one or more sample files (shards of one campaign
/// merge exactly). Returns the tables and notes for the user (partial files).
pub fn reduce_files(
    paths: &[std::path::PathBuf],
    measured: Option<&MeasuredArg>,
) -> Result<(Tables, Vec<String>)> {
    // Files that are not shards of one run are bad input files (exit 3).
    use crate::stream::StreamError;
    let (readers, mut notes) = open_shards(paths).map_err(StreamError)?;
    let (mut cfg, mut contexts) = shard_contexts(&readers).map_err(StreamError)?;
    if let Some(m) = measured {
        apply_measured(m, &mut cfg, &mut contexts)?;
    }
    let mut reduction = Reduction::new(cfg, contexts.into_values())?;
    let draws = reduce_batches(&readers, &mut reduction)?;
    notes.extend(short_frames_note(&readers[0], &draws));
    Ok((reduction.finish(), notes))
}

type Reader = crate::stream::SampleReader;

/// Opens every file once (the same file twice would count its draws
/// twice), with notes on incomplete files and runs.
fn open_shards(paths: &[std::path::PathBuf]) -> Result<(Vec<Reader>, Vec<String>)> {
    use crate::stream::SampleReader;
    let mut notes = Vec::new();
    let mut readers = Vec::new();
    let mut seen_paths: Vec<(std::path::PathBuf, &std::path::PathBuf)> = Vec::new();
    for p in paths {
        // The same file twice would count its draws twice.
        let canon = std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        if let Some((_, q)) = seen_paths.iter().find(|(c, _)| *c == canon) {
            bail!(
                "{} and {} are the same file: each shard may be given once",
                q.display(),
                p.display()
            );
        }
        seen_paths.push((canon, p));
        let r = SampleReader::open(p)?;
        if !r.is_complete() {
            notes.push(format!(
                "{} is incomplete (a killed run): reducing its complete chunks only{}",
                r.path().display(),
                r.recovery_note()
                    .map(|n| format!(" ({n})"))
                    .unwrap_or_default()
            ));
        }
        // The run's own manifest beside the file: a run that did not complete.
        let manifest = p.parent().map(|d| d.join(crate::output::RUN_MANIFEST));
        if let Some(m) = manifest.and_then(|m| std::fs::read(&m).ok()) {
            let v: serde_json::Value = serde_json::from_slice(&m).unwrap_or_default();
            if v["status"] != "complete" {
                notes.push(format!(
                    "{}: the run that wrote it is not complete ({} says status {})",
                    p.display(),
                    crate::output::RUN_MANIFEST,
                    v["status"]
                ));
            }
        }
        readers.push(r);
    }
    if readers.is_empty() {
        bail!("no sample file given")
    }
    Ok((readers, notes))
}

/// A config without its `[frames]` table (the text itself if it does not
/// parse, so that two unparsable texts still compare as texts).
fn sans_frames(text: &str) -> Result<toml::Table, String> {
    let mut t: toml::Table = toml::from_str(text).map_err(|_| text.to_string())?;
    t.remove("frames");
    Ok(t)
}

/// `r` is a shard of `first`'s run: the same seed, the same config but for
/// the frames it covers.
fn same_run(first: &Reader, r: &Reader) -> Result<()> {
    if r.metadata().seed != first.metadata().seed {
        return Err(crate::error::InputError::format(
            r.path(),
            format!(
                "seed {} and {} (seed {}) are not shards of one run",
                r.metadata().seed,
                first.path().display(),
                first.metadata().seed
            ),
        )
        .into());
    }
    // Shards of one run share its config but for the frames they cover
    // (`[frames]`); any other difference is another run, whatever frames.
    if sans_frames(&r.metadata().config_toml) != sans_frames(&first.metadata().config_toml) {
        return Err(crate::error::InputError::format(
            r.path(),
            format!(
                "written by another run than {} (their configs differ beyond [frames]): \
                 `reduce` merges the sample files of one run only (shards of it by frames)",
                first.path().display()
            ),
        )
        .into());
    }
    Ok(())
}

/// The reduce settings and per-frame contexts the shards agree on (the
/// same problem, seed and settings; a frame in several shards identical).
fn shard_contexts(
    readers: &[Reader],
) -> Result<(
    ReduceConfig,
    std::collections::BTreeMap<usize, FrameContext>,
)> {
    let first = &readers[0];
    let extra = |r: &Reader, key: &str| -> Result<String> {
        r.metadata().extra.get(key).cloned().ok_or_else(|| {
            crate::err!(
                "{}: no '{key}' record; it was not written by `musclespace run`",
                r.path().display()
            )
        })
    };
    let mut parts = crate::reducers::Parts::default();
    for r in readers {
        // Shards over the same frames must have sampled the same problem;
        // shards over different frames are checked frame by frame.
        let same_frames = r.metadata().frame_indices == first.metadata().frame_indices;
        if same_frames && r.metadata().inputs_hash != first.metadata().inputs_hash {
            bail!(
                "{} and {} sampled different problems (inputs hash {} vs {})",
                first.path().display(),
                r.path().display(),
                first.metadata().inputs_hash,
                r.metadata().inputs_hash
            );
        }
        same_run(first, r)?;
        let c: ReduceConfig = serde_json::from_str(&extra(r, "reduce_config")?)?;
        let ctx: Vec<FrameContext> = serde_json::from_str(&extra(r, "reduce_contexts")?)?;
        parts
            .add(&r.path().display().to_string(), c, ctx)
            .map_err(crate::error::Error::msg)?;
    }
    let (cfg, contexts) = parts.finish().expect("at least one sample file");
    Ok((cfg, contexts))
}

/// `--measured`: the reference force per frame, the joint it is for, and its label.
fn apply_measured(
    m: &MeasuredArg,
    cfg: &mut ReduceConfig,
    contexts: &mut std::collections::BTreeMap<usize, FrameContext>,
) -> Result<()> {
    let bw = contexts.values().next().map(|c| c.body_weight_n);
    let meas = Measured::read(&m.path, m.unit, bw)?;
    for c in contexts.values_mut() {
        c.measured_force_n = meas.at(c.time_s);
    }
    let joints: Vec<String> = contexts
        .values()
        .next()
        .map(|c| c.joints.iter().map(|j| j.name.clone()).collect())
        .unwrap_or_default();
    cfg.met_joint = match &m.joint {
        Some(j) if !joints.contains(j) => {
            bail!("--joint {j}: the samples' joints are {}", joints.join(", "))
        }
        Some(j) => Some(j.clone()),
        None => cfg.met_joint.clone().or_else(|| joints.first().cloned()),
    };
    if cfg.met_joint.is_none() {
        bail!("--measured needs joint-reaction maps in the run");
    }
    cfg.reference_label = m
        .label
        .clone()
        .unwrap_or_else(crate::reducers::default_reference_label);
    Ok(())
}

/// Feeds every batch of every shard to `reduction`; returns draws per frame.
fn reduce_batches(
    readers: &[Reader],
    reduction: &mut Reduction,
) -> Result<std::collections::BTreeMap<usize, u64>> {
    // Shards must be disjoint in (frame, chain): overlapping files would count
    // draws twice. One pass per frame, one chunk in memory at a time; a
    // chain's reducer is merged when its frame ends, in chain order.
    let mut owner: std::collections::HashMap<(usize, usize), usize> = Default::default();
    let mut draws: std::collections::BTreeMap<usize, u64> = Default::default();
    for (ri, r) in readers.iter().enumerate() {
        for f in r.frames() {
            let mut sinks: std::collections::BTreeMap<usize, Option<FrameReducer>> =
                Default::default();
            r.for_each_frame_batch(f, |b| {
                let o = *owner.entry((f, b.chain_idx)).or_insert(ri);
                if o != ri {
                    bail!(
                        "frame {f} chain {} is in both {} and {}: reduce merges disjoint shards of one run",
                        b.chain_idx,
                        readers[o].path().display(),
                        r.path().display()
                    );
                }
                *draws.entry(f).or_default() += b.n_rows() as u64;
                let sink = sinks.entry(b.chain_idx).or_insert_with(|| reduction.sink(f));
                if let Some(s) = sink.as_mut() {
                    use musclespace_samplers::SampleSink;
                    let _ = s.batch(f, b.chain_idx, b.first_step, &b.samples);
                }
                Ok(())
            })?;
            for s in sinks.values().flatten() {
                reduction.add(s);
            }
        }
    }
    Ok(draws)
}

/// A note naming the frames with fewer draws than the run asked for (a cut
/// file, missing shards), if any.
fn short_frames_note(
    first: &Reader,
    draws: &std::collections::BTreeMap<usize, u64>,
) -> Option<String> {
    let sampling = crate::config::parse_toml::<crate::config::Config>(
        &first.metadata().config_toml,
        first.path(),
    )
    .ok()?
    .sampling?;
    // Under a stop rule, samples_per_frame is a cap that frames may not reach.
    if sampling.stop.is_some() {
        return None;
    }
    let expected = sampling.samples_per_frame;
    let short: Vec<String> = draws
        .iter()
        .filter(|(_, &n)| n < expected)
        .map(|(f, n)| format!("frame {f} ({n} of {expected})"))
        .collect();
    (!short.is_empty()).then(|| {
        format!(
            "frames with fewer draws than samples_per_frame: {}",
            short.join(", ")
        )
    })
}

/// A reduction into a folder it owns ([`reduce_folder`]).
pub struct FolderReduce {
    /// Frames in the tables.
    pub frames: usize,
    /// What the user should know: incomplete files, frames short of draws.
    pub notes: Vec<String>,
    /// 0, or 4 (partial) when there are notes.
    pub exit: crate::exit::Exit,
}

/// `musclespace reduce` without the terminal: the files reduced, the
/// folder (which must not hold an input) locked, claimed and replaced by
/// the tables, plots and manifest, then marked finished.
pub fn reduce_folder(
    files: &[PathBuf],
    out: &Path,
    m: Option<MeasuredArg>,
    trajectories: &[String],
    force: bool,
) -> Result<FolderReduce> {
    let (tables, notes) = reduce_files(files, m.as_ref())?;
    let mut supplied = Vec::new();
    for t in trajectories {
        let Some((name, file)) = t.split_once('=') else {
            crate::bail!("--trajectory '{t}': expected NAME=FILE");
        };
        supplied.push(supplied_trajectory(&tables, name, Path::new(file))?);
    }
    let (frames, muscles) = run_frames_of(files)?;
    // The folder is replaced whole, so it must not hold an input.
    let out_abs = std::fs::canonicalize(out).ok();
    if let Some(f) = files.iter().find(|f| {
        let f = std::fs::canonicalize(f).unwrap_or_else(|_| f.to_path_buf());
        out_abs.as_ref().is_some_and(|o| f.starts_with(o))
    }) {
        crate::bail!(
            "--out {} holds the input {}; reduce into another folder",
            out.display(),
            f.display()
        );
    }
    let _lock = crate::output::OutputLock::acquire(out)?;
    // What identifies "the same reduction" for the folder's run.json.
    let what = format!(
        "reduce {files:?} measured={:?} trajectories={trajectories:?}",
        m.as_ref().map(|m| (&m.path, m.unit, &m.joint, &m.label))
    );
    crate::output::claim_output(out, "reduce", &what, None, force)?;
    crate::files::tables::write_tables_with(
        &tables,
        out,
        Some(crate::files::tables::RunFrames {
            frames: &frames,
            muscle_names: &muscles,
        }),
        &supplied,
        true,
    )?;
    // An incomplete file or frames short of their draws: partial (exit 4).
    let partial = !notes.is_empty();
    crate::output::finish_output(out, "reduce", &what, None, !partial)?;
    Ok(FolderReduce {
        frames: tables.frames.len(),
        notes,
        exit: crate::exit::Exit::partial_unless(!partial),
    })
}
