//! Errors of the world model.

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config value is out of range.
    #[error("rssm config: {0}")]
    Config(String),
    /// An input does not have the shape the config says.
    #[error("rssm: {what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: String,
        /// Values the config implies.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// An input holds a value the model cannot take (NaN, infinite).
    #[error("rssm: {0}")]
    BadInput(String),
    /// Training produced a non-finite loss; nothing was changed.
    #[error(
        "rssm: {what} is not finite at training step {step}; the model was left as before the step"
    )]
    NotFinite {
        /// Which loss.
        what: String,
        /// Training steps taken before.
        step: u64,
    },
    /// The replay store refused.
    #[error(transparent)]
    Replay(#[from] mm_replay::Error),
    /// A network operation or checkpoint failed.
    #[error(transparent)]
    Nn(#[from] mm_nn::Error),
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn check_len(what: &str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Shape {
            what: what.to_owned(),
            expected,
            got,
        })
    }
}
