//! Model-predictive forward planning (paper section 4.2, equations 7-8):
//! the cross-entropy method over action sequences, imagined by a world
//! model, proposed by an actor, closed at the horizon by a critic.
//!
//! For each environment, every step:
//! 1. the actor seeds a Gaussian over `H`-step action sequences
//!    ([`CemConfig::init`]): by default its mean and spread on the real
//!    observation `o_t` for the first step, and on the imagined
//!    observations of its own rollout through the world model for the
//!    later ones (equation 7);
//! 2. `L` candidates are drawn (clipped to `[-1, 1]`; candidate 0 is the
//!    actor's own sequence when [`CemConfig::actor_candidate`] is on),
//!    imagined, and scored by `sum_k gamma^k c_k r_k + gamma^H c_H Q(o_H,
//!    pi(o_H))` (equation 8, with `c_k` the product of predicted
//!    continuation probabilities up to step `k`, so that an imagined
//!    episode end stops the sum);
//! 3. the mean and standard deviation are refitted to the top `K` elites
//!    (the standard deviation clamped to `[min_std, max_std]`); steps 2-3
//!    repeat for [`CemConfig::iterations`];
//! 4. the first action of the final mean is executed, unless a trust
//!    margin is set and the elites' imagined returns do not clear the
//!    actor's sequence's by it ([`PlanOutcome::Declined`]: the actor's
//!    first action is executed).
//!
//! A candidate whose imagined return is not finite (a diverged model) is
//! never an elite; when no candidate of an iteration has a finite return,
//! or the final mean is not finite, the plan reports
//! [`PlanOutcome::NotFinite`] and leaves the action to the caller (the
//! method acts with its actor and counts the event).
//!
//! [`mppi`] is TD-MPC2's planner beside it, over a model that scores
//! action sequences ([`SequenceValue`]).
//!
//! [`HorizonSchedule`] is the paper's linear horizon from 1 to 8 over the
//! training budget. All randomness comes from the seed given to
//! [`Cem::new`]: a plan is a function of the seed, the models and the
//! observation.

pub mod mppi;
pub mod toy;

pub use mppi::{Mppi, MppiConfig, MppiOutcome, SequenceValue};

use mm_core::{ActMode, ActionDistribution, Imagination, ObsBatch, Policy, QFunction, WorldModel};
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A planner setting is out of range.
    #[error("planner config: {0}")]
    Config(String),
    /// The world model, the actor or the critic failed.
    #[error(transparent)]
    Model(#[from] mm_core::Error),
    /// An input has the wrong shape.
    #[error("planner: {what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Where the search distribution starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Init {
    /// The paper's reading (section 4.2, "initialized from the actor based
    /// on observation `o_t`"): the first step's mean and spread are the
    /// actor's distribution on the real observation; later steps take the
    /// actor's mean and spread on the imagined observations of its own
    /// rollout through the model (the first imagined step driven by the
    /// real observation's mean action). Spreads clamped to `[min_std,
    /// max_std]`.
    #[default]
    Actor,
    /// The actor's deterministic rollout through the model from the
    /// belief (its first action chosen on the decoded belief, not the real
    /// observation) as the mean, `max_std` as every step's spread: the
    /// search explores the whole action range around the proposal.
    Rollout,
}

