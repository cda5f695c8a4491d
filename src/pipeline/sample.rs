//! Sampling of solved frames: each frame's polytope, basis and chain
//! starts ([`prepare`]), then its chains in frame groups on the rayon pool,
//! feeding diagnostics, the online reducers and an optional sample writer
//! ([`RunTargets`]) in (frame, chain) order, so every output is identical
//! for any thread count.

pub use super::outcome::{FrameRun, RunOutcome};
pub use super::prepare::{prepare, FrameCache, Prepared, SkipReason};
use super::rounds::RoundFrame;
pub use super::rounds::{chain_samples, StopKind, StopOutcome, STOP_MUSCLES_LISTED};
pub use super::sinks::{DrawWriter, FrameTerms, RunSink, WhereSums};
use super::solve::SolveOutcome;
use super::spec::{RunPlan, SolveSpec};
use super::warm::{check_whole_segments, keep_ends, warm_starts, waves, Carried};
pub use super::warm::{ChainStart, StartUsed};
use crate::bail;
use crate::config::{LoadedConfig, SamplingPlan, WalkKind};
use crate::error::Result;
use crate::progress::{Progress, ProgressMode};
use crate::reducers::Reduction;
use crate::stream::Precision;
use musclespace_samplers::{
    run_tasks, run_tasks_ordered, ChainConfig, ChainEnd, DiagnosticsSink, FrameDiagnostics,
    StepSize, Task, Walk, STREAM_WIDTH,
};

/// The kernel of `s.walk` at null-space dimension `d` (`auto` resolved).
pub fn walk_of(s: &SamplingPlan, d: usize) -> Walk {
    match s.walk_at(d) {
        WalkKind::RandomWalk => Walk::RandomWalk {
            step: match s.step_size() {
                Some(v) => StepSize::Fixed(v),
                None => StepSize::Tuned {
                    target_acceptance: s.target_acceptance(),
                },
            },
        },
        // Rounding measured worse for these two at their burn-in (the
        // covariance of their few, correlated burn-in states is too noisy:
        // see `sampling.rounding` in the README), so it stays off.
        WalkKind::HitAndRun => Walk::HitAndRun { rounding: false },
        WalkKind::CoordinateHitAndRun | WalkKind::Auto => Walk::CoordinateHitAndRun {
            rounding: s.rounding(),
        },
        WalkKind::ExactHmc => Walk::ExactHmc,
        WalkKind::Billiard => Walk::Billiard {
            accelerated: true,
            rounding: false,
        },
    }
}

/// Solves only the frames at `positions` (indices into the config's frame
/// list): frames are independent, so each solution equals the whole run's.
/// `[joint_load]` is not computed (samples do not depend on it).
pub fn solve_positions(
    spec: &SolveSpec,
    positions: std::ops::Range<usize>,
) -> Result<SolveOutcome> {
    if positions.start >= positions.end {
        bail!(
            "frame positions {}..{} are an empty range",
            positions.start,
            positions.end
        );
    }
    solve_frames(spec, &positions.collect::<Vec<_>>())
}

/// [`solve_positions`] for any ascending, distinct list of positions.
pub fn solve_frames(solve: &SolveSpec, positions: &[usize]) -> Result<SolveOutcome> {
    let loaded = crate::load::problem(solve.lc).map_err(crate::error::Error::from)?;
    solve_frames_loaded(solve, loaded, positions)
}

/// [`solve_frames`] on the config's inputs and problem already loaded (the
/// Python package's `Problem` holds them).
pub fn solve_frames_loaded(
    solve: &SolveSpec,
    (inputs, mut spec): (crate::inputs::Inputs, crate::problem::ProblemSpec),
    positions: &[usize],
) -> Result<SolveOutcome> {
    let n = spec.frames.len();
    if let Some(&p) = positions.iter().find(|&&p| p >= n) {
        bail!("frame position {p} is outside the run's {n} frames (0..{n})");
    }
    if positions.is_empty() || positions.windows(2).any(|w| w[0] >= w[1]) {
        bail!("frame positions must be a non-empty ascending list without repeats");
    }
    super::solve::refuse_unbounded(solve, &spec)?;
    spec.frames = positions.iter().map(|&p| spec.frames[p]).collect();
    let frames = crate::static_opt::frame_data(&spec, &inputs);
    let solutions = crate::static_opt::solve_all(&spec, &frames, &solve.options, &|| {});
    let checks = crate::checks::input_checks(&inputs, &spec, &solutions);
    Ok(SolveOutcome {
        checks,
        positions: positions.to_vec(),
        frames,
        inputs,
        spec,
        solutions,
        joint_load: None,
    })
}

