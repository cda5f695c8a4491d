//! The TOML run configuration. Unknown keys are rejected and every error names
//! the key path (`problem.muscles[2]`). Relative paths resolve against the
//! config file's folder. `configs/default.toml` is the commented reference,
//! embedded and printed by `musclespace config template`.

use std::path::{Path, PathBuf};

pub const TEMPLATE: &str = include_str!("../../configs/default.toml");
pub const SCHEMA_VERSION: u32 = 1;

mod policy;
pub use policy::SamplingPlan;
mod schema;
mod validate;
pub use schema::*;

/// Deserialises TOML with unknown keys rejected; errors name the key path.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &Path,
) -> Result<T, ConfigError> {
    let de = toml::de::Deserializer::parse(text).map_err(|e| {
        // Line and column (1-based) of the error's span, when it has one.
        let at = e.span().map_or(String::new(), |s| {
            let before = &text[..s.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!(" at line {line}, column {col}")
        });
        ConfigError::Invalid {
            path: path.to_path_buf(),
            msg: format!("TOML syntax{at}: {}", e.message()),
        }
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        ConfigError::Key {
            path: path.to_path_buf(),
            key: if key == "." {
                "(top level)".into()
            } else {
                key
            },
            msg: e.into_inner().message().to_string(),
        }
    })
}

pub use crate::error::ConfigError;

mod overrides;
pub use overrides::Overrides;

/// A parsed config plus the folder its relative paths resolve against.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    pub config: Config,
    /// The config text as read (stored with the samples).
    pub text: String,
    pub path: PathBuf,
    pub base_dir: PathBuf,
}

impl LoadedConfig {
    pub fn load(path: &Path) -> Result<LoadedConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|err| ConfigError::Io {
            path: path.to_path_buf(),
            err,
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_str(&text, path, &base)
    }

    pub fn from_str(text: &str, path: &Path, base_dir: &Path) -> Result<LoadedConfig, ConfigError> {
        let config: Config = parse_toml(text, path)?;
        let lc = LoadedConfig {
            config,
            text: text.to_string(),
            path: path.to_path_buf(),
            base_dir: base_dir.to_path_buf(),
        };
        lc.validate()?;
        Ok(lc)
    }

    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
}
