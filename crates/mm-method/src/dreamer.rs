//! Dreamer V3 (baseline of the paper's Tables 1 and 2): the RSSM world
//! model learns from uniform replay windows of the store the agent owns,
//! and an actor and a critic learn purely in its imagination
//! (`mm_dreamer::ActorCritic`), from every posterior state of each
//! world-model batch; the agent acts with the actor on the filtered
//! belief. No SAC, no planner.

use std::path::Path;
use std::time::{Duration, Instant};

use mm_core::{ActMode, Agent, ObsBatch, Policy, Transition, UpdateStats};
use mm_dreamer::{ActorCritic, Rollouts};
use mm_replay::Experience;
use mm_rssm::{Actions, Belief, Filtered, ImaginationMode, WorldModel};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::slots::{
    Stream, begin_episodes, check_batch, check_slots, load_streams, previous_actions,
    record_actions, save_streams,
};

/// The world model's file in a checkpoint folder.
pub const WORLD_MODEL_FILE: &str = "rssm.safetensors";
/// The actor-critic's file in a checkpoint folder.
pub const ACTOR_CRITIC_FILE: &str = "dreamer.safetensors";

/// How the agent paces its learning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DreamerSettings {
    /// Windows per world-model batch.
    pub batch: usize,
    /// Learning steps (one world-model step, one imagination, one
    /// actor-critic update) per environment step after warm-up: the
    /// reference's train ratio over `batch * length` replayed steps.
    pub updates_per_step: f64,
    /// Environment steps of uniform random actions before any learning.
    pub warmup_steps: u64,
    /// Imagination starts per update at most (a uniform subset of the
    /// batch's posterior states); 0: every one, as the reference does.
    pub max_starts: usize,
}

/// Where the time of a run went.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DreamerTiming {
    /// Learning steps taken.
    pub updates: u64,
    /// Time in world-model training.
    pub wm_training: Duration,
    /// Time imagining and updating the actor and critic.
    pub behaviour: Duration,
    /// Time filtering beliefs while acting.
    pub filtering: Duration,
}

/// The Dreamer V3 agent.
#[derive(Debug)]
pub struct DreamerAgent {
    experience: Experience,
    wm: Filtered,
    ac: ActorCritic,
    settings: DreamerSettings,
    action_dim: usize,
    prev: Vec<f32>,
    stash: Stream,
    evaluating: bool,
    /// Warm-up actions and the actor's samples in the environment.
    act_rng: ChaCha8Rng,
    /// Window batches.
    window_rng: ChaCha8Rng,
    /// Imagination starts and the actor's samples in imagination.
    imag_rng: ChaCha8Rng,
    timing: DreamerTiming,
    features: Vec<f32>,
    /// The acting slots' previous actions.
    scratch: Vec<f32>,
    last_report: Option<mm_dreamer::UpdateReport>,
}

