//! Exact save / load of reducer accumulators, so reducers of other processes
//! (Slurm array tasks) can be merged. Only the accumulators are stored; the
//! [`FrameContext`] and [`ReduceConfig`] are rebuilt by the loader and must
//! equal the writer's. Every `f64` is stored as its bit pattern (`u64`), so
//! the round trip is exact, infinities of empty accumulators included; the
//! fixed-point sums are stored as decimal strings (i128).

use super::context::{FrameContext, ReduceConfig, ReduceError};
use super::frame::{Best, FrameReducer};
use super::reduction::Reduction;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Version of the JSON layout below.
pub const STATE_SCHEMA_VERSION: u32 = 3;

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn unbits(v: &[u64]) -> Vec<f64> {
    v.iter().map(|&x| f64::from_bits(x)).collect()
}

#[derive(Serialize, Deserialize)]
struct HistState {
    counts: Vec<u64>,
    overflow: u64,
}

#[derive(Serialize, Deserialize)]
struct JointState {
    min_n: u64,
    max_n: u64,
    n: u64,
    sum: String,
    sum_sq: String,
    hist: HistState,
    /// One per checkpoint: the prefix segment's min, max (bits) and histogram.
    seg: Vec<(u64, u64, HistState)>,
}

#[derive(Serialize, Deserialize)]
struct BestState {
    err_n: u64,
    chain_idx: usize,
    step: u64,
    force_n: u64,
    sample: Vec<u64>,
}

#[derive(Serialize, Deserialize)]
struct MetState {
    count: u64,
    min: Vec<u64>,
    max: Vec<u64>,
    best: Option<BestState>,
}

/// Accumulators of one [`FrameReducer`].
#[derive(Serialize, Deserialize)]
struct FrameState {
    frame_idx: usize,
    seg_count: Vec<u64>,
    seg_min: Vec<u64>,
    seg_max: Vec<u64>,
    dist: HistState,
    /// The distances' fixed-point sums (count, sum, sum of squares).
    dist_sum: (u64, String, String),
    joints: Vec<JointState>,
    met: Option<MetState>,
}

#[derive(Serialize, Deserialize)]
struct ReductionState {
    schema_version: u32,
    frames: Vec<FrameState>,
}

fn save(r: &FrameReducer) -> FrameState {
    FrameState {
        frame_idx: r.ctx.frame_idx,
        seg_count: r.seg_count.clone(),
        seg_min: bits(&r.seg_min),
        seg_max: bits(&r.seg_max),
        dist: HistState {
            counts: r.dist.counts.clone(),
            overflow: r.dist.overflow,
        },
        dist_sum: (
            r.dist_sum.n,
            r.dist_sum.sum.to_string(),
            r.dist_sum.sum_sq.to_string(),
        ),
        joints: r
            .joints
            .iter()
            .map(|j| JointState {
                min_n: j.min_n.to_bits(),
                max_n: j.max_n.to_bits(),
                n: j.sums.n,
                sum: j.sums.sum.to_string(),
                sum_sq: j.sums.sum_sq.to_string(),
                hist: HistState {
                    counts: j.hist.counts.clone(),
                    overflow: j.hist.overflow,
                },
                seg: j
                    .seg
                    .iter()
                    .map(|sg| {
                        (
                            sg.min_n.to_bits(),
                            sg.max_n.to_bits(),
                            HistState {
                                counts: sg.hist.counts.clone(),
                                overflow: sg.hist.overflow,
                            },
                        )
                    })
                    .collect(),
            })
            .collect(),
        met: r.met.as_ref().map(|m| MetState {
            count: m.count,
            min: bits(&m.min),
            max: bits(&m.max),
            best: m.best.as_ref().map(|b| BestState {
                err_n: b.err_n.to_bits(),
                chain_idx: b.chain_idx,
                step: b.step,
                force_n: b.force_n.to_bits(),
                sample: bits(&b.sample),
            }),
        }),
    }
}

