//! `mm-core` owns the vocabulary every other crate of the toolkit speaks.
//!
//! - [`Observation`] / [`ObsBatch`]: a robot-centric occupancy patch plus a flat
//!   state vector, singly or as contiguous batches ready for a network.
//! - [`Env`] / [`VecEnv`]: environments reset from a seed and stepped with a
//!   normalised action in `[-1, 1]^d`; [`StepInfo`] carries the per-step flags the
//!   paper measures (IK failure, base collision, sub-goal, success).
//! - [`Policy`], [`Agent`], [`WorldModel`], [`QFunction`], [`Planner`]: the roles of
//!   the method (SAC proposes and scores, the RSSM imagines, CEM picks).
//! - [`EpisodeMetrics`] and [`aggregate`]: the paper's AIKF, ABC, TCR and PSR,
//!   and [`ResultsTable`], the one results format used everywhere.
//!
//! - [`State`] / [`Resumable`]: the named arrays a component saves its whole
//!   state into, so that an interrupted run resumes exactly.
//!
//! The crate depends on nothing heavier than `serde`, `thiserror` and
//! `rand_chacha` (the generator every component draws from): no
//! neural-network, physics or linear-algebra crate may appear here.

mod action;
mod agent;
mod env;
mod error;
mod metrics;
mod model;
mod obs;
pub mod params;
mod pendulum;
mod record;
mod seed;
pub mod state;
mod table;
pub mod testing;

pub use action::{ActionSpec, check_action};
pub use agent::{ActMode, ActionDistribution, Agent, Policy, UpdateStats};
pub use env::{
    AutoResetStep, Env, EnvSpec, SequentialVecEnv, Step, StepInfo, VecEnv, VecStep,
    collect_vec_step, episode_seed, repeat_step, step_with_auto_reset,
};
pub use error::{Error, Result};
pub use metrics::{
    AggregateMetrics, EndReason, EndTable, EpisodeMetrics, MeanStd, SeedMetrics, TcrCriterion,
    aggregate,
};
pub use model::{Imagination, Planner, QFunction, WorldModel};
pub use obs::{ObsBatch, ObsSpec, Observation};
pub use params::{Checker, Violation};
pub use pendulum::{PENDULUM_STEPS, Pendulum};
pub use record::{Episode, Transition};
pub use seed::{ForkableRng, derive_seed};
pub use state::{Resumable, State};
pub use table::{ResultsRow, ResultsTable};

/// Traits only, for `use mm_core::prelude::*`.
pub mod prelude {
    pub use crate::{
        ActionDistribution, Agent, Env, Planner, Policy, QFunction, VecEnv, WorldModel,
    };
}
