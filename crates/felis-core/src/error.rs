//! Errors are values: each says what is wrong and what to do.
use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A setting out of range, unknown, or not of this algorithm.
    Setting(String),
    /// A state, action or reward of the wrong size or not finite.
    Input(String),
    /// The methods called in an order the agent cannot follow (observe before act, ...).
    Usage(String),
    /// A checkpoint that is not felis's, is corrupt, or is of another version.
    Checkpoint(String),
    /// Learning produced non-finite parameters.
    Diverged(String),
    /// The file system said no.
    Io(String),
    /// An allocation the system refused.
    Memory(String),
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Setting(m)
            | Error::Input(m)
            | Error::Usage(m)
            | Error::Checkpoint(m)
            | Error::Diverged(m)
            | Error::Io(m)
            | Error::Memory(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Error {}

pub type Result<T> = std::result::Result<T, Error>;
