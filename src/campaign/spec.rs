//! The campaign file (TOML): inputs × parameter grid × sample-size study,
//! a base run config, and the shard size. [`CampaignFile::expand`] turns it
//! into run configs (ordinary `musclespace run` configs, as TOML text).

use crate::config::{ConfigError, LoadedConfig, Overrides};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const CAMPAIGN_SCHEMA_VERSION: u32 = 1;

fn campaign_schema_version() -> u32 {
    CAMPAIGN_SCHEMA_VERSION
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// Optional, as in a run config: absent means this build's schema.
    #[serde(default = "campaign_schema_version")]
    pub schema_version: u32,
    /// Campaign name (job names, summary); default: the file stem.
    pub name: Option<String>,
    /// One entry per input: a name plus the keys of a run config's `[inputs]`.
    pub inputs: Vec<CampaignInput>,
    #[serde(default)]
    pub grid: Grid,
    pub convergence: Option<Convergence>,
    pub shards: ShardSize,
    /// The base run config: any run-config table except `inputs`
    /// (`frames`, `problem`, `sampling`, `reduce`, `output`, ...). Grid
    /// values override `sampling.walk`, `radius`, `samples_per_frame`, `seed`.
    #[serde(default)]
    pub run: toml::Table,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignInput {
    /// Short name used in run labels.
    pub name: String,
    pub builtin: Option<String>,
    pub bundle: Option<PathBuf>,
    pub model: Option<PathBuf>,
    pub inverse_dynamics: Option<PathBuf>,
    pub moment_arms: Option<PathBuf>,
    pub body_mass_kg: Option<f64>,
    /// Run-config tables for this input only, merged key by key over the
    /// base `[run]` (e.g. `[inputs.run.problem] exclude = [...]`).
    #[serde(default)]
    pub run: toml::Table,
}

/// Parameter grid; an absent key keeps the base run config's value.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    pub walk: Option<Vec<String>>,
    pub radius: Option<Vec<f64>>,
    /// `sampling.tilt` values (β of the target exp(−β J); 0 = uniform).
    pub tilt: Option<Vec<f64>>,
    pub samples_per_frame: Option<Vec<u64>>,
    pub seed: Option<Vec<u64>>,
}

/// A sample-size convergence study.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Convergence {
    /// Sample sizes N (draws per frame), ascending.
    pub n: Vec<u64>,
    /// `prefixes`: one run of max(N) draws, N as prefixes of its chains
    /// (reducer checkpoints); `independent`: one run per N; `both`.
    pub mode: StudyMode,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StudyMode {
    Prefixes,
    Independent,
    Both,
}

/// Shard size: frames × chains per task.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(deny_unknown_fields)]
pub struct ShardSize {
    pub frames: usize,
    pub chains: u32,
}

/// One expanded run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEntry {
    /// `r000`, `r001`, ... in grid order.
    pub id: String,
    /// `input/walk/r<radius>[/b<tilt>]/n<N>/s<seed>[/study]`.
    pub label: String,
    pub input: String,
    pub walk: String,
    pub radius: Option<f64>,
    /// `sampling.tilt` of the run (absent: the uniform target).
    #[serde(default)]
    pub tilt: Option<f64>,
    pub samples_per_frame: u64,
    /// The grid's seed.
    pub base_seed: u64,
    /// The seed the run uses: `base_seed`, except for independent runs of a
    /// convergence study, which use [`independent_seed`] (the same seed would
    /// make them the prefixes again).
    pub seed: u64,
    /// `prefixes`, `independent` (convergence study) or `grid`.
    pub study: String,
    /// The run config, as given to `musclespace run`.
    pub config_toml: String,
}

fn invalid(path: &Path, msg: String) -> ConfigError {
    ConfigError::Invalid {
        path: path.to_path_buf(),
        msg,
    }
}

/// A run config (one [inputs] table) given where a campaign belongs.
fn refuse_run_config(text: &str, path: &Path) -> Result<(), ConfigError> {
    let doc: Option<toml::Table> = toml::from_str(text).ok();
    if doc
        .as_ref()
        .is_some_and(|d| matches!(d.get("inputs"), Some(toml::Value::Table(_))))
    {
        return Err(ConfigError::Key {
            path: path.to_path_buf(),
            key: "inputs".into(),
            msg: "is one table, as in a run config: this looks like a run config (give it to \
                  `musclespace run`); a campaign file lists [[inputs]] entries and a [grid] \
                  (docs/campaigns.md)"
                .into(),
        });
    }
    Ok(())
}

