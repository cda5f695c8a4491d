//! [`FrameReducer`]: every per-frame statistic of science.md §5, as one
//! [`SampleSink`] per (frame, chain) that merges exactly with others of the
//! same frame.
//!
//! Sample-size prefixes (convergence): with `C` chains, checkpoint `N` is the
//! set of draws with `step < ceil(N / C)` of every chain, so it depends only
//! on the draws' `(chain, step)`, never on thread timing. Per-muscle min/max
//! are kept per *segment* between consecutive prefix lengths (the last
//! segment is everything beyond the last checkpoint); the range of a prefix
//! is the min/max over its segments, the full range over all segments. A draw
//! costs one segment update.

use super::context::{joint_force_kernel, sq_dist4, FrameContext, ReduceConfig, ReduceError};
use super::hist::{FixedSum, Histogram};
use super::summary::{CheckpointSummary, ForceBand, FrameSummary, JMet, JointSummary, MetSummary};
use musclespace_samplers::SampleSink;
use std::sync::Arc;

/// LP or box widths at or below this (activation units) count as zero: the
/// range ratio is then defined as 1 (a fixed muscle is trivially covered).
pub const ZERO_WIDTH: f64 = 1e-9;

/// Quantiles reported for joint forces.
pub const QUANTILES: [f64; 5] = [0.05, 0.25, 0.50, 0.75, 0.95];

#[derive(Clone, Debug)]
pub(super) struct JointAcc {
    /// `G ∘ Fmax`, `3 × n_muscles`.
    pub(super) gs: Vec<f64>,
    pub(super) min_n: f64,
    pub(super) max_n: f64,
    pub(super) sums: FixedSum,
    pub(super) hist: Histogram,
    /// Per prefix segment (one per checkpoint; draws beyond the last
    /// checkpoint are in no prefix): min, max and histogram of ‖F‖, N.
    pub(super) seg: Vec<JointSeg>,
}

#[derive(Clone, Debug)]
pub(super) struct JointSeg {
    pub(super) min_n: f64,
    pub(super) max_n: f64,
    pub(super) hist: Histogram,
}

/// Best J_met candidate; ordered by `(err, chain_idx, step)`.
#[derive(Clone, Debug)]
pub(super) struct Best {
    pub(super) err_n: f64,
    pub(super) chain_idx: usize,
    pub(super) step: u64,
    pub(super) force_n: f64,
    pub(super) sample: Vec<f64>,
}

impl Best {
    fn better_than(&self, o: &Best) -> bool {
        self.err_n
            .total_cmp(&o.err_n)
            .then(self.chain_idx.cmp(&o.chain_idx))
            .then(self.step.cmp(&o.step))
            .is_lt()
    }
}

#[derive(Clone, Debug)]
pub(super) struct MetAcc {
    pub(super) joint_idx: usize,
    pub(super) measured_n: f64,
    pub(super) tol_n: f64,
    pub(super) count: u64,
    pub(super) min: Vec<f64>,
    pub(super) max: Vec<f64>,
    pub(super) best: Option<Best>,
}

/// All reducers of one frame. Build with [`FrameReducer::new`], feed with
/// [`SampleSink::batch`], combine with [`FrameReducer::merge`], read with
/// [`FrameReducer::finish`].
#[derive(Clone, Debug)]
pub struct FrameReducer {
    pub(super) ctx: Arc<FrameContext>,
    pub(super) cfg: Arc<ReduceConfig>,
    pub(super) prefix: Vec<u64>,
    pub(super) seg_count: Vec<u64>,
    pub(super) seg_min: Vec<f64>,
    pub(super) seg_max: Vec<f64>,
    pub(super) dist: Histogram,
    /// Exact mean of the distances (the histogram's is binned).
    pub(super) dist_sum: FixedSum,
    pub(super) joints: Vec<JointAcc>,
    pub(super) met: Option<MetAcc>,
}

impl FrameReducer {
    /// Empty reducer for `ctx`'s frame; checks `ctx` and `cfg`.
    pub fn new(ctx: Arc<FrameContext>, cfg: Arc<ReduceConfig>) -> Result<Self, ReduceError> {
        cfg.validate()?;
        ctx.validate(&cfg)?;
        Ok(Self::new_unchecked(ctx, cfg))
    }

