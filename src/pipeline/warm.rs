//! Warm starts (`sampling.warm_start`): frames in waves of whole segments,
//! each chain of a frame started from its end in the frame before
//! ([`warm_starts`]), or cold.

use super::prepare::Prepared;
use super::sinks::RunSink;
use super::solve::SolveOutcome;
use crate::config::SamplingPlan;
use crate::error::Result;
use musclespace_samplers::{ChainEnd, FrameProblem};

/// Frame indices `k` in the order they run: segments of `l` positions
/// (position / l), `group` segments at a time, and within a group one wave
/// per offset in the segment (the frames at that offset of every segment).
/// With `l` = 1 a wave is `group` consecutive frames.
pub(super) fn waves(positions: &[usize], l: usize, group: usize) -> Vec<Vec<usize>> {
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
pub(super) fn check_whole_segments(solved: &SolveOutcome, s: &SamplingPlan) -> Result<(), String> {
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

/// Stores each chain's end of the wave's frames in `carry` (`None` when the
/// chain failed or was stopped early: its next frame starts cold),
/// and frees the frames before them.
pub(super) fn keep_ends(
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
pub(super) fn to_new_box(
    x: &[f64],
    lo_before: &[f64],
    hi_before: &[f64],
    p: &FrameProblem,
) -> Vec<f64> {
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
pub(super) struct Carried {
    pub(super) chord_point: Option<std::sync::Arc<Vec<f64>>>,
}

/// Each chain's start in frame `pr` (chain order), with what it carries: a segment's first frame keeps its cold starts; a later one is
/// warm-started from the frame before's chain ends (replacing
/// `pr.starts`), or falls back to cold.
pub(super) fn warm_starts(
    s: &SamplingPlan,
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
