//! `musclespace run`: samples every frame's solution polytope with parallel,
//! reproducible chains and writes per-frame, per-actuator diagnostics.
//!
//! Frames are processed in groups (all chains of a group in parallel on the
//! rayon pool); results are consumed in (frame, chain) order, so every output
//! is identical for any thread count.

use crate::commands::solve::{self, SolveOutcome};
use crate::config::{LoadedConfig, RunSpec, SamplingConfig, StartKind, WalkKind};
use crate::output::write_atomic;
use crate::progress::{Progress, ProgressMode};
use crate::reduce::{FrameReducer, Reduction};
use crate::solve::FrameStatus;
use crate::stream::{FrameReference, Precision, RunMetadata, SampleWriter, WriterOptions};
use anyhow::{bail, Context, Result};
use musclespace_samplers::{
    chebyshev_centre, dispersed_start, resolve_start, run_tasks, run_tasks_ordered, start_stream,
    Basis, ChainConfig, ChainReport, DiagnosticsSink, FrameDiagnostics, FrameProblem, SampleSink,
    Start, StepSize, Task, Walk, STREAM_WIDTH,
};
use std::path::Path;

/// What happened to one frame's sampling.
#[derive(Debug, Clone)]
pub enum FrameRun {
    Sampled {
        diagnostics: FrameDiagnostics,
        reports: Vec<ChainReport>,
        dim: usize,
        rank: usize,
        condition: f64,
    },
    /// Not sampled, and why.
    Skipped(SkipReason),
}

/// Why a frame was not sampled. Displayed in `diagnostics.csv` and the
/// run's frame lines.
#[derive(Debug, Clone, PartialEq)]
pub enum SkipReason {
    /// J_act is not optimal (its status name).
    NotOptimal(String),
    /// The frame's polytope is malformed.
    BadPolytope(String),
    /// No null-space basis.
    Basis(String),
    /// The polytope has no interior (a point, or empty at the tolerance).
    NoInterior(String),
    /// No feasible start point (for one chain, or for all).
    Start { chain: Option<u64>, why: String },
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SkipReason::NotOptimal(s) => write!(f, "not sampled: J_act is {s}"),
            SkipReason::BadPolytope(e) => write!(f, "bad polytope: {e}"),
            SkipReason::Basis(e) => write!(f, "null-space basis: {e}"),
            SkipReason::NoInterior(e) => write!(f, "no interior: {e}"),
            SkipReason::Start {
                chain: Some(c),
                why,
            } => write!(f, "start point of chain {c}: {why}"),
            SkipReason::Start { chain: None, why } => write!(f, "start point: {why}"),
        }
    }
}

pub struct RunOutcome {
    pub solved: SolveOutcome,
    pub frames: Vec<FrameRun>,
}

/// One frame ready to sample.
pub struct Prepared {
    pub k: usize,
    pub problem: FrameProblem,
    pub basis: Basis,
    /// Start point of every chain of the frame (index = chain).
    pub starts: Vec<Vec<f64>>,
}

pub fn walk_of(s: &SamplingConfig) -> Walk {
    match s.walk {
        WalkKind::RandomWalk => Walk::RandomWalk {
            step: match s.step_size {
                Some(v) => StepSize::Fixed(v),
                None => StepSize::Tuned {
                    target_acceptance: s.target_acceptance,
                },
            },
        },
        WalkKind::HitAndRun => Walk::HitAndRun,
        WalkKind::CoordinateHitAndRun => Walk::CoordinateHitAndRun {
            rounding: s.rounding,
        },
    }
}

/// Draws of chain `c` so that the chains of a frame emit `total` in all.
pub fn chain_samples(total: u64, chains: u32, c: u32) -> u64 {
    total / chains as u64 + u64::from((c as u64) < total % chains as u64)
}

fn refuse_unbounded(
    lc: &LoadedConfig,
    spec: &crate::problem::ProblemSpec,
    radius: Option<f64>,
) -> Result<()> {
    match spec.unbounded_for_sampling(radius) {
        None => Ok(()),
        Some((key, msg)) => Err(crate::config::ConfigError::Key {
            path: lc.path.clone(),
            key,
            msg,
        }
        .into()),
    }
}

