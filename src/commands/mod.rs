//! The CLI's subcommands as library functions, so tests drive them directly.
pub mod calibrate;
pub mod reduce;
pub mod run;
pub mod solve;