/// Where a run's samples go besides the diagnostics.
pub struct RunTargets<'a> {
    pub reduction: Option<&'a mut Reduction>,
    pub writer: Option<&'a mut dyn DrawWriter>,
    /// Reducers see the samples at the stored precision, so that reducing
    /// the file later gives identical results.
    pub precision: Precision,
    /// Frames prepared once for several runs of one solve (the weights of
    /// a calibration): None prepares every frame afresh.
    pub frames: Option<&'a FrameCache>,
}

/// Runs the sampling with diagnostics only.
pub fn run(lc: &LoadedConfig, progress: ProgressMode) -> Result<RunOutcome> {
    let spec = RunPlan::from_config(lc, &Default::default())?;
    let solved = super::solve::solve(&spec.solve(), ProgressMode::None)?;
    sample(
        &spec,
        solved,
        progress,
        RunTargets {
            frames: None,
            reduction: None,
            writer: None,
            precision: Precision::F64,
        },
    )
}

/// Samples every frame of a solved problem, feeding `targets` in (frame, chain) order.
pub fn sample(
    spec: &RunPlan,
    solved: SolveOutcome,
    progress: ProgressMode,
    targets: RunTargets,
) -> Result<RunOutcome> {
    let n_chains = spec.sampling().chains();
    sample_chains(spec, solved, progress, targets, 0..n_chains)
}

/// [`sample`] restricted to the chains `chains` of every frame (a campaign
/// shard). Chain `c` keeps its global RNG stream and its draw count
/// `chain_samples(samples_per_frame, chains_per_frame, c)`, so the chains of
/// any split are those of the whole run. Diagnostics cover these chains only.
pub fn sample_chains(
    spec: &RunPlan,
    solved: SolveOutcome,
    progress: ProgressMode,
    mut targets: RunTargets,
    chains: std::ops::Range<u32>,
) -> Result<RunOutcome> {
    let s = spec.sampling();
    let chains = chains.start.min(s.chains())..chains.end.min(s.chains());
    if s.stop().is_some() && chains != (0..s.chains()) {
        return Err(crate::pipeline::spec::key_error(
            &spec.config().path,
            "sampling.stop",
            format!(
                "needs every chain of a frame in one run (R-hat and ESS are over all of them); \
                 chains {}..{} of {} were asked for",
                chains.start,
                chains.end,
                s.chains()
            ),
        ));
    }
    check_whole_segments(&solved, s).map_err(|m| {
        crate::pipeline::spec::key_error(&spec.config().path, "sampling.warm_start", m)
    })?;
    let n_frames = solved.solutions.len();
    let p = Progress::new(progress, "sample", n_frames as u64);
    let n_chains = (chains.end - chains.start).max(1) as usize;
    // Stored draws are streamed in a fixed interleaved order over the tasks
    // of a wave, so a storing group is a fixed STREAM_WIDTH tasks (never
    // the thread count: the file must not depend on it). Without storage,
    // about two tasks per thread balance the pool.
    let group = if targets.writer.is_some() {
        (STREAM_WIDTH / n_chains).max(1)
    } else {
        (2 * rayon::current_num_threads()).div_ceil(n_chains).max(1)
    };
    let mut frames: Vec<Option<FrameRun>> = vec![None; n_frames];
    // Chain end points of the frames the next wave warm-starts from.
    let mut carry: Vec<Option<Vec<Option<ChainEnd>>>> = vec![None; n_frames];
    for wave in waves(&solved.positions, s.segment_frames(), group) {
        let ran = sample_wave(s, &solved, &mut targets, chains.clone(), &wave, &mut carry)?;
        for (k, fr) in wave.iter().zip(ran) {
            frames[*k] = Some(fr?);
            p.tick();
        }
    }
    p.finish();
    let frames = frames
        .into_iter()
        .map(|f| f.expect("every frame is in one wave"))
        .collect();
    let load_joints = s
        .load_weights()
        .iter()
        .map(|(j, _)| j.to_string())
        .collect();
    Ok(RunOutcome {
        solved,
        frames,
        load_joints,
    })
}

