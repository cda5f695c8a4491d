//! Sampling until converged (`[sampling] stop`): a group's chains run in
//! rounds of fixed cumulative draw counts per frame ([`StopRule::schedule`]);
//! after each round every still-running frame's diagnostics are checked
//! against the targets, and a frame that meets them all (or reaches the cap)
//! stops. The rounds depend only on the config, and a chain emits the same
//! draws whether it runs in one go or in rounds, so draws and stopping
//! points do not depend on the thread count; a shard must hold every chain
//! of its frames (R̂ and ESS are over all of them).

use crate::config::{SamplingPlan, StopRule};
use crate::error::Result;
use crate::reducers::ratios;
use musclespace_samplers::{
    advance_tasks, advance_tasks_ordered, start_tasks, DiagnosticsSink, FrameDiagnostics, LiveTask,
    SampleSink, Task, TaskOutput, STREAM_WIDTH,
};

/// How a frame's sampling ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StopOutcome {
    pub kind: StopKind,
    /// Rounds run (1 without a stop rule).
    pub rounds: u32,
    /// With a stop rule: the targets still unmet at the round before the
    /// last (met targets: the last to be met), or at the cap.
    pub criteria: Vec<&'static str>,
    /// The actuators (indices) that missed those targets then, worst first,
    /// at most [`STOP_MUSCLES_LISTED`].
    pub actuators: Vec<usize>,
}

/// Most actuators named per frame as the last to converge.
pub const STOP_MUSCLES_LISTED: usize = 5;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    /// No stop rule: `samples_per_frame` draws.
    Fixed,
    /// Every target of `sampling.stop` met.
    Targets,
    /// `samples_per_frame` reached with a target unmet.
    Cap,
}

impl StopKind {
    /// The name in `diagnostics.csv`.
    pub fn name(self) -> &'static str {
        match self {
            StopKind::Fixed => "fixed",
            StopKind::Targets => "targets",
            StopKind::Cap => "cap",
        }
    }
}

/// Draws of chain `c` so that the chains of a frame emit `total` in all.
pub fn chain_samples(total: u64, chains: u32, c: u32) -> u64 {
    total / chains as u64 + u64::from((c as u64) < total % chains as u64)
}

/// Where a round's stored draws go: `(frame_idx, chain_idx, first_step, rows)`.
pub type WriteBatch<'w> = dyn FnMut(usize, usize, u64, &[f64]) -> Result<()> + 'w;

/// A run's per-chain sink as the rule reads it: its diagnostics.
pub trait HasDiagnostics {
    fn diagnostics(&self) -> &DiagnosticsSink;
}

/// What the rule needs of a frame besides its chains: the LP range of each
/// muscle (the first `range_min.len()` actuators), for `r_change`.
pub struct RoundFrame<'a> {
    pub frame_idx: usize,
    pub range_min: &'a [f64],
    pub range_max: &'a [f64],
}

/// A target missed after a round, with the actuators that missed it and
/// by how much (≥ 1 means missed; larger is worse; NaN counts as infinite).
struct Miss {
    criterion: &'static str,
    actuators: Vec<(usize, f64)>,
}

/// Runs `tasks` (in (frame, chain) order, the frames of `frames`) under the
/// stop rule and returns their outputs in task order with each frame's
/// outcome.
pub fn run_group_rounds<S>(
    s: &SamplingPlan,
    rule: &StopRule,
    tasks: &[Task],
    frames: &[RoundFrame],
    mut writer: Option<&mut WriteBatch>,
    make_sink: &(dyn Fn(usize, usize) -> S + Sync),
) -> Result<(Vec<TaskOutput<S>>, Vec<StopOutcome>)>
where
    S: SampleSink<Error = std::convert::Infallible> + HasDiagnostics + Send,
{
    let mut live = start_tasks(tasks, s.seed(), make_sink);
    let schedule = rule.schedule(s.samples_per_frame(), s.chains());
    let mut outcome: Vec<Option<StopOutcome>> = vec![None; frames.len()];
    let mut misses: Vec<Vec<Miss>> = (0..frames.len()).map(|_| Vec::new()).collect();
    let mut prev_r: Vec<Option<Vec<f64>>> = vec![None; frames.len()];
    let pos = |f: usize| frames.iter().position(|fr| fr.frame_idx == f);
    for (r, &total) in schedule.iter().enumerate() {
        let before = if r == 0 { 0 } else { schedule[r - 1] };
        let counts: Vec<u64> = live
            .iter()
            .map(|t| match pos(t.frame_idx) {
                Some(k) if outcome[k].is_none() => {
                    let c = t.chain_idx as u32;
                    chain_samples(total, s.chains(), c) - chain_samples(before, s.chains(), c)
                }
                _ => 0,
            })
            .collect();
        advance(&mut live, &counts, writer.as_deref_mut())?;
        for (k, fr) in frames.iter().enumerate() {
            if outcome[k].is_some() {
                continue;
            }
            let mine: Vec<&LiveTask<S>> = live
                .iter()
                .filter(|t| t.frame_idx == fr.frame_idx)
                .collect();
            let now = check(rule, fr, &mine, prev_r[k].as_deref());
            let last = total == *schedule.last().expect("non-empty schedule");
            let failed = mine.iter().any(|t| t.chain.is_err());
            if now.misses.is_empty() || last || failed {
                let kind = if now.misses.is_empty() {
                    StopKind::Targets
                } else {
                    StopKind::Cap
                };
                // Met: name what was missing one round before; not met: now.
                let named = if now.misses.is_empty() {
                    &misses[k]
                } else {
                    &now.misses
                };
                outcome[k] = Some(describe(kind, r as u32 + 1, named));
            }
            misses[k] = now.misses;
            prev_r[k] = Some(now.r);
        }
        if outcome.iter().all(Option::is_some) {
            break;
        }
    }
    let outputs = live.into_iter().map(LiveTask::finish).collect();
    let outcome = outcome
        .into_iter()
        .map(|o| o.expect("the last round decides every frame"))
        .collect();
    Ok((outputs, outcome))
}