impl CampaignFile {
    pub fn load(path: &Path) -> Result<CampaignFile, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            err: source,
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<CampaignFile, ConfigError> {
        refuse_run_config(text, path)?;
        let c: CampaignFile = crate::config::parse_toml(text, path)?;
        let key = |k: &str, msg: &str| ConfigError::Key {
            path: path.to_path_buf(),
            key: k.into(),
            msg: msg.into(),
        };
        if c.schema_version != CAMPAIGN_SCHEMA_VERSION {
            return Err(key("schema_version", "this build reads campaign schema 1"));
        }
        if c.inputs.is_empty() {
            return Err(key("inputs", "list at least one [[inputs]] entry"));
        }
        if c.shards.frames == 0 || c.shards.chains == 0 {
            return Err(key("shards", "frames and chains must be at least 1"));
        }
        if c.run.contains_key("inputs") || c.run.contains_key("schema_version") {
            return Err(key(
                "run",
                "'inputs' and 'schema_version' come from the campaign, not the base run",
            ));
        }
        let mut names: Vec<&str> = c.inputs.iter().map(|i| i.name.as_str()).collect();
        names.sort();
        if names.windows(2).any(|w| w[0] == w[1]) {
            return Err(key("inputs", "input names must be distinct"));
        }
        for (k, v) in [
            ("grid.walk", c.grid.walk.as_ref().map(Vec::len)),
            ("grid.radius", c.grid.radius.as_ref().map(Vec::len)),
            ("grid.tilt", c.grid.tilt.as_ref().map(Vec::len)),
            (
                "grid.samples_per_frame",
                c.grid.samples_per_frame.as_ref().map(Vec::len),
            ),
            ("grid.seed", c.grid.seed.as_ref().map(Vec::len)),
        ] {
            if v == Some(0) {
                return Err(key(k, "an empty list gives no runs; omit the key instead"));
            }
        }
        if let Some(b) = c
            .grid
            .tilt
            .iter()
            .flatten()
            .find(|b| !(b.is_finite() && **b >= 0.0))
        {
            return Err(key(
                "grid.tilt",
                &format!("{b} is outside its valid range: a finite number >= 0"),
            ));
        }
        if let Some(cv) = &c.convergence {
            if cv.n.is_empty() || !cv.n.windows(2).all(|w| w[0] < w[1]) || cv.n[0] == 0 {
                return Err(key(
                    "convergence.n",
                    "must be positive and strictly ascending",
                ));
            }
            if c.grid.samples_per_frame.is_some() {
                return Err(key(
                    "grid.samples_per_frame",
                    "set either it or [convergence], not both",
                ));
            }
        }
        Ok(c)
    }

    /// The runs, in grid order (input, walk, radius, tilt, samples, seed, study).
    /// Relative input paths resolve against `base_dir` (the campaign file's
    /// folder); every run config is validated.
    pub fn expand(&self, path: &Path, base_dir: &Path) -> Result<Vec<RunEntry>, ConfigError> {
        self.refuse_repeated_grid_values(path)?;
        let axes = self.axes(path)?;
        let mut runs = Vec::new();
        for input in &self.inputs {
            let inputs = input_table(input, base_dir);
            let base = self.run_table_for(input);
            for walk in &axes.walks {
                for (&radius, &tilt) in axes
                    .radii
                    .iter()
                    .flat_map(|r| axes.tilts.iter().map(move |t| (r, t)))
                {
                    for (spf, checkpoints, study) in &axes.sizes {
                        for &seed in &axes.seeds {
                            let point = GridPoint {
                                walk,
                                radius,
                                tilt,
                                spf: *spf,
                                checkpoints: checkpoints.as_deref(),
                                study,
                                seed,
                            };
                            let (t, run_seed) = run_table(&base, &inputs, &point, path)?;
                            let id = format!("r{:03}", runs.len());
                            let text = toml::to_string(&t).map_err(|e| {
                                invalid(path, format!("run {id}: cannot render config: {e}"))
                            })?;
                            let rpath = path.with_file_name(format!(
                                "{}#{id}",
                                path.file_name()
                                    .and_then(|n| n.to_str())
                                    .unwrap_or("campaign")
                            ));
                            LoadedConfig::from_str(&text, &rpath, base_dir)?;
                            runs.push(point.entry(id, &input.name, run_seed, text));
                        }
                    }
                }
            }
        }
        Ok(runs)
    }

