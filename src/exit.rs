//! Exit codes of the command line, in one place (README, "Exit codes").

use crate::error::{Error, Kind};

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

    /// The exit status of a failed command, from its error's kind: the
    /// one mapping of error types to codes.
    pub fn of_error(e: &Error) -> Exit {
        match e.kind() {
            Kind::Config => Exit::Config,
            Kind::Input | Kind::SampleFile => Exit::Input,
            Kind::Other => Exit::Other,
        }
    }
}
