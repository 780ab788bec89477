//! Soft actor-critic (Haarnoja et al. 2018, with automatic entropy tuning)
//! for the mobile base: the N^2M^2 baseline of every table, and the habitual
//! skill of the paper's method (section 4.2).
//!
//! - [`Sac`]: the networks (an actor with its own map encoder; twin critics
//!   sharing one encoder pass; target critics), their optimisers, one
//!   [`Sac::update`] on a [`mm_replay::TransitionBatch`], batched acting,
//!   and the batched `Q(o, a)` / `pi(o)` a planner needs;
//! - [`SacLearner`]: SAC's learning schedule (warm-up, replay ratio,
//!   n-step batches, demonstrations) on the [`mm_replay::Experience`] a
//!   method lends it; SAC holds no store (the `n2m2` agent of `mm-method`
//!   owns one and hands it over).

mod agent;
mod cpu;
mod error;
mod nets;
mod params;
mod sac;

pub use agent::{SacAgentConfig, SacLearner};
pub use error::{Error, Result};
pub use nets::{Actor, Critic, LogAlpha};
pub use params::{DemoMix, EncoderParams, SacParams};
pub use sac::{Backend, CriticLoss, Sac, SacConfig, StateInput, UpdateReport};
