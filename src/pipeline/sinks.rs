//! Where a run's draws go: each chain's [`RunSink`] (diagnostics, online
//! reducers, where the draws sit) and the [`DrawWriter`] of stored draws.

use super::rounds::HasDiagnostics;
use crate::error::Result;
use crate::reducers::FrameReducer;
use crate::stream::SampleWriter;
use musclespace_samplers::{DiagnosticsSink, SampleSink};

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