/// CEM settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CemConfig {
    /// Candidate sequences per iteration, `L` (paper: 50).
    pub candidates: usize,
    /// Elites refitted to, `K` (paper: 10).
    pub elites: usize,
    /// Sample-score-refit iterations (the paper does not say; 6).
    pub iterations: usize,
    /// Lower bound of the sampling standard deviation (keeps exploring).
    pub min_std: f32,
    /// Upper bound of the standard deviation (and every step's initial
    /// value under [`Init::Rollout`]).
    pub max_std: f32,
    /// Discount of the imagined rewards and the horizon value (paper: 0.99).
    pub gamma: f32,
    /// Where the search starts.
    pub init: Init,
    /// The actor's own sequence (the initial mean) is candidate 0 of every
    /// iteration (TD-MPC's policy samples, one of them): the search can
    /// always keep the actor's proposal, and its imagined return is the
    /// reference [`CemConfig::trust_margin`] compares with.
    pub actor_candidate: bool,
    /// When the imagined returns are trusted: with `Some(m)`, the plan is
    /// executed only if the last iteration's elites score on average at
    /// least `m` above the actor's sequence (needs `actor_candidate`);
    /// otherwise the actor's first action is ([`PlanOutcome::Declined`]).
    /// `None`: always the plan.
    pub trust_margin: Option<f32>,
    /// [`Cem::plan_envs`]: the environments of a vector searched side by
    /// side, their candidates imagined, acted on and valued in one batch
    /// (products `envs` times taller than one environment's). Off: one
    /// environment after another ([`Cem::plan_env`]).
    pub batch_envs: bool,
}

impl Default for CemConfig {
    fn default() -> Self {
        Self {
            candidates: 50,
            elites: 10,
            iterations: 6,
            min_std: 0.05,
            max_std: 1.0,
            gamma: 0.99,
            init: Init::Actor,
            actor_candidate: true,
            trust_margin: None,
            batch_envs: false,
        }
    }
}

impl CemConfig {
    /// Checks the settings, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.candidates == 0 {
            return bad("candidates (L) must be at least 1".into());
        }
        if self.elites == 0 || self.elites > self.candidates {
            return bad(format!(
                "elites (K = {}) must lie in 1..=candidates (L = {})",
                self.elites, self.candidates
            ));
        }
        if self.iterations == 0 {
            return bad("iterations must be at least 1".into());
        }
        if !(self.min_std.is_finite() && self.min_std > 0.0) {
            return bad(format!("min_std = {} must be positive", self.min_std));
        }
        if !(self.max_std.is_finite() && self.max_std >= self.min_std) {
            return bad(format!(
                "max_std = {} must be finite and at least min_std = {}",
                self.max_std, self.min_std
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("gamma = {} must lie in [0, 1]", self.gamma));
        }
        if let Some(m) = self.trust_margin {
            if !m.is_finite() {
                return bad(format!("trust_margin = {m} must be finite"));
            }
            if !self.actor_candidate {
                return bad(
                    "trust_margin compares with the actor's sequence: it needs actor_candidate = true"
                        .into(),
                );
            }
        }
        Ok(())
    }
}

/// The planning horizon over training: linear from `start` to `end` over
/// `steps` environment steps (paper: 1 to 8 over the training budget), then
/// `end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HorizonSchedule {
    /// Horizon at step 0.
    pub start: usize,
    /// Horizon from `steps` on.
    pub end: usize,
    /// Steps over which it grows.
    pub steps: u64,
}

impl HorizonSchedule {
    /// Checks that both ends are at least 1.
    pub fn validate(&self) -> Result<()> {
        if self.start == 0 || self.end == 0 {
            return Err(Error::Config(format!(
                "horizons must be at least 1 (got {} to {})",
                self.start, self.end
            )));
        }
        Ok(())
    }

    /// The horizon at environment step `step`: `start + (end - start) *
    /// step / steps`, rounded to the nearest integer.
    pub fn at(&self, step: u64) -> usize {
        if self.steps == 0 || step >= self.steps {
            return self.end;
        }
        let t = step as f64 / self.steps as f64;
        let h = self.start as f64 + (self.end as f64 - self.start as f64) * t;
        (h.round() as usize).max(1)
    }
}

