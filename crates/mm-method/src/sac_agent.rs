//! N^2M^2's learner as an agent: SAC and the store it learns from.

use mm_core::{ActMode, Agent, ObsBatch, Policy, QFunction, Transition, UpdateStats};
use mm_replay::{Experience, Store, WindowConfig};
use mm_sac::{Result, SacAgentConfig, SacLearner};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

/// SAC with the store it owns: episodes enter the store when they end;
/// updates keep pace with `updates_per_step` once `warmup_steps` have been
/// seen, each on a batch from the store (and the demonstrations, if any).
#[derive(Debug)]
pub struct SacAgent {
    experience: Experience,
    learner: SacLearner,
    /// Warm-up actions and batches.
    rng: ChaCha8Rng,
}

impl SacAgent {
    /// An agent whose networks, warm-up actions and batches all derive
    /// from `seed`; its store serves transitions only.
    pub fn new(config: SacAgentConfig, seed: u64) -> Result<Self> {
        Self::with_windows(config, seed, None)
    }

    /// As [`SacAgent::new`], the store also keeping world-model windows
    /// (AES or uniform).
    pub fn with_windows(
        config: SacAgentConfig,
        seed: u64,
        windows: Option<WindowConfig>,
    ) -> Result<Self> {
        let learner = SacLearner::new(config, seed)?;
        let store = Store::new(learner.store_config(windows))?;
        Ok(Self {
            experience: Experience::new(store),
            learner,
            rng: ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[2])),
        })
    }

    /// Demonstrations to learn from beside the agent's own experience:
    /// each batch then draws `demo_fraction` of its transitions from them
    /// (RLPD's symmetric sampling at 0.5). The store's sizes must match
    /// the agent's.
    pub fn set_demonstrations(&mut self, demos: Store) -> Result<()> {
        Ok(self.experience.set_demonstrations(demos)?)
    }

    /// The demonstrations, if any.
    pub fn demonstrations(&self) -> Option<&Store> {
        self.experience.demonstrations()
    }

    /// The learner (networks and schedule).
    pub fn learner(&self) -> &SacLearner {
        &self.learner
    }

    /// The networks.
    pub fn sac(&self) -> &mm_sac::Sac {
        self.learner.sac()
    }

    /// The networks, mutably (to load a checkpoint).
    pub fn sac_mut(&mut self) -> &mut mm_sac::Sac {
        self.learner.sac_mut()
    }

    /// The experience store.
    pub fn store(&self) -> &Store {
        self.experience.store()
    }

    /// The store with the episodes in progress.
    pub fn experience(&self) -> &Experience {
        &self.experience
    }

    /// Transitions observed so far.
    pub fn observed(&self) -> u64 {
        self.experience.observed()
    }
}

impl Policy for SacAgent {
    fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        let observed = self.experience.observed();
        Ok(self.learner.act(obs, mode, observed, &mut self.rng, out)?)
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
        self.learner.q_values(obs, actions, out)
    }
}

impl Agent for SacAgent {
    fn observe(&mut self, transitions: &[Transition]) -> mm_core::Result<()> {
        self.experience
            .observe(transitions)
            .map_err(mm_core::Error::other)
    }

    fn update(&mut self, env_steps: u64) -> mm_core::Result<UpdateStats> {
        Ok(self
            .learner
            .update(&self.experience, env_steps, &mut self.rng)?)
    }
}

impl mm_core::Resumable for SacAgent {
    /// The learner, the store, the episodes in progress, the step count and
    /// the generator of warm-up actions and batches.
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        self.learner.save_state(&key(prefix, "sac"), state)?;
        self.experience.save_state(prefix, state)?;
        state.put_rng(&key(prefix, "rng"), &self.rng);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        self.learner.load_state(&key(prefix, "sac"), state)?;
        self.experience.load_state(prefix, state)?;
        self.rng = state.rng(&key(prefix, "rng"))?;
        Ok(())
    }
}
