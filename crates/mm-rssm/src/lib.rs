//! The recurrent state-space world model of the method (paper section
//! 4.1, equation 2), with Dreamer V3's structure and losses, on burn 0.22
//! through `mm-nn`.
//!
//! - [`RssmNet`]: the observation encoder `e(o)` (the map CNN and state
//!   MLP of `mm-nn`, the state symlog-squashed), a LayerNorm GRU
//!   `h_t = f(h_{t-1}, z_{t-1}, a_{t-1})`, the prior `p(z_t | h_t)` and
//!   posterior `q(z_t | h_t, e(o_t))` over categorical latents (1% unimix,
//!   straight-through samples), and decoders from `[h, z]` for the map
//!   (a Bernoulli logit per cell), the state (symlog squared error), the
//!   reward (two-hot over symlog bins) and the continuation (Bernoulli).
//! - [`WorldModel::train_step`] / [`WorldModel::train_on`]: the prediction,
//!   dynamics (`KL[sg(post) || prior]`, 0.5) and representation
//!   (`KL[post || sg(prior)]`, 0.1) losses with free bits on replay windows
//!   from `mm-replay`, each transition's loss returned for AES's `P_per`.
//! - [`WorldModel::observe`]: online filtering of each environment's
//!   belief `(h, z)` while acting.
//! - [`WorldModel::imagine`]: batched rollouts for the planner, with given
//!   action sequences or a policy on decoded observations, in the
//!   [`ImaginationMode::DecodeReencode`] (paper equation 7) or
//!   [`ImaginationMode::Latent`] mode.
//! - [`Filtered`]: the model with one belief per environment behind
//!   `mm-core`'s `WorldModel` trait, the planner's view.
//! - [`Inference`]: filtering and imagination run on a flat-buffer copy of
//!   the networks with `mm-nn`'s CPU kernels by default (`Inference::Cpu`,
//!   tested equal to burn's outputs); `Inference::Burn` keeps burn's path
//!   (the route to a GPU backend). Training is burn's either way. The
//!   filtering step and the imagination loop are written once over the
//!   two (`rollout.rs`).
//!
//! Which of Dreamer V3's versions the choices follow is in
//! `docs/PAPER-READINGS.md` ("World model").

mod config;
mod cpu_train;
pub mod dist;
mod error;
mod fast;
mod model;
mod params;
mod rollout;
mod world_model;

pub use config::{ImaginationMode, LossScales, MapDecoderKind, RssmConfig, TrainEngine};
pub use error::{Error, Result};
pub use model::RssmNet;
pub use params::RssmParams;
pub use world_model::{
    Actions, Belief, FeaturePolicy, Filtered, Imagined, Inference, TrainStats, WorldModel,
};