    pub(crate) fn new_unchecked(ctx: Arc<FrameContext>, cfg: Arc<ReduceConfig>) -> Self {
        let m = ctx.n_muscles;
        let prefix = cfg.prefix_per_chain();
        let n_seg = prefix.len() + 1;
        let db = cfg
            .distance_bins
            .unwrap_or_else(|| super::context::DistanceBins::default_for(&ctx));
        let fb = cfg.force_bins;
        let joints = ctx
            .joints
            .iter()
            .enumerate()
            .map(|(j, _)| JointAcc {
                gs: ctx.scaled_g(j),
                min_n: f64::INFINITY,
                max_n: f64::NEG_INFINITY,
                sums: FixedSum::default(),
                hist: Histogram::new(fb.max_bw * ctx.body_weight_n, fb.n_bins),
                seg: (0..prefix.len())
                    .map(|_| JointSeg {
                        min_n: f64::INFINITY,
                        max_n: f64::NEG_INFINITY,
                        hist: Histogram::new(fb.max_bw * ctx.body_weight_n, fb.n_bins),
                    })
                    .collect(),
            })
            .collect();
        let met = match (ctx.met_joint_idx(&cfg), ctx.measured_force_n) {
            (Some(joint_idx), Some(measured_n)) => Some(MetAcc {
                joint_idx,
                measured_n,
                tol_n: cfg.met_tolerance * measured_n.abs(),
                count: 0,
                min: vec![f64::INFINITY; m],
                max: vec![f64::NEG_INFINITY; m],
                best: None,
            }),
            _ => None,
        };
        FrameReducer {
            prefix,
            seg_count: vec![0; n_seg],
            seg_min: vec![f64::INFINITY; n_seg * m],
            seg_max: vec![f64::NEG_INFINITY; n_seg * m],
            dist: Histogram::new(db.max, db.n_bins),
            dist_sum: FixedSum::default(),
            joints,
            met,
            ctx,
            cfg,
        }
    }

    /// The frame's context.
    pub fn context(&self) -> &Arc<FrameContext> {
        &self.ctx
    }

    /// Draws received so far.
    pub fn n_draws(&self) -> u64 {
        self.seg_count.iter().sum()
    }

    fn push(&mut self, chain_idx: usize, step: u64, row: &[f64]) {
        let ctx = &*self.ctx;
        let m = ctx.n_muscles;
        let a = &row[..m];
        let seg = self.prefix.partition_point(|&p| p <= step);
        self.seg_count[seg] += 1;
        let (lo, hi) = (
            &mut self.seg_min[seg * m..(seg + 1) * m],
            &mut self.seg_max[seg * m..(seg + 1) * m],
        );
        for ((l, h), &x) in lo.iter_mut().zip(hi.iter_mut()).zip(a) {
            *l = l.min(x);
            *h = h.max(x);
        }
        let dist = sq_dist4(a, &ctx.j_act).sqrt();
        self.dist.add(dist);
        self.dist_sum.add(dist);
        for (j, acc) in self.joints.iter_mut().enumerate() {
            let f = joint_force_kernel(&ctx.joints[j].f0, &acc.gs, a);
            let norm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
            acc.min_n = acc.min_n.min(norm);
            acc.max_n = acc.max_n.max(norm);
            acc.sums.add(norm);
            acc.hist.add(norm);
            if let Some(sg) = acc.seg.get_mut(seg) {
                sg.min_n = sg.min_n.min(norm);
                sg.max_n = sg.max_n.max(norm);
                sg.hist.add(norm);
            }
            if let Some(met) = self.met.as_mut().filter(|mt| mt.joint_idx == j) {
                let err_n = (norm - met.measured_n).abs();
                if err_n <= met.tol_n {
                    met.count += 1;
                    for ((lo, hi), &x) in met.min.iter_mut().zip(&mut met.max).zip(a) {
                        *lo = lo.min(x);
                        *hi = hi.max(x);
                    }
                }
                let cand_better = match &met.best {
                    None => true,
                    Some(b) => err_n
                        .total_cmp(&b.err_n)
                        .then(chain_idx.cmp(&b.chain_idx))
                        .then(step.cmp(&b.step))
                        .is_lt(),
                };
                if cand_better {
                    met.best = Some(Best {
                        err_n,
                        chain_idx,
                        step,
                        force_n: norm,
                        sample: row.to_vec(),
                    });
                }
            }
        }
    }

