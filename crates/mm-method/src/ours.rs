//! The paper's method (`ours`): SAC and the RSSM learn in the same process
//! from one store that the agent owns (SAC's transitions, the world
//! model's AES or uniform windows, section 4.1; each learner is lent the
//! store for its updates), and CEM model-predictive forward planning (MPFP,
//! section 4.2) chooses the executed action in training and in evaluation.
//! The ablations of Table 4 are switches of the same agent.

use std::path::Path;
use std::time::{Duration, Instant};

use mm_core::{ActMode, Agent, ObsBatch, Policy, Transition, UpdateStats};
use mm_planner::{Cem, HorizonSchedule, PlanOutcome};
use mm_replay::Experience;
use mm_rssm::{Filtered, WorldModel};
use mm_sac::SacLearner;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::slots::{
    Stream, begin_episodes, check_batch, check_slots, load_streams, previous_actions,
    record_actions, save_streams,
};

/// What acts on the training steps drawn to plan
/// ([`OursSettings::train_plan_fraction`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlannedSteps {
    /// CEM through the world model (the paper's MPFP in training).
    #[default]
    Plan,
    /// The actor's deterministic action (the mode of its distribution), no
    /// search: a control for what planning in training adds beyond acting
    /// with less noise than the actor's sample (a plan executes the mean
    /// of its elites). The world model still filters and trains.
    ActorMean,
}

/// When the agent plans and how the world model keeps pace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OursSettings {
    /// Plan while training (`planner.train`).
    pub plan_train: bool,
    /// Plan while evaluating (`planner.eval`).
    pub plan_eval: bool,
    /// Share of training vector steps that plan.
    pub train_plan_fraction: f32,
    /// What acts on those steps: the planner, or the control.
    pub planned_steps: PlannedSteps,
    /// Horizon over training.
    pub schedule: HorizonSchedule,
    /// Horizon in evaluation.
    pub horizon_eval: usize,
    /// Windows per world-model step.
    pub rssm_batch: usize,
    /// World-model steps per environment step after warm-up.
    pub rssm_updates_per_step: f64,
    /// Environment steps before any learning (SAC's warm-up).
    pub warmup_steps: u64,
    /// How imagined steps get their latent (paper equation 7's decode and
    /// re-encode, or Dreamer's prior).
    pub imagination: mm_rssm::ImaginationMode,
    /// Evaluation episodes plan with noise of their own, drawn afresh from
    /// the run's seed at the start of every evaluation (`planner.own_eval_noise`):
    /// evaluating then never moves the training's plans, and evaluating a
    /// run's saved networks replays its final evaluation. Off, they draw on
    /// the training's stream.
    pub own_eval_noise: bool,
}

/// Where the time of a run went (wall clock, since the agent was made).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timing {
    /// Planning calls (one per environment and step that planned).
    pub plans: u64,
    /// Time in planning calls while training.
    pub planning_train: Duration,
    /// Time in planning calls while evaluating.
    pub planning_eval: Duration,
    /// Time filtering beliefs (both phases).
    pub filtering: Duration,
    /// World-model training steps.
    pub wm_steps: u64,
    /// Time in world-model training.
    pub wm_training: Duration,
    /// Planning calls whose imagined returns were not finite, where the
    /// actor acted instead ([`mm_planner::PlanOutcome::NotFinite`]).
    pub plan_fallbacks: u64,
    /// Planning calls whose elites did not clear the trust margin over the
    /// actor's own sequence, where the actor's action was executed
    /// ([`mm_planner::PlanOutcome::Declined`]).
    pub plan_declines: u64,
    /// Training steps drawn to plan on which the actor's mode acted
    /// instead ([`PlannedSteps::ActorMean`]), one per environment.
    pub stand_ins: u64,
    /// Time learning the behaviour in imagination (Dreamer's actor and
    /// critic; zero for the other methods).
    pub behaviour_training: Duration,
}

