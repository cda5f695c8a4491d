//! The library's errors. Each layer's own type says what went wrong and
//! names the file, key, frame and column ([`InputError`], [`ConfigError`],
//! [`StreamError`]); [`Error`] carries one of them, or any other error,
//! with its [`Kind`] (which decides the exit code and the Python
//! exception) and the context added on the way up.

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
    /// A selection by config keys (muscle patterns, coordinates, the frame
    /// window) that selects nothing of the inputs: a config error (exit 2).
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

/// A config that cannot be used: a key missing, out of range or unknown
/// (exit 2), named with its file and key path.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read config: {err}")]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{path}: key '{key}': {msg}")]
    Key {
        path: PathBuf,
        key: String,
        msg: String,
    },
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
}

/// A sample file that cannot be read (missing, not an MCAP file, damaged,
/// or its content contradicts the run): an input error, exit 3. The
/// message names the file and, where it applies, the frame.
#[derive(Debug)]
pub struct StreamError(pub Error);

impl std::fmt::Display for StreamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#}", self.0)
    }
}

impl std::error::Error for StreamError {}

/// What kind of failure an [`Error`] is: the exit code and the Python
/// exception follow from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A config key, a bad pattern, a plan that cannot fit (exit 2).
    Config,
    /// A bad input file (exit 3).
    Input,
    /// A bad, truncated or foreign sample file (exit 3).
    SampleFile,
    /// Anything else: the OS, a bug (exit 1).
    Other,
}

impl Kind {
    /// The kind of a typed error (`Other` for types of no kind).
    fn of(e: &(dyn std::error::Error + 'static)) -> Kind {
        // A selection the config's keys make (patterns, coordinates, the
        // frame window) that the inputs cannot meet is the config's to fix.
        let selection = matches!(
            e.downcast_ref(),
            Some(InputError::BadPattern(_) | InputError::Selection(_))
        );
        if e.is::<ConfigError>() || selection {
            Kind::Config
        } else if e.is::<StreamError>() {
            Kind::SampleFile
        } else if e.is::<InputError>() {
            Kind::Input
        } else {
            Kind::Other
        }
    }
}

/// An error of the library: a typed error (or a message) with its kind and
/// the context added by the callers, outermost first. `{}` prints the
/// outermost line, `{:#}` the whole chain joined by ": ".
pub struct Error {
    kind: Kind,
    source: Box<dyn std::error::Error + Send + Sync + 'static>,
    context: Vec<String>,
}

/// A message as an error.
#[derive(Debug)]
struct Message(String);

impl std::fmt::Display for Message {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Message {}

impl Error {
    /// An error of kind `Other` from a message.
    pub fn msg(m: impl std::fmt::Display) -> Error {
        Error {
            kind: Kind::Other,
            source: Box::new(Message(m.to_string())),
            context: Vec::new(),
        }
    }
    pub fn kind(&self) -> Kind {
        self.kind
    }
    /// The same error under a context line.
    pub fn context(mut self, c: impl std::fmt::Display) -> Error {
        self.context.insert(0, c.to_string());
        self
    }
    /// The typed error inside, if it is a `T`.
    pub fn downcast_ref<T: std::error::Error + 'static>(&self) -> Option<&T> {
        self.source.downcast_ref()
    }
}

impl<E: std::error::Error + Send + Sync + 'static> From<E> for Error {
    fn from(e: E) -> Error {
        Error {
            kind: Kind::of(&e),
            source: Box::new(e),
            context: Vec::new(),
        }
    }
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if !f.alternate() {
            return match self.context.first() {
                Some(c) => f.write_str(c),
                None => write!(f, "{}", self.source),
            };
        }
        for c in &self.context {
            write!(f, "{c}: ")?;
        }
        write!(f, "{}", self.source)?;
        let mut cause = self.source.source();
        while let Some(c) = cause {
            write!(f, ": {c}")?;
            cause = c.source();
        }
        Ok(())
    }
}

impl std::fmt::Debug for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{self:#} ({:?})", self.kind)
    }
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Context on the way up, as a line before the error's own.
pub trait Context<T> {
    fn context<C: std::fmt::Display>(self, c: C) -> Result<T>;
    fn with_context<C: std::fmt::Display, F: FnOnce() -> C>(self, f: F) -> Result<T>;
}

impl<T, E: Into<Error>> Context<T> for std::result::Result<T, E> {
    fn context<C: std::fmt::Display>(self, c: C) -> Result<T> {
        self.map_err(|e| e.into().context(c))
    }
    fn with_context<C: std::fmt::Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.map_err(|e| e.into().context(f()))
    }
}

impl<T> Context<T> for Option<T> {
    fn context<C: std::fmt::Display>(self, c: C) -> Result<T> {
        self.ok_or_else(|| Error::msg(c))
    }
    fn with_context<C: std::fmt::Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.ok_or_else(|| Error::msg(f()))
    }
}

/// An [`Error`] of kind `Other` from a format string.
#[macro_export]
macro_rules! err {
    ($($t:tt)*) => { $crate::error::Error::msg(format!($($t)*)) };
}

/// Returns an [`Error`] of kind `Other` from a format string.
#[macro_export]
macro_rules! bail {
    ($($t:tt)*) => { return Err($crate::error::Error::msg(format!($($t)*)).into()) };
}

/// Returns an [`Error`] of kind `Other` unless the condition holds.
#[macro_export]
macro_rules! ensure {
    ($c:expr, $($t:tt)*) => { if !$c { $crate::bail!($($t)*); } };
}

impl From<Error> for StreamError {
    fn from(e: Error) -> StreamError {
        StreamError(e)
    }
}
