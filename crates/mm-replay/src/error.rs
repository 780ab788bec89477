//! Errors of the replay crate.

/// What went wrong in the replay store, the SumTree or the LOF.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Error {
    /// A priority that is NaN, infinite or negative.
    #[error("priority {value} at index {index} is not a finite non-negative number")]
    BadPriority {
        /// The leaf it was meant for.
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// An index past the tree's capacity.
    #[error("index {index} is out of range for a SumTree of capacity {capacity}")]
    IndexOutOfRange {
        /// The index asked for.
        index: usize,
        /// The tree's capacity.
        capacity: usize,
    },
    /// A mass outside `[0, total)` or a query on an empty tree.
    #[error("mass {mass} is outside [0, {total})")]
    MassOutOfRange {
        /// The mass asked for.
        mass: f64,
        /// The tree's total priority.
        total: f64,
    },
    /// LOF needs `1 <= k < n`.
    #[error("LOF needs 1 <= k < n, got k = {k} for n = {n} points")]
    BadNeighbours {
        /// Neighbours asked for.
        k: usize,
        /// Points given.
        n: usize,
    },
    /// Inputs whose sizes disagree.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The size implied by the other inputs.
        expected: usize,
        /// The size given.
        got: usize,
    },
    /// An episode the store cannot take, with the reason.
    #[error("episode refused: {0}")]
    BadEpisode(String),
    /// A store or AES setting out of range, naming the field and value.
    #[error("bad replay setting: {0}")]
    BadConfig(String),
    /// A world-model loss report that does not fit the batch it names.
    #[error("prediction errors refused: {0}")]
    BadErrors(String),
    /// Sampling from a store with no transitions.
    #[error("the replay store is empty")]
    Empty,
    /// A state vector value that is NaN or infinite.
    #[error("state vector {observation}, value {index}: {value} is not finite")]
    BadState {
        /// Which observation of the episode.
        observation: usize,
        /// Which value of its state vector.
        index: usize,
        /// The rejected value.
        value: f32,
    },
    /// A weight `lambda` of equation 3 that is NaN, infinite or negative.
    #[error("lambda = {0} (equation 3's weight of the state term) must be finite and non-negative")]
    BadLambda(f32),
    /// A distance that is NaN, infinite or negative.
    #[error("distance ({row}, {col}) = {value} is not a finite non-negative number")]
    BadDistance {
        /// Row of the matrix.
        row: usize,
        /// Column of the matrix.
        col: usize,
        /// The rejected value.
        value: f32,
    },
}

/// Result with the replay crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