/// A view of the last planning call ([`OursAgent::last_plan`]).
#[derive(Debug, Clone, Copy)]
pub struct LastPlan<'a> {
    /// The final iteration's candidates, `[candidates, horizon * action_dim]`.
    pub candidates: &'a [f32],
    /// Their imagined returns (equation 8).
    pub scores: &'a [f32],
    /// The actor's sequence the search started from.
    pub actor_sequence: &'a [f32],
    /// The final mean sequence (its first action is the plan's).
    pub final_mean: &'a [f32],
    /// The elites' mean imagined return over the actor's sequence's
    /// ([`Cem::imagined_advantage`], what a trust margin compares).
    pub imagined_advantage: Option<f32>,
}

/// SAC + RSSM + MPFP. Training and evaluation keep separate beliefs, so an
/// evaluation in the middle of training leaves the training environments'
/// filters as they were ([`OursAgent::set_evaluating`]).
#[derive(Debug)]
pub struct OursAgent {
    /// The one store, with the episodes in progress.
    experience: Experience,
    sac: SacLearner,
    /// SAC's warm-up actions and batches (the generator the N^2M^2 agent
    /// draws them from, for the same seed).
    sac_rng: ChaCha8Rng,
    wm: Filtered,
    cem: Cem,
    settings: OursSettings,
    action_dim: usize,
    /// The previous action of each slot of the stream in use.
    prev: Vec<f32>,
    /// The stream not in use.
    stash: Stream,
    evaluating: bool,
    env_steps: u64,
    plan_rng: ChaCha8Rng,
    window_rng: ChaCha8Rng,
    /// The seed of every evaluation's own planning noise.
    eval_noise_seed: u64,
    timing: Timing,
    scratch: Vec<f32>,
}

