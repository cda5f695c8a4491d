//! Sampling of solved frames: each frame's polytope, basis and chain
//! starts ([`prepare`]), then its chains in frame groups on the rayon pool,
//! feeding diagnostics, the online reducers and an optional sample writer
//! ([`RunTargets`]) in (frame, chain) order, so every output is identical
//! for any thread count.

pub use super::prepare::{prepare, FrameCache, Prepared, SkipReason};
pub use super::rounds::{chain_samples, StopKind, StopOutcome, STOP_MUSCLES_LISTED};
use super::rounds::{HasDiagnostics, RoundFrame};
use super::solve::SolveOutcome;
use super::spec::{RunSpec, SolveSpec};
use crate::bail;
use crate::config::{LoadedConfig, SamplingConfig, WalkKind};
use crate::error::Result;
use crate::progress::{Progress, ProgressMode};
use crate::reducers::{FrameReducer, Reduction};
use crate::stream::{Precision, SampleWriter};
use musclespace_samplers::{
    run_tasks, run_tasks_ordered, ChainConfig, ChainEnd, ChainReport, DiagnosticsSink,
    FrameDiagnostics, FrameProblem, SampleSink, StepSize, Task, Walk, STREAM_WIDTH,
};

/// What happened to one frame's sampling.
#[derive(Debug, Clone)]
pub enum FrameRun {
    Sampled {
        diagnostics: FrameDiagnostics,
        reports: Vec<ChainReport>,
        /// The walk the chains ran (`auto` resolved for this frame's `dim`).
        walk: WalkKind,
        /// Why the frame stopped at its draw count.
        stop: StopOutcome,
        /// How each chain (of the run's chain range, in order) started.
        starts: Vec<ChainStart>,
        /// Mean over the draws of J (the static-optimization objective) and
        /// of the muscles' distance to J_act: where the draws sit.
        mean_j: f64,
        mean_distance: f64,
        /// Mean over the draws of each joint-load term's (‖F_j‖/BW)², per
        /// joint of `sampling.tilt.joint_load` (empty without one).
        mean_loads: Vec<(String, f64)>,
        dim: usize,
        rank: usize,
        condition: f64,
    },
    /// Not sampled, and why.
    Skipped(SkipReason),
}

pub struct RunOutcome {
    pub solved: SolveOutcome,
    pub frames: Vec<FrameRun>,
    /// The joints of the tilt's joint-load terms (`sampling.tilt.joint_load`),
    /// whose mean (‖F_j‖/BW)² each sampled frame reports.
    pub load_joints: Vec<String>,
}