/// One round: the counts into the sinks, and to the writer (blocks of at
/// most [`STREAM_WIDTH`] tasks, in task order) when there is one.
fn advance<S>(
    live: &mut [LiveTask<S>],
    counts: &[u64],
    writer: Option<&mut WriteBatch>,
) -> Result<()>
where
    S: SampleSink<Error = std::convert::Infallible> + Send,
{
    match writer {
        Some(w) => {
            let threads = rayon::current_num_threads();
            for (block, n) in live
                .chunks_mut(STREAM_WIDTH)
                .zip(counts.chunks(STREAM_WIDTH))
            {
                if n.iter().all(|&c| c == 0) {
                    continue;
                }
                advance_tasks_ordered(block, n, threads, &mut *w)?;
            }
        }
        None => advance_tasks(live, counts),
    }
    Ok(())
}

/// The targets a frame misses after a round, and its range ratios.
struct Check {
    misses: Vec<Miss>,
    r: Vec<f64>,
}

fn check<S: SampleSink + HasDiagnostics>(
    rule: &StopRule,
    fr: &RoundFrame,
    chains: &[&LiveTask<S>],
    prev_r: Option<&[f64]>,
) -> Check {
    let sinks: Vec<&DiagnosticsSink> = chains.iter().map(|t| t.sink.diagnostics()).collect();
    let d = FrameDiagnostics::from_chains(&sinks);
    let nm = fr.range_min.len();
    let r = ratios(
        d.n_draws,
        &d.min[..nm],
        &d.max[..nm],
        fr.range_min,
        fr.range_max,
    );
    let mut misses = Vec::new();
    // A chain that never moved (or failed) has no effective draws.
    let stuck = chains.iter().any(|t| {
        t.chain.as_ref().map_or(true, |c| {
            let rep = c.report();
            rep.proposed > 0 && rep.accepted == 0
        })
    });
    if stuck {
        misses.push(Miss {
            criterion: "moving_chains",
            actuators: Vec::new(),
        });
    }
    if let Some(t) = rule.ess_bulk {
        misses.extend(miss("ess_bulk", &d.ess_bulk, |e| t / e));
    }
    if let Some(t) = rule.ess_tail {
        misses.extend(miss("ess_tail", &d.ess_tail, |e| t / e));
    }
    if let Some(t) = rule.rhat {
        misses.extend(miss("rhat", &d.rhat, |x| (x - 1.0) / (t - 1.0)));
    }
    if let Some(t) = rule.r_change {
        match prev_r {
            // No earlier round to compare with.
            None => misses.push(Miss {
                criterion: "r_change",
                actuators: Vec::new(),
            }),
            Some(p) => {
                // A muscle without an LP range (NaN) has no ratio to settle.
                let change: Vec<f64> = r
                    .iter()
                    .zip(p)
                    .map(|(a, b)| {
                        if a.is_nan() && b.is_nan() {
                            0.0
                        } else {
                            (a - b).abs()
                        }
                    })
                    .collect();
                misses.extend(miss("r_change", &change, |c| c / t));
            }
        }
    }
    Check { misses, r }
}

/// The actuators whose shortfall is above 1 (NaN, too few draws: worst).
fn miss(criterion: &'static str, v: &[f64], shortfall: impl Fn(f64) -> f64) -> Option<Miss> {
    let actuators: Vec<(usize, f64)> = v
        .iter()
        .enumerate()
        .map(|(i, &x)| (i, shortfall(x)))
        .filter(|&(_, q)| q.is_nan() || q > 1.0)
        .map(|(i, q)| (i, if q.is_nan() { f64::INFINITY } else { q }))
        .collect();
    (!actuators.is_empty()).then_some(Miss {
        criterion,
        actuators,
    })
}

/// The outcome naming the missed criteria and the worst actuators.
fn describe(kind: StopKind, rounds: u32, misses: &[Miss]) -> StopOutcome {
    let mut worst: Vec<(usize, f64)> = Vec::new();
    for m in misses {
        for &(i, q) in &m.actuators {
            match worst.iter_mut().find(|w| w.0 == i) {
                Some(w) => w.1 = w.1.max(q),
                None => worst.push((i, q)),
            }
        }
    }
    worst.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    StopOutcome {
        kind,
        rounds,
        criteria: misses.iter().map(|m| m.criterion).collect(),
        actuators: worst
            .iter()
            .take(STOP_MUSCLES_LISTED)
            .map(|w| w.0)
            .collect(),
    }
}
