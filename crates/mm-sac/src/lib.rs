//! Soft actor-critic (Haarnoja et al. 2018, with automatic entropy tuning)
//! for the mobile base: the N^2M^2 baseline of every table, and the habitual
//! skill of the paper's method (section 4.2).
//!
//! - [`Sac`]: the networks (an actor with its own map encoder; twin critics
//!   sharing one encoder pass; target critics), their optimisers, one
//!   [`Sac::update`] on a [`mm_replay::TransitionBatch`], batched acting,
//!   and the batched `Q(o, a)` / `pi(o)` a planner needs;
//! - [`SacAgent`]: SAC with its [`mm_replay::Store`], warm-up and replay
//!   ratio, as an `mm-core` [`Agent`](mm_core::Agent).

mod agent;
mod cpu;
mod error;
mod nets;
mod params;
mod sac;

pub use agent::{SacAgent, SacAgentConfig};
pub use error::{Error, Result};
pub use nets::{Actor, Critic, LogAlpha};
pub use params::{DemoMix, EncoderParams, SacParams};
pub use sac::{Backend, CriticLoss, Sac, SacConfig, StateInput, UpdateReport};
