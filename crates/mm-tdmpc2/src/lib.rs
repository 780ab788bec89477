//! TD-MPC2 (Hansen et al. 2024; the reference is nicklashansen/tdmpc2,
//! `tdmpc2/tdmpc2.py` and `tdmpc2/common/world_model.py`), a baseline of
//! the paper's Tables 1 and 2: a decoder-free world model that plans.
//!
//! - The **encoder** maps an observation to a latent on a product of
//!   simplices (SimNorm, groups of 8): an MLP on a state vector, or the
//!   project's occupancy-map encoder followed by a SimNorm layer.
//! - The **dynamics** predict the next latent from a latent and an action
//!   (SimNorm output); the **reward** head and an **ensemble of
//!   Q-functions** (dropout on their first layer) predict two-hot symlog
//!   distributions (101 bins on `[-10, 10]`); the **policy prior** is a
//!   tanh-squashed Gaussian.
//! - Losses over sub-trajectories of `horizon + 1` observations: the
//!   latent rollout's consistency with the encoded next observations
//!   (weight 20), the reward's and the values' cross-entropies against
//!   two-hot targets (0.1 each; value targets `r + gamma min(Q1', Q2')`
//!   from two random target members at the policy's next action), each
//!   step weighted by `rho^t` (0.5); the policy maximises the mean of two
//!   random members scaled by a running 5-95% range, with an entropy bonus.
//! - With `episodic` (an environment that terminates), a **termination
//!   head** on the predicted next latents (binary cross-entropy, weight 1).
//! - **Acting**: MPPI in the latent ([`mm_planner::Mppi`]) scoring
//!   sequences by discounted predicted rewards plus the policy's value at
//!   the horizon, both stopped after a predicted termination, or the
//!   policy prior alone.
//!
//! Every network runs on `mm-nn`'s CPU path ([`mm_nn::cpu::NormedMlpLayout`],
//! [`mm_nn::cpu::Ensemble`]) with gradients written out here by hand and
//! checked against finite differences in the tests. Deviations from the
//! reference are named in docs/PAPER-READINGS.md ("TD-MPC2").

mod model;
pub mod params;
mod plan;

pub use model::{Batch, TdMpc2, UpdateReport};
pub use params::TdMpc2Params;
pub use plan::LatentPlanner;

use mm_nn::MapEncoderConfig;
use serde::{Deserialize, Serialize};

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting out of its range.
    #[error("tdmpc2 config: {0}")]
    Config(String),
    /// Buffers whose lengths do not fit the shapes.
    #[error("tdmpc2: {what}: expected {expected} values, got {got}")]
    Shape {
        /// What was checked.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A network or optimiser error (a non-finite gradient, named).
    #[error(transparent)]
    Nn(#[from] mm_nn::Error),
    /// The planner failed.
    #[error(transparent)]
    Planner(#[from] mm_planner::Error),
    /// A resume state that does not fit.
    #[error(transparent)]
    State(#[from] mm_core::Error),
}

/// The crate's results.
pub type Result<T> = std::result::Result<T, Error>;

impl From<Error> for mm_core::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::State(e) => e,
            other => mm_core::Error::other(other),
        }
    }
}

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Shape {
            what,
            expected,
            got,
        })
    }
}

/// Sizes and learning settings (defaults: the reference's `config.yaml`
/// at its 5M-parameter size, where it names them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TdMpc2Config {
    /// Values of the state vector.
    pub state_dim: usize,
    /// Action dimensions (actions in `[-1, 1]`).
    pub action_dim: usize,
    /// The occupancy-map encoder ahead of the SimNorm layer (`None`: the
    /// state vector alone, through the reference's state encoder).
    pub map: Option<MapEncoderConfig>,
    /// Latent values (`latent_dim: 512`).
    pub latent_dim: usize,
    /// Hidden width of the dynamics, reward, value and policy MLPs (512).
    pub mlp_dim: usize,
    /// Hidden width of the state encoder (`enc_dim: 256`).
    pub enc_dim: usize,
    /// Values per simplex (`simnorm_dim: 8`).
    pub simnorm_dim: usize,
    /// Q-functions in the ensemble (`num_q: 5`).
    pub num_q: usize,
    /// Dropout on each Q-function's first layer (0.01).
    pub dropout: f32,
    /// Two-hot bins (101) on `[vmin, vmax]` in symlog space (-10, 10).
    pub bins: usize,
    /// See `bins`.
    pub vmin: f32,
    /// See `bins`.
    pub vmax: f32,
    /// Learning rate (3e-4); the encoder's is `lr * enc_lr_scale` (0.3).
    pub lr: f64,
    /// See `lr`.
    pub enc_lr_scale: f64,
    /// Global gradient-norm clip of the model and of the policy (20).
    pub grad_clip: f32,
    /// Target Q-functions' Polyak rate per update (0.01), also the running
    /// value scale's.
    pub tau: f32,
    /// Per-step loss weight decay over the horizon (0.5).
    pub rho: f32,
    /// Latent consistency weight (20).
    pub consistency_coef: f32,
    /// Reward cross-entropy weight (0.1).
    pub reward_coef: f32,
    /// Value cross-entropy weight (0.1).
    pub value_coef: f32,
    /// The policy's entropy bonus (1e-4).
    pub entropy_coef: f32,
    /// Bounds of the policy's log spread (-10, 2).
    pub log_std_min: f32,
    /// See `log_std_min`.
    pub log_std_max: f32,
    /// Discount (the reference derives it from the episode length:
    /// `(T/5 - 1) / (T/5)` clamped to `[0.95, 0.995]`).
    pub gamma: f32,
    /// Sub-trajectory length of the losses and planning horizon (3).
    pub horizon: usize,
    /// Terminations (`episodic`, off in the reference's `config.yaml`,
    /// which refuses to train on an environment that terminates without
    /// it: `trainer/online_trainer.py`): a termination head on the
    /// predicted next latents, trained by binary cross-entropy, and plans
    /// whose rewards and value stop after a predicted termination
    /// (`tdmpc2.py`, `_estimate_value`).
    #[serde(default)]
    pub episodic: bool,
    /// The termination loss's weight (`termination_coef: 1`).
    #[serde(default = "one")]
    pub termination_coef: f32,
}