impl DreamerAgent {
    /// The agent for `slots` environment slots; every random choice from
    /// `seed`. The actor-critic must read the world model's features and
    /// act in its action space.
    pub fn new(
        experience: Experience,
        mut world_model: WorldModel,
        actor_critic: ActorCritic,
        settings: DreamerSettings,
        slots: usize,
        seed: u64,
    ) -> mm_core::Result<Self> {
        let wc = world_model.config();
        let ac = actor_critic.config();
        for (what, model, actor) in [
            ("actor-critic features", wc.feature_dim(), ac.feature_dim),
            ("actor-critic actions", wc.action_dim, ac.action_dim),
        ] {
            if model != actor {
                return Err(mm_core::Error::Shape {
                    what,
                    expected: model,
                    got: actor,
                });
            }
        }
        let action_dim = wc.action_dim;
        world_model.set_keep_posterior(true);
        let wm = Filtered::new(world_model, slots, ImaginationMode::Latent);
        let stash = Stream::like(&wm, action_dim);
        let rng = |k: u64| ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0xd3ea, k]));
        Ok(Self {
            experience,
            wm,
            ac: actor_critic,
            settings,
            action_dim,
            prev: vec![0.0; slots * action_dim],
            stash,
            evaluating: false,
            act_rng: rng(0),
            window_rng: rng(1),
            imag_rng: rng(2),
            timing: DreamerTiming::default(),
            features: Vec::new(),
            scratch: Vec::new(),
            last_report: None,
        })
    }

    /// The world model.
    pub fn world_model(&self) -> &WorldModel {
        &self.wm.model
    }

    /// The actor and critic.
    pub fn actor_critic(&self) -> &ActorCritic {
        &self.ac
    }

    /// The store, with the episodes in progress.
    pub fn experience(&self) -> &Experience {
        &self.experience
    }

    /// Where the time went so far.
    pub fn timing(&self) -> DreamerTiming {
        self.timing
    }

    /// Switches between the training and the evaluation stream of
    /// episodes (each keeps its own beliefs and previous actions).
    pub fn set_evaluating(&mut self, on: bool) {
        if on == self.evaluating {
            return;
        }
        self.stash.swap(&mut self.wm, &mut self.prev);
        self.evaluating = on;
    }

    /// Writes the world model's networks to `<dir>/rssm.safetensors` and
    /// the actor-critic's to `<dir>/dreamer.safetensors` (each
    /// atomically).
    pub fn save(&self, dir: &Path) -> mm_core::Result<()> {
        self.wm
            .model
            .save(&dir.join(WORLD_MODEL_FILE))
            .map_err(mm_core::Error::other)?;
        Ok(self.ac.save(&dir.join(ACTOR_CRITIC_FILE))?)
    }

    /// Loads the networks [`DreamerAgent::save`] wrote into `dir` (refused,
    /// naming the file and why, for a missing file or one of another kind
    /// or config). The beliefs start afresh.
    pub fn load(&mut self, dir: &Path) -> mm_core::Result<()> {
        self.wm
            .model
            .load(&dir.join(WORLD_MODEL_FILE))
            .map_err(mm_core::Error::other)?;
        self.ac.load(&dir.join(ACTOR_CRITIC_FILE))?;
        let slots = self.wm.belief.len;
        self.wm.belief = self.wm.model.initial_belief(slots);
        self.wm.starting = vec![true; slots];
        Ok(())
    }

    fn slot_check(&self, slots: &[usize]) -> mm_core::Result<()> {
        check_slots(slots, self.wm.belief.len)
    }

    /// One learning step: a world-model step on a window batch, then the
    /// actor and critic on rollouts imagined from its posterior states.
    fn learn(&mut self) -> mm_core::Result<(mm_rssm::TrainStats, mm_dreamer::UpdateReport)> {
        let t = Instant::now();
        let mut stats = self
            .wm
            .model
            .train_on(
                self.experience.store_mut(),
                self.settings.batch,
                &mut self.window_rng,
            )
            .map_err(mm_core::Error::other)?;
        self.timing.wm_training += t.elapsed();
        let t = Instant::now();
        let Some(mut starts) = stats.posterior.take() else {
            return Err(mm_core::Error::other(mm_rssm::Error::Config(
                "the world model reported no posterior states".into(),
            )));
        };
        let cap = self.settings.max_starts;
        if cap > 0 && starts.len > cap {
            starts = subset(&starts, cap, &mut self.imag_rng);
        }
        let horizon = self.ac.config().horizon;
        let ad = self.action_dim;
        let (ac, rng) = (&mut self.ac, &mut self.imag_rng);
        let mut policy = |feat: &[f32], out: &mut [f32]| -> mm_rssm::Result<()> {
            ac.act(feat, out.len() / ad, true, rng, out)
                .map_err(|e| mm_rssm::Error::BadInput(e.to_string()))
        };
        let imagined = self
            .wm
            .model
            .imagine(
                &starts,
                horizon,
                ImaginationMode::Latent,
                Actions::Features(&mut policy),
                false,
            )
            .map_err(mm_core::Error::other)?;
        let im = &imagined.imagination;
        let report = self.ac.update(&Rollouts {
            rows: im.batch,
            horizon,
            features: &imagined.features,
            actions: &im.actions,
            rewards: &im.rewards,
            conts: &im.continues,
        })?;
        self.timing.behaviour += t.elapsed();
        self.timing.updates += 1;
        Ok((stats, report))
    }
}

