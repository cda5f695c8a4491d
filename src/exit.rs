//! Exit codes of the command line, in one place (README, "Exit codes").

use crate::config::ConfigError;
use crate::error::InputError;
use crate::stream::StreamError;

/// What a command's exit status says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Exit {
    Success = 0,
    /// Anything not below (a bug, an OS error outside the inputs).
    Other = 1,
    /// A config key out of range, a bad pattern, a plan that cannot fit.
    Config = 2,
    /// A bad input file (inputs, sample files), named in the message.
    Input = 3,
    /// Done, but not all of it: infeasible frames, partial input, failed shards.
    Partial = 4,
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e as u8)
    }
}

impl Exit {
    /// `Success` when `ok`, `Partial` otherwise.
    pub fn partial_unless(ok: bool) -> Exit {
        if ok {
            Exit::Success
        } else {
            Exit::Partial
        }
    }

    /// The exit status of a failed command, from its error's type.
    pub fn of_error(e: &anyhow::Error) -> Exit {
        if e.downcast_ref::<ConfigError>().is_some()
            || matches!(
                e.downcast_ref::<InputError>(),
                Some(InputError::BadPattern(_))
            )
        {
            Exit::Config
        } else if e.downcast_ref::<InputError>().is_some()
            || e.downcast_ref::<StreamError>().is_some()
        {
            Exit::Input
        } else {
            Exit::Other
        }
    }
}
