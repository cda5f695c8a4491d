//! Each frame made ready to sample: its polytope, null-space basis,
//! Chebyshev centre and chain starts ([`prepare`]), or why it is skipped;
//! and [`FrameCache`], which keeps them for several runs of one solve.

use super::solve::SolveOutcome;
use crate::config::{SamplingPlan, StartKind};
use crate::static_opt::FrameStatus;
use musclespace_samplers::{
    chebyshev_centre, dispersed_start, resolve_start, start_stream, Basis, FrameProblem, Start,
};
use std::collections::BTreeMap;
use std::sync::Mutex;

/// Why a frame was not sampled. Displayed in `diagnostics.csv` and the
/// run's frame lines.
#[derive(Debug, Clone, PartialEq)]
pub enum SkipReason {
    /// J_act is not optimal (its status name).
    NotOptimal(String),
    /// The frame's polytope is malformed.
    BadPolytope(String),
    /// No null-space basis.
    Basis(String),
    /// The polytope has no interior (a point, or empty at the tolerance).
    NoInterior(String),
    /// No feasible start point (for one chain, or for all).
    Start { chain: Option<u64>, why: String },
}

impl std::fmt::Display for SkipReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SkipReason::NotOptimal(s) => write!(f, "not sampled: J_act is {s}"),
            SkipReason::BadPolytope(e) => write!(f, "bad polytope: {e}"),
            SkipReason::Basis(e) => write!(f, "null-space basis: {e}"),
            SkipReason::NoInterior(e) => write!(f, "no interior: {e}"),
            SkipReason::Start {
                chain: Some(c),
                why,
            } => write!(f, "start point of chain {c}: {why}"),
            SkipReason::Start { chain: None, why } => write!(f, "start point: {why}"),
        }
    }
}

/// One frame ready to sample.
#[derive(Clone)]
pub struct Prepared {
    pub k: usize,
    pub problem: FrameProblem,
    pub basis: Basis,
    /// Start point of every chain of the frame (index = chain).
    pub starts: Vec<Vec<f64>>,
    /// The Chebyshev centre (warm starts are pulled toward it).
    pub centre: Vec<f64>,
}

/// Builds the polytope, basis and start point of frame `k`, or says why it is skipped.
pub fn prepare(solved: &SolveOutcome, s: &SamplingPlan, k: usize) -> Result<Prepared, SkipReason> {
    let sol = &solved.solutions[k];
    if sol.status != FrameStatus::Optimal {
        return Err(SkipReason::NotOptimal(sol.status.name().to_string()));
    }
    let fd = &solved.frames[k];
    let problem = FrameProblem {
        n_rows: fd.n_rows,
        n_cols: fd.n_cols,
        a: fd.a.clone(),
        b: fd.b.clone(),
        lo: sol.lo.clone(),
        hi: sol.hi.clone(),
    };
    problem
        .validate()
        .map_err(|e| SkipReason::BadPolytope(e.to_string()))?;
    let basis = Basis::new(&problem).map_err(|e| SkipReason::Basis(e.to_string()))?;
    let (cheb, _r) =
        chebyshev_centre(&problem, &basis).map_err(|e| SkipReason::NoInterior(e.to_string()))?;
    let frame_idx = solved.spec.frames[k] as u64;
    if s.start() == StartKind::Dispersed {
        let starts = (0..s.chains() as u64)
            .map(|c| {
                let mut rng = start_stream(s.seed(), frame_idx, c);
                dispersed_start(&problem, &basis, &cheb, &mut rng).map_err(|e| SkipReason::Start {
                    chain: Some(c),
                    why: e.to_string(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        return Ok(Prepared {
            k,
            problem,
            basis,
            starts,
            centre: cheb,
        });
    }
    let start = match s.start() {
        StartKind::Dispersed => unreachable!("handled above"),
        StartKind::Chebyshev => Start::Chebyshev,
        StartKind::TowardChebyshev => Start::Toward {
            point: sol.activation.clone(),
            fraction: s.start_fraction(),
        },
        StartKind::Metabolica => Start::MetabolicaNudge {
            point: sol.activation.clone(),
            nudge: s.start_nudge(),
        },
    };
    let start = resolve_start(&problem, &basis, &cheb, &start).map_err(|e| SkipReason::Start {
        chain: None,
        why: e.to_string(),
    })?;
    Ok(Prepared {
        k,
        problem,
        basis,
        starts: vec![start; s.chains() as usize],
        centre: cheb,
    })
}

/// What a frame's preparation reads from the sampling settings besides
/// the solve: the start streams' seed, the chain count and the start rule.
#[derive(Debug, Clone, PartialEq)]
struct PrepareKey {
    seed: u64,
    chains: u32,
    start: StartKind,
    start_fraction: f64,
    start_nudge: f64,
}

impl PrepareKey {
    fn of(s: &SamplingPlan) -> Self {
        PrepareKey {
            seed: s.seed(),
            chains: s.chains(),
            start: s.start(),
            start_fraction: s.start_fraction(),
            start_nudge: s.start_nudge(),
        }
    }
}

/// Frames prepared once and reused by every run of the same solve whose
/// sampling settings prepare them alike (the tilt and the walk do not: a
/// calibration's weights share them). A run with other settings prepares
/// afresh, so a cached frame is always the one [`prepare`] would build.
#[derive(Default)]
pub struct FrameCache {
    frames: Mutex<BTreeMap<usize, (PrepareKey, Result<Prepared, SkipReason>)>>,
}

impl FrameCache {
    /// [`prepare`] of frame `k`, from the cache when it holds it for these
    /// settings (the caller must keep to one solve per cache).
    pub fn prepare(
        &self,
        solved: &SolveOutcome,
        s: &SamplingPlan,
        k: usize,
    ) -> Result<Prepared, SkipReason> {
        let key = PrepareKey::of(s);
        let lock = || self.frames.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((have, p)) = lock().get(&k) {
            if *have == key {
                return p.clone();
            }
        }
        let p = prepare(solved, s, k);
        lock().insert(k, (key, p.clone()));
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LoadedConfig;
    use std::path::Path;

    /// A cached frame is the one `prepare` builds for the same settings,
    /// and a run with other settings (another seed) gets its own, not the
    /// cached one.
    #[test]
    fn the_cache_gives_what_prepare_would_build() {
        let text = "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[frames]\nstride = 25\n[sampling]\nseed = 1\n";
        let lc = LoadedConfig::from_str(text, Path::new("c.toml"), Path::new(".")).unwrap();
        let spec = crate::pipeline::RunPlan::from_config(&lc, &Default::default()).unwrap();
        let solved =
            crate::pipeline::solve(&spec.solve(), crate::progress::ProgressMode::None).unwrap();
        let seed2 = crate::config::Overrides::new().seed(2).unwrap();
        let other = crate::pipeline::RunPlan::from_config(&lc, &seed2).unwrap();
        let other = other.sampling();
        let cache = FrameCache::default();
        let starts = |p: Result<Prepared, SkipReason>| p.ok().unwrap().starts;
        for k in 0..solved.solutions.len() {
            let fresh = starts(prepare(&solved, spec.sampling(), k));
            assert_eq!(starts(cache.prepare(&solved, spec.sampling(), k)), fresh);
            assert_eq!(starts(cache.prepare(&solved, spec.sampling(), k)), fresh);
            let seed2 = starts(prepare(&solved, other, k));
            assert_ne!(seed2, fresh, "another seed starts elsewhere");
            assert_eq!(starts(cache.prepare(&solved, other, k)), seed2);
        }
    }
}