/// Indices of the `k` largest scores, best first (ties by index: the
/// earlier candidate wins, so the choice is deterministic); a score that is
/// not finite ranks below every finite one (`NaN` included, which
/// `f32::total_cmp` alone would rank above `+inf`).
pub fn top_k(scores: &[f32], k: usize, out: &mut Vec<usize>) {
    let key = |s: f32| if s.is_finite() { s } else { f32::NEG_INFINITY };
    out.clear();
    out.extend(0..scores.len());
    out.sort_by(|&a, &b| key(scores[b]).total_cmp(&key(scores[a])).then(a.cmp(&b)));
    out.truncate(k);
}

/// What a planning call did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum PlanOutcome {
    /// The first action of the final mean was written.
    Planned,
    /// No candidate of an iteration had a finite imagined return, or the
    /// final mean was not finite: nothing was written, the caller acts
    /// otherwise.
    NotFinite,
    /// The elites did not beat the actor's sequence by
    /// [`CemConfig::trust_margin`]: the actor's first action was written.
    Declined,
}

/// Refits `mean` and `std` (`[horizon * dim]`) to the elite rows of
/// `samples` (`[candidates, horizon * dim]`): the elites' per-component mean
/// and population standard deviation, the latter clamped to `[min_std,
/// max_std]`.
pub fn refit(
    samples: &[f32],
    width: usize,
    elites: &[usize],
    min_std: f32,
    max_std: f32,
    mean: &mut [f32],
    std: &mut [f32],
) {
    let n = elites.len().max(1) as f32;
    for j in 0..width {
        let m = elites.iter().map(|&e| samples[e * width + j]).sum::<f32>() / n;
        let v = elites
            .iter()
            .map(|&e| (samples[e * width + j] - m).powi(2))
            .sum::<f32>()
            / n;
        mean[j] = m;
        std[j] = v.sqrt().clamp(min_std, max_std);
    }
}

/// Discounted returns of imagined rollouts plus the discounted horizon
/// value (paper equation 8), each step weighted by the product of the
/// continuation probabilities before it.
pub fn returns(
    rewards: &[f32],
    continues: &[f32],
    values: &[f32],
    horizon: usize,
    gamma: f32,
    out: &mut [f32],
) {
    for (c, o) in out.iter_mut().enumerate() {
        let mut g = 0.0;
        let mut weight = 1.0;
        for k in 0..horizon {
            g += weight * rewards[c * horizon + k];
            weight *= gamma * continues[c * horizon + k];
        }
        *o = g + weight * values[c];
    }
}

