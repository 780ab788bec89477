//! World models, value functions and planners: the model-based roles of the
//! method (paper, section 4.2).

use crate::{ObsBatch, Result};

/// What an imagined rollout predicts, for `batch` candidates over `horizon`
/// steps. Arrays are row-major `[batch, horizon]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Imagination {
    /// Number of candidates.
    pub batch: usize,
    /// Number of imagined steps.
    pub horizon: usize,
    /// Predicted rewards `r_hat`.
    pub rewards: Vec<f32>,
    /// Predicted probability that the episode continues.
    pub continues: Vec<f32>,
    /// The decoded observation after the last step, for the critic
    /// (paper, equation 8).
    pub final_obs: ObsBatch,
    /// The actions that were imagined, `[batch, horizon, action_dim]`
    /// (equal to the given ones, or produced by a policy).
    pub actions: Vec<f32>,
}

/// A learned model that filters observations into a belief per environment
/// and imagines futures from it.
pub trait WorldModel {
    /// Starts the filter of environment `env` afresh (episode start).
    fn reset_env(&mut self, env: usize) -> Result<()>;

    /// Updates the belief of every environment with its newest observation and
    /// the action that led to it (`prev_actions` is `[obs.len(), dim]`; zeros on
    /// the first step of an episode).
    fn observe(&mut self, obs: &ObsBatch, prev_actions: &[f32]) -> Result<()>;

    /// Imagines `batch` futures from environment `env`'s belief under the given
    /// action sequences (`actions` is `[batch, horizon, dim]`).
    fn imagine(
        &mut self,
        env: usize,
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> Result<Imagination>;

    /// Imagines `batch` futures from each of several environments' beliefs
    /// in one call: rows are environment-major (`envs[i]`'s futures are rows
    /// `i * batch .. (i + 1) * batch` of `actions`, `[envs.len() * batch,
    /// horizon, dim]`, and of the result). A model that can stack the
    /// beliefs into one batch overrides this (taller products, one pass);
    /// the default imagines environment by environment and concatenates.
    fn imagine_envs(
        &mut self,
        envs: &[usize],
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> Result<Imagination> {
        let per_env = actions.len() / envs.len().max(1);
        let mut all: Option<Imagination> = None;
        for (i, &env) in envs.iter().enumerate() {
            let im = self.imagine(
                env,
                &actions[i * per_env..(i + 1) * per_env],
                batch,
                horizon,
            )?;
            match &mut all {
                None => all = Some(im),
                Some(a) => {
                    a.batch += im.batch;
                    a.rewards.extend_from_slice(&im.rewards);
                    a.continues.extend_from_slice(&im.continues);
                    a.actions.extend_from_slice(&im.actions);
                    a.final_obs.extend_from(&im.final_obs)?;
                }
            }
        }
        all.ok_or(crate::Error::OutOfRange {
            what: "environments to imagine from",
            value: "none".into(),
            allowed: "at least one",
        })
    }

    /// Imagines `batch` futures from environment `env`'s belief, the actions
    /// chosen step by step by `policy` acting on the imagined observations.
    fn imagine_with_policy(
        &mut self,
        env: usize,
        batch: usize,
        horizon: usize,
        policy: &mut dyn FnMut(&ObsBatch, &mut [f32]) -> Result<()>,
    ) -> Result<Imagination>;
}

/// A state-action value function `Q(o, a)`, batched.
pub trait QFunction {
    /// Writes `Q(obs_i, actions_i)` into `out` (one value per observation).
    fn q_values(&mut self, obs: &ObsBatch, actions: &[f32], out: &mut [f32]) -> Result<()>;
}

/// Chooses the action to execute for each environment, possibly by search.
pub trait Planner {
    /// Writes the action to execute for each observation into `out`
    /// (`[obs.len(), dim]`). `horizon` is the planning horizon in force.
    fn plan(&mut self, obs: &ObsBatch, horizon: usize, out: &mut [f32]) -> Result<()>;
}