/// Solves only the frames at `positions` (indices into the config's frame
/// list): frames are independent, so each solution equals the whole run's.
/// `[joint_load]` is not computed (samples do not depend on it).
pub fn solve_positions(
    lc: &LoadedConfig,
    positions: std::ops::Range<usize>,
) -> Result<SolveOutcome> {
    let (inputs, mut spec) = crate::load::problem(lc).map_err(anyhow::Error::from)?;
    let n = spec.frames.len();
    if positions.start >= positions.end || positions.end > n {
        bail!(
            "frame positions {}..{} are outside the run's {n} frames",
            positions.start,
            positions.end
        );
    }
    if let Some(s) = &lc.config.sampling {
        refuse_unbounded(lc, &spec, s.radius)?;
    }
    spec.frames = spec.frames[positions].to_vec();
    let frames = crate::solve::frame_data(&spec, &inputs);
    let solutions = crate::solve::solve_all(&spec, &frames, &solve::options(lc), &|| {});
    Ok(SolveOutcome {
        frames,
        inputs,
        spec,
        solutions,
        joint_load: None,
    })
}

/// Builds the polytope, basis and start point of frame `k`, or says why it is skipped.
pub fn prepare(
    solved: &SolveOutcome,
    s: &SamplingConfig,
    k: usize,
) -> Result<Prepared, SkipReason> {
    let sol = &solved.solutions[k];
    if sol.status != FrameStatus::Optimal {
        return Err(SkipReason::NotOptimal(
            solve::status_name(&sol.status).to_string(),
        ));
    }
    let fd = &solved.frames[k];
    let problem = FrameProblem {
        n_rows: fd.n_rows,
        n_cols: fd.n_cols,
        a: fd.a.clone(),
        b: fd.b.clone(),
        lo: sol.lo.clone(),
        hi: sol.hi.clone(),
    };
    problem
        .validate()
        .map_err(|e| SkipReason::BadPolytope(e.to_string()))?;
    let basis = Basis::new(&problem).map_err(|e| SkipReason::Basis(e.to_string()))?;
    let (cheb, _r) =
        chebyshev_centre(&problem, &basis).map_err(|e| SkipReason::NoInterior(e.to_string()))?;
    let frame_idx = solved.spec.frames[k] as u64;
    if s.start == StartKind::Dispersed {
        let starts = (0..s.chains_per_frame as u64)
            .map(|c| {
                let mut rng = start_stream(s.seed, frame_idx, c);
                dispersed_start(&problem, &basis, &cheb, &mut rng).map_err(|e| SkipReason::Start {
                    chain: Some(c),
                    why: e.to_string(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        return Ok(Prepared {
            k,
            problem,
            basis,
            starts,
        });
    }
    let start = match s.start {
        StartKind::Dispersed => unreachable!("handled above"),
        StartKind::Chebyshev => Start::Chebyshev,
        StartKind::TowardChebyshev => Start::Toward {
            point: sol.activation.clone(),
            fraction: s.start_fraction,
        },
        StartKind::Metabolica => Start::MetabolicaNudge {
            point: sol.activation.clone(),
            nudge: s.start_nudge,
        },
    };
    let start = resolve_start(&problem, &basis, &cheb, &start).map_err(|e| SkipReason::Start {
        chain: None,
        why: e.to_string(),
    })?;
    Ok(Prepared {
        k,
        problem,
        basis,
        starts: vec![start; s.chains_per_frame as usize],
    })
}

/// Per-chain sink of a run: diagnostics and the online reducers. Stored
/// draws go to the writer through the ordered stream, never buffered here.
pub struct RunSink {
    pub diag: DiagnosticsSink,
    pub reducer: Option<FrameReducer>,
    pub round_f32: bool,
}

impl SampleSink for RunSink {
    type Error = std::convert::Infallible;
    fn batch(
        &mut self,
        f: usize,
        c: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        self.diag.batch(f, c, first_step, samples)?;
        if let Some(r) = &mut self.reducer {
            if self.round_f32 {
                let rounded: Vec<f64> = samples.iter().map(|&v| v as f32 as f64).collect();
                r.batch(f, c, first_step, &rounded)?;
            } else {
                r.batch(f, c, first_step, samples)?;
            }
        }
        Ok(true)
    }
}

/// Where a run's samples go besides the diagnostics.
pub struct RunTargets<'a> {
    pub reduction: Option<&'a mut Reduction>,
    pub writer: Option<&'a mut SampleWriter>,
    /// Reducers see the samples at the stored precision, so that reducing
    /// the file later gives identical results.
    pub precision: Precision,
}

/// Runs the sampling with diagnostics only.
pub fn run(lc: &LoadedConfig, progress: ProgressMode) -> Result<RunOutcome> {
    let spec = RunSpec::new(lc)?;
    let solved = solve::solve(lc, ProgressMode::None)?;
    sample(
        &spec,
        solved,
        progress,
        RunTargets {
            reduction: None,
            writer: None,
            precision: Precision::F64,
        },
    )
}

/// Samples every frame of a solved problem, feeding `targets` in (frame, chain) order.
pub fn sample(
    spec: &RunSpec,
    solved: SolveOutcome,
    progress: ProgressMode,
    targets: RunTargets,
) -> Result<RunOutcome> {
    let n_chains = spec.sampling.chains_per_frame;
    sample_chains(spec, solved, progress, targets, 0..n_chains)
}

/// [`sample`] restricted to the chains `chains` of every frame (a campaign
/// shard). Chain `c` keeps its global RNG stream and its draw count
/// `chain_samples(samples_per_frame, chains_per_frame, c)`, so the chains of
/// any split are those of the whole run. Diagnostics cover these chains only.
pub fn sample_chains(
    spec: &RunSpec,
    solved: SolveOutcome,
    progress: ProgressMode,
    mut targets: RunTargets,
    chains: std::ops::Range<u32>,
) -> Result<RunOutcome> {
    let s = spec.sampling;
    let chains = chains.start.min(s.chains_per_frame)..chains.end.min(s.chains_per_frame);
    let n_frames = solved.solutions.len();
    let p = Progress::new(progress, "sample", n_frames as u64);
    let n_chains = (chains.end - chains.start).max(1) as usize;
    // Stored draws are streamed in a fixed interleaved order over the tasks
    // of a group, so a storing group is a fixed STREAM_WIDTH tasks (never
    // the thread count: the file must not depend on it). Without storage,
    // about two tasks per thread balance the pool.
    let group = if targets.writer.is_some() {
        (STREAM_WIDTH / n_chains).max(1)
    } else {
        (2 * rayon::current_num_threads()).div_ceil(n_chains).max(1)
    };
    let mut frames = Vec::with_capacity(n_frames);
    for start in (0..n_frames).step_by(group) {
        let ks: Vec<usize> = (start..(start + group).min(n_frames)).collect();
        let prepared: Vec<Result<Prepared, SkipReason>> = {
            use rayon::prelude::*;
            ks.par_iter().map(|&k| prepare(&solved, s, k)).collect()
        };
        let ok: Vec<&Prepared> = prepared.iter().filter_map(|p| p.as_ref().ok()).collect();
        let cfgs = chain_configs(s, &ok, chains.clone());
        let tasks = group_tasks(&solved.spec.frames, &ok, chains.clone(), &cfgs);
        let outputs = run_group(s, solved.spec.n_actuators(), &tasks, &mut targets)?;
        // R-hat and ESS in parallel over the group's frames.
        let runs: Vec<Result<FrameRun>> = {
            use rayon::prelude::*;
            prepared
                .par_iter()
                .zip(&ks)
                .map(|(pk, &k)| frame_run(pk, solved.spec.frames[k], &outputs))
                .collect()
        };
        for fr in runs {
            frames.push(fr?);
            p.tick();
        }
    }
    p.finish();
    Ok(RunOutcome { solved, frames })
}

/// One chain config per (frame, chain): thinning and burn-in follow the
/// frame's dimension, the draw count the chain (remainder to the first).
fn chain_configs(
    s: &SamplingConfig,
    ok: &[&Prepared],
    chains: std::ops::Range<u32>,
) -> Vec<ChainConfig> {
    let walk = walk_of(s);
    ok.iter()
        .flat_map(|p| {
            let d = p.basis.dim;
            chains.clone().map(move |c| {
                let n = chain_samples(s.samples_per_frame, s.chains_per_frame, c);
                ChainConfig::new(walk, n, s.thin_for(d), s.burn_in_for(d))
            })
        })
        .collect()
}

/// The group's tasks in (frame, chain) order, with `cfgs` in the same order.
fn group_tasks<'a>(
    frame_of: &[usize],
    ok: &[&'a Prepared],
    chains: std::ops::Range<u32>,
    cfgs: &'a [ChainConfig],
) -> Vec<Task<'a>> {
    ok.iter()
        .flat_map(|&p| chains.clone().map(move |c| (p, c as usize)))
        .zip(cfgs)
        .map(|((p, c), cfg)| Task {
            frame_idx: frame_of[p.k],
            chain_idx: c,
            problem: &p.problem,
            basis: &p.basis,
            start: &p.starts[c],
            cfg,
        })
        .collect()
}

/// Runs a group's tasks into their sinks; stored draws are streamed to the
/// writer (tasks in (frame, chain) order; a frame with more than
/// STREAM_WIDTH chains in consecutive blocks of them). The reducers are
/// merged into the run's in task order.
fn run_group(
    s: &SamplingConfig,
    m: usize,
    tasks: &[Task],
    targets: &mut RunTargets,
) -> Result<Vec<musclespace_samplers::TaskOutput<RunSink>>> {
    let reduction = targets.reduction.as_deref();
    let round_f32 = targets.precision == Precision::F32;
    let make_sink = |f, _| RunSink {
        diag: DiagnosticsSink::new(m),
        reducer: reduction.and_then(|r| r.sink(f)),
        round_f32,
    };
    let outputs = match targets.writer.as_deref_mut() {
        Some(w) => {
            let threads = rayon::current_num_threads();
            let mut outs = Vec::with_capacity(tasks.len());
            for block in tasks.chunks(STREAM_WIDTH) {
                outs.extend(run_tasks_ordered(
                    block,
                    s.seed,
                    threads,
                    &make_sink,
                    |t, first, rows| w.write_batch(t.frame_idx, t.chain_idx, first, rows),
                )?);
            }
            outs
        }
        None => run_tasks(tasks, s.seed, &make_sink),
    };
    if let Some(red) = targets.reduction.as_deref_mut() {
        for r in outputs.iter().filter_map(|o| o.sink.reducer.as_ref()) {
            red.add(r);
        }
    }
    Ok(outputs)
}

/// A frame's outcome from its chains' outputs: R-hat and ESS over its
/// chains, or why it was skipped.
fn frame_run(
    prepared: &Result<Prepared, SkipReason>,
    f: usize,
    outputs: &[musclespace_samplers::TaskOutput<RunSink>],
) -> Result<FrameRun> {
    let pr = match prepared {
        Err(why) => return Ok(FrameRun::Skipped(why.clone())),
        Ok(pr) => pr,
    };
    let mine: Vec<_> = outputs.iter().filter(|o| o.frame_idx == f).collect();
    let mut reports = Vec::new();
    for o in &mine {
        match &o.report {
            Ok(r) => reports.push(r.clone()),
            Err(e) => bail!("frame {f} chain {}: {e}", o.chain_idx),
        }
    }
    let sinks: Vec<&DiagnosticsSink> = mine.iter().map(|o| &o.sink.diag).collect();
    Ok(FrameRun::Sampled {
        diagnostics: FrameDiagnostics::from_chains(&sinks),
        reports,
        dim: pr.basis.dim,
        rank: pr.basis.rank,
        condition: pr.basis.condition,
    })
}

/// Convergence targets a frame must meet to count as converged.
pub const RHAT_MAX: f64 = 1.01;
pub const ESS_MIN: f64 = 400.0;

/// Per-frame summary of the diagnostics (worst actuator).
#[derive(Debug, Clone, Copy)]
pub struct FrameVerdict {
    pub max_rhat: f64,
    pub min_ess_bulk: f64,
    pub min_ess_tail: f64,
    pub max_residual: f64,
    pub max_bound_violation: f64,
    pub residual_failures: u64,
    /// Chains that proposed moves after burn-in but never moved (e.g. a
    /// random-walk step far too large): their draws are one point, so their
    /// ESS and R̂ mean nothing.
    pub stuck_chains: usize,
}

impl FrameVerdict {
    pub fn of(d: &FrameDiagnostics, reports: &[ChainReport]) -> Self {
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        FrameVerdict {
            max_rhat: d.rhat.iter().copied().fold(0.0, f64::max),
            min_ess_bulk: min(&d.ess_bulk),
            min_ess_tail: min(&d.ess_tail),
            max_residual: reports
                .iter()
                .map(|r| r.max_emitted_residual)
                .fold(0.0, f64::max),
            max_bound_violation: reports
                .iter()
                .map(|r| r.max_bound_violation)
                .fold(0.0, f64::max),
            residual_failures: reports.iter().map(|r| r.residual_failures).sum(),
            stuck_chains: reports
                .iter()
                .filter(|r| r.proposed > 0 && r.accepted == 0)
                .count(),
        }
    }
    /// R̂ ≤ [`RHAT_MAX`] and bulk and tail ESS ≥ [`ESS_MIN`] for every actuator.
    /// NaN (too few draws) is not converged.
    pub fn converged(&self) -> bool {
        self.stuck_chains == 0
            && self.max_rhat <= RHAT_MAX
            && self.min_ess_bulk >= ESS_MIN
            && self.min_ess_tail >= ESS_MIN
    }
    /// `sampled`, `not_converged`, or `residual_exceeded` (draws beyond the
    /// equality tolerance even after re-projection).
    pub fn status(&self) -> &'static str {
        if self.residual_failures > 0 {
            "residual_exceeded"
        } else if self.stuck_chains > 0 {
            "stuck"
        } else if self.converged() {
            "sampled"
        } else {
            "not_converged"
        }
    }
}

/// `diagnostics.csv`: one row per frame and actuator. ESS, R̂ and MCSE come
/// from an evenly thinned copy of each chain (every `diag_stride`-th kept
/// draw, at most 2000 per chain), so ESS is conservative.
pub fn diagnostics_csv(out: &RunOutcome) -> String {
    let mut s = String::from(
        "frame,time,muscle,mean,mcse_mean,min,max,ess_bulk,ess_tail,rhat,acceptance,diag_stride,\
         frame_max_residual,frame_max_bound_violation,status\n",
    );
    let names = out.solved.spec.actuator_names();
    for (k, fr) in out.frames.iter().enumerate() {
        let f = out.solved.spec.frames[k];
        let t = out.solved.solutions[k].time_s;
        match fr {
            FrameRun::Sampled {
                diagnostics: d,
                reports,
                ..
            } => {
                let acc = reports.iter().map(|r| r.acceptance_rate()).sum::<f64>()
                    / reports.len().max(1) as f64;
                let v = FrameVerdict::of(d, reports);
                // A chain that never moved has no effective draws to count.
                let stat = |x: f64| if v.stuck_chains > 0 { f64::NAN } else { x };
                for (i, n) in names.iter().enumerate() {
                    s.push_str(&format!(
                        "{f},{t:?},{n},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{acc:?},{},{:?},{:?},{}\n",
                        d.mean[i],
                        stat(d.mcse_mean[i]),
                        d.min[i],
                        d.max[i],
                        stat(d.ess_bulk[i]),
                        stat(d.ess_tail[i]),
                        stat(d.rhat[i]),
                        d.thin_stride,
                        v.max_residual,
                        v.max_bound_violation,
                        v.status()
                    ));
                }
            }
            FrameRun::Skipped(why) => {
                for n in &names {
                    s.push_str(&format!(
                        "{f},{t:?},{n},NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,NaN,\"{}\"\n",
                        why.to_string().replace('"', "'")
                    ));
                }
            }
        }
    }
    s
}

/// One line per frame for the terminal.
pub fn frame_lines(out: &RunOutcome) -> Vec<String> {
    out.frames
        .iter()
        .enumerate()
        .map(|(k, fr)| {
            let f = out.solved.spec.frames[k];
            let t = out.solved.solutions[k].time_s;
            match fr {
                FrameRun::Sampled { diagnostics: d, reports, dim, rank, condition } => {
                    let v = FrameVerdict::of(d, reports);
                    let acc = reports.iter().map(|r| r.acceptance_rate()).sum::<f64>() / reports.len().max(1) as f64;
                    format!(
                        "frame {f:4} t={t:.4} s  d={dim:3} rank={rank:2} cond={condition:.1e}  draws={}  min ESS bulk={:.0} tail={:.0}  max R-hat={:.3}  acceptance={acc:.3}  max |Ax-b|={:.1e}  {}",
                        d.n_draws, v.min_ess_bulk, v.min_ess_tail, v.max_rhat, v.max_residual, v.status()
                    )
                }
                FrameRun::Skipped(why) => format!("frame {f:4} t={t:.4} s  skipped: {why}"),
            }
        })
        .collect()
}

/// The run's last line: converged or not, against the stated targets.
pub fn convergence_line(out: &RunOutcome) -> String {
    let verdicts: Vec<FrameVerdict> = out
        .frames
        .iter()
        .filter_map(|fr| match fr {
            FrameRun::Sampled {
                diagnostics,
                reports,
                ..
            } => Some(FrameVerdict::of(diagnostics, reports)),
            FrameRun::Skipped(_) => None,
        })
        .collect();
    if verdicts.is_empty() {
        return "not converged: no frame was sampled".into();
    }
    let worst_rhat =
        verdicts.iter().map(|v| v.max_rhat).fold(
            0.0,
            |a: f64, b| if b.is_nan() { f64::NAN } else { a.max(b) },
        );
    let min_bulk = verdicts
        .iter()
        .map(|v| v.min_ess_bulk)
        .fold(f64::INFINITY, f64::min);
    let min_tail = verdicts
        .iter()
        .map(|v| v.min_ess_tail)
        .fold(f64::INFINITY, f64::min);
    let bad = verdicts.iter().filter(|v| !v.converged()).count();
    let figures = format!(
        "max split-R-hat {worst_rhat:.4} (target <= {RHAT_MAX}), min ESS bulk {min_bulk:.0} / tail {min_tail:.0} (target >= {ESS_MIN:.0})"
    );
    if bad == 0 {
        format!(
            "converged on all {} sampled frames: {figures}",
            verdicts.len()
        )
    } else {
        format!(
            "NOT converged on {bad} of {} sampled frames: {figures}; raise sampling.samples_per_frame or sampling.thin",
            verdicts.len()
        )
    }
}

/// FNV-1a over the problem every chain sees (names, times, A, b, bounds):
/// two files with the same hash sampled the same polytopes.
pub fn inputs_hash(solved: &SolveOutcome) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for n in solved
        .spec
        .actuator_names()
        .iter()
        .chain(&solved.spec.coord_names)
    {
        eat(n.as_bytes());
        eat(&[0]);
    }
    for (k, sol) in solved.solutions.iter().enumerate() {
        let fd = &solved.frames[k];
        for v in std::iter::once(&sol.time_s)
            .chain(&fd.a)
            .chain(&fd.b)
            .chain(&sol.lo)
            .chain(&sol.hi)
        {
            eat(&v.to_le_bytes());
        }
    }
    format!("fnv1a64:{h:016x}")
}

/// `run` with everything a run directory holds: solve outputs, diagnostics,
/// `samples.mcap` (unless `output.store_samples = false`) and the online
/// reductions in `reduced/` (tables, plots, manifest).
pub fn run_to_dir(lc: &LoadedConfig, dir: &Path, progress: ProgressMode) -> Result<RunOutcome> {
    let spec = RunSpec::new(lc)?;
    let solved = solve::solve(lc, ProgressMode::None)?;
    refuse_unbounded(lc, &solved.spec, spec.sampling.radius)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // The deterministic results go to disk before sampling starts, so a
    // killed run keeps them.
    solve::write(&solved, lc, dir)?;
    let samples = dir.join("samples.mcap");
    let Sampled { out, reduction, .. } = sample_into(
        &spec,
        solved,
        0..spec.sampling.chains_per_frame,
        lc.config.output.store_samples.then_some(samples.as_path()),
        progress,
    )?;
    write_atomic(
        &dir.join("diagnostics.csv"),
        diagnostics_csv(&out).as_bytes(),
    )?;
    let all: Vec<(usize, f64)> = out
        .solved
        .spec
        .frames
        .iter()
        .zip(&out.solved.solutions)
        .map(|(&f, s)| (f, s.time_s))
        .collect();
    let all = crate::commands::reduce::RunFrames {
        frames: &all,
        muscle_names: &out.solved.spec.muscle_names,
    };
    crate::commands::reduce::write_tables_with(
        &reduction.finish(),
        &dir.join("reduced"),
        Some(all),
        &[],
    )?;
    Ok(out)
}

/// What sampling gives: the frames' outcome, the reducers, and the contexts
/// and settings they were built with (a shard saves them beside its state).
pub struct Sampled {
    pub out: RunOutcome,
    pub reduction: Reduction,
    pub contexts: Vec<crate::reduce::FrameContext>,
    pub rcfg: crate::reduce::ReduceConfig,
}

/// Samples the chains `chains` of every frame of `solved` into the online
/// reducers and, with `samples`, a sample file at that path (its
/// `.partial` removed when sampling fails: a full disk gets its space
/// back). The one sampling path of `run` and of campaign shards.
pub fn sample_into(
    spec: &RunSpec,
    solved: SolveOutcome,
    chains: std::ops::Range<u32>,
    samples: Option<&Path>,
    progress: ProgressMode,
) -> Result<Sampled> {
    let lc = spec.lc;
    let sampled: Vec<usize> = (0..solved.solutions.len())
        .filter(|&k| solved.solutions[k].status == FrameStatus::Optimal)
        .collect();
    let (contexts, met_joint) = crate::commands::reduce::contexts(&solved, lc, &sampled)?;
    // n_chains is the run's chains per frame, not a shard's: checkpoint
    // prefixes (ceil(N / C) draws per chain) stay those of the whole run.
    let rcfg = crate::commands::reduce::reduce_config(
        &lc.config.reduce,
        met_joint,
        spec.sampling.chains_per_frame as usize,
    );
    let mut reduction = Reduction::new(rcfg.clone(), contexts.clone())?;
    let mut writer = samples
        .map(|p| create_writer(spec, &solved, &contexts, &rcfg, p))
        .transpose()?;
    let targets = RunTargets {
        reduction: Some(&mut reduction),
        writer: writer.as_mut(),
        precision: lc.config.output.precision,
    };
    let result = sample_chains(spec, solved, progress, targets, chains).and_then(|out| {
        writer.map_or(Ok(()), |w| w.finish())?;
        Ok(out)
    });
    // A killed run keeps its .partial, for `reduce` to recover.
    let out = result.map_err(|e| {
        let partial = samples.map(crate::stream::partial_path);
        match partial.map(|p| (std::fs::remove_file(&p), p)) {
            Some((Ok(()), p)) => e.context(format!("removed the incomplete {}", p.display())),
            _ => e,
        }
    })?;
    Ok(Sampled {
        out,
        reduction,
        contexts,
        rcfg,
    })
}

/// Creates `path` (a sample file) with the run's metadata and the frame
/// references of `solved`'s frames.
pub fn create_writer(
    spec: &RunSpec,
    solved: &SolveOutcome,
    contexts: &[crate::reduce::FrameContext],
    rcfg: &crate::reduce::ReduceConfig,
    path: &Path,
) -> Result<SampleWriter> {
    let (lc, s) = (spec.lc, spec.sampling);
    let precision = lc.config.output.precision;
    let spec = &solved.spec;
    let meta = RunMetadata {
        schema_version: crate::stream::SCHEMA_VERSION,
        config_toml: lc.text.clone(),
        seed: s.seed,
        crate_versions: [
            (
                "musclespace".to_string(),
                env!("CARGO_PKG_VERSION").to_string(),
            ),
            (
                "musclespace-samplers".to_string(),
                musclespace_samplers::VERSION.to_string(),
            ),
        ]
        .into(),
        inputs_hash: inputs_hash(solved),
        actuator_names: spec.actuator_names(),
        n_muscles: spec.n_muscles(),
        coordinate_names: spec.coord_names.clone(),
        frame_indices: spec.frames.clone(),
        frame_times_s: solved.solutions.iter().map(|x| x.time_s).collect(),
        units: [
            (
                "activation".to_string(),
                "1 (force / max isometric force; reserves: control)".to_string(),
            ),
            ("time".to_string(), "s".to_string()),
        ]
        .into(),
        precision,
        extra: [
            (
                "reduce_contexts".to_string(),
                serde_json::to_string(contexts)?,
            ),
            ("reduce_config".to_string(), serde_json::to_string(rcfg)?),
            (
                "config_schema_version".to_string(),
                lc.config.schema_version.to_string(),
            ),
        ]
        .into(),
    };
    let opts = WriterOptions {
        precision,
        ..Default::default()
    };
    let mut w = SampleWriter::create(path, &meta, &opts)?;
    for (k, sol) in solved.solutions.iter().enumerate() {
        w.write_reference(&FrameReference {
            frame_idx: spec.frames[k],
            time_s: sol.time_s,
            status: solve::status_name(&sol.status).to_string(),
            status_json: serde_json::to_string(&sol.status)?,
            j_act: sol.activation.clone(),
            range_min: sol.range_min.clone(),
            range_max: sol.range_max.clone(),
            lo: sol.lo.clone(),
            hi: sol.hi.clone(),
        })?;
    }
    Ok(w)
}
