//! Errors of `mm-experiment`.

use std::path::PathBuf;

/// What can go wrong while resolving or running an experiment.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A scene, method or profile name with no file behind it.
    #[error("unknown {kind} `{name}` (available: {})", available.join(", "))]
    Unknown {
        /// `"scene"`, `"method"` or `"profile"`.
        kind: &'static str,
        /// The name asked for.
        name: String,
        /// The names that exist.
        available: Vec<String>,
    },
    /// A file could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file is not valid TOML.
    #[error("{source_name}: invalid TOML at line {line}: {message}")]
    Syntax {
        /// The file (or `--set ...`).
        source_name: String,
        /// 1-based line of the error.
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// A key that does not exist, a value of the wrong type or out of range.
    #[error("{source_name}: `{key}`: {message}")]
    Invalid {
        /// The file (or `--set ...`) that introduced the value.
        source_name: String,
        /// Dotted key path, e.g. `sac.batch_size`.
        key: String,
        /// What is wrong, with the allowed values or range.
        message: String,
    },
    /// A malformed `--set` override.
    #[error("--set {text}: {message}")]
    Override {
        /// The override as given.
        text: String,
        /// What is wrong.
        message: String,
    },
    /// A run folder that cannot be used as asked (another config hash, a
    /// missing or corrupted file, a source run not finished).
    #[error("{}: {message}", dir.display())]
    Run {
        /// The run's folder (or file).
        dir: PathBuf,
        /// What is wrong and what to do.
        message: String,
    },
    /// A run plan (`runs.jsonl`) that cannot be read or used.
    #[error("{}: {message}", path.display())]
    Plan {
        /// The plan file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// `Result` with [`ConfigError`] as its default error.
pub type Result<T, E = ConfigError> = std::result::Result<T, E>;
