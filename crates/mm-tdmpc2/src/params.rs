//! TD-MPC2 as an experiment file states it (the `[tdmpc2]` section): the
//! model's sizes, the learning pace and MPPI's budget, with the
//! reference's defaults (nicklashansen/tdmpc2 `config.yaml`, the 5M
//! model) and their range checks; [`TdMpc2Params::model`] turns them into
//! a [`TdMpc2Config`] for an observation and action space.

use mm_core::{Checker, Violation};
use mm_nn::MapEncoderConfig;
use serde::{Deserialize, Serialize};

use crate::TdMpc2Config;

/// The `[tdmpc2]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TdMpc2Params {
    /// Latent values (`latent_dim: 512`).
    pub latent_dim: usize,
    /// Hidden width of the dynamics, reward, value and policy MLPs (512).
    pub mlp_dim: usize,
    /// Hidden width of the state encoder, or the map encoder's output
    /// (`enc_dim: 256`).
    pub enc_dim: usize,
    /// Q-functions (`num_q: 5`).
    pub num_q: usize,
    /// Learning rate (`lr: 3e-4`).
    pub lr: f64,
    /// Planning and loss horizon (`horizon: 3`).
    pub horizon: usize,
    /// Sub-trajectories per update (`batch_size: 256`).
    pub batch: usize,
    /// Updates per environment step after the seed steps (1).
    pub updates_per_step: f64,
    /// Steps of uniform random actions, then as many updates at once
    /// (`max(1000, 5 * episode_length)`).
    pub seed_steps: u64,
    /// Plan with MPPI (`mpc: true`), else the policy prior acts.
    pub plan: bool,
    /// MPPI's refits per step (`iterations: 6`).
    pub iterations: usize,
    /// MPPI's candidates per refit (`num_samples: 512`).
    pub samples: usize,
    /// Of which from the policy prior (`num_pi_trajs: 24`).
    pub policy_samples: usize,
    /// MPPI's elites (`num_elites: 64`).
    pub elites: usize,
    /// The discount; 0: the caller's default (the reference derives it
    /// from the episode length, [`crate::discount`]; the experiment
    /// platform uses `sac.gamma`, every learner's discount there).
    pub gamma: f32,
    /// A termination head and plans that stop at a predicted termination
    /// (the reference's `episodic`). On here, unlike the reference's
    /// default: the scenes end episodes in terminal states (a collision),
    /// and the reference refuses to train on terminations without it
    /// (`trainer/online_trainer.py`).
    pub episodic: bool,
}

impl Default for TdMpc2Params {
    fn default() -> Self {
        let r = TdMpc2Config::reference(1, 1, 1);
        let m = mm_planner::MppiConfig::default();
        Self {
            latent_dim: r.latent_dim,
            mlp_dim: r.mlp_dim,
            enc_dim: r.enc_dim,
            num_q: r.num_q,
            lr: r.lr,
            horizon: r.horizon,
            batch: 256,
            updates_per_step: 1.0,
            seed_steps: 1_000,
            plan: true,
            iterations: m.iterations,
            samples: m.samples,
            policy_samples: m.policy_samples,
            elites: m.elites,
            gamma: 0.0,
            episodic: true,
        }
    }
}

