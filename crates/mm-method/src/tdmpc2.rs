//! TD-MPC2 (baseline of the paper's Tables 1 and 2): the model of
//! `mm-tdmpc2` learns from uniform sub-trajectories of `horizon + 1`
//! observations of the store the agent owns, and the agent acts by MPPI in
//! its latent (`mm_planner::Mppi`), warm-started per environment slot from
//! the previous step's plan, or with the policy prior alone.
//!
//! Pacing as the reference's online trainer: uniform random actions for
//! the seed steps, then as many updates as seed steps at once (its
//! "pretraining on seed data"), then `updates_per_step` per step.

use std::time::{Duration, Instant};

use mm_core::{ActMode, Agent, ObsBatch, Policy, Transition, UpdateStats};
use mm_planner::{Mppi, MppiConfig, MppiOutcome};
use mm_replay::{Experience, WindowBatch};
use mm_tdmpc2::{Batch, LatentPlanner, TdMpc2};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::slots::{check_batch, check_slots};

/// The model's file in a checkpoint folder.
pub const MODEL_FILE: &str = "tdmpc2.safetensors";

/// How the agent paces its learning and acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdMpc2Settings {
    /// Sub-trajectories per update (the reference: 256).
    pub batch: usize,
    /// Updates per environment step after the seed steps (the reference: 1).
    pub updates_per_step: f64,
    /// Environment steps of uniform random actions before any learning
    /// (the reference: `max(1000, 5 * episode_length)`), followed by as
    /// many updates at once.
    pub seed_steps: u64,
    /// Plan with MPPI (the reference's `mpc: true`) or act with the policy
    /// prior.
    pub plan: bool,
    /// MPPI's settings (its horizon must be the model's).
    pub mppi: MppiConfig,
}

/// Where the time of a run went.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TdMpc2Timing {
    /// Updates taken.
    pub updates: u64,
    /// Time in updates (sampling included).
    pub training: Duration,
    /// Time planning (or running the policy) while acting.
    pub acting: Duration,
    /// Plans whose mean or action was not finite (the policy acted).
    pub not_finite: u64,
}

/// The TD-MPC2 agent.
#[derive(Debug)]
pub struct TdMpc2Agent {
    experience: Experience,
    model: TdMpc2,
    settings: TdMpc2Settings,
    mppi: Mppi,
    action_dim: usize,
    /// Per slot: the previous step's final MPPI mean and whether the next
    /// step is an episode's first; one set for training, one for evaluation.
    warm: Vec<f32>,
    first: Vec<bool>,
    stash: (Vec<f32>, Vec<bool>),
    evaluating: bool,
    act_rng: ChaCha8Rng,
    window_rng: ChaCha8Rng,
    windows: WindowBatch,
    maps: Vec<f32>,
    timing: TdMpc2Timing,
    last: Option<mm_tdmpc2::UpdateReport>,
    /// Networks loaded from a checkpoint ([`TdMpc2Agent::load`]): they act
    /// even though this agent has neither updated nor seen its seed steps.
    loaded: bool,
}

