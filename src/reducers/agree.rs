//! [`Parts`]: the reduce settings and per-frame contexts that the parts of
//! one run (sample files of `reduce`, shards of a campaign) must agree on
//! before their reducers merge: the same settings, and a frame that is in
//! several parts the same in each.

use super::{FrameContext, ReduceConfig};
use std::collections::BTreeMap;

/// The parts seen so far, and what they agree on.
#[derive(Default)]
pub struct Parts {
    first: Option<(String, ReduceConfig)>,
    contexts: BTreeMap<usize, FrameContext>,
}

impl Parts {
    /// Adds part `name` (a file or a shard, as messages call it); the error
    /// says how it differs from the parts before it.
    pub fn add(
        &mut self,
        name: &str,
        cfg: ReduceConfig,
        contexts: Vec<FrameContext>,
    ) -> Result<(), String> {
        let first = match &self.first {
            Some((first, have)) if *have != cfg => {
                return Err(format!("{name}: reduce settings differ from {first}"))
            }
            Some((first, _)) => first.clone(),
            None => {
                self.first = Some((name.to_string(), cfg));
                name.to_string()
            }
        };
        for c in contexts {
            match self.contexts.get(&c.frame_idx) {
                Some(have) if *have != c => {
                    return Err(format!(
                        "{name}: frame {} (t = {} s) differs from the same frame in {first}",
                        c.frame_idx, c.time_s
                    ))
                }
                Some(_) => {}
                None => {
                    self.contexts.insert(c.frame_idx, c);
                }
            }
        }
        Ok(())
    }

    /// The settings and every frame's context, by frame index; None
    /// without parts.
    pub fn finish(self) -> Option<(ReduceConfig, BTreeMap<usize, FrameContext>)> {
        self.first.map(|(_, cfg)| (cfg, self.contexts))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(f: usize, j: f64) -> FrameContext {
        FrameContext {
            frame_idx: f,
            time_s: f as f64 * 0.01,
            n_muscles: 1,
            n_cols: 1,
            muscle_names: vec!["m".into()],
            reserve_names: vec![],
            j_act: vec![j],
            range_min: vec![0.0],
            range_max: vec![1.0],
            box_lo: vec![0.0],
            box_hi: vec![1.0],
            max_force_n: vec![100.0],
            joints: vec![],
            body_weight_n: 700.0,
            measured_force_n: None,
        }
    }

    /// Parts over different frames and the same settings merge to every
    /// frame; another setting or a frame that differs is named.
    #[test]
    fn parts_agree_or_say_where_they_differ() {
        let mut p = Parts::default();
        p.add("a", ReduceConfig::new(4), vec![ctx(0, 0.1), ctx(1, 0.2)])
            .unwrap();
        p.add("b", ReduceConfig::new(4), vec![ctx(1, 0.2), ctx(2, 0.3)])
            .unwrap();
        let e = p.add("c", ReduceConfig::new(3), vec![]).unwrap_err();
        assert_eq!(e, "c: reduce settings differ from a");
        let e = p
            .add("d", ReduceConfig::new(4), vec![ctx(2, 0.31)])
            .unwrap_err();
        assert!(
            e.starts_with("d: frame 2 (t = 0.02 s) differs from the same frame in a"),
            "{e}"
        );
        let (cfg, frames) = p.finish().unwrap();
        assert_eq!(cfg, ReduceConfig::new(4));
        assert_eq!(frames.keys().copied().collect::<Vec<_>>(), [0, 1, 2]);
        assert!(Parts::default().finish().is_none());
    }
}