impl TdMpc2Params {
    /// The defaults (a config that does not set the section; not written
    /// then, so that other methods' run folders keep their hash).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every value against its allowed range (NaN fails), naming
    /// the first bad key as the experiment file spells it.
    pub fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        c.range("tdmpc2.latent_dim", self.latent_dim, 8, 65_536);
        c.range("tdmpc2.mlp_dim", self.mlp_dim, 1, 65_536);
        c.range("tdmpc2.enc_dim", self.enc_dim, 1, 65_536);
        c.range("tdmpc2.num_q", self.num_q, 2, 64);
        c.range("tdmpc2.lr", self.lr, 1e-9, 1.0);
        c.range("tdmpc2.horizon", self.horizon, 1, 64);
        c.range("tdmpc2.batch", self.batch, 1, 1 << 16);
        c.range("tdmpc2.updates_per_step", self.updates_per_step, 0.0, 1e3);
        c.range("tdmpc2.iterations", self.iterations, 1, 100);
        c.range("tdmpc2.samples", self.samples, 2, 1 << 16);
        c.range(
            "tdmpc2.policy_samples",
            self.policy_samples,
            0,
            self.samples.saturating_sub(1),
        );
        c.range("tdmpc2.elites", self.elites, 1, self.samples);
        c.range("tdmpc2.gamma", self.gamma, 0.0, 1.0);
        let latent_ok = self.latent_dim.is_multiple_of(8);
        let mut v = c.finish();
        if v.is_ok() && !latent_ok {
            v = Err(Violation {
                key: "tdmpc2.latent_dim".into(),
                message: format!(
                    "{} is not a whole number of SimNorm groups of 8",
                    self.latent_dim
                ),
            });
        }
        v
    }

    /// The model for `state_dim` state values (and `map`, the map
    /// encoder with its output set to `enc_dim`, when there is a map) and
    /// `action_dim` actions, discounting by `gamma` unless the section
    /// sets one: these settings, the reference's others.
    pub fn model(
        &self,
        state_dim: usize,
        action_dim: usize,
        map: Option<MapEncoderConfig>,
        default_gamma: f32,
    ) -> TdMpc2Config {
        let reference = TdMpc2Config {
            gamma: default_gamma,
            ..TdMpc2Config::reference(state_dim, action_dim, 1)
        };
        TdMpc2Config {
            map: map.map(|m| MapEncoderConfig {
                output: self.enc_dim,
                ..m
            }),
            latent_dim: self.latent_dim,
            mlp_dim: self.mlp_dim,
            enc_dim: self.enc_dim,
            num_q: self.num_q,
            lr: self.lr,
            horizon: self.horizon,
            episodic: self.episodic,
            gamma: if self.gamma > 0.0 {
                self.gamma
            } else {
                reference.gamma
            },
            ..reference
        }
    }

    /// MPPI's settings (the reference's temperature and spreads).
    pub fn mppi(&self) -> mm_planner::MppiConfig {
        mm_planner::MppiConfig {
            horizon: self.horizon,
            iterations: self.iterations,
            samples: self.samples,
            elites: self.elites,
            policy_samples: self.policy_samples,
            ..mm_planner::MppiConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_references_and_valid() {
        let p = TdMpc2Params::default();
        assert_eq!(p.validate(), Ok(()));
        let m = p.model(41, 2, None, crate::discount(500));
        assert_eq!(
            (m.latent_dim, m.mlp_dim, m.num_q, m.horizon),
            (512, 512, 5, 3)
        );
        assert!((m.gamma - 0.99).abs() < 1e-6, "{}", m.gamma);
        assert!(m.episodic && !TdMpc2Config::reference(3, 1, 200).episodic);
        assert!(m.validate().is_ok());
        assert!(p.mppi().validate().is_ok());
        let fixed = TdMpc2Params {
            gamma: 0.97,
            ..TdMpc2Params::default()
        };
        assert_eq!(fixed.model(3, 1, None, 0.95).gamma, 0.97);
    }

    #[test]
    fn out_of_range_values_are_named() {
        for (p, key) in [
            (
                TdMpc2Params {
                    num_q: 1,
                    ..TdMpc2Params::default()
                },
                "tdmpc2.num_q",
            ),
            (
                TdMpc2Params {
                    elites: 600,
                    ..TdMpc2Params::default()
                },
                "tdmpc2.elites",
            ),
            (
                TdMpc2Params {
                    latent_dim: 100,
                    ..TdMpc2Params::default()
                },
                "tdmpc2.latent_dim",
            ),
            (
                TdMpc2Params {
                    updates_per_step: f64::NAN,
                    ..TdMpc2Params::default()
                },
                "tdmpc2.updates_per_step",
            ),
        ] {
            assert_eq!(p.validate().expect_err(key).key, key);
        }
    }
}
