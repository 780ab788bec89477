//! Dreamer V3's behaviour learning as an experiment file states it (the
//! `[dreamer]` section): the actor's and critic's widths and learning
//! rate, the imagination's horizon and returns, and how much the agent
//! learns per environment step, with the reference's defaults
//! (danijar/dreamerv3 `configs.yaml`) and their range checks;
//! [`DreamerParams::actor_critic`] turns them into an [`ActorCriticConfig`]
//! for a world model's features.

use mm_core::{Checker, Violation};
use serde::{Deserialize, Serialize};

use crate::ActorCriticConfig;

/// The `[dreamer]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DreamerParams {
    /// Width of the actor's and the critic's three hidden layers (the
    /// reference's `units`: 256 at its `size12m`).
    pub width: usize,
    /// Learning rate of both (Dreamer V3's 2023 paper: 3e-5 with Adam).
    pub lr: f64,
    /// Imagined steps per rollout (`imag_length: 15`).
    pub horizon: usize,
    /// `gamma = 1 - 1 / discount_horizon` (`horizon: 333`).
    pub discount_horizon: f32,
    /// The lambda of the returns (`lam: 0.95`).
    pub lambda: f32,
    /// The actor's entropy bonus (`actent: 3e-4`).
    pub entropy: f32,
    /// Replayed steps per environment step (`run.train_ratio: 32`): one
    /// learning step (a world-model step on `rssm.batch` windows of
    /// `rssm.seq_len` transitions, an imagination from its posterior
    /// states, an actor-critic update) per `batch * seq_len / train_ratio`
    /// environment steps.
    pub train_ratio: f32,
    /// Imagination starts per learning step at most (a uniform subset of
    /// the batch's posterior states); 0: every one, as the reference.
    pub max_starts: usize,
    /// Environment steps of uniform random actions before any learning
    /// (the store must hold windows first; the reference acts with its
    /// untrained actor, whose spread is near uniform).
    pub warmup_steps: u64,
}

impl Default for DreamerParams {
    fn default() -> Self {
        let reference = ActorCriticConfig::dreamer(1, 1, 256);
        Self {
            width: 256,
            lr: reference.lr,
            horizon: reference.horizon,
            discount_horizon: reference.discount_horizon,
            lambda: reference.lambda,
            entropy: reference.entropy,
            train_ratio: 32.0,
            max_starts: 0,
            warmup_steps: 1_000,
        }
    }
}

impl DreamerParams {
    /// The defaults (a config that does not set the section; not written
    /// then, so that other methods' run folders keep their hash).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every value against its allowed range (NaN fails), naming
    /// the first bad key as the experiment file spells it.
    pub fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        c.range("dreamer.width", self.width, 1, 65_536);
        c.range("dreamer.lr", self.lr, 1e-9, 1.0);
        c.range("dreamer.horizon", self.horizon, 1, 1000);
        c.range("dreamer.discount_horizon", self.discount_horizon, 1.0, 1e6);
        c.range("dreamer.lambda", self.lambda, 0.0, 1.0);
        c.range("dreamer.entropy", self.entropy, 0.0, 10.0);
        c.range("dreamer.train_ratio", self.train_ratio, 0.0, 1e6);
        c.range("dreamer.max_starts", self.max_starts, 0, 1 << 24);
        c.finish()
    }

    /// The actor-critic on `feature_dim` world-model features acting in
    /// `action_dim` dimensions: these settings, the reference's others
    /// ([`ActorCriticConfig::dreamer`]).
    pub fn actor_critic(&self, feature_dim: usize, action_dim: usize) -> ActorCriticConfig {
        ActorCriticConfig {
            lr: self.lr,
            horizon: self.horizon,
            discount_horizon: self.discount_horizon,
            lambda: self.lambda,
            entropy: self.entropy,
            ..ActorCriticConfig::dreamer(feature_dim, action_dim, self.width)
        }
    }

    /// Learning steps per environment step for windows of `batch_steps`
    /// transitions in all (`rssm.batch * rssm.seq_len`).
    pub fn updates_per_step(&self, batch_steps: usize) -> f64 {
        f64::from(self.train_ratio) / batch_steps.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_references_and_valid() {
        let p = DreamerParams::default();
        assert_eq!(p.validate(), Ok(()));
        let ac = p.actor_critic(256, 2);
        assert_eq!(ac.hidden, vec![256; 3]);
        assert!((ac.gamma() - (1.0 - 1.0 / 333.0)).abs() < 1e-7);
        assert_eq!(ac.horizon, 15);
        // The reference's 16 x 64 windows at train ratio 32: one learning
        // step per 32 environment steps.
        assert!((p.updates_per_step(16 * 64) - 1.0 / 32.0).abs() < 1e-12);
    }

    #[test]
    fn out_of_range_values_are_named() {
        for (p, key) in [
            (
                DreamerParams {
                    lambda: 1.5,
                    ..DreamerParams::default()
                },
                "dreamer.lambda",
            ),
            (
                DreamerParams {
                    train_ratio: f32::NAN,
                    ..DreamerParams::default()
                },
                "dreamer.train_ratio",
            ),
            (
                DreamerParams {
                    width: 0,
                    ..DreamerParams::default()
                },
                "dreamer.width",
            ),
        ] {
            assert_eq!(p.validate().expect_err(key).key, key);
        }
    }
}