impl TdMpc2Agent {
    /// The agent for `slots` environment slots; every random choice from
    /// `seed`. The store must serve windows of the model's horizon.
    pub fn new(
        experience: Experience,
        model: TdMpc2,
        settings: TdMpc2Settings,
        slots: usize,
        seed: u64,
    ) -> mm_core::Result<Self> {
        let c = model.config();
        let window = experience.store().config().windows.map(|w| w.length);
        if window != Some(c.horizon) {
            return Err(mm_tdmpc2::Error::Config(format!(
                "the store serves windows of {window:?} steps, the model's horizon is {}",
                c.horizon
            ))
            .into());
        }
        if settings.mppi.horizon != c.horizon {
            return Err(mm_tdmpc2::Error::Config(format!(
                "MPPI's horizon {} differs from the model's {}",
                settings.mppi.horizon, c.horizon
            ))
            .into());
        }
        if settings.batch == 0
            || !(settings.updates_per_step.is_finite() && settings.updates_per_step >= 0.0)
        {
            return Err(mm_tdmpc2::Error::Config(
                "batch must be positive and updates_per_step finite and non-negative".into(),
            )
            .into());
        }
        let action_dim = c.action_dim;
        let mppi = Mppi::new(settings.mppi, action_dim).map_err(mm_core::Error::other)?;
        let rng = |k: u64| ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0x7d4c, k]));
        let warm_len = slots * c.horizon * action_dim;
        Ok(Self {
            experience,
            model,
            settings,
            mppi,
            action_dim,
            warm: vec![0.0; warm_len],
            first: vec![true; slots],
            stash: (vec![0.0; warm_len], vec![true; slots]),
            evaluating: false,
            act_rng: rng(0),
            window_rng: rng(1),
            windows: WindowBatch::default(),
            maps: Vec::new(),
            timing: TdMpc2Timing::default(),
            last: None,
            loaded: false,
        })
    }

    /// The model.
    pub fn model(&self) -> &TdMpc2 {
        &self.model
    }

    /// The store.
    pub fn experience(&self) -> &Experience {
        &self.experience
    }

    /// Where the time went so far.
    pub fn timing(&self) -> TdMpc2Timing {
        TdMpc2Timing {
            updates: self.model.updates(),
            ..self.timing
        }
    }

    /// Switches between the training and the evaluation stream of
    /// episodes (each keeps its own warm starts).
    pub fn set_evaluating(&mut self, on: bool) {
        if on != self.evaluating {
            std::mem::swap(&mut self.warm, &mut self.stash.0);
            std::mem::swap(&mut self.first, &mut self.stash.1);
            self.evaluating = on;
        }
    }

    /// Writes the model to `<dir>/tdmpc2.safetensors` (atomically).
    pub fn save(&self, dir: &std::path::Path) -> mm_core::Result<()> {
        Ok(self.model.save(&dir.join(MODEL_FILE))?)
    }

    /// Loads what [`TdMpc2Agent::save`] wrote into `dir` (refused, naming
    /// the file and why, for a missing file or one of another kind or
    /// config). The warm starts begin afresh, and the loaded networks act
    /// from the first step (no random seed steps).
    pub fn load(&mut self, dir: &std::path::Path) -> mm_core::Result<()> {
        self.model.load(&dir.join(MODEL_FILE))?;
        self.first.fill(true);
        self.stash.1.fill(true);
        self.loaded = true;
        Ok(())
    }

    fn learn(&mut self) -> mm_core::Result<mm_tdmpc2::UpdateReport> {
        let store = self.experience.store();
        store
            .sample_windows(self.settings.batch, &mut self.window_rng, &mut self.windows)
            .map_err(mm_core::Error::other)?;
        let w = &self.windows;
        w.unpack_maps(&mut self.maps);
        let report = self.model.update(&Batch {
            batch: w.batch,
            maps: &self.maps,
            states: &w.states,
            actions: &w.actions,
            rewards: &w.rewards,
            terminals: &w.terminals,
            valid: &w.valid,
        })?;
        Ok(report)
    }
}

impl Policy for TdMpc2Agent {
    fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        let slots: Vec<usize> = (0..obs.len()).collect();
        self.act_slots(obs, &slots, mode, out)
    }

    fn act_slots(
        &mut self,
        obs: &ObsBatch,
        slots: &[usize],
        mode: ActMode,
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let ad = self.action_dim;
        check_slots(slots, self.first.len())?;
        check_batch(obs.len(), slots.len(), out.len(), ad)?;
        let seeding = !self.evaluating && self.experience.observed() < self.settings.seed_steps;
        if !self.loaded && (seeding || self.model.updates() == 0) {
            TdMpc2::random_action(&mut self.act_rng, out);
        } else {
            let t = Instant::now();
            let z = self.model.encode(&obs.maps, &obs.states, obs.len())?;
            let explore = mode == ActMode::Stochastic;
            let l = self.model.config().latent_dim;
            let h = self.model.config().horizon;
            if self.settings.plan {
                for (i, &slot) in slots.iter().enumerate() {
                    let zi = &z[i * l..(i + 1) * l];
                    // The model's draws (policy samples, value members) from
                    // a generator of their own, seeded from the acting one.
                    let mut plan_rng = ChaCha8Rng::seed_from_u64(self.act_rng.random());
                    let warm = &mut self.warm[slot * h * ad..(slot + 1) * h * ad];
                    let action = &mut out[i * ad..(i + 1) * ad];
                    let outcome = {
                        let mut planner =
                            LatentPlanner::new(&self.model, zi.to_vec(), &mut plan_rng)?;
                        self.mppi
                            .plan(
                                &mut planner,
                                warm,
                                self.first[slot],
                                explore,
                                &mut self.act_rng,
                                action,
                            )
                            .map_err(mm_core::Error::other)?
                    };
                    if outcome == MppiOutcome::NotFinite {
                        self.timing.not_finite += 1;
                        let a = self.model.policy_actions(zi, 1, None)?;
                        action.copy_from_slice(&a);
                        warm.fill(0.0);
                    }
                    self.first[slot] = false;
                }
            } else {
                let rng = explore.then_some(&mut self.act_rng);
                let a = self.model.policy_actions(&z, obs.len(), rng)?;
                out.copy_from_slice(&a);
            }
            for v in out.iter_mut() {
                *v = if v.is_finite() {
                    v.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
            }
            self.timing.acting += t.elapsed();
        }
        Ok(())
    }

    fn begin_episodes(&mut self, slots: &[usize]) -> mm_core::Result<()> {
        check_slots(slots, self.first.len())?;
        for &s in slots {
            self.first[s] = true;
        }
        Ok(())
    }
}