/// The kernel of `s.walk` at null-space dimension `d` (`auto` resolved).
pub fn walk_of(s: &SamplingConfig, d: usize) -> Walk {
    match s.walk_at(d) {
        WalkKind::RandomWalk => Walk::RandomWalk {
            step: match s.step_size {
                Some(v) => StepSize::Fixed(v),
                None => StepSize::Tuned {
                    target_acceptance: s.target_acceptance,
                },
            },
        },
        // Rounding measured worse for these two at their burn-in (the
        // covariance of their few, correlated burn-in states is too noisy:
        // see `sampling.rounding` in the README), so it stays off.
        WalkKind::HitAndRun => Walk::HitAndRun { rounding: false },
        WalkKind::CoordinateHitAndRun | WalkKind::Auto => Walk::CoordinateHitAndRun {
            rounding: s.rounding,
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

/// Per-chain sink of a run: diagnostics and the online reducers. Stored
/// draws go to the writer through the ordered stream, never buffered here.
pub struct RunSink {
    pub diag: DiagnosticsSink,
    pub reducer: Option<FrameReducer>,
    pub round_f32: bool,
    /// Sums of J and of the distance to J_act over the chain's draws.
    pub where_: WhereSums,
}

/// Where a chain's draws sit: running sums of J (the static-optimization
/// objective) and of the muscles' distance to J_act (Eq 3.5).
#[derive(Debug, Clone, Default)]
pub struct WhereSums {
    pub objective: Option<std::sync::Arc<FrameTerms>>,
    pub n: u64,
    pub sum_j: f64,
    pub sum_distance: f64,
    /// Σ (‖F_j‖/BW)² per joint-load term of the tilt.
    pub sum_loads: Vec<f64>,
}

/// What a frame's draws are measured by: J, the distance to J_act, and the
/// tilt's joint-load terms.
#[derive(Debug)]
pub struct FrameTerms {
    pub objective: crate::static_opt::ObjectiveValue,
    pub loads: Vec<super::tilt::LoadTerm>,
}

impl WhereSums {
    fn add(&mut self, samples: &[f64], m: usize) {
        let Some(o) = &self.objective else { return };
        self.sum_loads.resize(o.loads.len(), 0.0);
        for x in samples.chunks_exact(m) {
            self.sum_j += o.objective.value(x);
            self.sum_distance += o.objective.distance(x);
            for (s, l) in self.sum_loads.iter_mut().zip(&o.loads) {
                *s += l.value(x);
            }
            self.n += 1;
        }
    }

    /// (mean J, mean distance, mean of each load term) over the chains'
    /// draws, in chain order.
    pub fn means<'a>(chains: impl Iterator<Item = &'a WhereSums>) -> (f64, f64, Vec<f64>) {
        let (mut n, mut j, mut d) = (0u64, 0.0, 0.0);
        let mut loads: Vec<f64> = Vec::new();
        for c in chains {
            n += c.n;
            j += c.sum_j;
            d += c.sum_distance;
            loads.resize(loads.len().max(c.sum_loads.len()), 0.0);
            for (a, b) in loads.iter_mut().zip(&c.sum_loads) {
                *a += b;
            }
        }
        if n == 0 {
            (f64::NAN, f64::NAN, vec![f64::NAN; loads.len()])
        } else {
            let n = n as f64;
            (j / n, d / n, loads.iter().map(|v| v / n).collect())
        }
    }
}

impl HasDiagnostics for RunSink {
    fn diagnostics(&self) -> &DiagnosticsSink {
        &self.diag
    }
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
        self.where_.add(samples, self.diag.mean().len());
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

/// Where stored draws go, one batch at a time, in the stream's fixed order
/// (a sample file, or a consumer in memory such as the Python iterator).
pub trait DrawWriter {
    /// `rows` is row-major, `rows.len() / n_actuators` draws of chain
    /// `chain_idx` of frame `frame_idx`, from chain step `first_step` on.
    fn write_batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        rows: &[f64],
    ) -> Result<()>;
}

impl DrawWriter for SampleWriter {
    fn write_batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        rows: &[f64],
    ) -> Result<()> {
        SampleWriter::write_batch(self, frame_idx, chain_idx, first_step, rows)
    }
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
    let spec = RunSpec::new(lc)?;
    let solved = super::solve::solve(&spec.solve, ProgressMode::None)?;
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
    if s.stop.is_some() && chains != (0..s.chains_per_frame) {
        return Err(crate::pipeline::spec::key_error(
            &spec.lc.path,
            "sampling.stop",
            format!(
                "needs every chain of a frame in one run (R-hat and ESS are over all of them); \
                 chains {}..{} of {} were asked for",
                chains.start, chains.end, s.chains_per_frame
            ),
        ));
    }
    check_whole_segments(&solved, s)
        .map_err(|m| crate::pipeline::spec::key_error(&spec.lc.path, "sampling.warm_start", m))?;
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

/// Frame indices `k` in the order they run: segments of `l` positions
/// (position / l), `group` segments at a time, and within a group one wave
/// per offset in the segment (the frames at that offset of every segment).
/// With `l` = 1 a wave is `group` consecutive frames.
fn waves(positions: &[usize], l: usize, group: usize) -> Vec<Vec<usize>> {
    let mut segments: Vec<Vec<usize>> = Vec::new();
    for (k, &p) in positions.iter().enumerate() {
        match segments.last_mut() {
            Some(seg) if positions[seg[0]] / l == p / l => seg.push(k),
            _ => segments.push(vec![k]),
        }
    }
    let mut out = Vec::new();
    for g in segments.chunks(group) {
        let longest = g.iter().map(Vec::len).max().unwrap_or(0);
        for j in 0..longest {
            out.push(g.iter().filter_map(|seg| seg.get(j).copied()).collect());
        }
    }
    out
}

/// With warm starts, a frame inside a segment needs the frame before it in
/// the same run: a shard or a frame selection must not cut a segment.
fn check_whole_segments(solved: &SolveOutcome, s: &SamplingConfig) -> Result<(), String> {
    let l = s.segment_frames();
    let pos = &solved.positions;
    for (k, &p) in pos.iter().enumerate() {
        if p % l != 0 && (k == 0 || pos[k - 1] + 1 != p) {
            let seg = p / l;
            return Err(format!(
                "frame position {p} is inside warm-start segment {seg} \
                 (positions {}..{}, segment_frames = {l}) but frame position {} is not in this \
                 run; select whole segments",
                seg * l,
                (seg + 1) * l,
                p - 1
            ));
        }
    }
    Ok(())
}

/// Samples one wave (frames `wave`, chains `chains`): prepares the frames,
/// starts warm frames from `carry`, runs the chains and stores their end
/// points in `carry` for the next wave.
fn sample_wave(
    s: &SamplingConfig,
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

/// Stores each chain's end of the wave's frames in `carry` (`None` when the
/// chain failed or was stopped early: its next frame starts cold),
/// and frees the frames before them.
fn keep_ends(
    solved: &SolveOutcome,
    wave: &[usize],
    outputs: &[musclespace_samplers::TaskOutput<RunSink>],
    c0: u32,
    carry: &mut [Option<Vec<Option<ChainEnd>>>],
) {
    for &k in wave {
        if k > 0 {
            carry[k - 1] = None;
        }
        let f = solved.spec.frames[k];
        let mut ends: Vec<Option<ChainEnd>> = Vec::new();
        for o in outputs.iter().filter(|o| o.frame_idx == f) {
            let c = o.chain_idx - c0 as usize;
            ends.resize(c + 1, None);
            let early = o.report.as_ref().map_or(true, |r| r.stopped_early);
            ends[c] = if early { None } else { o.end.clone() };
        }
        carry[k] = (!ends.is_empty()).then_some(ends);
    }
}

/// How a chain of a frame started.
#[derive(Debug, Clone, PartialEq)]
pub enum StartUsed {
    /// The config's start rule (`sampling.start`).
    Cold,
    /// From the chain's last draw in the frame before; `lambda` of
    /// [`musclespace_samplers::WarmStart`].
    Warm { lambda: f64 },
    /// Cold although inside a segment, and why.
    Fallback(String),
}

impl StartUsed {
    /// The name in `starts.csv`.
    pub fn name(&self) -> String {
        match self {
            StartUsed::Cold => "cold".into(),
            StartUsed::Warm { .. } => "warm".into(),
            StartUsed::Fallback(why) => format!("cold-fallback: {why}"),
        }
    }
}

/// A chain's start and the burn-in it ran.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainStart {
    /// The chain's index in the frame.
    pub chain: u32,
    pub used: StartUsed,
    pub burn_in: u64,
}

/// `x` of the frame before carried to this frame's bounds: each muscle
/// keeps its relative place in its box, `lo + (x − lo_before)/(hi_before −
/// lo_before)·(hi − lo)` (the identity for the same bounds; a radius box
/// moves with J_act, and its draws with it). A box without width (below
/// 1e-12 of its bounds' scale) keeps `x`.
fn to_new_box(x: &[f64], lo_before: &[f64], hi_before: &[f64], p: &FrameProblem) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let w = hi_before[i] - lo_before[i];
            let scale = lo_before[i].abs().max(hi_before[i].abs()).max(1.0);
            if w > 1e-12 * scale {
                p.lo[i] + (x[i] - lo_before[i]) / w * (p.hi[i] - p.lo[i])
            } else {
                x[i]
            }
        })
        .collect()
}

