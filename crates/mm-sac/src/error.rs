//! Errors of SAC.

/// What went wrong in SAC.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting out of range, naming it.
    #[error("bad SAC setting: {0}")]
    Config(String),
    /// From the networks (a non-finite loss names the step).
    #[error(transparent)]
    Nn(#[from] mm_nn::Error),
    /// From the experience store.
    #[error(transparent)]
    Replay(#[from] mm_replay::Error),
    /// Inputs whose sizes disagree.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The size needed.
        expected: usize,
        /// The size given.
        got: usize,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl From<Error> for mm_core::Error {
    fn from(e: Error) -> Self {
        mm_core::Error::other(e)
    }
}
