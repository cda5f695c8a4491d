//! Agreement of a force trajectory with the measured one (Eq 5.5–5.6).

/// RMSE and R² over `n_frames` frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitMetrics {
    /// Frames used (both values finite).
    pub n_frames: usize,
    /// `sqrt(Σ (p − m)² / T)`, in the inputs' unit (Eq 5.5).
    pub rmse: f64,
    /// `1 − SS_res / SS_tot`, `SS_tot` about the mean measured value
    /// (Eq 5.6); NaN if the measured values are constant.
    pub r2: f64,
}

fn pairs<'a>(pred: &'a [f64], meas: &'a [f64]) -> impl Iterator<Item = (f64, f64)> + 'a {
    assert_eq!(pred.len(), meas.len(), "trajectory lengths differ");
    pred.iter()
        .zip(meas)
        .map(|(&p, &m)| (p, m))
        .filter(|(p, m)| p.is_finite() && m.is_finite())
}

/// Root-mean-square error (Eq 5.5) over the frames where both are finite;
/// NaN if there are none.
pub fn rmse(pred: &[f64], meas: &[f64]) -> f64 {
    fit_metrics(pred, meas).rmse
}

/// Coefficient of determination (Eq 5.6); see [`FitMetrics::r2`].
pub fn r_squared(pred: &[f64], meas: &[f64]) -> f64 {
    fit_metrics(pred, meas).r2
}

/// Both metrics; frames where either value is not finite are skipped.
pub fn fit_metrics(pred: &[f64], meas: &[f64]) -> FitMetrics {
    let v: Vec<(f64, f64)> = pairs(pred, meas).collect();
    let t = v.len();
    if t == 0 {
        return FitMetrics {
            n_frames: 0,
            rmse: f64::NAN,
            r2: f64::NAN,
        };
    }
    let ss_res: f64 = v.iter().map(|(p, m)| (p - m) * (p - m)).sum();
    let mean = v.iter().map(|(_, m)| m).sum::<f64>() / t as f64;
    let ss_tot: f64 = v.iter().map(|(_, m)| (m - mean) * (m - mean)).sum();
    FitMetrics {
        n_frames: t,
        rmse: (ss_res / t as f64).sqrt(),
        r2: if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            f64::NAN
        },
    }
}
