//! Errors of the neural building blocks.

/// What went wrong in a network, an optimiser step or a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value out of range, naming it.
    #[error("bad network setting: {0}")]
    Config(String),
    /// Inputs whose sizes disagree with the network.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The size the network needs.
        expected: usize,
        /// The size given.
        got: usize,
    },
    /// A loss or a parameter that is NaN or infinite.
    #[error("{what} is not finite at step {step}")]
    NotFinite {
        /// Which value (a loss's name, or "parameters").
        what: String,
        /// The update step it happened at.
        step: u64,
    },
    /// A checkpoint that cannot be read or does not fit.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong with it.
        why: String,
    },
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
