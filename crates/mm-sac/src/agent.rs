//! SAC's learning schedule: warm-up, the replay ratio, n-step batches
//! mixed with demonstrations, drawn from the experience a method lends it.
//! SAC holds no store: the method owns the [`Experience`] and hands it over
//! for each update.

use mm_core::{ActMode, ObsBatch, UpdateStats};
use mm_replay::{Experience, NStep, StoreConfig, TransitionBatch, WindowConfig};
use rand::{Rng, RngExt as _};
use serde::{Deserialize, Serialize};

use crate::{Backend, Error, Result, Sac, SacConfig};

/// SAC and how it learns from experience.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SacAgentConfig {
    /// The learner.
    pub sac: SacConfig,
    /// Transitions per update.
    pub batch_size: usize,
    /// Transitions the store keeps (whole episodes, oldest evicted).
    pub replay_size: usize,
    /// Updates per environment step after warm-up (N^2M^2 replays about
    /// 25.6 samples per step: 0.1 at batch 256).
    pub updates_per_step: f64,
    /// Environment steps of uniformly random actions before learning.
    pub warmup_steps: u64,
    /// Which implementation runs the networks.
    #[serde(default)]
    pub backend: Backend,
    /// Rewards summed per sampled transition before bootstrapping (1:
    /// one-step SAC, as N^2M^2).
    #[serde(default = "one")]
    pub n_step: usize,
    /// Discount and bootstrap over each step's control periods
    /// ([`mm_replay::NStep::per_period`]).
    pub discount_periods: bool,
    /// Share of each batch drawn from the demonstrations, once there are
    /// any ([`Experience::set_demonstrations`]; RLPD's symmetric sampling is
    /// 0.5).
    #[serde(default)]
    pub demo_fraction: f64,
    /// Environment steps over which the demonstrations' share fades
    /// linearly from `demo_fraction` to none (and with it the cloning term,
    /// which acts on those rows only); `None`: the share stays (RLPD).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demo_fade_steps: Option<u64>,
    /// Factor on every reward SAC learns from (Haarnoja et al. 2018's
    /// "reward scale"; 1: the environment's rewards).
    #[serde(default = "unit")]
    pub reward_scale: f32,
}

fn unit() -> f32 {
    1.0
}

fn one() -> usize {
    1
}

/// SAC and its learning schedule; the experience it learns from is lent
/// to each call. Warm-up actions and batches draw from the generator the
/// caller passes, so that a method keeps one stream for both.
#[derive(Debug)]
pub struct SacLearner {
    config: SacAgentConfig,
    sac: Sac,
    batch: TransitionBatch,
}

impl SacLearner {
    /// The learner of `config`, its networks drawn from `seed` (the stream
    /// `[1]` of it, as before the store moved out).
    pub fn new(config: SacAgentConfig, seed: u64) -> Result<Self> {
        if config.batch_size == 0 || config.replay_size < config.batch_size {
            return Err(Error::Config(format!(
                "batch_size {} and replay_size {} (need 0 < batch <= replay)",
                config.batch_size, config.replay_size
            )));
        }
        if !(config.updates_per_step.is_finite() && config.updates_per_step >= 0.0) {
            return Err(Error::Config(format!(
                "updates_per_step = {}",
                config.updates_per_step
            )));
        }
        if !(config.reward_scale.is_finite() && config.reward_scale > 0.0) {
            return Err(Error::Config(format!(
                "reward_scale = {} (need a positive factor)",
                config.reward_scale
            )));
        }
        if config.n_step == 0 {
            return Err(Error::Config(
                "n_step = 0 (need at least one reward)".into(),
            ));
        }
        if config.demo_fade_steps == Some(0) {
            return Err(Error::Config(
                "demo_fade_steps = 0 (need at least one step, or none)".into(),
            ));
        }
        if !(0.0..1.0).contains(&config.demo_fraction) {
            return Err(Error::Config(format!(
                "demo_fraction = {} (need 0 <= f < 1)",
                config.demo_fraction
            )));
        }
        Ok(Self {
            sac: Sac::with_backend(
                config.sac.clone(),
                mm_core::derive_seed(seed, &[1]),
                config.backend,
            )?,
            batch: TransitionBatch::default(),
            config,
        })
    }

    /// The schedule and the networks' settings.
    pub fn config(&self) -> &SacAgentConfig {
        &self.config
    }

    /// The store this learner needs: `replay_size` transitions of its
    /// observation and action sizes, keeping `windows` for a world model
    /// if given.
    pub fn store_config(&self, windows: Option<WindowConfig>) -> StoreConfig {
        let enc = &self.config.sac.encoder;
        StoreConfig {
            capacity: self.config.replay_size,
            map_cells: enc.map_side * enc.map_side,
            state_dim: enc.state_dim,
            action_dim: self.config.sac.action_dim,
            windows,
        }
    }