impl OursAgent {
    /// The agent for `slots` environment slots (the larger of the training
    /// and evaluation vectors), every random choice derived from `seed`.
    pub fn new(
        sac: SacLearner,
        experience: Experience,
        world_model: WorldModel,
        cem: Cem,
        settings: OursSettings,
        slots: usize,
        seed: u64,
    ) -> Self {
        let action_dim = world_model.config().action_dim;
        let wm = Filtered::new(world_model, slots, settings.imagination);
        let stash = Stream::like(&wm, action_dim);
        Self {
            experience,
            sac,
            sac_rng: ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[2])),
            wm,
            cem,
            settings,
            action_dim,
            prev: vec![0.0; slots * action_dim],
            stash,
            evaluating: false,
            env_steps: 0,
            plan_rng: ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0x91a7])),
            window_rng: ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0x3d0c])),
            eval_noise_seed: mm_core::derive_seed(seed, &[0xe7a1]),
            timing: Timing::default(),
            scratch: Vec::new(),
        }
    }

    /// SAC (actor and critics).
    pub fn sac(&self) -> &SacLearner {
        &self.sac
    }

    /// SAC, mutably (its actor and critics value real rollouts in the
    /// planner's diagnostics).
    pub fn sac_mut(&mut self) -> &mut SacLearner {
        &mut self.sac
    }

    /// The last planning call's search: its final iteration's candidate
    /// sequences and their imagined returns, the actor's sequence it
    /// started from and the final mean (each sequence `[horizon,
    /// action_dim]`; empty before the first plan).
    pub fn last_plan(&self) -> LastPlan<'_> {
        let (candidates, scores) = self.cem.last_candidates();
        LastPlan {
            candidates,
            scores,
            actor_sequence: self.cem.actor_sequence(),
            final_mean: self.cem.last_mean(),
            imagined_advantage: self.cem.imagined_advantage(),
        }
    }

    /// The store both learners sample from, with the episodes in progress.
    pub fn experience(&self) -> &Experience {
        &self.experience
    }

    /// Demonstrations for SAC's batches ([`Experience::set_demonstrations`];
    /// the world model trains on the agent's own windows only).
    pub fn set_demonstrations(&mut self, demos: mm_replay::Store) -> mm_core::Result<()> {
        self.experience
            .set_demonstrations(demos)
            .map_err(mm_core::Error::other)
    }

    /// The world model.
    pub fn world_model(&self) -> &WorldModel {
        &self.wm.model
    }

    /// Where the time went so far.
    pub fn timing(&self) -> Timing {
        self.timing
    }

    /// Switches between the training and the evaluation stream of episodes
    /// (each keeps its own beliefs); planning follows `planner.eval` while
    /// evaluating and `planner.train` otherwise. With
    /// [`OursSettings::own_eval_noise`] each switch to evaluating restarts
    /// the evaluation's noise (the planner's samples and the world model's
    /// latent samples) from its seed, and the switch back resumes the
    /// training's where it was.
    pub fn set_evaluating(&mut self, on: bool) {
        if on == self.evaluating {
            return;
        }
        self.stash.swap(&mut self.wm, &mut self.prev);
        self.evaluating = on;
        if self.settings.own_eval_noise {
            if on {
                self.cem.fork(self.eval_noise_seed);
                self.wm
                    .model
                    .fork_noise(mm_core::derive_seed(self.eval_noise_seed, &[1]));
            } else {
                self.cem.rejoin();
                self.wm.model.rejoin_noise();
            }
        }
    }

    /// Whether evaluation episodes plan from now on (`planner.eval` at
    /// construction): the seed loop turns it off for the validation
    /// episodes of `planner.validate = false` and back on for the final
    /// evaluation. Training is untouched.
    pub fn set_plan_eval(&mut self, on: bool) {
        self.settings.plan_eval = on;
    }

    /// Writes SAC's networks to `<dir>/sac.safetensors` and the world
    /// model's to `<dir>/rssm.safetensors` (each atomically).
    pub fn save(&self, dir: &Path) -> mm_core::Result<()> {
        self.sac.sac().save(&dir.join("sac.safetensors"))?;
        self.wm
            .model
            .save(&dir.join("rssm.safetensors"))
            .map_err(mm_core::Error::other)
    }

    /// Loads the networks [`OursAgent::save`] wrote into `dir` (refused,
    /// naming the file and why, for a missing file or one of another kind
    /// or config). The beliefs start afresh.
    pub fn load(&mut self, dir: &Path) -> mm_core::Result<()> {
        self.sac.sac_mut().load(&dir.join("sac.safetensors"))?;
        self.wm
            .model
            .load(&dir.join("rssm.safetensors"))
            .map_err(mm_core::Error::other)?;
        let slots = self.wm.belief.len;
        self.wm.belief = self.wm.model.initial_belief(slots);
        self.wm.starting = vec![true; slots];
        Ok(())
    }

    fn slot_check(&self, slots: &[usize]) -> mm_core::Result<()> {
        check_slots(slots, self.wm.belief.len)
    }

    /// Whether this phase uses the world model at all (then every step is
    /// filtered, planned or not).
    fn phase_plans(&self) -> bool {
        if self.evaluating {
            self.settings.plan_eval
        } else {
            self.settings.plan_train
        }
    }
}

