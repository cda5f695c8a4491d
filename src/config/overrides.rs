//! [`Overrides`]: the one way a caller changes a run's settings (a
//! calibration's weights and draw count, a campaign plan's timing runs,
//! the Python package's keyword arguments). Each edit is made on the
//! config's TOML and the result parsed and validated as a file would be,
//! so its errors name the key and the text always says what runs. The
//! thread count (`--threads`) is the one setting that is not a TOML edit:
//! it cannot change a draw, so the stored text stays the user's.

use super::{ConfigError, LoadedConfig, TiltConfig, MAX_THREADS};

/// Edits of `[table] key`: a value, or the key removed (its default).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    edits: Vec<(String, String, Option<toml::Value>)>,
    threads: Option<usize>,
}

/// A u64 as a TOML integer (values above i64::MAX are refused by the
/// validation as any file's would be, naming the key).
fn int(table: &str, key: &str, v: u64) -> Result<toml::Value, ConfigError> {
    i64::try_from(v)
        .map(toml::Value::Integer)
        .map_err(|_| ConfigError::Key {
            path: "overrides".into(),
            key: format!("{table}.{key}"),
            msg: format!("{v} is outside its valid range: at most {}", i64::MAX),
        })
}

impl Overrides {
    pub fn new() -> Self {
        Self::default()
    }
    /// `[table] key = value`.
    pub fn set(mut self, table: &str, key: &str, value: toml::Value) -> Self {
        self.edits.push((table.into(), key.into(), Some(value)));
        self
    }
    /// `[table] key` removed: its default applies.
    pub fn remove(mut self, table: &str, key: &str) -> Self {
        self.edits.push((table.into(), key.into(), None));
        self
    }
    /// No TOML edit (a thread count may be set).
    pub fn is_empty(&self) -> bool {
        self.edits.is_empty()
    }
    /// Worker threads of the run, in place of `sampling.threads` (the
    /// command line's `--threads`); refused outside 1..=[`MAX_THREADS`].
    pub fn threads(mut self, n: usize) -> Result<Self, ConfigError> {
        if n == 0 || n > MAX_THREADS {
            return Err(ConfigError::Key {
                path: "--threads".into(),
                key: "threads".into(),
                msg: format!("{n} is outside 1..={MAX_THREADS}"),
            });
        }
        self.threads = Some(n);
        Ok(self)
    }
    /// The thread count set by [`Self::threads`].
    pub fn thread_count(&self) -> Option<usize> {
        self.threads
    }
    /// `sampling.seed`.
    pub fn seed(self, seed: u64) -> Result<Self, ConfigError> {
        Ok(self.set("sampling", "seed", int("sampling", "seed", seed)?))
    }
    /// `sampling.samples_per_frame`.
    pub fn samples_per_frame(self, n: u64) -> Result<Self, ConfigError> {
        let v = int("sampling", "samples_per_frame", n)?;
        Ok(self.set("sampling", "samples_per_frame", v))
    }
    /// `sampling.chains_per_frame`.
    pub fn chains_per_frame(self, n: u32) -> Self {
        self.set(
            "sampling",
            "chains_per_frame",
            toml::Value::Integer(n.into()),
        )
    }
    /// `sampling.tilt`, in the form it is given (a number or a table).
    pub fn tilt(self, t: &TiltConfig) -> Self {
        let v = match t {
            TiltConfig::Effort(b) => toml::Value::Float(*b),
            TiltConfig::Terms(terms) => {
                let mut loads = toml::Table::new();
                for (j, g) in &terms.joint_load {
                    loads.insert(j.clone(), toml::Value::Float(*g));
                }
                let mut tt = toml::Table::new();
                tt.insert("effort".into(), toml::Value::Float(terms.effort));
                tt.insert("joint_load".into(), toml::Value::Table(loads));
                toml::Value::Table(tt)
            }
        };
        self.set("sampling", "tilt", v)
    }

    /// The edits made on a config's TOML document, in order (`path`
    /// names the document in errors).
    pub fn apply_to(
        &self,
        doc: &mut toml::Table,
        path: &std::path::Path,
    ) -> Result<(), ConfigError> {
        for (table, key, value) in &self.edits {
            let t = doc
                .entry(table.clone())
                .or_insert_with(|| toml::Value::Table(Default::default()));
            let toml::Value::Table(t) = t else {
                return Err(ConfigError::Key {
                    path: path.to_path_buf(),
                    key: table.clone(),
                    msg: "is not a table".into(),
                });
            };
            match value {
                Some(v) => {
                    t.insert(key.clone(), v.clone());
                }
                None => {
                    t.remove(key);
                }
            }
        }
        Ok(())
    }
}

impl LoadedConfig {
    /// This config with `o`'s edits, parsed and validated as a file (the
    /// same path, folder and messages); its text is the edited TOML.
    pub fn with_overrides(&self, o: &Overrides) -> Result<LoadedConfig, ConfigError> {
        let invalid = |msg: String| ConfigError::Invalid {
            path: self.path.clone(),
            msg,
        };
        let mut doc: toml::Table =
            toml::from_str(&self.text).map_err(|e| invalid(e.to_string()))?;
        o.apply_to(&mut doc, &self.path)?;
        let text = toml::to_string(&doc).map_err(|e| invalid(e.to_string()))?;
        LoadedConfig::from_str(&text, &self.path, &self.base_dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn base() -> LoadedConfig {
        let text = "[inputs]\nbuiltin = \"gait10dof18musc_walk\"\n[sampling]\nseed = 1\nstop = { ess_bulk = 400 }\n";
        LoadedConfig::from_str(text, Path::new("c.toml"), Path::new(".")).unwrap()
    }

    /// The edited config is what a file with those keys would give, and
    /// its text says so.
    #[test]
    fn overrides_are_a_file_with_those_keys() {
        let t = TiltConfig::Terms(super::super::TiltTerms {
            effort: 22.8,
            joint_load: [("knee_r".to_string(), 3.0)].into_iter().collect(),
        });
        let o = Overrides::new()
            .seed(7)
            .unwrap()
            .samples_per_frame(1000)
            .unwrap()
            .chains_per_frame(2)
            .tilt(&t)
            .remove("sampling", "stop");
        let lc = base().with_overrides(&o).unwrap();
        let s = lc.config.sampling.as_ref().unwrap();
        assert_eq!(
            (s.seed, s.samples_per_frame, s.chains_per_frame),
            (7, 1000, 2)
        );
        assert_eq!(s.tilt.as_ref(), Some(&t));
        assert!(s.stop.is_none());
        let again = LoadedConfig::from_str(&lc.text, Path::new("c.toml"), Path::new(".")).unwrap();
        assert_eq!(again.config.sampling.unwrap().tilt, Some(t));
        let same = base().with_overrides(&Overrides::new()).unwrap();
        assert_eq!(same.config.sampling.unwrap().seed, 1);
    }

    /// An edit the schema refuses is refused as in a file: the key named.
    #[test]
    fn a_bad_override_names_its_key() {
        let e = base()
            .with_overrides(&Overrides::new().chains_per_frame(0))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sampling.chains_per_frame"), "{e}");
        let e = Overrides::new().seed(u64::MAX).unwrap_err().to_string();
        assert!(e.contains("sampling.seed"), "{e}");
        let e = base()
            .with_overrides(&Overrides::new().tilt(&TiltConfig::Effort(-1.0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sampling.tilt"), "{e}");
    }
}
