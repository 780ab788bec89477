//! The methods of the paper's tables as `mm-core` agents, usable without
//! the experiment platform (no configuration files, plots, run folders or
//! logs here):
//!
//! - [`SacAgent`]: N^2M^2's learner, SAC with the store it owns
//!   (episodes enter the store when they end; SAC samples from it);
//! - [`OursAgent`]: the paper's method, SAC and an RSSM world model
//!   learning from one store (AES or uniform windows for the model),
//!   CEM model-predictive forward planning through the model in training
//!   and in evaluation; the ablations of Table 4 are its switches
//!   ([`OursSettings`], the store's [`mm_replay::WindowConfig`]).
//!
//! - [`DreamerAgent`]: the Dreamer V3 baseline, the RSSM on uniform
//!   windows of its store and an actor and critic learning in its
//!   imagination (`mm-dreamer`), acting with the actor on the filtered
//!   belief.
//!
//! - [`TdMpc2Agent`]: the TD-MPC2 baseline, `mm-tdmpc2`'s model on
//!   uniform sub-trajectories of its store, acting by MPPI in its latent.
//!
//! Each agent owns its [`mm_replay::Experience`] and lends it to its
//! learners: data flows env -> loop -> method -> store -> learners ->
//! planner.

mod dreamer;
mod ours;
mod sac_agent;
mod slots;
mod tdmpc2;

pub use dreamer::{
    ACTOR_CRITIC_FILE, DreamerAgent, DreamerSettings, DreamerTiming, WORLD_MODEL_FILE,
};
pub use ours::{LastPlan, OursAgent, OursSettings, PlannedSteps, Timing};
pub use sac_agent::SacAgent;
pub use tdmpc2::{MODEL_FILE as TDMPC2_MODEL_FILE, TdMpc2Agent, TdMpc2Settings, TdMpc2Timing};
