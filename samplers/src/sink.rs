//! Where draws go. Chains never keep samples (HOPS: propose/accept/record
//! kept apart); a sink (MCAP writer, reducer, test collector) receives them
//! in row-major batches.

/// Receives the emitted draws of one chain.
pub trait SampleSink {
    /// Error the sink may fail with (IO in a writer, for example).
    type Error;
    /// `samples` is row-major `k × m`; `first_step` is the 0-based index
    /// (among the emitted, post-burn-in draws of this chain) of the batch's
    /// first row. Return `Ok(false)` to stop the chain early.
    fn batch(
        &mut self,
        frame_idx: usize,
        chain_idx: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error>;
}

/// Keeps every draw in memory (tests, small runs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CollectSink {
    /// Row-major draws, in emission order.
    pub samples: Vec<f64>,
    /// `first_step` of each batch received.
    pub first_steps: Vec<u64>,
}

impl SampleSink for CollectSink {
    type Error = std::convert::Infallible;
    fn batch(
        &mut self,
        _f: usize,
        _c: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        self.first_steps.push(first_step);
        self.samples.extend_from_slice(samples);
        Ok(true)
    }
}

impl<S: SampleSink + ?Sized> SampleSink for &mut S {
    type Error = S::Error;
    fn batch(
        &mut self,
        f: usize,
        c: usize,
        first_step: u64,
        samples: &[f64],
    ) -> Result<bool, Self::Error> {
        (**self).batch(f, c, first_step, samples)
    }
}