impl Policy for OursAgent {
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
        // The model is worth filtering (and planning with) once it has
        // trained; before that the actor acts alone.
        let model_ready = self.wm.model.steps() > 0;
        let plan = model_ready
            && self.phase_plans()
            && (self.evaluating
                || (self.experience.observed() >= self.settings.warmup_steps
                    && self.plan_rng.random::<f32>() < self.settings.train_plan_fraction));
        if model_ready && self.phase_plans() {
            let t = Instant::now();
            previous_actions(&self.prev, slots, ad, &mut self.scratch);
            self.wm.observe_rows(slots, obs, &self.scratch)?;
            self.timing.filtering += t.elapsed();
        }
        // The control: the drawn training steps act with the actor's mode.
        let stand_in =
            plan && !self.evaluating && self.settings.planned_steps == PlannedSteps::ActorMean;
        if plan && !stand_in {
            let horizon = if self.evaluating {
                self.settings.horizon_eval
            } else {
                self.settings.schedule.at(self.env_steps)
            };
            let t = Instant::now();
            let outcomes = if self.cem.config().batch_envs {
                self.cem
                    .plan_envs(&mut self.wm, self.sac.sac_mut(), slots, obs, horizon, out)
                    .map_err(mm_core::Error::other)?
            } else {
                let mut real = ObsBatch::with_capacity(obs.spec(), 1);
                let mut outcomes = Vec::with_capacity(slots.len());
                for (i, &s) in slots.iter().enumerate() {
                    real.clear();
                    real.push(&obs.get(i))?;
                    outcomes.push(
                        self.cem
                            .plan_env(
                                &mut self.wm,
                                self.sac.sac_mut(),
                                s,
                                &real,
                                horizon,
                                &mut out[i * ad..(i + 1) * ad],
                            )
                            .map_err(mm_core::Error::other)?,
                    );
                }
                outcomes
            };
            let mut real = ObsBatch::with_capacity(obs.spec(), 1);
            for (i, outcome) in outcomes.into_iter().enumerate() {
                match outcome {
                    PlanOutcome::Planned => {}
                    PlanOutcome::Declined => self.timing.plan_declines += 1,
                    PlanOutcome::NotFinite => {
                        // A diverged model never drives the robot: the
                        // actor acts on the real observation, and the
                        // event counts.
                        let observed = self.experience.observed();
                        real.clear();
                        real.push(&obs.get(i))?;
                        self.sac
                            .act(
                                &real,
                                mode,
                                observed,
                                &mut self.sac_rng,
                                &mut out[i * ad..(i + 1) * ad],
                            )
                            .map_err(mm_core::Error::other)?;
                        self.timing.plan_fallbacks += 1;
                    }
                }
            }
            self.timing.plans += slots.len() as u64;
            let spent = t.elapsed();
            if self.evaluating {
                self.timing.planning_eval += spent;
            } else {
                self.timing.planning_train += spent;
            }
        } else {
            let mode = if stand_in {
                self.timing.stand_ins += slots.len() as u64;
                ActMode::Deterministic
            } else {
                mode
            };
            let observed = self.experience.observed();
            self.sac
                .act(obs, mode, observed, &mut self.sac_rng, out)
                .map_err(mm_core::Error::other)?;
        }
        record_actions(&mut self.prev, slots, out, ad);
        Ok(())
    }

    fn begin_episodes(&mut self, slots: &[usize]) -> mm_core::Result<()> {
        self.slot_check(slots)?;
        begin_episodes(&mut self.wm, &mut self.prev, slots, self.action_dim)
    }
}

impl Agent for OursAgent {
    fn observe(&mut self, transitions: &[Transition]) -> mm_core::Result<()> {
        self.experience
            .observe(transitions)
            .map_err(mm_core::Error::other)
    }

