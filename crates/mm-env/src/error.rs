//! Errors of `mm-env`.

/// What can go wrong in the simulator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value out of range.
    #[error("`{key}`: {message}")]
    Config {
        /// Dotted key, e.g. `env.dt`.
        key: String,
        /// What is wrong, with the allowed range.
        message: String,
    },
    /// A scene generator could not produce a solvable layout.
    #[error(
        "could not generate a solvable {layout} layout from seed {seed} in {attempts} attempts"
    )]
    Generation {
        /// The layout.
        layout: &'static str,
        /// The episode seed.
        seed: u64,
        /// Attempts made.
        attempts: usize,
    },
    /// An error from the kinematics.
    #[error(transparent)]
    Kinematics(#[from] mm_kinematics::Error),
    /// Writing an image failed.
    #[error("{path}: {message}")]
    Image {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

/// `Result` with [`Error`] as its default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<Error> for mm_core::Error {
    fn from(e: Error) -> Self {
        mm_core::Error::other(e)
    }
}