/// A planning call's inputs: a horizon of at least one step and the
/// `(what, expected, got)` value counts of its buffers.
fn check_inputs(horizon: usize, shapes: [(&'static str, usize, usize); 2]) -> Result<()> {
    if horizon == 0 {
        return Err(Error::Config("planning horizon must be at least 1".into()));
    }
    for (what, expected, got) in shapes {
        if expected != got {
            return Err(Error::Shape {
                what,
                expected,
                got,
            });
        }
    }
    Ok(())
}

/// The planner's state: its RNG and reused buffers.
#[derive(Debug)]
pub struct Cem {
    config: CemConfig,
    action_dim: usize,
    rng: mm_core::ForkableRng,
    mean: Vec<f32>,
    std: Vec<f32>,
    samples: Vec<f32>,
    scores: Vec<f32>,
    values: Vec<f32>,
    final_actions: Vec<f32>,
    elites: Vec<usize>,
    actor_sequence: Vec<f32>,
}

impl Cem {
    /// A planner for `action_dim`-dimensional actions, its samples drawn
    /// from a generator seeded with `seed`.
    pub fn new(config: CemConfig, action_dim: usize, seed: u64) -> Result<Self> {
        config.validate()?;
        if action_dim == 0 {
            return Err(Error::Config("action_dim must be at least 1".into()));
        }
        Ok(Self {
            config,
            action_dim,
            rng: mm_core::ForkableRng::seed_from_u64(seed),
            mean: Vec::new(),
            std: Vec::new(),
            samples: Vec::new(),
            scores: Vec::new(),
            values: Vec::new(),
            final_actions: Vec::new(),
            elites: Vec::new(),
            actor_sequence: Vec::new(),
        })
    }

    /// Draws the samples of the plans from now on from a generator seeded
    /// with `seed`, the main stream parked untouched until
    /// [`Cem::rejoin`] (for example an evaluation's own noise, so that
    /// evaluating never moves the training's plans). Forking again
    /// restarts the forked stream and keeps the main one parked.
    pub fn fork(&mut self, seed: u64) {
        self.rng.fork(seed);
    }

    /// Back to the main stream where [`Cem::fork`] parked it (nothing to
    /// do when no fork is open).
    pub fn rejoin(&mut self) {
        self.rng.rejoin();
    }

    /// The settings.
    pub fn config(&self) -> &CemConfig {
        &self.config
    }

    /// The final mean sequence of the last plan, `[horizon, action_dim]`.
    pub fn last_mean(&self) -> &[f32] {
        &self.mean
    }

    /// Plans for environment `env` (whose belief `model` holds; `obs` is
    /// its real observation, one row) over `horizon` steps and writes the
    /// action to execute into `out` (`[action_dim]`). `agent` is the actor
    /// (proposals, its distribution, the action at the horizon) and the
    /// critic (the horizon value): SAC is all three.
    /// [`PlanOutcome::NotFinite`] (with `out` untouched) when the imagined
    /// returns were not finite; [`PlanOutcome::Declined`] (the actor's first
    /// action in `out`) when the plan did not clear the trust margin.
    pub fn plan_env<A: Policy + QFunction + ActionDistribution + ?Sized>(
        &mut self,
        model: &mut dyn WorldModel,
        agent: &mut A,
        env: usize,
        obs: &ObsBatch,
        horizon: usize,
        out: &mut [f32],
    ) -> Result<PlanOutcome> {
        let (l, ad) = (self.config.candidates, self.action_dim);
        check_inputs(
            horizon,
            [
                ("planned action", ad, out.len()),
                ("real observation rows", 1, obs.len()),
            ],
        )?;
        let width = horizon * ad;
        // 1. The actor seeds the search.
        self.seed_sequence(model, agent, env, obs, horizon)?;
        self.samples.resize(l * width, 0.0);
        for _ in 0..self.config.iterations {
            // 2. Sample, imagine, score.
            for c in 0..l {
                if c == 0 && self.config.actor_candidate {
                    self.samples[..width].copy_from_slice(&self.actor_sequence);
                    continue;
                }
                for j in 0..width {
                    let z: f32 = StandardNormal.sample(self.rng.current());
                    self.samples[c * width + j] = (self.mean[j] + self.std[j] * z).clamp(-1.0, 1.0);
                }
            }
            let im = model.imagine(env, &self.samples, l, horizon)?;
            self.score(agent, &im, horizon)?;
            // 3. Refit to the elites (finite returns only).
            top_k(&self.scores, self.config.elites, &mut self.elites);
            let finite = self
                .elites
                .iter()
                .take_while(|&&e| self.scores[e].is_finite())
                .count();
            if finite == 0 {
                return Ok(PlanOutcome::NotFinite);
            }
            self.elites.truncate(finite);
            refit(
                &self.samples,
                width,
                &self.elites,
                self.config.min_std,
                self.config.max_std,
                &mut self.mean,
                &mut self.std,
            );
        }
        // 4. The first action of the final mean, if trusted.
        Ok(self.first_action(
            &self.mean,
            &self.actor_sequence,
            &self.scores,
            &self.elites,
            out,
        ))
    }

    /// Plans for the environments `envs` (row `i` of `obs` is `envs[i]`'s
    /// real observation) and writes their actions into `out` (`[envs.len(),
    /// action_dim]`): for each environment the search of
    /// [`plan_env`](Self::plan_env) (its own Gaussian, elites, trust test
    /// and outcome), with every iteration's candidates of all of them
    /// imagined in one [`WorldModel::imagine_envs`] call and acted on and
    /// valued in one batch. The candidates' noise is drawn environment by
    /// environment in the order consecutive `plan_env` calls draw it; the
    /// world model's latent samples come in another order (row by row over
    /// the whole batch), so plans equal sequential ones in distribution,
    /// not bit for bit. An environment whose iteration has no finite
    /// imagined return stops searching ([`PlanOutcome::NotFinite`], its
    /// `out` row untouched) while the others go on. Afterwards the
    /// diagnostics ([`last_candidates`](Self::last_candidates) and the
    /// rest) describe the last environment, as after sequential calls.
    pub fn plan_envs<A: Policy + QFunction + ActionDistribution + ?Sized>(
        &mut self,
        model: &mut dyn WorldModel,
        agent: &mut A,
        envs: &[usize],
        obs: &ObsBatch,
        horizon: usize,
        out: &mut [f32],
    ) -> Result<Vec<PlanOutcome>> {
        let (l, ad, n) = (self.config.candidates, self.action_dim, envs.len());
        check_inputs(
            horizon,
            [
                ("planned actions", n * ad, out.len()),
                ("real observation rows", n, obs.len()),
            ],
        )?;
        if n == 0 {
            return Ok(Vec::new());
        }
        let width = horizon * ad;
        let iterations = self.config.iterations;
        // 1. Each environment's actor seeds its search; its noise for every
        // iteration is drawn now, in sequential planning's order.
        let (mut means, mut stds, mut actors) = (
            Vec::with_capacity(n * width),
            Vec::with_capacity(n * width),
            Vec::with_capacity(n * width),
        );
        let per_iter = l * width;
        let mut noise = vec![0.0f32; n * iterations * per_iter];
        let mut row = ObsBatch::with_capacity(obs.spec(), 1);
        for (i, &env) in envs.iter().enumerate() {
            row.clear();
            row.push(&obs.get(i))?;
            self.seed_sequence(model, agent, env, &row, horizon)?;
            means.extend_from_slice(&self.mean);
            stds.extend_from_slice(&self.std);
            actors.extend_from_slice(&self.actor_sequence);
            for it in 0..iterations {
                let block = &mut noise[(i * iterations + it) * per_iter..][..per_iter];
                for c in 0..l {
                    if c == 0 && self.config.actor_candidate {
                        continue;
                    }
                    for z in &mut block[c * width..(c + 1) * width] {
                        *z = StandardNormal.sample(self.rng.current());
                    }
                }
            }
        }
        let mut outcomes = vec![PlanOutcome::Planned; n];
        let mut searching = vec![true; n];
        let mut elites: Vec<Vec<usize>> = vec![Vec::new(); n];
        self.samples.resize(n * per_iter, 0.0);
        for it in 0..iterations {
            // 2. Sample every environment's candidates, imagine, score.
            for i in 0..n {
                let samples = &mut self.samples[i * per_iter..][..per_iter];
                let z = &noise[(i * iterations + it) * per_iter..][..per_iter];
                let (mean, std) = (&means[i * width..][..width], &stds[i * width..][..width]);
                for c in 0..l {
                    let dst = &mut samples[c * width..(c + 1) * width];
                    if c == 0 && self.config.actor_candidate {
                        dst.copy_from_slice(&actors[i * width..][..width]);
                        continue;
                    }
                    for (j, d) in dst.iter_mut().enumerate() {
                        *d = (mean[j] + std[j] * z[c * width + j]).clamp(-1.0, 1.0);
                    }
                }
            }
            let im = model.imagine_envs(envs, &self.samples, l, horizon)?;
            self.score(agent, &im, horizon)?;
            // 3. Refit each environment still searching to its elites.
            for i in 0..n {
                if !searching[i] {
                    continue;
                }
                let scores = &self.scores[i * l..][..l];
                let e = &mut elites[i];
                top_k(scores, self.config.elites, e);
                let finite = e.iter().take_while(|&&k| scores[k].is_finite()).count();
                if finite == 0 {
                    outcomes[i] = PlanOutcome::NotFinite;
                    searching[i] = false;
                    continue;
                }
                e.truncate(finite);
                refit(
                    &self.samples[i * per_iter..][..per_iter],
                    width,
                    e,
                    self.config.min_std,
                    self.config.max_std,
                    &mut means[i * width..][..width],
                    &mut stds[i * width..][..width],
                );
            }
        }
        // 4. Each environment's first action, if finite and trusted.
        for i in 0..n {
            if !searching[i] {
                continue;
            }
            outcomes[i] = self.first_action(
                &means[i * width..][..width],
                &actors[i * width..][..width],
                &self.scores[i * l..][..l],
                &elites[i],
                &mut out[i * ad..(i + 1) * ad],
            );
        }
        // The last environment's search, for the diagnostics.
        let last = n - 1;
        self.samples.drain(..last * per_iter);
        self.scores.drain(..last * l);
        self.mean.clear();
        self.mean.extend_from_slice(&means[last * width..]);
        self.std.clear();
        self.std.extend_from_slice(&stds[last * width..]);
        self.actor_sequence.clear();
        self.actor_sequence
            .extend_from_slice(&actors[last * width..]);
        self.elites = std::mem::take(&mut elites[last]);
        Ok(outcomes)
    }

    /// Step 4 of one environment's search: the first action of its final
    /// `mean` into `out`, unless that is not finite
    /// ([`PlanOutcome::NotFinite`], `out` untouched) or a trust margin is
    /// set and the last iteration's elites (`scores`, `elites`) do not
    /// clear the actor's sequence by it (the actor's first action,
    /// [`PlanOutcome::Declined`]).
    fn first_action(
        &self,
        mean: &[f32],
        actor: &[f32],
        scores: &[f32],
        elites: &[usize],
        out: &mut [f32],
    ) -> PlanOutcome {
        let ad = self.action_dim;
        if !mean[..ad].iter().all(|m| m.is_finite()) {
            return PlanOutcome::NotFinite;
        }
        if let Some(margin) = self.config.trust_margin {
            let advantage = Self::advantage(self.config.actor_candidate, scores, elites);
            if !advantage.is_some_and(|a| a >= margin) {
                for (o, a) in out.iter_mut().zip(&actor[..ad]) {
                    *o = a.clamp(-1.0, 1.0);
                }
                return PlanOutcome::Declined;
            }
        }
        for (o, m) in out.iter_mut().zip(&mean[..ad]) {
            *o = m.clamp(-1.0, 1.0);
        }
        PlanOutcome::Planned
    }

    /// Equation 8's score of every imagined candidate into `self.scores`:
    /// its discounted predicted rewards plus the critic's value of the
    /// actor's action at its last imagined observation.
    fn score<A: Policy + QFunction + ?Sized>(
        &mut self,
        agent: &mut A,
        im: &Imagination,
        horizon: usize,
    ) -> Result<()> {
        self.final_actions.resize(im.batch * self.action_dim, 0.0);
        self.values.resize(im.batch, 0.0);
        self.scores.resize(im.batch, 0.0);
        agent.act(
            &im.final_obs,
            ActMode::Deterministic,
            &mut self.final_actions,
        )?;
        agent.q_values(&im.final_obs, &self.final_actions, &mut self.values)?;
        returns(
            &im.rewards,
            &im.continues,
            &self.values,
            horizon,
            self.config.gamma,
            &mut self.scores,
        );
        Ok(())
    }

    /// The actor's sequence and the initial mean and spread
    /// ([`CemConfig::init`]).
    fn seed_sequence<A: Policy + ActionDistribution + ?Sized>(
        &mut self,
        model: &mut dyn WorldModel,
        agent: &mut A,
        env: usize,
        obs: &ObsBatch,
        horizon: usize,
    ) -> Result<()> {
        let ad = self.action_dim;
        let width = horizon * ad;
        let (lo, hi) = (self.config.min_std, self.config.max_std);
        let mut spreads = Vec::with_capacity(width);
        let seed = match self.config.init {
            Init::Rollout => {
                let mut act = |o: &ObsBatch, a: &mut [f32]| agent.act(o, ActMode::Deterministic, a);
                let seed = model.imagine_with_policy(env, 1, horizon, &mut act)?;
                spreads.resize(width, hi);
                seed
            }
            Init::Actor => {
                let (mut m0, mut s0) = (vec![0.0; ad], vec![0.0; ad]);
                agent.action_distribution(obs, &mut m0, &mut s0)?;
                let mut std_row = vec![0.0; ad];
                let mut step = 0usize;
                let mut act = |o: &ObsBatch, a: &mut [f32]| {
                    if step == 0 {
                        a.copy_from_slice(&m0);
                        spreads.extend_from_slice(&s0);
                    } else {
                        std_row.resize(a.len(), 0.0);
                        agent.action_distribution(o, a, &mut std_row)?;
                        spreads.extend_from_slice(&std_row);
                    }
                    step += 1;
                    Ok(())
                };
                model.imagine_with_policy(env, 1, horizon, &mut act)?
            }
        };
        if seed.actions.len() != width || spreads.len() != width {
            return Err(Error::Shape {
                what: "actor rollout actions",
                expected: width,
                got: seed.actions.len().min(spreads.len()),
            });
        }
        self.actor_sequence.clear();
        self.actor_sequence
            .extend(seed.actions.iter().map(|a| a.clamp(-1.0, 1.0)));
        self.mean.clear();
        self.mean.extend_from_slice(&self.actor_sequence);
        self.std.clear();
        self.std.extend(
            spreads
                .iter()
                .map(|s| if s.is_finite() { s.clamp(lo, hi) } else { hi }),
        );
        Ok(())
    }

    /// The last plan's final iteration: its candidate sequences
    /// (`[candidates, horizon * action_dim]`) and their imagined returns
    /// (equation 8), for diagnostics (how well the imagined returns rank
    /// the candidates against real rollouts).
    pub fn last_candidates(&self) -> (&[f32], &[f32]) {
        (&self.samples, &self.scores)
    }

    /// The actor's sequence the last plan started from,
    /// `[horizon, action_dim]`.
    pub fn actor_sequence(&self) -> &[f32] {
        &self.actor_sequence
    }

    /// What [`CemConfig::trust_margin`] compares with: the last iteration's
    /// elites' mean imagined return minus the actor's sequence's (candidate
    /// 0). `None` without the actor's sequence among the candidates, before
    /// a plan's first refit, or when the actor's return is not finite.
    pub fn imagined_advantage(&self) -> Option<f32> {
        Self::advantage(self.config.actor_candidate, &self.scores, &self.elites)
    }

    /// The elites' mean imagined return minus candidate 0's, of one
    /// environment's `scores` (`[candidates]`).
    fn advantage(actor_candidate: bool, scores: &[f32], elites: &[usize]) -> Option<f32> {
        let actor = *scores.first()?;
        if !actor_candidate || elites.is_empty() || !actor.is_finite() {
            return None;
        }
        let elite_mean = elites.iter().map(|&e| scores[e]).sum::<f32>() / elites.len() as f32;
        Some(elite_mean - actor)
    }
}

/// A plan is a function of the models and the generator's position (the
/// sampling buffers are scratch), so the generator is the whole state: the
/// main stream's, parked or not (a fork is an evaluation's, restarted from
/// its seed).
impl mm_core::Resumable for Cem {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        state.put_rng(&mm_core::state::key(prefix, "rng"), self.rng.main());
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        self.rng = mm_core::ForkableRng::from_main(state.rng(&mm_core::state::key(prefix, "rng"))?);
        Ok(())
    }
}