    fn update(&mut self, env_steps: u64) -> mm_core::Result<UpdateStats> {
        self.env_steps = env_steps;
        let mut stats = self
            .sac
            .update(&self.experience, env_steps, &mut self.sac_rng)
            .map_err(mm_core::Error::other)?;
        let past = env_steps.saturating_sub(self.settings.warmup_steps);
        let due = (past as f64 * self.settings.rssm_updates_per_step).floor() as u64;
        let t = Instant::now();
        let (mut done, mut loss, mut map, mut kl) = (0u32, 0.0f64, 0.0f64, 0.0f64);
        while self.wm.model.steps() < due && !self.experience.store().is_empty() {
            let s = self
                .wm
                .model
                .train_on(
                    self.experience.store_mut(),
                    self.settings.rssm_batch,
                    &mut self.window_rng,
                )
                .map_err(mm_core::Error::other)?;
            loss += f64::from(s.loss);
            map += f64::from(s.map);
            kl += f64::from(s.kl);
            done += 1;
        }
        if done > 0 {
            self.timing.wm_steps += u64::from(done);
            self.timing.wm_training += t.elapsed();
            let n = f64::from(done);
            stats.extend([
                ("wm_updates", n),
                ("wm_loss", loss / n),
                ("wm_map", map / n),
                ("wm_kl", kl / n),
            ]);
            // What the model's windows hold (AES against uniform windows):
            // the share of held transitions it can see, and how often a
            // drawn window holds its episode's end and a terminal one.
            // Beside them, uniform windows' figures on the same store.
            let store = self.experience.store();
            if let (Some(c), Some(u)) = (store.window_coverage(), store.uniform_window_coverage()) {
                stats.extend([
                    ("wm_cover", c.transitions),
                    ("wm_ends", c.ends),
                    ("wm_terminals", c.terminals),
                    ("wm_ends_uniform", u.ends),
                    ("wm_terminals_uniform", u.terminals),
                ]);
            }
        }
        Ok(stats)
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Everything the agent carries between steps: SAC, the store, the
/// world model, the planner's generator, both streams' beliefs and last
/// actions, the counters and generators of this agent, and the time spent
/// so far.
impl mm_core::Resumable for OursAgent {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        // The keys of the N^2M^2 agent under "sac" (its networks, its store,
        // its generator), so that the two agents' states read alike.
        let sac = key(prefix, "sac");
        self.sac.save_state(&key(&sac, "sac"), state)?;
        self.experience.save_state(&sac, state)?;
        state.put_rng(&key(&sac, "rng"), &self.sac_rng);
        self.wm.model.save_state(&key(prefix, "wm"), state)?;
        self.cem.save_state(&key(prefix, "cem"), state)?;
        save_streams(
            prefix,
            state,
            &self.wm,
            &self.prev,
            &self.stash,
            self.evaluating,
        );
        state.put_u64(key(prefix, "env_steps"), self.env_steps);
        state.put_rng(&key(prefix, "plan_rng"), &self.plan_rng);
        state.put_rng(&key(prefix, "window_rng"), &self.window_rng);
        let t = &self.timing;
        state.put(
            key(prefix, "timing"),
            Array::U64(vec![
                t.plans,
                nanos(t.planning_train),
                nanos(t.planning_eval),
                nanos(t.filtering),
                t.wm_steps,
                nanos(t.wm_training),
                t.plan_fallbacks,
                t.plan_declines,
                t.stand_ins,
            ]),
        );
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{check_len, key};
        let sac = key(prefix, "sac");
        self.sac.load_state(&key(&sac, "sac"), state)?;
        self.experience.load_state(&sac, state)?;
        self.sac_rng = state.rng(&key(&sac, "rng"))?;
        self.wm.model.load_state(&key(prefix, "wm"), state)?;
        self.cem.load_state(&key(prefix, "cem"), state)?;
        self.evaluating =
            load_streams(prefix, state, &mut self.wm, &mut self.prev, &mut self.stash)?;
        self.env_steps = state.u64(&key(prefix, "env_steps"))?;
        self.plan_rng = state.rng(&key(prefix, "plan_rng"))?;
        self.window_rng = state.rng(&key(prefix, "window_rng"))?;
        let timing_key = key(prefix, "timing");
        let mut t = state.u64s(&timing_key)?.to_vec();
        // Resume files from before `plan_fallbacks` hold six counters, from
        // before `plan_declines` seven, from before `stand_ins` eight.
        while (6..9).contains(&t.len()) {
            t.push(0);
        }
        check_len(&timing_key, t.len(), 9)?;
        self.timing = Timing {
            plans: t[0],
            planning_train: Duration::from_nanos(t[1]),
            planning_eval: Duration::from_nanos(t[2]),
            filtering: Duration::from_nanos(t[3]),
            wm_steps: t[4],
            wm_training: Duration::from_nanos(t[5]),
            plan_fallbacks: t[6],
            plan_declines: t[7],
            stand_ins: t[8],
            behaviour_training: Duration::ZERO,
        };
        Ok(())
    }
}