    /// Adds `other`'s draws (same frame, context and config). The result is
    /// identical whatever the order or grouping of merges.
    #[track_caller]
    pub fn merge(&mut self, other: &FrameReducer) {
        assert!(
            Arc::ptr_eq(&self.ctx, &other.ctx) || *self.ctx == *other.ctx,
            "merging reducers of different frames or contexts"
        );
        assert!(
            Arc::ptr_eq(&self.cfg, &other.cfg) || *self.cfg == *other.cfg,
            "merging reducers with different configs"
        );
        for (a, b) in self.seg_count.iter_mut().zip(&other.seg_count) {
            *a += b;
        }
        for (a, b) in self.seg_min.iter_mut().zip(&other.seg_min) {
            *a = a.min(*b);
        }
        for (a, b) in self.seg_max.iter_mut().zip(&other.seg_max) {
            *a = a.max(*b);
        }
        self.dist.merge(&other.dist);
        self.dist_sum.merge(&other.dist_sum);
        for (a, b) in self.joints.iter_mut().zip(&other.joints) {
            a.min_n = a.min_n.min(b.min_n);
            a.max_n = a.max_n.max(b.max_n);
            a.sums.merge(&b.sums);
            a.hist.merge(&b.hist);
            for (x, y) in a.seg.iter_mut().zip(&b.seg) {
                x.min_n = x.min_n.min(y.min_n);
                x.max_n = x.max_n.max(y.max_n);
                x.hist.merge(&y.hist);
            }
        }
        if let (Some(a), Some(b)) = (self.met.as_mut(), other.met.as_ref()) {
            a.count += b.count;
            for (x, y) in a.min.iter_mut().zip(&b.min) {
                *x = x.min(*y);
            }
            for (x, y) in a.max.iter_mut().zip(&b.max) {
                *x = x.max(*y);
            }
            if let Some(bb) = &b.best {
                if a.best.as_ref().is_none_or(|ab| bb.better_than(ab)) {
                    a.best = Some(bb.clone());
                }
            }
        }
    }

    /// Per-muscle (min, max) over segments `0..n_seg`.
    fn range_upto(&self, n_seg: usize) -> (Vec<f64>, Vec<f64>, u64) {
        let m = self.ctx.n_muscles;
        let mut lo = vec![f64::INFINITY; m];
        let mut hi = vec![f64::NEG_INFINITY; m];
        for s in 0..n_seg {
            for i in 0..m {
                lo[i] = lo[i].min(self.seg_min[s * m + i]);
                hi[i] = hi[i].max(self.seg_max[s * m + i]);
            }
        }
        (lo, hi, self.seg_count[..n_seg].iter().sum())
    }

    /// The frame's tables.
    pub fn finish(&self) -> FrameSummary {
        let ctx = &*self.ctx;
        let (smin, smax, n_draws) = self.range_upto(self.seg_count.len());
        let ratio_lp = ratios(n_draws, &smin, &smax, &ctx.range_min, &ctx.range_max);
        let ratio_box = ratios(n_draws, &smin, &smax, &ctx.box_lo, &ctx.box_hi);
        let joints = self.joint_summaries();
        let met = self.met_summary();
        let convergence = self.checkpoint_summaries();
        FrameSummary {
            frame_idx: ctx.frame_idx,
            time_s: ctx.time_s,
            body_weight_n: ctx.body_weight_n,
            n_draws,
            sampled_min: if n_draws > 0 {
                smin
            } else {
                vec![f64::NAN; ctx.n_muscles]
            },
            sampled_max: if n_draws > 0 {
                smax
            } else {
                vec![f64::NAN; ctx.n_muscles]
            },
            ratio_lp,
            ratio_box,
            distance: self.dist.clone(),
            mean_distance: self.dist_sum.mean(),
            joints,
            met,
            convergence,
        }
    }

