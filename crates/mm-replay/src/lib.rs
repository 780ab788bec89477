//! The experience store shared by the model-free learner (SAC) and the world
//! model (RSSM), with the paper's Adaptive Experience Selection (AES,
//! section 4.1, equations 3-6).
//!
//! - [`Store`]: whole episodes in order with bit-packed maps, bounded by a
//!   number of transitions; uniform [`TransitionBatch`]es for SAC and
//!   [`WindowBatch`]es of fixed length for the world model, the latter
//!   chosen by AES (or uniformly, the paper's "w/o AES");
//! - [`aes`]: equation 6 with its ablation switches, the best windows of an
//!   episode, and the settings of selection and prioritized sampling;
//! - [`lof`]: scikit-learn's local outlier factor, on a distance matrix and
//!   on occupancy maps plus state vectors with the paper's distance
//!   (equation 3);
//! - [`SumTree`]: proportional sampling by priority.
//!
//! The flow with AES on: [`Store::add`] scores a finished episode (LOF of
//! each transition's next observation, IK failures, prediction errors at the
//! running maximum), keeps its best non-overlapping windows and puts their
//! priorities in the SumTree; [`Store::sample_windows`] draws windows in
//! proportion to priority with importance weights;
//! [`Store::update_prediction_errors`] feeds the world model's
//! per-transition losses back into `P_per` and the windows' priorities.

pub mod aes;
mod error;
mod experience;
pub mod lof;
mod params;
mod state;
mod store;
mod sumtree;
mod window;

pub use error::{Error, Result};
pub use experience::Experience;
pub use params::AesParams;
pub use store::{NStep, Store, StoreConfig, TransitionBatch, WindowConfig, unpack_maps};
pub use sumtree::SumTree;
pub use window::{WindowBatch, WindowCoverage, WindowRef};