/// Samples one wave (frames `wave`, chains `chains`): prepares the frames,
/// starts warm frames from `carry`, runs the chains and stores their end
/// points in `carry` for the next wave.
fn sample_wave(
    s: &SamplingPlan,
    solved: &SolveOutcome,
    targets: &mut RunTargets,
    chains: std::ops::Range<u32>,
    wave: &[usize],
    carry: &mut [Option<Vec<Option<ChainEnd>>>],
) -> Result<Vec<Result<FrameRun>>> {
    let mut prepared: Vec<Result<Prepared, SkipReason>> = {
        use rayon::prelude::*;
        let cache = targets.frames;
        wave.par_iter()
            .map(|&k| match cache {
                Some(c) => c.prepare(solved, s, k),
                None => prepare(solved, s, k),
            })
            .collect()
    };
    let (starts, carried): (Vec<Vec<ChainStart>>, Vec<Vec<Carried>>) = prepared
        .iter_mut()
        .map(|pr| match pr {
            Ok(pr) => warm_starts(s, solved, pr, carry, chains.clone())
                .into_iter()
                .unzip(),
            Err(_) => (Vec::new(), Vec::new()),
        })
        .unzip();
    let ok: Vec<&Prepared> = prepared.iter().filter_map(|p| p.as_ref().ok()).collect();
    let mut cfgs = chain_configs(s, solved, &ok, chains.clone());
    let per_task = starts.iter().flatten().zip(carried.into_iter().flatten());
    for (cfg, (st, ca)) in cfgs.iter_mut().zip(per_task) {
        cfg.burn_in = st.burn_in;
        cfg.chord_point = ca.chord_point;
    }
    let tasks = group_tasks(&solved.spec.frames, &ok, chains.clone(), &cfgs);
    let rounds = round_frames(solved, &ok);
    let objectives = objectives_of(s, solved, &ok);
    let m = solved.spec.n_actuators();
    let (outputs, stops) = run_group(s, m, &tasks, &rounds, &objectives, targets)?;
    if s.segment_frames() > 1 {
        keep_ends(solved, wave, &outputs, chains.start, carry);
    }
    let mut stops = stops.into_iter();
    let stop_of: Vec<Option<StopOutcome>> = prepared
        .iter()
        .map(|p| {
            p.as_ref()
                .ok()
                .map(|_| stops.next().expect("one outcome per sampled frame"))
        })
        .collect();
    // R-hat and ESS in parallel over the wave's frames.
    use rayon::prelude::*;
    Ok(prepared
        .par_iter()
        .zip(wave)
        .zip(&stop_of)
        .zip(starts)
        .map(|(((pk, &k), stop), st)| {
            frame_run(pk, solved.spec.frames[k], s, &outputs, stop.clone(), st)
        })
        .collect())
}

/// What the stop rule reads of each sampled frame (its LP ranges).
fn round_frames<'a>(solved: &'a SolveOutcome, ok: &[&Prepared]) -> Vec<RoundFrame<'a>> {
    ok.iter()
        .map(|p| RoundFrame {
            frame_idx: solved.spec.frames[p.k],
            range_min: &solved.solutions[p.k].range_min,
            range_max: &solved.solutions[p.k].range_max,
        })
        .collect()
}

/// Each sampled frame's J, J_act and the tilt's load terms, for the
/// draws' [`WhereSums`].
fn objectives_of(
    s: &SamplingPlan,
    solved: &SolveOutcome,
    ok: &[&Prepared],
) -> Vec<(usize, std::sync::Arc<FrameTerms>)> {
    ok.iter()
        .map(|p| {
            let (fd, sol) = (&solved.frames[p.k], &solved.solutions[p.k]);
            let o = crate::static_opt::ObjectiveValue::new(&solved.spec, fd, &sol.activation);
            let loads = super::tilt::load_terms(s, solved, p.k);
            let terms = FrameTerms {
                objective: o,
                loads,
            };
            (solved.spec.frames[p.k], std::sync::Arc::new(terms))
        })
        .collect()
}