/// `count` rows of `belief` drawn uniformly without replacement (a partial
/// Fisher-Yates shuffle), in the order drawn.
fn subset(belief: &Belief, count: usize, rng: &mut ChaCha8Rng) -> Belief {
    let n = belief.len;
    let mut idx: Vec<usize> = (0..n).collect();
    let take = count.min(n);
    for i in 0..take {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    belief.select(&idx[..take])
}

impl Policy for DreamerAgent {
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
        self.slot_check(slots)?;
        check_batch(obs.len(), slots.len(), out.len(), ad)?;
        let warming_up =
            !self.evaluating && self.experience.observed() < self.settings.warmup_steps;
        if warming_up || self.wm.model.steps() == 0 {
            // Before the model has trained, uniform random commands (the
            // reference's random policy for its first steps).
            for v in out.iter_mut() {
                *v = self.act_rng.random_range(-1.0..=1.0);
            }
        } else {
            let t = Instant::now();
            previous_actions(&self.prev, slots, ad, &mut self.scratch);
            self.wm.observe_rows(slots, obs, &self.scratch)?;
            self.timing.filtering += t.elapsed();
            self.features = self.wm.features_of(slots)?;
            let sample = mode == ActMode::Stochastic;
            self.ac
                .act(&self.features, slots.len(), sample, &mut self.act_rng, out)?;
            for v in out.iter_mut() {
                *v = if v.is_finite() {
                    v.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
            }
        }
        record_actions(&mut self.prev, slots, out, ad);
        Ok(())
    }

    fn begin_episodes(&mut self, slots: &[usize]) -> mm_core::Result<()> {
        self.slot_check(slots)?;
        begin_episodes(&mut self.wm, &mut self.prev, slots, self.action_dim)
    }
}

impl Agent for DreamerAgent {
    fn observe(&mut self, transitions: &[Transition]) -> mm_core::Result<()> {
        self.experience
            .observe(transitions)
            .map_err(mm_core::Error::other)
    }

    fn update(&mut self, env_steps: u64) -> mm_core::Result<UpdateStats> {
        let past = env_steps.saturating_sub(self.settings.warmup_steps);
        let due = (past as f64 * self.settings.updates_per_step).floor() as u64;
        let mut stats = UpdateStats::new();
        let (mut done, mut wm_loss) = (0u32, 0.0f64);
        while self.wm.model.steps() < due && !self.experience.store().is_empty() {
            let (s, report) = self.learn()?;
            wm_loss += f64::from(s.loss);
            self.last_report = Some(report);
            done += 1;
        }
        if done > 0 {
            let n = f64::from(done);
            stats.push(("wm_updates", n));
            stats.push(("wm_loss", wm_loss / n));
            if let Some(r) = self.last_report {
                stats.extend([
                    ("policy_loss", f64::from(r.policy_loss)),
                    ("value_loss", f64::from(r.value_loss)),
                    ("imagined_return", f64::from(r.ret)),
                    ("value", f64::from(r.value)),
                    ("return_scale", f64::from(r.return_scale)),
                    ("entropy", f64::from(r.entropy)),
                ]);
            }
        }
        Ok(stats)
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Everything the agent carries between steps: the store, the world
/// model, the actor-critic, both streams' beliefs and previous actions,
/// its generators and the time spent so far.
impl mm_core::Resumable for DreamerAgent {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        self.experience.save_state(&key(prefix, "store"), state)?;
        self.wm.model.save_state(&key(prefix, "wm"), state)?;
        self.ac.save_state(&key(prefix, "ac"), state)?;
        save_streams(
            prefix,
            state,
            &self.wm,
            &self.prev,
            &self.stash,
            self.evaluating,
        );
        state.put_rng(&key(prefix, "act_rng"), &self.act_rng);
        state.put_rng(&key(prefix, "window_rng"), &self.window_rng);
        state.put_rng(&key(prefix, "imag_rng"), &self.imag_rng);
        let t = &self.timing;
        state.put(
            key(prefix, "timing"),
            Array::U64(vec![
                t.updates,
                nanos(t.wm_training),
                nanos(t.behaviour),
                nanos(t.filtering),
            ]),
        );
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{check_len, key};
        self.experience.load_state(&key(prefix, "store"), state)?;
        self.wm.model.load_state(&key(prefix, "wm"), state)?;
        self.ac.load_state(&key(prefix, "ac"), state)?;
        self.evaluating =
            load_streams(prefix, state, &mut self.wm, &mut self.prev, &mut self.stash)?;
        self.act_rng = state.rng(&key(prefix, "act_rng"))?;
        self.window_rng = state.rng(&key(prefix, "window_rng"))?;
        self.imag_rng = state.rng(&key(prefix, "imag_rng"))?;
        let timing_key = key(prefix, "timing");
        let t = state.u64s(&timing_key)?;
        check_len(&timing_key, t.len(), 4)?;
        self.timing = DreamerTiming {
            updates: t[0],
            wm_training: Duration::from_nanos(t[1]),
            behaviour: Duration::from_nanos(t[2]),
            filtering: Duration::from_nanos(t[3]),
        };
        self.last_report = None;
        Ok(())
    }
}