fn one() -> f32 {
    1.0
}

impl TdMpc2Config {
    /// The reference's settings for a state of `state_dim` values and
    /// `action_dim` actions, discount from an episode of `episode_length`
    /// steps.
    pub fn reference(state_dim: usize, action_dim: usize, episode_length: usize) -> Self {
        Self {
            state_dim,
            action_dim,
            map: None,
            latent_dim: 512,
            mlp_dim: 512,
            enc_dim: 256,
            simnorm_dim: 8,
            num_q: 5,
            dropout: 0.01,
            bins: 101,
            vmin: -10.0,
            vmax: 10.0,
            lr: 3e-4,
            enc_lr_scale: 0.3,
            grad_clip: 20.0,
            tau: 0.01,
            rho: 0.5,
            consistency_coef: 20.0,
            reward_coef: 0.1,
            value_coef: 0.1,
            entropy_coef: 1e-4,
            log_std_min: -10.0,
            log_std_max: 2.0,
            gamma: discount(episode_length),
            horizon: 3,
            episodic: false,
            termination_coef: 1.0,
        }
    }

    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.state_dim == 0 || self.action_dim == 0 {
            return bad("state_dim and action_dim must be positive".into());
        }
        if self.latent_dim == 0 || self.mlp_dim == 0 || self.enc_dim == 0 {
            return bad("latent_dim, mlp_dim and enc_dim must be positive".into());
        }
        if self.simnorm_dim == 0 || !self.latent_dim.is_multiple_of(self.simnorm_dim) {
            return bad(format!(
                "latent_dim {} is not a whole number of SimNorm groups of {}",
                self.latent_dim, self.simnorm_dim
            ));
        }
        if self.num_q < 2 {
            return bad(format!(
                "num_q {} < 2 (targets take the minimum of two)",
                self.num_q
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(format!("dropout {} outside [0, 1)", self.dropout));
        }
        if self.bins < 2 || self.vmin.partial_cmp(&self.vmax) != Some(std::cmp::Ordering::Less) {
            return bad("need bins >= 2 and vmin < vmax".into());
        }
        let positive = [
            ("lr", self.lr),
            ("enc_lr_scale", self.enc_lr_scale),
            ("grad_clip", f64::from(self.grad_clip)),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be positive"));
            }
        }
        for (name, v) in [("tau", self.tau), ("rho", self.rho), ("gamma", self.gamma)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} {v} outside [0, 1]"));
            }
        }
        for (name, v) in [
            ("consistency_coef", self.consistency_coef),
            ("reward_coef", self.reward_coef),
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
            ("termination_coef", self.termination_coef),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} must be finite and non-negative"));
            }
        }
        if self.log_std_min.partial_cmp(&self.log_std_max) != Some(std::cmp::Ordering::Less) {
            return bad("need log_std_min < log_std_max".into());
        }
        if self.horizon == 0 {
            return bad("horizon must be at least 1".into());
        }
        if let Some(m) = &self.map
            && m.state_dim != self.state_dim
        {
            return bad(format!(
                "the map encoder reads {} state values, the config has {}",
                m.state_dim, self.state_dim
            ));
        }
        Ok(())
    }
}

/// The reference's discount for episodes of `episode_length` steps
/// (`discount_denom: 5`, clamped to `[0.95, 0.995]`).
pub fn discount(episode_length: usize) -> f32 {
    let frac = episode_length as f32 / 5.0;
    ((frac - 1.0) / frac).clamp(0.95, 0.995)
}

#[cfg(test)]
mod tests;