/// One chain config per (frame, chain): thinning and burn-in follow the
/// frame's dimension, the draw count the chain (remainder to the first).
fn chain_configs(
    s: &SamplingPlan,
    solved: &SolveOutcome,
    ok: &[&Prepared],
    chains: std::ops::Range<u32>,
) -> Vec<ChainConfig> {
    ok.iter()
        .flat_map(|p| {
            let d = p.basis.dim;
            let walk = walk_of(s, d);
            let tilt = super::tilt::tilt_of(s, solved, p.k);
            chains.clone().map(move |c| {
                let n = chain_samples(s.samples_per_frame(), s.chains(), c);
                ChainConfig {
                    tilt: tilt.clone(),
                    round_min_spread: musclespace_samplers::ROUND_MIN_SPREAD,
                    ..ChainConfig::new(walk, n, s.thin_for(d), s.burn_in_for(d))
                }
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

/// Runs a group's tasks into their sinks (in rounds under a stop rule,
/// `rounds` naming the group's sampled frames); stored draws are streamed
/// to the writer (tasks in (frame, chain) order; a frame with more than
/// STREAM_WIDTH chains in consecutive blocks of them). The reducers are
/// merged into the run's in task order. Returns each sampled frame's stop.
fn run_group(
    s: &SamplingPlan,
    m: usize,
    tasks: &[Task],
    rounds: &[RoundFrame],
    objectives: &[(usize, std::sync::Arc<FrameTerms>)],
    targets: &mut RunTargets,
) -> Result<(
    Vec<musclespace_samplers::TaskOutput<RunSink>>,
    Vec<StopOutcome>,
)> {
    let RunTargets {
        reduction,
        writer,
        precision,
        ..
    } = targets;
    let shared = reduction.as_deref();
    let round_f32 = *precision == Precision::F32;
    let make_sink = |f, _| RunSink {
        diag: DiagnosticsSink::new(m),
        reducer: shared.and_then(|r| r.sink(f)),
        round_f32,
        where_: WhereSums {
            objective: objectives.iter().find(|o| o.0 == f).map(|o| o.1.clone()),
            ..Default::default()
        },
    };
    let writer = writer.as_deref_mut();
    let (outputs, stops) = match s.stop() {
        Some(rule) => {
            let mut write = writer.map(|w| {
                move |f: usize, c: usize, first: u64, rows: &[f64]| w.write_batch(f, c, first, rows)
            });
            let write = write.as_mut().map(|w| w as &mut super::rounds::WriteBatch);
            super::rounds::run_group_rounds(s, rule, tasks, rounds, write, &make_sink)?
        }
        None => {
            let fixed = StopOutcome {
                kind: StopKind::Fixed,
                rounds: 1,
                criteria: Vec::new(),
                actuators: Vec::new(),
            };
            (
                run_group_fixed(s, tasks, writer, &make_sink)?,
                vec![fixed; rounds.len()],
            )
        }
    };
    if let Some(red) = reduction.as_deref_mut() {
        for r in outputs.iter().filter_map(|o| o.sink.reducer.as_ref()) {
            red.add(r);
        }
    }
    Ok((outputs, stops))
}

/// The group's chains in one go each.
fn run_group_fixed(
    s: &SamplingPlan,
    tasks: &[Task],
    writer: Option<&mut (dyn DrawWriter + '_)>,
    make_sink: &(dyn Fn(usize, usize) -> RunSink + Sync),
) -> Result<Vec<musclespace_samplers::TaskOutput<RunSink>>> {
    Ok(match writer {
        Some(w) => {
            let threads = rayon::current_num_threads();
            let mut outs = Vec::with_capacity(tasks.len());
            for block in tasks.chunks(STREAM_WIDTH) {
                outs.extend(run_tasks_ordered(
                    block,
                    s.seed(),
                    threads,
                    make_sink,
                    |t, first, rows| w.write_batch(t.frame_idx, t.chain_idx, first, rows),
                )?);
            }
            outs
        }
        None => run_tasks(tasks, s.seed(), make_sink),
    })
}

/// A frame's outcome from its chains' outputs: R-hat and ESS over its
/// chains, or why it was skipped.
fn frame_run(
    prepared: &Result<Prepared, SkipReason>,
    f: usize,
    s: &SamplingPlan,
    outputs: &[musclespace_samplers::TaskOutput<RunSink>],
    stop: Option<StopOutcome>,
    starts: Vec<ChainStart>,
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
    let (mean_j, mean_distance, loads) = WhereSums::means(mine.iter().map(|o| &o.sink.where_));
    let mean_loads = s
        .load_weights()
        .iter()
        .zip(loads.iter().chain(std::iter::repeat(&f64::NAN)))
        .map(|((j, _), v)| (j.to_string(), *v))
        .collect();
    Ok(FrameRun::Sampled {
        mean_j,
        mean_distance,
        mean_loads,
        diagnostics: FrameDiagnostics::from_chains(&sinks),
        reports,
        walk: s.walk_at(pr.basis.dim),
        stop: stop.expect("a sampled frame has a stop outcome"),
        starts,
        dim: pr.basis.dim,
        rank: pr.basis.rank,
        condition: pr.basis.condition,
    })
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