    /// The grid's axes, each defaulting to the run config's one value.
    /// A value listed twice on one axis would plan identical runs.
    fn refuse_repeated_grid_values(&self, path: &Path) -> Result<(), ConfigError> {
        let g = &self.grid;
        let show = |v: &dyn std::fmt::Debug| format!("{v:?}");
        let axes: [(&str, Vec<String>); 5] = [
            ("walk", g.walk.iter().flatten().map(|v| show(v)).collect()),
            (
                "radius",
                g.radius.iter().flatten().map(|v| show(v)).collect(),
            ),
            ("tilt", g.tilt.iter().flatten().map(|v| show(v)).collect()),
            (
                "samples_per_frame",
                g.samples_per_frame
                    .iter()
                    .flatten()
                    .map(|v| show(v))
                    .collect(),
            ),
            ("seed", g.seed.iter().flatten().map(|v| show(v)).collect()),
        ];
        for (k, vals) in axes {
            for (i, a) in vals.iter().enumerate() {
                if let Some(j) = vals[..i].iter().position(|b| b == a) {
                    return Err(ConfigError::Key {
                        path: path.to_path_buf(),
                        key: format!("grid.{k}"),
                        msg: format!(
                            "{a} is listed twice (entries {j} and {i}): that plans identical runs"
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    fn axes(&self, path: &Path) -> Result<Axes, ConfigError> {
        let base_sampling = self
            .run
            .get("sampling")
            .and_then(|v| v.as_table())
            .cloned()
            .unwrap_or_default();
        if base_sampling.get("tilt").is_some_and(|t| t.is_table()) {
            // The grid's tilt axis, its labels and tables are β alone.
            return Err(ConfigError::Key {
                path: path.to_path_buf(),
                key: "run.sampling.tilt".into(),
                msg: "a campaign sweeps the effort-only tilt (a number β, or grid.tilt); a tilt table with joint_load terms is not supported in campaigns: run its configs one by one, or calibrate its weights with `musclespace calibrate --gammas`".into(),
            });
        }
        let one_str = |k: &str| {
            base_sampling
                .get(k)
                .and_then(|v| v.as_str())
                .map(String::from)
        };
        let one_int = |k: &str| {
            base_sampling
                .get(k)
                .and_then(|v| v.as_integer())
                .map(|i| i as u64)
        };
        let need = |k: &str| {
            invalid(
                path,
                format!("set grid.{k} or run.sampling.{k} (every run needs one)"),
            )
        };
        let walks = match &self.grid.walk {
            Some(w) => w.clone(),
            // Absent: the run config's default walk.
            None => vec![one_str("walk").unwrap_or_else(|| crate::config::DEFAULT_WALK.into())],
        };
        let radii = float_axis(&self.grid.radius, &base_sampling, "radius");
        let tilts = float_axis(&self.grid.tilt, &base_sampling, "tilt");
        let seeds = match &self.grid.seed {
            Some(s) => s.clone(),
            None => vec![one_int("seed").ok_or_else(|| need("seed"))?],
        };
        // (samples_per_frame, checkpoints, study)
        let mut sizes: Vec<(u64, Option<Vec<u64>>, &str)> = Vec::new();
        match &self.convergence {
            Some(cv) => {
                let max = *cv.n.last().expect("validated non-empty");
                if matches!(cv.mode, StudyMode::Prefixes | StudyMode::Both) {
                    sizes.push((max, Some(cv.n.clone()), "prefixes"));
                }
                if matches!(cv.mode, StudyMode::Independent | StudyMode::Both) {
                    for &n in &cv.n {
                        sizes.push((n, Some(vec![n]), "independent"));
                    }
                }
            }
            None => match &self.grid.samples_per_frame {
                Some(v) => sizes.extend(v.iter().map(|&n| (n, None, "grid"))),
                None => sizes.push((
                    one_int("samples_per_frame")
                        .unwrap_or(crate::config::DEFAULT_SAMPLES_PER_FRAME),
                    None,
                    "grid",
                )),
            },
        }
        Ok(Axes {
            walks,
            radii,
            tilts,
            seeds,
            sizes: sizes
                .into_iter()
                .map(|(n, cp, st)| (n, cp, st.to_string()))
                .collect(),
        })
    }

    /// The `[run]` table with the input's own `run` overrides merged in (a
    /// table key merges key by key, any other replaces).
    fn run_table_for(&self, input: &CampaignInput) -> toml::Table {
        let mut base = self.run.clone();
        for (k, v) in &input.run {
            match (base.get_mut(k), v) {
                (Some(toml::Value::Table(have)), toml::Value::Table(over)) => {
                    for (k2, v2) in over {
                        have.insert(k2.clone(), v2.clone());
                    }
                }
                _ => {
                    base.insert(k.clone(), v.clone());
                }
            }
        }
        base
    }
}

/// A numeric grid axis: its values, or the base run's one value of `key`
/// (absent: `None`).
fn float_axis(grid: &Option<Vec<f64>>, base_sampling: &toml::Table, key: &str) -> Vec<Option<f64>> {
    match grid {
        Some(v) => v.iter().map(|&x| Some(x)).collect(),
        None => vec![base_sampling
            .get(key)
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))],
    }
}

/// The grid's axes.
struct Axes {
    walks: Vec<String>,
    radii: Vec<Option<f64>>,
    tilts: Vec<Option<f64>>,
    seeds: Vec<u64>,
    /// (samples_per_frame, checkpoints, study)
    sizes: Vec<(u64, Option<Vec<u64>>, String)>,
}

/// One point of the grid.
struct GridPoint<'a> {
    walk: &'a str,
    radius: Option<f64>,
    tilt: Option<f64>,
    spf: u64,
    checkpoints: Option<&'a [u64]>,
    study: &'a str,
    seed: u64,
}

impl GridPoint<'_> {
    fn entry(&self, id: String, input: &str, run_seed: u64, config_toml: String) -> RunEntry {
        let (walk, spf, seed, study) = (self.walk, self.spf, self.seed, self.study);
        let r_label = self.radius.map_or("box".to_string(), |r| format!("r{r}"));
        // The tilt appears only when set, so untilted labels stay as before.
        let b_label = self.tilt.map_or(String::new(), |b| format!("/b{b}"));
        let mut label = format!("{input}/{walk}/{r_label}{b_label}/n{spf}/s{seed}");
        if study != "grid" {
            label.push('/');
            label.push_str(study);
        }
        RunEntry {
            id,
            label,
            input: input.to_string(),
            walk: walk.to_string(),
            radius: self.radius,
            tilt: self.tilt,
            samples_per_frame: spf,
            base_seed: seed,
            seed: run_seed,
            study: study.to_string(),
            config_toml,
        }
    }
}

/// The run config table of one grid point, and its seed (independent
/// study runs get their own).
fn run_table(
    base: &toml::Table,
    inputs: &toml::Table,
    p: &GridPoint,
    path: &Path,
) -> Result<(toml::Table, u64), ConfigError> {
    let (walk, radius, spf, checkpoints, study, seed) =
        (p.walk, p.radius, &p.spf, p.checkpoints, p.study, p.seed);
    let mut t = base.clone();
    t.insert("schema_version".into(), toml::Value::Integer(1));
    t.insert("inputs".into(), toml::Value::Table(inputs.clone()));
    let run_seed = if study == "independent" {
        independent_seed(seed, *spf)
    } else {
        seed
    };
    // The grid point's settings are overrides of the base run, as any
    // caller's are; the run's config is then validated as a file.
    let opt = |o: Overrides, key: &str, v: Option<f64>| match v {
        Some(x) => o.set("sampling", key, toml::Value::Float(x)),
        None => o.remove("sampling", key),
    };
    let mut o = Overrides::new().set("sampling", "walk", toml::Value::String(walk.to_string()));
    o = opt(o, "radius", radius);
    o = opt(o, "tilt", p.tilt);
    o = o
        .set("sampling", "samples_per_frame", int(*spf))
        .set("sampling", "seed", int(run_seed));
    if let Some(cp) = checkpoints {
        let cp = toml::Value::Array(cp.iter().map(|&n| int(n)).collect());
        o = o.set("reduce", "checkpoints", cp);
    }
    o.apply_to(&mut t, path)?;
    Ok((t, run_seed))
}

/// Seed of the independent run of `n` draws in a study with seed `seed`:
/// `(seed * 1_000_003 + n) mod 2^63` (positive, so TOML can hold it).
pub fn independent_seed(seed: u64, n: u64) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(n) & (u64::MAX >> 1)
}

fn int(v: u64) -> toml::Value {
    toml::Value::Integer(v as i64)
}

/// The run config's `[inputs]` table, with paths made absolute.
fn input_table(i: &CampaignInput, base_dir: &Path) -> toml::Table {
    let abs = |p: &Path| -> String {
        let j = if p.is_absolute() {
            p.to_path_buf()
        } else {
            base_dir.join(p)
        };
        std::fs::canonicalize(&j)
            .unwrap_or(j)
            .to_string_lossy()
            .into_owned()
    };
    let mut t = toml::Table::new();
    if let Some(b) = &i.builtin {
        t.insert("builtin".into(), toml::Value::String(b.clone()));
    }
    for (k, v) in [
        ("bundle", &i.bundle),
        ("model", &i.model),
        ("inverse_dynamics", &i.inverse_dynamics),
        ("moment_arms", &i.moment_arms),
    ] {
        if let Some(p) = v {
            t.insert(k.into(), toml::Value::String(abs(p)));
        }
    }
    if let Some(m) = i.body_mass_kg {
        t.insert("body_mass_kg".into(), toml::Value::Float(m));
    }
    t
}