    /// The networks.
    pub fn sac(&self) -> &Sac {
        &self.sac
    }

    /// The networks, mutably (to load a checkpoint).
    pub fn sac_mut(&mut self) -> &mut Sac {
        &mut self.sac
    }

    /// Actions for `obs`: uniformly random in `[-1, 1]` (from `rng`) while
    /// fewer than `warmup_steps` transitions have been `observed` and the
    /// mode is stochastic, the actor's otherwise.
    pub fn act(
        &mut self,
        obs: &ObsBatch,
        mode: ActMode,
        observed: u64,
        rng: &mut impl Rng,
        out: &mut [f32],
    ) -> Result<()> {
        if mode == ActMode::Stochastic && observed < self.config.warmup_steps {
            for a in out.iter_mut() {
                *a = rng.random_range(-1.0..=1.0);
            }
            return Ok(());
        }
        self.sac.act(obs, mode, out)
    }

    /// The critic `min(Q1, Q2)(o, a)` into `out` (one per row).
    pub fn q_values(
        &mut self,
        obs: &ObsBatch,
        actions: &[f32],
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        mm_core::QFunction::q_values(&mut self.sac, obs, actions, out)
    }

    /// The demonstrations' share of a batch at `env_steps`
    /// ([`SacAgentConfig::demo_fade_steps`]).
    pub fn demo_share(&self, env_steps: u64) -> f64 {
        let f = self.config.demo_fraction;
        match self.config.demo_fade_steps {
            Some(n) => f * (1.0 - env_steps as f64 / n as f64).max(0.0),
            None => f,
        }
    }

    fn updates_due(&self, env_steps: u64) -> u64 {
        let past = env_steps.saturating_sub(self.config.warmup_steps);
        (past as f64 * self.config.updates_per_step).floor() as u64
    }

    /// The updates due by `env_steps` (after the warm-up, at
    /// `updates_per_step`), each on a batch from `experience`'s store and,
    /// for `demo_fraction` of its rows, its demonstrations; the mean
    /// statistics of those updates (empty when none was due).
    pub fn update(
        &mut self,
        experience: &Experience,
        env_steps: u64,
        rng: &mut impl Rng,
    ) -> Result<UpdateStats> {
        let due = self.updates_due(env_steps);
        let mut sums = [0.0f64; 5];
        let mut bc_kept = (0.0f64, 0u32);
        let mut done = 0u32;
        let n_step = NStep {
            n: self.config.n_step,
            gamma: self.config.sac.gamma,
            per_period: self.config.discount_periods,
        };
        let batch = self.config.batch_size;
        let demos = experience.demonstrations();
        let from_demos = match demos {
            Some(_) => (batch as f64 * self.demo_share(env_steps)).round() as usize,
            None => 0,
        };
        let store = experience.store();
        while self.sac.updates() < due && store.len() >= batch {
            store.sample_n_step(batch - from_demos, n_step, rng, &mut self.batch, false)?;
            if let (Some(demos), true) = (demos, from_demos > 0) {
                demos.sample_n_step(from_demos, n_step, rng, &mut self.batch, true)?;
            }
            if self.config.reward_scale != 1.0 {
                let k = self.config.reward_scale;
                self.batch.rewards.iter_mut().for_each(|r| *r *= k);
            }
            let demo_rows = (batch - from_demos)..self.batch.len();
            let r = self
                .sac
                .update_with_demonstrations(&self.batch, demo_rows)?;
            for (s, v) in
                sums.iter_mut()
                    .zip([r.critic_loss, r.actor_loss, r.alpha, r.entropy, r.q_mean])
            {
                *s += f64::from(v);
            }
            if let Some(k) = r.bc_kept {
                bc_kept.0 += f64::from(k);
                bc_kept.1 += 1;
            }
            done += 1;
        }
        if done == 0 {
            return Ok(Vec::new());
        }
        let mean = |i: usize| sums[i] / f64::from(done);
        let mut stats = vec![
            ("updates", f64::from(done)),
            ("critic_loss", mean(0)),
            ("actor_loss", mean(1)),
            ("alpha", mean(2)),
            ("entropy", mean(3)),
            ("q_mean", mean(4)),
        ];
        // The share of demonstration rows the cloning term cloned (below 1
        // only with the Q-filter).
        if bc_kept.1 > 0 {
            stats.push(("bc_kept", bc_kept.0 / f64::from(bc_kept.1)));
        }
        Ok(stats)
    }

    /// The networks, optimisers and update count under `prefix`.
    pub fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        mm_core::Resumable::save_state(&self.sac, prefix, state)
    }

    /// What [`SacLearner::save_state`] wrote under `prefix`.
    pub fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        mm_core::Resumable::load_state(&mut self.sac, prefix, state)
    }
}