fn load(
    ctx: Arc<FrameContext>,
    cfg: Arc<ReduceConfig>,
    s: FrameState,
) -> Result<FrameReducer, ReduceError> {
    let bad = |what: &str| ReduceError::Context {
        frame_idx: ctx.frame_idx,
        what: format!("saved reducer state does not fit: {what}"),
    };
    let mut r = FrameReducer::new_unchecked(ctx.clone(), cfg);
    let same = |a: usize, b: usize, what: &str| if a == b { Ok(()) } else { Err(bad(what)) };
    same(s.frame_idx, ctx.frame_idx, "frame index")?;
    same(s.seg_count.len(), r.seg_count.len(), "checkpoints")?;
    same(s.seg_min.len(), r.seg_min.len(), "muscles")?;
    same(s.seg_max.len(), r.seg_max.len(), "muscles")?;
    same(s.dist.counts.len(), r.dist.counts.len(), "distance bins")?;
    same(s.joints.len(), r.joints.len(), "joints")?;
    r.seg_count = s.seg_count;
    r.seg_min = unbits(&s.seg_min);
    r.seg_max = unbits(&s.seg_max);
    r.dist.counts = s.dist.counts;
    r.dist.overflow = s.dist.overflow;
    r.dist_sum.n = s.dist_sum.0;
    r.dist_sum.sum = s.dist_sum.1.parse().map_err(|_| bad("distance sum"))?;
    r.dist_sum.sum_sq = s.dist_sum.2.parse().map_err(|_| bad("distance sum"))?;
    for (j, js) in r.joints.iter_mut().zip(s.joints) {
        same(js.hist.counts.len(), j.hist.counts.len(), "force bins")?;
        j.min_n = f64::from_bits(js.min_n);
        j.max_n = f64::from_bits(js.max_n);
        j.sums.n = js.n;
        j.sums.sum = js.sum.parse().map_err(|_| bad("sum"))?;
        j.sums.sum_sq = js.sum_sq.parse().map_err(|_| bad("sum_sq"))?;
        j.hist.counts = js.hist.counts;
        j.hist.overflow = js.hist.overflow;
        same(js.seg.len(), j.seg.len(), "checkpoints")?;
        for (sg, (lo, hi, h)) in j.seg.iter_mut().zip(js.seg) {
            same(h.counts.len(), sg.hist.counts.len(), "force bins")?;
            sg.min_n = f64::from_bits(lo);
            sg.max_n = f64::from_bits(hi);
            sg.hist.counts = h.counts;
            sg.hist.overflow = h.overflow;
        }
    }
    match (r.met.as_mut(), s.met) {
        (None, None) => {}
        (Some(m), Some(ms)) => {
            same(ms.min.len(), m.min.len(), "muscles")?;
            same(ms.max.len(), m.max.len(), "muscles")?;
            m.count = ms.count;
            m.min = unbits(&ms.min);
            m.max = unbits(&ms.max);
            m.best = match ms.best {
                None => None,
                Some(b) => {
                    same(b.sample.len(), ctx.n_cols, "columns")?;
                    Some(Best {
                        err_n: f64::from_bits(b.err_n),
                        chain_idx: b.chain_idx,
                        step: b.step,
                        force_n: f64::from_bits(b.force_n),
                        sample: unbits(&b.sample),
                    })
                }
            };
        }
        _ => return Err(bad("measured force present in one and not the other")),
    }
    Ok(r)
}

impl Reduction {
    /// The accumulators of every frame as JSON (exact; see the module doc).
    pub fn state_json(&self) -> String {
        let st = ReductionState {
            schema_version: STATE_SCHEMA_VERSION,
            frames: self.frames().map(save).collect(),
        };
        serde_json::to_string(&st).expect("serialisable")
    }

    /// Rebuilds a reduction saved by [`Reduction::state_json`]; `contexts`
    /// must hold (at least) the saved frames, equal to the writer's, and
    /// `cfg` must equal the writer's. Frames in `contexts` that were not
    /// saved start empty.
    pub fn from_state_json(
        cfg: ReduceConfig,
        contexts: impl IntoIterator<Item = FrameContext>,
        json: &str,
    ) -> Result<Self, ReduceError> {
        let st: ReductionState = serde_json::from_str(json)
            .map_err(|e| ReduceError::Config(format!("reducer state: {e}")))?;
        if st.schema_version != STATE_SCHEMA_VERSION {
            return Err(ReduceError::Config(format!(
                "reducer state schema {} (expected {STATE_SCHEMA_VERSION})",
                st.schema_version
            )));
        }
        let mut red = Reduction::new(cfg, contexts)?;
        for fs in st.frames {
            let idx = fs.frame_idx;
            let empty = red.sink(idx).ok_or_else(|| ReduceError::Context {
                frame_idx: idx,
                what: "saved frame has no context".into(),
            })?;
            let r = load(empty.ctx.clone(), empty.cfg.clone(), fs)?;
            red.add(&r);
        }
        Ok(red)
    }
}
