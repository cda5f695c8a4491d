//! Validation of a loaded config: every numeric key against its valid
//! range, the keys that only go together, the tables a key needs; each
//! error names the key (exit 2).

use super::*;

impl LoadedConfig {
    /// Every numeric key against its valid range (exit 2, key and range named).
    fn out_of_range(&self, k: &str, v: String, range: &str) -> ConfigError {
        self.key_error(k, format!("{v} is outside its valid range: {range}"))
    }

    fn check_positive(&self, k: &str, v: Option<f64>) -> Result<(), ConfigError> {
        match v {
            Some(x) if !(x.is_finite() && x > 0.0) => {
                Err(self.out_of_range(k, x.to_string(), "a finite number > 0"))
            }
            _ => Ok(()),
        }
    }

    fn check_non_negative(&self, k: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(self.out_of_range(k, v.to_string(), "a finite number >= 0"))
        }
    }

    /// Every numeric key's valid range (the key and the range in the message).
    fn validate_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        let non_negative = |k: &str, v: f64| self.check_non_negative(k, v);
        positive("inputs.body_mass_kg", c.inputs.body_mass_kg)?;
        if let Some(kg) = c.inputs.body_mass_kg.filter(|&kg| kg > MAX_BODY_MASS_KG) {
            return Err(bad(
                "inputs.body_mass_kg",
                kg.to_string(),
                &format!("a body mass in kg, at most {MAX_BODY_MASS_KG}"),
            ));
        }
        positive("output.max_memory_mib", c.output.max_memory_mib)?;
        if c.problem.muscles.is_empty() {
            return Err(self.key_error(
                "problem.muscles",
                "is empty: list name patterns, or leave it out for every muscle (\"*\")".into(),
            ));
        }
        if let Some(cs) = &c.problem.coordinates {
            if cs.is_empty() {
                return Err(self.key_error(
                    "problem.coordinates",
                    "is empty: list coordinates, or leave it out for every muscle-driven one"
                        .into(),
                ));
            }
            for (i, a) in cs.iter().enumerate() {
                if let Some(j) = cs[..i].iter().position(|b| b == a) {
                    return Err(self.key_error(
                        &format!("problem.coordinates[{i}]"),
                        format!("'{a}' is listed twice (entries {j} and {i})"),
                    ));
                }
            }
        }
        for (k, v) in [
            ("frames.start_s", c.frames.start_s),
            ("frames.end_s", c.frames.end_s),
        ] {
            if v.is_some_and(|x| !x.is_finite()) {
                return Err(bad(k, format!("{v:?}"), "a finite time in s"));
            }
        }
        non_negative(
            "problem.crossing_threshold_m",
            c.problem.crossing_threshold_m,
        )?;
        positive(
            "actuators.reserve_optimal_force",
            c.actuators.reserve_optimal_force,
        )?;
        positive("residuals.optimal_force", c.residuals.optimal_force)?;
        let tol = c.solver.tolerance;
        if !(tol.is_finite() && tol > 0.0 && tol < 1.0) {
            return Err(bad(
                "solver.tolerance",
                tol.to_string(),
                "0 < tolerance < 1",
            ));
        }
        if c.solver.max_iterations == 0 {
            return Err(bad("solver.max_iterations", "0".into(), "at least 1"));
        }
        self.validate_reduce_ranges()?;
        self.validate_sampling_ranges()
    }

    fn validate_reduce_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        let non_negative = |k: &str, v: f64| self.check_non_negative(k, v);
        let r = &c.reduce;
        non_negative("reduce.met_tolerance", r.met_tolerance)?;
        non_negative("reduce.convergence_threshold", r.convergence_threshold)?;
        positive("reduce.force_max_bw", Some(r.force_max_bw))?;
        if r.force_bins == 0 || r.force_bins > MAX_FORCE_BINS {
            return Err(bad(
                "reduce.force_bins",
                r.force_bins.to_string(),
                &format!("1..={MAX_FORCE_BINS}"),
            ));
        }
        if let Some(cp) = &r.checkpoints {
            if cp.is_empty() || cp.contains(&0) || !cp.windows(2).all(|w| w[0] < w[1]) {
                return Err(bad(
                    "reduce.checkpoints",
                    format!("{cp:?}"),
                    "a non-empty, strictly ascending list of sample sizes >= 1",
                ));
            }
        }
        if r.reference_label.trim().is_empty() || r.reference_label.contains([',', '"', '\n']) {
            return Err(bad(
                "reduce.reference_label",
                format!("{:?}", r.reference_label),
                "a non-empty name without commas, quotes or newlines",
            ));
        }
        Ok(())
    }

    fn validate_sampling_ranges(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let bad = |k: &str, v: String, range: &str| self.out_of_range(k, v, range);
        let positive = |k: &str, v: Option<f64>| self.check_positive(k, v);
        if let Some(s) = &c.sampling {
            positive("sampling.step_size", s.step_size)?;
            let ta = s.target_acceptance;
            if !(ta > 0.0 && ta < 1.0) {
                return Err(bad(
                    "sampling.target_acceptance",
                    ta.to_string(),
                    "0 < target_acceptance < 1",
                ));
            }
            positive("sampling.start_nudge", Some(s.start_nudge))?;
            if let Some(stop) = &s.stop {
                self.validate_stop(stop)?;
            }
            if let Some(w) = &s.warm_start {
                self.validate_warm(s, w)?;
            }
            if let Some(t) = &s.tilt {
                self.validate_tilt(s, t)?;
            }
            if s.walk == WalkKind::ExactHmc && !SamplingPlan::new(s).tilted() {
                return Err(self.key_error(
                    "sampling.walk",
                    "\"exact-hmc\" samples a tilted target only: set sampling.tilt > 0, or another walk".into(),
                ));
            }
            if s.chains_per_frame > MAX_CHAINS_PER_FRAME {
                return Err(bad(
                    "sampling.chains_per_frame",
                    s.chains_per_frame.to_string(),
                    &format!("1..={MAX_CHAINS_PER_FRAME}"),
                ));
            }
            if let Some([lo, hi]) = c.actuators.muscle_bounds {
                if lo == hi {
                    return Err(bad(
                        "actuators.muscle_bounds",
                        format!("[{lo}, {hi}]"),
                        "lo < hi when sampling (equal bounds leave no interior)",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Every weight finite and ≥ 0, a walk with an exact tilted kernel,
    /// exact HMC only with an effort term (its P must be definite).
    fn validate_tilt(&self, s: &SamplingConfig, t: &TiltConfig) -> Result<(), ConfigError> {
        let bad = |k: &str, v: f64| self.out_of_range(k, v.to_string(), "a finite number >= 0");
        let effort_key = match t {
            TiltConfig::Effort(_) => "sampling.tilt",
            TiltConfig::Terms(_) => "sampling.tilt.effort",
        };
        let b = t.effort();
        if !(b.is_finite() && b >= 0.0) {
            return Err(bad(effort_key, b));
        }
        for (j, g) in t.joint_load() {
            if !(g.is_finite() && g >= 0.0) {
                return Err(bad(&format!("sampling.tilt.joint_load.{j}"), g));
            }
        }
        let exact = matches!(
            s.walk,
            WalkKind::Auto | WalkKind::CoordinateHitAndRun | WalkKind::ExactHmc
        );
        let plan = SamplingPlan::new(s);
        if plan.tilted() && !exact {
            return Err(self.key_error(
                "sampling.tilt",
                format!(
                    "is sampled by exact HMC or coordinate hit-and-run only (the walks with an exact tilted kernel), not walk = \"{}\"; set walk = \"auto\", \"exact-hmc\" or \"coordinate-hit-and-run\"",
                    s.walk.name()
                ),
            ));
        }
        if s.walk == WalkKind::ExactHmc && plan.beta().is_none() && plan.tilted() {
            return Err(self.key_error(
                effort_key,
                "\"exact-hmc\" needs an effort weight > 0: a joint-load term alone is only semidefinite in the activations (set walk = \"coordinate-hit-and-run\" or \"auto\")".into(),
            ));
        }
        Ok(())
    }

    fn validate_warm(&self, s: &SamplingConfig, w: &WarmStartConfig) -> Result<(), ConfigError> {
        let bad = |k: &str, v: String, range: &str| {
            Err(self.out_of_range(&format!("sampling.warm_start.{k}"), v, range))
        };
        if w.segment_frames == Some(0) {
            return bad("segment_frames", "0".into(), "at least 1");
        }
        if let Some(m) = w.margin.filter(|m| !(*m > 0.0 && *m < 1.0)) {
            return bad("margin", m.to_string(), "0 < margin < 1");
        }
        if let (Some(wb), Some(b)) = (w.burn_in, s.burn_in) {
            if wb > b {
                return bad(
                    "burn_in",
                    wb.to_string(),
                    &format!("at most sampling.burn_in ({b})"),
                );
            }
        }
        if s.start == StartKind::Metabolica {
            return Err(self.key_error(
                "sampling.warm_start",
                "is not read with start = \"metabolica\": that mode starts every frame next to J_act by design; use another start or remove warm_start".into(),
            ));
        }
        Ok(())
    }

    fn validate_stop(&self, stop: &StopRule) -> Result<(), ConfigError> {
        let bad = |k: &str, v: f64, range: &str| {
            Err(self.out_of_range(&format!("sampling.stop.{k}"), v.to_string(), range))
        };
        if stop.ess_bulk.is_none()
            && stop.ess_tail.is_none()
            && stop.rhat.is_none()
            && stop.r_change.is_none()
        {
            return Err(self.key_error(
                "sampling.stop",
                "sets no target: give at least one of ess_bulk, ess_tail, rhat, r_change".into(),
            ));
        }
        for (k, v) in [("ess_bulk", stop.ess_bulk), ("ess_tail", stop.ess_tail)] {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v > 0.0)) {
                return bad(k, v, "a finite number > 0");
            }
        }
        if let Some(v) = stop.rhat.filter(|v| !(v.is_finite() && *v > 1.0)) {
            return bad("rhat", v, "a finite number > 1");
        }
        if let Some(v) = stop.r_change.filter(|v| !(*v > 0.0 && *v < 1.0)) {
            return bad("r_change", v, "0 < r_change < 1");
        }
        if stop.first_round == Some(0) {
            return bad("first_round", 0.0, "at least 1 draw");
        }
        Ok(())
    }

    fn key_error(&self, k: &str, msg: String) -> ConfigError {
        ConfigError::Key {
            path: self.path.clone(),
            key: k.into(),
            msg,
        }
    }

    /// Every check of a loaded config (run again after changing it in code).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if c.schema_version != SCHEMA_VERSION {
            return Err(key(
                "schema_version",
                format!("is {}, this build reads {SCHEMA_VERSION}", c.schema_version),
            ));
        }
        self.validate_inputs()?;
        self.validate_frames_and_actuators()?;
        self.validate_ranges()?;
        if let Some(j) = &c.joint_load {
            if j.measured.is_some() != j.match_joint.is_some() {
                return Err(key(
                    "joint_load.match_joint",
                    "set both 'measured' and 'match_joint', or neither".into(),
                ));
            }
        }
        self.validate_sampling()
    }

    /// Exactly one kind of input, with the files it needs.
    fn validate_inputs(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        let i = &c.inputs;
        let kinds = [i.builtin.is_some(), i.bundle.is_some(), i.model.is_some()];
        if kinds.iter().filter(|&&k| k).count() != 1 {
            return Err(key(
                "inputs",
                "set exactly one of 'builtin', 'bundle' or 'model'".into(),
            ));
        }
        if i.model.is_some() {
            for (k, v) in [
                ("inverse_dynamics", &i.inverse_dynamics),
                ("moment_arms", &i.moment_arms),
            ] {
                if v.is_none() {
                    return Err(key(
                        &format!("inputs.{k}"),
                        "required when 'inputs.model' is set".into(),
                    ));
                }
            }
        }
        if i.model.is_some() {
            // OpenSim's own files carry no joint-reaction maps: refuse what
            // needs them up front rather than after the solve.
            let why = "needs joint-reaction maps, which the OpenSim-files input ('inputs.model') \
                       does not have: export a bundle (python -m musclespace.opensim, or \
                       python -m musclespace.prepare on a subject folder) and set 'inputs.bundle'";
            if c.joint_load.is_some() {
                return Err(key("joint_load", why.into()));
            }
            if c.reduce.joints.as_ref().is_some_and(|j| !j.is_empty()) {
                return Err(key("reduce.joints", why.into()));
            }
            if c.reduce.measured.is_some() {
                return Err(key("reduce.measured", why.into()));
            }
            if let Some(s) = &c.sampling {
                if s.tilt.as_ref().is_some_and(|t| !t.joint_load().is_empty()) {
                    return Err(key("sampling.tilt.joint_load", why.into()));
                }
            }
        }
        if i.kinematics.is_some() && i.model.is_none() {
            return Err(key(
                "inputs.kinematics",
                "is read only with 'inputs.model' (OpenSim files); a bundle's tau is already projected".into(),
            ));
        }
        Ok(())
    }

    /// The frame window and stride; muscle and reserve bounds.
    fn validate_frames_and_actuators(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if c.frames.stride == 0 {
            return Err(key("frames.stride", "must be at least 1".into()));
        }
        if let (Some(a), Some(b)) = (c.frames.start_s, c.frames.end_s) {
            if a > b {
                return Err(key(
                    "frames.end_s",
                    format!("{b} s is before frames.start_s {a} s"),
                ));
            }
        }
        if let Some([lo, hi]) = c.actuators.muscle_bounds {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(key(
                    "actuators.muscle_bounds",
                    format!("[{lo}, {hi}] is not a finite interval"),
                ));
            }
            if lo < 0.0 || hi > 1.0 {
                return Err(key(
                    "actuators.muscle_bounds",
                    format!("[{lo}, {hi}] leaves [0, 1]: an activation is between 0 and 1"),
                ));
            }
        }
        let [rlo, rhi] = c.actuators.reserve_control_bounds;
        if !(rlo <= 0.0 && rhi >= 0.0) {
            return Err(key(
                "actuators.reserve_control_bounds",
                "must contain 0".into(),
            ));
        }
        if rlo == rhi {
            return Err(key(
                "actuators.reserve_control_bounds",
                format!("[{rlo}, {rhi}] fixes every reserve at 0; to drop reserves set actuators.reserves = \"none\""),
            ));
        }
        Ok(())
    }

    /// Counts, thinning, radius and start fraction of `[sampling]`.
    fn validate_sampling(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let key = |k: &str, msg: String| self.key_error(k, msg);
        if let Some(s) = &c.sampling {
            if s.samples_per_frame == 0 {
                return Err(key(
                    "sampling.samples_per_frame",
                    "must be at least 1".into(),
                ));
            }
            if s.chains_per_frame == 0 {
                return Err(key(
                    "sampling.chains_per_frame",
                    "must be at least 1".into(),
                ));
            }
            if s.samples_per_frame < u64::from(s.chains_per_frame) {
                return Err(key(
                    "sampling.samples_per_frame",
                    format!(
                        "{} draws cannot be split over sampling.chains_per_frame = {} chains \
                         (at least one draw per chain; R-hat and ESS need at least {} per chain)",
                        s.samples_per_frame, s.chains_per_frame, MIN_CHAIN_DRAWS
                    ),
                ));
            }
            if s.thin == Some(0) {
                return Err(key("sampling.thin", "must be at least 1".into()));
            }
            let steps = s
                .samples_per_frame
                .checked_mul(s.thin.unwrap_or(1))
                .and_then(|n| n.checked_add(s.burn_in.unwrap_or(0)));
            if steps.is_none_or(|n| n > MAX_CHAIN_STEPS) {
                let k = if s.burn_in.unwrap_or(0) > MAX_CHAIN_STEPS {
                    "sampling.burn_in"
                } else {
                    "sampling.thin"
                };
                return Err(key(
                    k,
                    format!(
                        "samples_per_frame x thin + burn_in is above {MAX_CHAIN_STEPS:e} steps, \
                         more than a run can take (days per frame)"
                    ),
                ));
            }
            if let Some(n) = s.threads.filter(|&n| n == 0 || n > MAX_THREADS) {
                return Err(key(
                    "sampling.threads",
                    format!("{n} is outside 1..={MAX_THREADS}"),
                ));
            }
            if let Some(r) = s.radius {
                if !(r.is_finite() && r > 0.0) {
                    return Err(key(
                        "sampling.radius",
                        format!("{r} must be a positive activation"),
                    ));
                }
            }
            if !(0.0..1.0).contains(&s.start_fraction) || s.start_fraction <= 0.0 {
                return Err(key("sampling.start_fraction", "must be in (0, 1)".into()));
            }
        }
        Ok(())
    }
}
