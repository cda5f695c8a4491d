//! Typed input errors. Every message names the file, and where it applies the
//! frame (row, time) and column, so a user can find the bad value.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{path}: cannot read: {source_err}")]
    Io {
        path: PathBuf,
        // Not a #[source]: the message already holds it, and `{:#}` would repeat it.
        source_err: std::io::Error,
    },
    #[error("{path}: {msg}")]
    Format { path: PathBuf, msg: String },
    #[error(
        "{path}: non-finite value {value} in column '{column}' at row {row} (time {time_s} s)"
    )]
    NonFinite {
        path: PathBuf,
        column: String,
        row: usize,
        time_s: f64,
        value: f64,
    },
    #[error("{path}: column '{column}' is missing{hint}")]
    MissingColumn {
        path: PathBuf,
        column: String,
        hint: String,
    },
    #[error("{path}: file is missing ({what})")]
    MissingFile { path: PathBuf, what: String },
    #[error(
        "time ranges do not overlap: {a} covers {a_start}..{a_end} s but {b} covers {b_start}..{b_end} s (frame time {time_s} s is outside)"
    )]
    TimeRange {
        a: PathBuf,
        a_start: f64,
        a_end: f64,
        b: PathBuf,
        b_start: f64,
        b_end: f64,
        time_s: f64,
    },
    #[error("{0}")]
    Selection(String),
    /// A malformed glob pattern in the config: a config error (exit 2).
    #[error("{0}")]
    BadPattern(String),
}

impl InputError {
    pub fn format(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        InputError::Format {
            path: path.into(),
            msg: msg.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        InputError::Io {
            path: path.into(),
            source_err: source,
        }
    }
}