impl Agent for TdMpc2Agent {
    fn observe(&mut self, transitions: &[Transition]) -> mm_core::Result<()> {
        self.experience
            .observe(transitions)
            .map_err(mm_core::Error::other)
    }

    fn update(&mut self, env_steps: u64) -> mm_core::Result<UpdateStats> {
        let seed = self.settings.seed_steps;
        let mut stats = UpdateStats::new();
        if env_steps < seed || self.experience.store().is_empty() {
            return Ok(stats);
        }
        let past = env_steps - seed;
        let due = seed + (past as f64 * self.settings.updates_per_step).floor() as u64;
        let t = Instant::now();
        let mut done = 0u32;
        while self.model.updates() < due {
            self.last = Some(self.learn()?);
            done += 1;
        }
        self.timing.training += t.elapsed();
        if let (true, Some(r)) = (done > 0, self.last) {
            stats.extend([
                ("updates", f64::from(done)),
                ("model_loss", f64::from(r.model_loss)),
                ("consistency", f64::from(r.consistency)),
                ("reward_loss", f64::from(r.reward_loss)),
                ("value_loss", f64::from(r.value_loss)),
                ("termination_loss", f64::from(r.termination_loss)),
                ("pi_loss", f64::from(r.pi_loss)),
                ("td_target", f64::from(r.td_target)),
                ("value_scale", f64::from(r.scale)),
            ]);
        }
        Ok(stats)
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// The store, the model, the warm starts of both streams, the generators
/// and the timing: a resumed agent continues exactly.
impl mm_core::Resumable for TdMpc2Agent {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        self.experience.save_state(&key(prefix, "store"), state)?;
        self.model.save_state(&key(prefix, "model"), state)?;
        state.put(key(prefix, "warm"), Array::F32(self.warm.clone()));
        state.put_bools(key(prefix, "first"), &self.first);
        state.put(key(prefix, "stash_warm"), Array::F32(self.stash.0.clone()));
        state.put_bools(key(prefix, "stash_first"), &self.stash.1);
        state.put_bools(key(prefix, "evaluating"), &[self.evaluating]);
        state.put_rng(&key(prefix, "act_rng"), &self.act_rng);
        state.put_rng(&key(prefix, "window_rng"), &self.window_rng);
        let t = &self.timing;
        state.put(
            key(prefix, "timing"),
            Array::U64(vec![nanos(t.training), nanos(t.acting), t.not_finite]),
        );
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{check_len, key};
        self.experience.load_state(&key(prefix, "store"), state)?;
        self.model.load_state(&key(prefix, "model"), state)?;
        state.copy_f32s(&key(prefix, "warm"), &mut self.warm)?;
        state.copy_f32s(&key(prefix, "stash_warm"), &mut self.stash.0)?;
        for (name, flags) in [
            ("first", &mut self.first),
            ("stash_first", &mut self.stash.1),
        ] {
            let k = key(prefix, name);
            let got = state.bools(&k)?;
            check_len(&k, got.len(), flags.len())?;
            *flags = got;
        }
        let k = key(prefix, "evaluating");
        let e = state.bools(&k)?;
        check_len(&k, e.len(), 1)?;
        self.evaluating = e[0];
        self.act_rng = state.rng(&key(prefix, "act_rng"))?;
        self.window_rng = state.rng(&key(prefix, "window_rng"))?;
        let k = key(prefix, "timing");
        let t = state.u64s(&k)?;
        check_len(&k, t.len(), 3)?;
        self.timing = TdMpc2Timing {
            updates: 0,
            training: Duration::from_nanos(t[0]),
            acting: Duration::from_nanos(t[1]),
            not_finite: t[2],
        };
        self.last = None;
        Ok(())
    }
}
