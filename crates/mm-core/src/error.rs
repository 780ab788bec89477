//! The error type shared by the traits of `mm-core`.

/// What can go wrong at a trait boundary of the toolkit.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An action component is not finite or lies outside `[-1, 1]`.
    #[error("invalid action: component {index} is {value} (must be finite and in [-1, 1])")]
    InvalidAction {
        /// Index of the offending component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// A buffer has the wrong length for the shape it should hold.
    #[error("shape mismatch for {what}: expected {expected} values, got {got}")]
    Shape {
        /// What was being checked (`"action"`, `"state vector"`, ...).
        what: &'static str,
        /// Expected number of values.
        expected: usize,
        /// Number of values received.
        got: usize,
    },
    /// A value outside its allowed range.
    #[error("{what} = {value} is out of range ({allowed})")]
    OutOfRange {
        /// The quantity.
        what: &'static str,
        /// The offending value, formatted.
        value: String,
        /// The allowed range, in words.
        allowed: &'static str,
    },
    /// `step` was called on an environment whose episode has ended.
    #[error("step called after the episode ended; call reset first")]
    EpisodeOver,
    /// A saved state (a run's resume checkpoint) lacks a key or holds a
    /// malformed value under it.
    #[error("resume state: {key}: {why}")]
    State {
        /// The key.
        key: String,
        /// What is wrong with it.
        why: String,
    },
    /// An error from an implementation of one of the traits.
    #[error(transparent)]
    Other(#[from] Box<dyn std::error::Error + Send + Sync + 'static>),
}

impl Error {
    /// Wraps any implementation error.
    pub fn other(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Other(Box::new(e))
    }
}

/// `Result` with [`Error`] as its default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
