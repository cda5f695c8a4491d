//! The reducers' settings and per-frame contexts of a run, from its solve:
//! the joints reduced, the measured force per frame, the checkpoints.

use crate::config::ReduceTomlConfig;
use crate::error::Result;
use crate::inputs::measured::Measured;
use crate::joint_force::G_BW;
use crate::pipeline::spec::key_error;
use crate::pipeline::{ReduceSpec, SolveOutcome};
use crate::reducers::{ForceBins, FrameContext, JointMap, ReduceConfig};

/// The reduce settings for `n_chains` chains per frame.
pub fn reduce_config(
    rc: &ReduceTomlConfig,
    met_joint: Option<String>,
    n_chains: usize,
    samples_per_frame: u64,
) -> ReduceConfig {
    let mut c = ReduceConfig::new(n_chains);
    c.checkpoints = match &rc.checkpoints {
        Some(cp) => cp.clone(),
        None => default_checkpoints(samples_per_frame, n_chains),
    };
    c.met_tolerance = rc.met_tolerance;
    c.reference_label = rc.reference_label.clone();
    c.convergence_threshold = rc.convergence_threshold;
    c.force_bins = ForceBins {
        max_bw: rc.force_max_bw,
        n_bins: rc.force_bins,
    };
    c.met_joint = met_joint;
    c
}

/// The convergence table's sample sizes when `reduce.checkpoints` is not
/// set: 1/8, 1/4, 1/2 and all of a frame's draws, as whole draws per chain
/// (multiples of `n_chains`, so every prefix is complete once the frame has
/// its `samples_per_frame` draws). Fixed sizes such as the thesis's 1e5-1e6
/// would all lie beyond the default 20 000 draws and leave the table and
/// its plots empty.
pub fn default_checkpoints(samples_per_frame: u64, n_chains: usize) -> Vec<u64> {
    let c = (n_chains as u64).max(1);
    let per_chain = (samples_per_frame / c).max(1);
    let mut cp: Vec<u64> = [8, 4, 2, 1]
        .iter()
        .map(|d| (per_chain / d).max(1) * c)
        .collect();
    cp.dedup();
    cp
}

/// Joints to reduce (indices into the inputs' reaction maps, none without
/// maps): configured, or every joint a selected muscle crosses.
pub fn joints_to_reduce(out: &SolveOutcome, rs: &ReduceSpec) -> Result<Vec<usize>> {
    let rc = rs.reduce;
    let Some(maps) = &out.inputs.joints else {
        if rc.joints.as_ref().is_some_and(|j| !j.is_empty()) {
            return Err(key_error(
                &rs.config,
                "reduce.joints",
                "the inputs have no joint-reaction maps",
            ));
        }
        return Ok(Vec::new());
    };
    if let Some(list) = &rc.joints {
        let mut idx = Vec::with_capacity(list.len());
        for (i, j) in list.iter().enumerate() {
            let Some(k) = maps.joint(j) else {
                return Err(key_error(
                    &rs.config,
                    &format!("reduce.joints[{i}]"),
                    format!(
                        "unknown joint '{j}' (the inputs have {})",
                        maps.names.join(", ")
                    ),
                ));
            };
            idx.push(k);
        }
        return Ok(idx);
    }
    // "Crosses" is the one spanning rule (round-off in exported maps does not count).
    let (m_all, na) = (out.inputs.n_muscles(), out.spec.n_actuators());
    Ok((0..maps.names.len())
        .filter(|&j| {
            out.spec.frames.iter().any(|&f| {
                maps.spans(f, j, m_all, &out.spec.muscle_idx, na)
                    .contains(&true)
            })
        })
        .collect())
}

/// Per-frame contexts of the frames in `sampled` (indices into the spec's frames).
pub fn contexts(
    out: &SolveOutcome,
    rs: &ReduceSpec,
    sampled: &[usize],
) -> Result<(Vec<FrameContext>, Option<String>)> {
    let rc = rs.reduce;
    let (inputs, spec) = (&out.inputs, &out.spec);
    let idx = joints_to_reduce(out, rs)?;
    let joints: Vec<String> = match &inputs.joints {
        Some(jm) => idx.iter().map(|&j| jm.names[j].clone()).collect(),
        None => Vec::new(),
    };
    let bw = inputs.body_mass_kg.map(|m| m * G_BW);
    let measured = match &rs.measured {
        Some(m) => Some(Measured::read(&m.file, m.unit, bw)?),
        None => None,
    };
    let met_joint = match (&rc.met_joint, &measured) {
        (Some(j), _) if !joints.contains(j) => {
            return Err(key_error(
                &rs.config,
                "reduce.met_joint",
                format!("'{j}' is not among the reduced joints"),
            ))
        }
        (Some(j), _) => Some(j.clone()),
        (None, Some(_)) => Some(joints.first().cloned().ok_or_else(|| {
            key_error(&rs.config, "reduce.measured", "needs joint-reaction maps")
        })?),
        (None, None) => None,
    };
    let Some(bw) = bw.or((joints.is_empty()).then_some(1.0)) else {
        return Err(key_error(
            &rs.config,
            "inputs.body_mass_kg",
            "joint forces in BW need the body mass: set it",
        ));
    };
    let m = spec.n_muscles();
    let ctx = sampled
        .iter()
        .map(|&k| {
            let s = &out.solutions[k];
            let f = spec.frames[k];
            let maps: Vec<JointMap> = match &inputs.joints {
                Some(jm) => idx
                    .iter()
                    .map(|&j| jm.frame_map(f, j, inputs.n_muscles(), &spec.muscle_idx))
                    .collect(),
                None => Vec::new(),
            };
            FrameContext {
                frame_idx: f,
                time_s: s.time_s,
                n_muscles: m,
                n_cols: spec.n_actuators(),
                muscle_names: spec.muscle_names.clone(),
                reserve_names: spec.reserves.iter().map(|r| r.name.clone()).collect(),
                j_act: s.activation[..m].to_vec(),
                range_min: s.range_min.clone(),
                range_max: s.range_max.clone(),
                box_lo: s.lo[..m].to_vec(),
                box_hi: s.hi[..m].to_vec(),
                max_force_n: spec.max_force_n[..m].to_vec(),
                joints: maps,
                body_weight_n: bw,
                measured_force_n: measured.as_ref().and_then(|ms| ms.at(s.time_s)),
            }
        })
        .collect();
    Ok((ctx, met_joint))
}

#[cfg(test)]
mod tests {
    /// Whole draws per chain, ascending, the last all of a frame's draws
    /// (less what does not divide among the chains).
    #[test]
    fn default_checkpoints_are_whole_prefixes_up_to_the_draws() {
        for (n, c) in [
            (20_000u64, 4usize),
            (300, 4),
            (301, 4),
            (1000, 3),
            (5, 4),
            (1, 1),
        ] {
            let cp = super::default_checkpoints(n, c);
            let c = c as u64;
            assert!(!cp.is_empty(), "{n} {c}");
            assert!(cp.windows(2).all(|w| w[0] < w[1]), "{n} {c}: {cp:?}");
            assert!(cp.iter().all(|&k| k > 0 && k % c == 0), "{n} {c}: {cp:?}");
            let last = *cp.last().unwrap();
            assert!(last <= n && n - last < c, "{n} {c}: {cp:?}");
        }
        // Four doublings when the draws allow.
        let cp = super::default_checkpoints(20_000, 4);
        assert_eq!(cp.len(), 4);
        assert!(cp.windows(2).all(|w| w[1] == 2 * w[0]), "{cp:?}");
    }
}