/// What a warm chain carries into its kernel: the point for the
/// billiard's first chords (the frame's centre; the chain's own start, a
/// point of the frame before's distribution, sees shorter ones).
#[derive(Default)]
struct Carried {
    chord_point: Option<std::sync::Arc<Vec<f64>>>,
}

/// Each chain's start in frame `pr` (chain order), with what it carries: a segment's first frame keeps its cold starts; a later one is
/// warm-started from the frame before's chain ends (replacing
/// `pr.starts`), or falls back to cold.
fn warm_starts(
    s: &SamplingConfig,
    solved: &SolveOutcome,
    pr: &mut Prepared,
    carry: &[Option<Vec<Option<ChainEnd>>>],
    chains: std::ops::Range<u32>,
) -> Vec<(ChainStart, Carried)> {
    let d = pr.basis.dim;
    let cold = |chain, used| {
        let st = ChainStart {
            chain,
            used,
            burn_in: s.burn_in_for(d),
        };
        (st, Carried::default())
    };
    let l = s.segment_frames();
    let k = pr.k;
    if solved.positions[k] % l == 0 {
        return chains.map(|c| cold(c, StartUsed::Cold)).collect();
    }
    let Some(ends) = &carry[k - 1] else {
        let why = "the frame before was not sampled";
        return chains
            .map(|c| cold(c, StartUsed::Fallback(why.into())))
            .collect();
    };
    let c0 = chains.start;
    let centre = std::sync::Arc::new(pr.centre.clone());
    chains
        .map(|c| {
            let Some(prev) = &ends[(c - c0) as usize] else {
                return cold(
                    c,
                    StartUsed::Fallback(
                        "the chain failed or stopped early in the frame before".into(),
                    ),
                );
            };
            let before = &solved.solutions[k - 1];
            let x = to_new_box(&prev.x, &before.lo, &before.hi, &pr.problem);
            let w = musclespace_samplers::warm_start(
                &pr.problem,
                &pr.basis,
                &pr.centre,
                &x,
                s.warm_margin(),
            );
            match w {
                Err(e) => cold(c, StartUsed::Fallback(e.to_string())),
                Ok(w) if w.lambda_max < crate::config::WARM_FALLBACK_LAMBDA => cold(
                    c,
                    StartUsed::Fallback(format!(
                        "the polytope moved (lambda_max {:.3} < {})",
                        w.lambda_max,
                        crate::config::WARM_FALLBACK_LAMBDA
                    )),
                ),
                Ok(w) => {
                    pr.starts[c as usize] = w.x;
                    let st = ChainStart {
                        chain: c,
                        used: StartUsed::Warm { lambda: w.lambda },
                        burn_in: s.warm_burn_in_for(d),
                    };
                    let carried = Carried {
                        chord_point: Some(centre.clone()),
                    };
                    (st, carried)
                }
            }
        })
        .collect()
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
    s: &SamplingConfig,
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
    s: &SamplingConfig,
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
                let n = chain_samples(s.samples_per_frame, s.chains_per_frame, c);
                ChainConfig {
                    tilt: tilt.clone(),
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
    s: &SamplingConfig,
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
    let (outputs, stops) = match &s.stop {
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
    s: &SamplingConfig,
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
                    s.seed,
                    threads,
                    make_sink,
                    |t, first, rows| w.write_batch(t.frame_idx, t.chain_idx, first, rows),
                )?);
            }
            outs
        }
        None => run_tasks(tasks, s.seed, make_sink),
    })
}

