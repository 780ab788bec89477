//! Policies and learning agents.

use crate::{ObsBatch, Result, Transition};

/// How a policy chooses actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActMode {
    /// Sample from the policy's distribution (training).
    Stochastic,
    /// Take the distribution's mode (evaluation).
    Deterministic,
}

/// Maps a batch of observations to a batch of normalised actions.
pub trait Policy {
    /// Writes one action per observation into `out` (`[obs.len(), dim]`
    /// row-major), each component in `[-1, 1]`.
    fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> Result<()>;

    /// Acts for observations from some environment slots only: row `i` of
    /// `obs` comes from slot `slots[i]` (evaluation steps only the
    /// environments still running). A stateful policy (one that filters a
    /// belief or plans per environment) keeps its state per slot and
    /// overrides this; the default ignores the slots.
    fn act_slots(
        &mut self,
        obs: &ObsBatch,
        slots: &[usize],
        mode: ActMode,
        out: &mut [f32],
    ) -> Result<()> {
        let _ = slots;
        self.act(obs, mode, out)
    }

    /// The environments in `slots` start new episodes: their next
    /// observation is a first one. The default does nothing (a memoryless
    /// policy).
    fn begin_episodes(&mut self, slots: &[usize]) -> Result<()> {
        let _ = slots;
        Ok(())
    }
}

/// A stochastic policy's action distribution, summarised for a planner
/// that starts its search from it (paper, section 4.2: the Gaussian of MPFP
/// "initialized from the actor").
pub trait ActionDistribution {
    /// Writes, per observation, the distribution's mean action (in
    /// `[-1, 1]`, the action [`ActMode::Deterministic`] takes) into `mean`
    /// and its spread (a standard deviation in action units) into `std`,
    /// both `[obs.len(), dim]` row-major.
    fn action_distribution(
        &mut self,
        obs: &ObsBatch,
        mean: &mut [f32],
        std: &mut [f32],
    ) -> Result<()>;
}

/// Named scalar statistics of one update (losses, entropy coefficient, ...).
pub type UpdateStats = Vec<(&'static str, f64)>;

/// A policy that learns from the transitions it observes.
pub trait Agent: Policy {
    /// Records transitions (from any number of environments).
    fn observe(&mut self, transitions: &[Transition]) -> Result<()>;

    /// Performs whatever learning is due after `env_steps` environment steps
    /// in total, and reports statistics of it (empty if nothing was done).
    fn update(&mut self, env_steps: u64) -> Result<UpdateStats>;
}
