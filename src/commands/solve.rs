//! `musclespace solve`: J_act, forces, residuals and LP ranges per frame.

use crate::config::LoadedConfig;
use crate::progress::ProgressMode;
use crate::static_opt::FrameStatus;

use crate::error::Result;
pub use crate::pipeline::SolveOutcome;

/// The `solve` command's computation: its spec built once from `lc`.
pub fn solve(lc: &LoadedConfig, progress: ProgressMode) -> Result<SolveOutcome> {
    crate::pipeline::solve(&crate::pipeline::SolveSpec::new(lc), progress)
}

/// One line per frame that is not optimal, for the terminal.
pub fn report_problems(out: &SolveOutcome) -> Vec<String> {
    // muscle_capacity restates infeasibility; the other checks explain it.
    let failed: Vec<&str> = out
        .failed_checks()
        .into_iter()
        .filter(|c| *c != "muscle_capacity")
        .collect();
    out.solutions
        .iter()
        .filter_map(|s| match &s.status {
            FrameStatus::Optimal => None,
            FrameStatus::Infeasible {
                unbalanced,
                reserves_at_bound,
            } => {
                let mut line = format!(
                    "frame {} (t = {} s): infeasible; cannot balance {}",
                    s.frame_idx,
                    s.time_s,
                    unbalanced
                        .iter()
                        .map(|u| format!("{} (short by {:.4})", u.coordinate, u.shortfall))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                if !failed.is_empty() {
                    line.push_str(&format!(
                        "; the input check {} failed (solve_summary.json 'input_checks'): fix the inputs, \
                         widening reserves would only hide it",
                        failed.join(", ")
                    ));
                } else if !reserves_at_bound.is_empty() {
                    line.push_str(&format!(
                        "; reserves at their control bound: {} (config key 'actuators.reserve_control_bounds'; \
                         OpenSim's StaticOptimization leaves reserves unbounded: [-inf, inf]; a reserve \
                         that then carries more than 5 % of the moment is warned by the input check reserve_share)",
                        reserves_at_bound
                            .iter()
                            .map(|r| format!("{} = {}", r.reserve, r.control))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ));
                }
                Some(line)
            }
            FrameStatus::NumericalTrouble { detail } => Some(format!(
                "frame {} (t = {} s): numerical trouble: {detail}",
                s.frame_idx, s.time_s
            )),
        })
        .collect()
}

/// One line per input check that is not ok, for the terminal.
pub fn report_checks(out: &SolveOutcome) -> Vec<String> {
    out.checks
        .iter()
        .filter(|c| c.status != crate::checks::CheckStatus::Ok)
        .map(|c| format!("input check {}", c.line()))
        .collect()
}