    /// ‖F_j‖ statistics of every reduced joint (NaN extremes without draws).
    fn joint_summaries(&self) -> Vec<JointSummary> {
        let ctx = &*self.ctx;
        self.joints
            .iter()
            .enumerate()
            .map(|(j, acc)| {
                let f = ctx.joint_force(j, &ctx.j_act);
                let n = acc.sums.count();
                let (lo, hi) = if n > 0 {
                    (acc.min_n, acc.max_n)
                } else {
                    (f64::NAN, f64::NAN)
                };
                JointSummary {
                    name: ctx.joints[j].name.clone(),
                    n,
                    min_n: lo,
                    max_n: hi,
                    mean_n: acc.sums.mean(),
                    sd_n: acc.sums.sd(),
                    quantiles_n: QUANTILES.map(|q| acc.hist.quantile(q, lo, hi)),
                    hist: acc.hist.clone(),
                    j_act_n: (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt(),
                }
            })
            .collect()
    }

    /// Met_close and J_met, when the frame has a reference force.
    fn met_summary(&self) -> Option<MetSummary> {
        let ctx = &*self.ctx;
        self.met.as_ref().map(|mt| MetSummary {
            joint: ctx.joints[mt.joint_idx].name.clone(),
            measured_n: mt.measured_n,
            tolerance: self.cfg.met_tolerance,
            count: mt.count,
            ratio_box: ratios(mt.count, &mt.min, &mt.max, &ctx.box_lo, &ctx.box_hi),
            ratio_lp: ratios(mt.count, &mt.min, &mt.max, &ctx.range_min, &ctx.range_max),
            j_met: mt.best.as_ref().map(|b| JMet {
                chain_idx: b.chain_idx,
                step: b.step,
                force_n: b.force_n,
                sample: b.sample.clone(),
            }),
        })
    }

    /// r_i at each sample-size checkpoint (each chain's first draws).
    fn checkpoint_summaries(&self) -> Vec<CheckpointSummary> {
        let ctx = &*self.ctx;
        self.cfg
            .checkpoints
            .iter()
            .zip(&self.prefix)
            .enumerate()
            .map(|(c, (&n, &per_chain))| {
                let (lo, hi, k) = self.range_upto(c + 1);
                CheckpointSummary {
                    n,
                    per_chain,
                    n_draws: k,
                    complete: k >= per_chain * self.cfg.n_chains as u64,
                    ratio_lp: ratios(k, &lo, &hi, &ctx.range_min, &ctx.range_max),
                    joints: self.joints.iter().map(|j| band_upto(j, c + 1)).collect(),
                }
            })
            .collect()
    }
}

/// ‖F‖ band of the prefix made of a joint's first `n_seg` segments.
fn band_upto(j: &JointAcc, n_seg: usize) -> ForceBand {
    let mut hist = j.seg[0].hist.clone();
    let (mut lo, mut hi) = (j.seg[0].min_n, j.seg[0].max_n);
    for sg in &j.seg[1..n_seg] {
        hist.merge(&sg.hist);
        lo = lo.min(sg.min_n);
        hi = hi.max(sg.max_n);
    }
    if hist.total() == 0 {
        return ForceBand {
            min_n: f64::NAN,
            q05_n: f64::NAN,
            q95_n: f64::NAN,
            max_n: f64::NAN,
        };
    }
    ForceBand {
        min_n: lo,
        q05_n: hist.quantile(0.05, lo, hi),
        q95_n: hist.quantile(0.95, lo, hi),
        max_n: hi,
    }
}

/// Range ratio per muscle (Eq 3.4 / 5.7): sampled width over reference
/// width; 1 where the reference width is ≤ [`ZERO_WIDTH`]; NaN without
/// draws. Not clamped: a value slightly above 1 means the reference (an LP
/// solved to a tolerance) is narrower than the draws.
pub fn ratios(n: u64, smin: &[f64], smax: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
    (0..smin.len())
        .map(|i| {
            if n == 0 {
                f64::NAN
            } else if hi[i] - lo[i] <= ZERO_WIDTH {
                1.0
            } else {
                (smax[i] - smin[i]) / (hi[i] - lo[i])
            }
        })
        .collect()
}

impl SampleSink for FrameReducer {
    type Error = std::convert::Infallible;

    /// Panics if `frame_idx` is not this reducer's frame or `samples` is not
    /// a whole number of rows (bugs, not input errors).
    #[track_caller]
    fn batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        assert_eq!(frame_idx, self.ctx.frame_idx, "batch for another frame");
        let nc = self.ctx.n_cols;
        assert!(
            nc > 0 && samples.len().is_multiple_of(nc),
            "batch of {} values is not a multiple of {nc} columns",
            samples.len()
        );
        for (k, row) in samples.chunks_exact(nc).enumerate() {
            self.push(chain_idx, first_step + k as u64, row);
        }
        Ok(true)
    }
}