/// A frame's outcome from its chains' outputs: R-hat and ESS over its
/// chains, or why it was skipped.
fn frame_run(
    prepared: &Result<Prepared, SkipReason>,
    f: usize,
    s: &SamplingConfig,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A radius box that moved carries each muscle to the same relative
    /// place; unchanged bounds and boxes without width keep the point.
    #[test]
    fn points_keep_their_place_in_a_moved_box() {
        let p = FrameProblem {
            n_rows: 0,
            n_cols: 3,
            a: Vec::new(),
            b: Vec::new(),
            lo: vec![0.2, 0.0, 0.5],
            hi: vec![0.4, 1.0, 0.5],
        };
        let x = to_new_box(&[0.15, 0.3, 0.7], &[0.1, 0.0, 0.7], &[0.3, 1.0, 0.7], &p);
        let want = [0.25, 0.3, 0.7];
        for (a, b) in x.iter().zip(want) {
            assert!((a - b).abs() < 1e-15, "{x:?}");
        }
        // A width at round-off (1e-15) is no box: x is kept, not amplified
        // to the middle of [0, 1].
        let one = FrameProblem {
            n_cols: 1,
            lo: vec![0.0],
            hi: vec![1.0],
            ..p
        };
        let x = to_new_box(&[0.5 + 1e-15], &[0.5], &[0.5 + 1e-15], &one);
        assert!((x[0] - 0.5).abs() < 1e-14, "{x:?}");
    }
}
