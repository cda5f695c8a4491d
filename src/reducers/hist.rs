//! Mergeable accumulators: a fixed-edge histogram with integer counts and a
//! fixed-point sum. Both merge exactly and in any order (integer addition),
//! unlike a floating-point running sum.

/// `n_bins` equal bins on `[0, max)` plus an overflow bin for values `≥ max`
/// (and NaN); values `< 0` go to the first bin (distances and norms are never
/// negative).
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    pub(super) max: f64,
    pub(super) counts: Vec<u64>,
    pub(super) overflow: u64,
}

impl Histogram {
    /// Empty histogram on `[0, max)` with `n_bins` bins.
    pub fn new(max: f64, n_bins: usize) -> Self {
        assert!(
            max > 0.0 && max.is_finite() && n_bins > 0,
            "bad histogram edges"
        );
        Histogram {
            max,
            counts: vec![0; n_bins],
            overflow: 0,
        }
    }

    /// Upper edge of the last regular bin.
    pub fn max(&self) -> f64 {
        self.max
    }

    /// Counts of the regular bins.
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }

    /// Count of values `≥ max` (or NaN).
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    /// Lower edge of bin `k` (`k = n_bins` gives `max`).
    pub fn edge(&self, k: usize) -> f64 {
        if k == self.counts.len() {
            self.max
        } else {
            self.max * k as f64 / self.counts.len() as f64
        }
    }

    /// Total count including overflow.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.overflow
    }

    /// Adds one value.
    #[inline]
    pub fn add(&mut self, x: f64) {
        if x < self.max {
            let n = self.counts.len();
            let k = ((x / self.max) * n as f64) as usize; // saturates at 0 below 0
            self.counts[k.min(n - 1)] += 1;
        } else {
            self.overflow += 1;
        }
    }

    /// Adds `other`'s counts; the edges must be equal.
    #[track_caller]
    pub fn merge(&mut self, other: &Histogram) {
        assert!(
            self.max == other.max && self.counts.len() == other.counts.len(),
            "merging histograms with different edges"
        );
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.overflow += other.overflow;
    }

    /// Quantile `q ∈ [0, 1]`, linearly interpolated within the bin holding
    /// rank `q · n`, then clamped to `[lo, hi]` (the exact min and max): the
    /// error is at most one bin width. In the overflow bin it interpolates
    /// between `max` and `hi`. NaN if empty.
    pub fn quantile(&self, q: f64, lo: f64, hi: f64) -> f64 {
        let n = self.total();
        if n == 0 {
            return f64::NAN;
        }
        let target = q.clamp(0.0, 1.0) * n as f64;
        let mut cum = 0u64;
        for (k, &c) in self.counts.iter().enumerate() {
            if c > 0 && (cum + c) as f64 >= target {
                let frac = (target - cum as f64) / c as f64;
                let v = self.edge(k) + frac * (self.edge(k + 1) - self.edge(k));
                return v.clamp(lo, hi);
            }
            cum += c;
        }
        let frac = (target - cum as f64) / self.overflow.max(1) as f64;
        (self.max + frac * (hi - self.max)).clamp(lo, hi)
    }
}

/// Sum and sum of squares in fixed point (i128), so merging is exact and
/// order-free. Each value is rounded to `2^-24` (≈ 6e-8) of its unit, each
/// square to `2^-16` of the squared unit; for forces up to 1e5 N and 1e12
/// values neither overflows.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FixedSum {
    pub(super) n: u64,
    pub(super) sum: i128,
    pub(super) sum_sq: i128,
}

const SUM_SCALE: f64 = (1u64 << 24) as f64;
const SQ_SCALE: f64 = (1u64 << 16) as f64;

impl FixedSum {
    /// Adds one finite value (non-finite values are ignored).
    #[inline]
    pub fn add(&mut self, x: f64) {
        if x.is_finite() {
            self.n += 1;
            self.sum += (x * SUM_SCALE).round() as i128;
            self.sum_sq += (x * x * SQ_SCALE).round() as i128;
        }
    }

    /// Adds `other`.
    pub fn merge(&mut self, other: &FixedSum) {
        self.n += other.n;
        self.sum += other.sum;
        self.sum_sq += other.sum_sq;
    }

    /// Number of values added.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Mean; NaN if empty.
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            return f64::NAN;
        }
        self.sum as f64 / SUM_SCALE / self.n as f64
    }

    /// Sample standard deviation (n − 1); NaN below two values.
    pub fn sd(&self) -> f64 {
        if self.n < 2 {
            return f64::NAN;
        }
        let n = self.n as f64;
        let mean = self.mean();
        let var = (self.sum_sq as f64 / SQ_SCALE - n * mean * mean) / (n - 1.0);
        var.max(0.0).sqrt()
    }
}
