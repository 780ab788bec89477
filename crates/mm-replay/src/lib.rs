//! The experience store shared by the model-free learner (SAC) and the world
//! model (RSSM), with the paper's Adaptive Experience Selection (AES,
//! section 4.1, equations 3-6).
//!
//! Built so far: [`aes`], equation 6 and the best windows of an episode;
//! [`Store`], whole episodes with bit-packed maps and uniform
//! transition batches; [`lof`], scikit-learn's local outlier factor (on a distance
//! matrix, and on occupancy maps plus state vectors with the paper's
//! distance, equation 3), and [`SumTree`], proportional sampling by priority.

pub mod aes;
mod error;
pub mod lof;
mod store;
mod sumtree;

pub use error::{Error, Result};
pub use store::{Store, StoreConfig, TransitionBatch};
pub use sumtree::SumTree;
