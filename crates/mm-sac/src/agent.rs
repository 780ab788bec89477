//! SAC with its experience store, as an `mm-core` agent.

use mm_core::{ActMode, Agent, Episode, ObsBatch, Policy, QFunction, Transition, UpdateStats};
use mm_replay::{NStep, Store, StoreConfig, TransitionBatch, WindowConfig};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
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
    /// Share of each batch drawn from the demonstrations, once there are
    /// any ([`SacAgent::set_demonstrations`]; RLPD's symmetric sampling is
    /// 0.5).
    #[serde(default)]
    pub demo_fraction: f64,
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

/// SAC with its store: episodes enter the store when they end; updates
/// keep pace with `updates_per_step` once `warmup_steps` have been seen.
#[derive(Debug)]
pub struct SacAgent {
    config: SacAgentConfig,
    sac: Sac,
    store: Store,
    /// The episode in progress in each environment.
    open: Vec<Option<Episode>>,
    observed: u64,
    rng: ChaCha8Rng,
    batch: TransitionBatch,
    /// Demonstrations sampled beside the agent's own experience.
    demos: Option<Store>,
}

impl SacAgent {
    /// An agent whose networks, warm-up actions and batches all derive
    /// from `seed`; its store serves transitions only.
    pub fn new(config: SacAgentConfig, seed: u64) -> Result<Self> {
        Self::with_windows(config, seed, None)
    }

    /// As [`SacAgent::new`], the store also keeping world-model windows
    /// (AES or uniform): the one buffer SAC's transitions and a world
    /// model's windows come from (paper section 4).
    pub fn with_windows(
        config: SacAgentConfig,
        seed: u64,
        windows: Option<WindowConfig>,
    ) -> Result<Self> {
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
        if !(0.0..1.0).contains(&config.demo_fraction) {
            return Err(Error::Config(format!(
                "demo_fraction = {} (need 0 <= f < 1)",
                config.demo_fraction
            )));
        }
        let enc = &config.sac.encoder;
        let store = Store::new(StoreConfig {
            capacity: config.replay_size,
            map_cells: enc.map_side * enc.map_side,
            state_dim: enc.state_dim,
            action_dim: config.sac.action_dim,
            windows,
        })?;
        Ok(Self {
            sac: Sac::with_backend(
                config.sac.clone(),
                mm_core::derive_seed(seed, &[1]),
                config.backend,
            )?,
            store,
            open: Vec::new(),
            observed: 0,
            rng: ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[2])),
            batch: TransitionBatch::default(),
            demos: None,
            config,
        })
    }

    /// Demonstrations to learn from beside the agent's own experience:
    /// each batch then draws `demo_fraction` of its transitions from them
    /// (RLPD's symmetric sampling at 0.5). The store's sizes must match
    /// the agent's.
    pub fn set_demonstrations(&mut self, demos: Store) -> Result<()> {
        let (mine, theirs) = (self.store.config(), demos.config());
        if (mine.map_cells, mine.state_dim, mine.action_dim)
            != (theirs.map_cells, theirs.state_dim, theirs.action_dim)
        {
            return Err(Error::Config(format!(
                "demonstrations of {} map cells, {} state values and {} action values do not fit an agent of {}, {} and {}",
                theirs.map_cells,
                theirs.state_dim,
                theirs.action_dim,
                mine.map_cells,
                mine.state_dim,
                mine.action_dim
            )));
        }
        self.demos = (!demos.is_empty()).then_some(demos);
        Ok(())
    }

    /// The demonstrations, if any.
    pub fn demonstrations(&self) -> Option<&Store> {
        self.demos.as_ref()
    }

    /// The learner.
    pub fn sac(&self) -> &Sac {
        &self.sac
    }

    /// The learner, mutably (to load a checkpoint).
    pub fn sac_mut(&mut self) -> &mut Sac {
        &mut self.sac
    }

    /// The experience store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The experience store, mutably (a world model samples windows from it
    /// and reports its prediction errors back).
    pub fn store_mut(&mut self) -> &mut Store {
        &mut self.store
    }

    /// Transitions observed so far.
    pub fn observed(&self) -> u64 {
        self.observed
    }

    fn updates_due(&self, env_steps: u64) -> u64 {
        let past = env_steps.saturating_sub(self.config.warmup_steps);
        (past as f64 * self.config.updates_per_step).floor() as u64
    }
}

impl Policy for SacAgent {
    fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        if mode == ActMode::Stochastic && self.observed < self.config.warmup_steps {
            for a in out.iter_mut() {
                *a = self.rng.random_range(-1.0..=1.0);
            }
            return Ok(());
        }
        Ok(self.sac.act(obs, mode, out)?)
    }
}

