//! [`Reduction`]: the reducers of a run or shard, one per frame, merged
//! exactly and finished into [`Tables`].

use super::context::{FrameContext, ReduceConfig, ReduceError};
use super::frame::FrameReducer;
use super::summary::{FrameSummary, MuscleVerdict, Tables};
use musclespace_samplers::SampleSink;
use std::collections::BTreeMap;
use std::sync::Arc;

/// The reducers of a run or shard, one [`FrameReducer`] per frame. Also a
/// [`SampleSink`] itself (dispatching on `frame_idx`), for single-threaded
/// use and tests.
#[derive(Clone, Debug)]
pub struct Reduction {
    cfg: Arc<ReduceConfig>,
    frames: BTreeMap<usize, FrameReducer>,
}

impl Reduction {
    /// Empty reducers for `contexts` (distinct frame indices, equal muscle
    /// names).
    pub fn new(
        cfg: ReduceConfig,
        contexts: impl IntoIterator<Item = FrameContext>,
    ) -> Result<Self, ReduceError> {
        cfg.validate()?;
        let cfg = Arc::new(cfg);
        let mut frames = BTreeMap::new();
        let mut names: Option<Vec<String>> = None;
        for ctx in contexts {
            ctx.validate(&cfg)?;
            let err = |what: String| ReduceError::Context {
                frame_idx: ctx.frame_idx,
                what,
            };
            match &names {
                None => names = Some(ctx.muscle_names.clone()),
                Some(n) if *n != ctx.muscle_names => {
                    return Err(err("muscle names differ from the first frame's".into()))
                }
                _ => {}
            }
            if frames.contains_key(&ctx.frame_idx) {
                return Err(err("duplicate frame index".into()));
            }
            let idx = ctx.frame_idx;
            frames.insert(idx, FrameReducer::new_unchecked(Arc::new(ctx), cfg.clone()));
        }
        Ok(Reduction { cfg, frames })
    }

    /// The frame reducers, by frame index.
    pub fn frames(&self) -> impl Iterator<Item = &FrameReducer> {
        self.frames.values()
    }

    /// The config.
    pub fn config(&self) -> &Arc<ReduceConfig> {
        &self.cfg
    }

    /// A fresh, empty reducer for `frame_idx` (one per chain, to be
    /// [`Reduction::add`]ed back); `None` for an unknown frame.
    pub fn sink(&self, frame_idx: usize) -> Option<FrameReducer> {
        self.frames
            .get(&frame_idx)
            .map(|r| FrameReducer::new_unchecked(r.context().clone(), self.cfg.clone()))
    }

    /// Merges a frame reducer in (adds its frame if new).
    #[track_caller]
    pub fn add(&mut self, r: &FrameReducer) {
        let idx = r.context().frame_idx;
        match self.frames.get_mut(&idx) {
            Some(mine) => mine.merge(r),
            None => {
                self.frames.insert(idx, r.clone());
            }
        }
    }

    /// Merges another shard's reducers (frames split, chains split, or both).
    #[track_caller]
    pub fn merge(&mut self, other: &Reduction) {
        assert!(
            *self.cfg == *other.cfg,
            "merging reductions with different configs"
        );
        for r in other.frames.values() {
            self.add(r);
        }
    }

    /// The finished tables.
    pub fn finish(&self) -> Tables {
        let frames: Vec<FrameSummary> = self.frames.values().map(|r| r.finish()).collect();
        let first = self.frames.values().next().map(|r| r.context().clone());
        let muscle_names = first
            .as_ref()
            .map_or_else(Vec::new, |c| c.muscle_names.clone());
        let reserve_names = first.map_or_else(Vec::new, |c| c.reserve_names.clone());
        let verdicts = verdicts(&muscle_names, &frames, self.cfg.convergence_threshold);
        Tables {
            muscle_names,
            reserve_names,
            frames,
            checkpoints: self.cfg.checkpoints.clone(),
            convergence_threshold: self.cfg.convergence_threshold,
            reference_label: self.cfg.reference_label.clone(),
            verdicts,
            run_frames: Vec::new(),
        }
    }
}

fn verdicts(names: &[String], frames: &[FrameSummary], threshold: f64) -> Vec<MuscleVerdict> {
    let mut out = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let mut best: Option<(f64, usize)> = None;
        for f in frames {
            let k = f.convergence.len();
            if k < 2 {
                continue;
            }
            let (a, b) = (&f.convergence[k - 2], &f.convergence[k - 1]);
            if !(a.complete && b.complete) {
                continue;
            }
            let d = (b.ratio_lp[i] - a.ratio_lp[i]).abs();
            if best.is_none_or(|(bd, _)| d > bd) {
                best = Some((d, f.frame_idx));
            }
        }
        if frames.iter().all(|f| f.convergence.len() < 2) {
            return Vec::new();
        }
        out.push(MuscleVerdict {
            muscle: name.clone(),
            max_change: best.map_or(f64::NAN, |b| b.0),
            frame_idx: best.map(|b| b.1),
            still_changing: best.is_some_and(|b| b.0 > threshold),
        });
    }
    out
}

impl SampleSink for Reduction {
    type Error = std::convert::Infallible;

    /// Panics for a frame without a context.
    #[track_caller]
    fn batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        let r = self
            .frames
            .get_mut(&frame_idx)
            .unwrap_or_else(|| panic!("no reducer context for frame {frame_idx}"));
        r.batch(frame_idx, chain_idx, first_step, samples)
    }
}
