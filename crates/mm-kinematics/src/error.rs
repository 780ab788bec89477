//! Errors of `mm-kinematics`.

use std::path::PathBuf;

/// What can go wrong in kinematics.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The URDF could not be read or parsed.
    #[error("{}: {message}", path.display())]
    Urdf {
        /// The file (or `<string>`).
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// The URDF lacks something the robot model needs.
    #[error("URDF: {0}")]
    Model(String),
    /// A target pose that is not a rigid transform.
    #[error("invalid target pose: {0}")]
    InvalidTarget(&'static str),
    /// A seed or joint vector with a non-finite entry.
    #[error("invalid joint vector: joint {joint} is {value}")]
    InvalidJoints {
        /// Index of the joint.
        joint: usize,
        /// Its value.
        value: f64,
    },
    /// A fallback setting out of range.
    #[error("invalid IK setting {name} = {value}: {allowed}")]
    InvalidSetting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        allowed: &'static str,
    },
}

/// The IK error type (an alias: IK shares the crate's errors).
pub type IkError = Error;

/// `Result` with [`Error`] as its default error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