/// The critic `min(Q1, Q2)(o, a)`, for the planner's horizon value (paper
/// equation 8).
impl QFunction for SacAgent {
    fn q_values(
        &mut self,
        obs: &ObsBatch,
        actions: &[f32],
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let q = self.sac.q_values(&obs.maps, &obs.states, actions)?;
        if out.len() != q.len() {
            return Err(mm_core::Error::Shape {
                what: "Q values",
                expected: q.len(),
                got: out.len(),
            });
        }
        out.copy_from_slice(&q);
        Ok(())
    }
}

impl Agent for SacAgent {
    fn observe(&mut self, transitions: &[Transition]) -> mm_core::Result<()> {
        for t in transitions {
            if self.open.len() <= t.env_index {
                self.open.resize_with(t.env_index + 1, || None);
            }
            let episode =
                self.open[t.env_index].get_or_insert_with(|| Episode::start(t.obs.clone()));
            episode.push(t.action.clone(), t.reward, t.next_obs.clone(), t.info);
            self.observed += 1;
            if (t.terminated || t.truncated)
                && let Some(mut e) = self.open[t.env_index].take()
            {
                e.terminated = t.terminated;
                self.store.add(&e).map_err(Error::from)?;
            }
        }
        Ok(())
    }

    fn update(&mut self, env_steps: u64) -> mm_core::Result<UpdateStats> {
        let due = self.updates_due(env_steps);
        let mut sums = [0.0f64; 5];
        let mut done = 0u32;
        let n_step = NStep {
            n: self.config.n_step,
            gamma: self.config.sac.gamma,
        };
        let batch = self.config.batch_size;
        let from_demos = match &self.demos {
            Some(_) => (batch as f64 * self.config.demo_fraction).round() as usize,
            None => 0,
        };
        while self.sac.updates() < due && self.store.len() >= batch {
            self.store
                .sample_n_step(
                    batch - from_demos,
                    n_step,
                    &mut self.rng,
                    &mut self.batch,
                    false,
                )
                .map_err(Error::from)?;
            if let (Some(demos), true) = (&self.demos, from_demos > 0) {
                demos
                    .sample_n_step(from_demos, n_step, &mut self.rng, &mut self.batch, true)
                    .map_err(Error::from)?;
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
            done += 1;
        }
        if done == 0 {
            return Ok(Vec::new());
        }
        let mean = |i: usize| sums[i] / f64::from(done);
        Ok(vec![
            ("updates", f64::from(done)),
            ("critic_loss", mean(0)),
            ("actor_loss", mean(1)),
            ("alpha", mean(2)),
            ("entropy", mean(3)),
            ("q_mean", mean(4)),
        ])
    }
}

impl mm_core::Resumable for SacAgent {
    /// The learner, the store, the episodes in progress, the step count and
    /// the generator of warm-up actions and batches.
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        self.sac.save_state(&key(prefix, "sac"), state)?;
        self.store.save_state(&key(prefix, "store"), state)?;
        state.put_u64(key(prefix, "observed"), self.observed);
        state.put_rng(&key(prefix, "rng"), &self.rng);
        state.put_bools(
            key(prefix, "open"),
            &self.open.iter().map(Option::is_some).collect::<Vec<_>>(),
        );
        for (i, e) in self.open.iter().enumerate() {
            let Some(e) = e else { continue };
            let p = key(prefix, &format!("open.{i}"));
            state.put_observations(&key(&p, "obs"), &e.observations);
            state.put(
                key(&p, "actions"),
                Array::F32(e.actions.iter().flatten().copied().collect()),
            );
            state.put(key(&p, "rewards"), Array::F32(e.rewards.clone()));
            state.put_infos(&key(&p, "infos"), &e.infos);
        }
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{check_len, key};
        self.sac.load_state(&key(prefix, "sac"), state)?;
        self.store.load_state(&key(prefix, "store"), state)?;
        self.observed = state.u64(&key(prefix, "observed"))?;
        self.rng = state.rng(&key(prefix, "rng"))?;
        let ad = self.config.sac.action_dim;
        let mut open = Vec::new();
        for (i, present) in state.bools(&key(prefix, "open"))?.into_iter().enumerate() {
            if !present {
                open.push(None);
                continue;
            }
            let p = key(prefix, &format!("open.{i}"));
            let observations = state.observations(&key(&p, "obs"))?;
            let steps = observations.len().saturating_sub(1);
            let actions = state.f32s_len(&key(&p, "actions"), steps * ad)?;
            let rewards = state.f32s_len(&key(&p, "rewards"), steps)?.to_vec();
            let infos = state.infos(&key(&p, "infos"))?;
            check_len(&key(&p, "infos"), infos.len(), steps)?;
            open.push(Some(Episode {
                observations,
                actions: actions.chunks_exact(ad).map(<[f32]>::to_vec).collect(),
                rewards,
                infos,
                ..Episode::default()
            }));
        }
        self.open = open;
        Ok(())
    }
}
