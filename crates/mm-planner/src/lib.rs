//! Model-predictive forward planning (paper section 4.2, equations 7-8):
//! the cross-entropy method over action sequences, imagined by a world
//! model, proposed by an actor, closed at the horizon by a critic.
//!
//! For each environment, every step:
//! 1. the actor's rollout through the world model (the actor acting on the
//!    imagined observations, equation 7) gives the initial mean of a
//!    Gaussian over `H`-step action sequences; the standard deviation
//!    starts at [`CemConfig::max_std`];
//! 2. `L` candidates are drawn (clipped to `[-1, 1]`), imagined, and scored
//!    by `sum_k gamma^k c_k r_k + gamma^H c_H Q(o_H, pi(o_H))` (equation 8,
//!    with `c_k` the product of predicted continuation probabilities up to
//!    step `k`, so that an imagined episode end stops the sum);
//! 3. the mean and standard deviation are refitted to the top `K` elites
//!    (the standard deviation clamped to `[min_std, max_std]`); steps 2-3
//!    repeat for [`CemConfig::iterations`];
//! 4. the first action of the final mean is executed.
//!
//! A candidate whose imagined return is not finite (a diverged model) is
//! never an elite; when no candidate of an iteration has a finite return,
//! or the final mean is not finite, the plan reports
//! [`PlanOutcome::NotFinite`] and leaves the action to the caller (the
//! method acts with its actor and counts the event).
//!
//! [`HorizonSchedule`] is the paper's linear horizon from 1 to 8 over the
//! training budget. All randomness comes from the seed given to
//! [`Cem::new`]: a plan is a function of the seed, the models and the
//! observation.

pub mod toy;

use mm_core::{ActMode, ObsBatch, Policy, QFunction, WorldModel};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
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
    /// Upper bound and initial value of the standard deviation.
    pub max_std: f32,
    /// Discount of the imagined rewards and the horizon value (paper: 0.99).
    pub gamma: f32,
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

/// The planner's state: its RNG and reused buffers.
#[derive(Debug)]
pub struct Cem {
    config: CemConfig,
    action_dim: usize,
    rng: ChaCha8Rng,
    mean: Vec<f32>,
    std: Vec<f32>,
    samples: Vec<f32>,
    scores: Vec<f32>,
    values: Vec<f32>,
    final_actions: Vec<f32>,
    elites: Vec<usize>,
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
            rng: ChaCha8Rng::seed_from_u64(seed),
            mean: Vec::new(),
            std: Vec::new(),
            samples: Vec::new(),
            scores: Vec::new(),
            values: Vec::new(),
            final_actions: Vec::new(),
            elites: Vec::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &CemConfig {
        &self.config
    }

    /// The final mean sequence of the last plan, `[horizon, action_dim]`.
    pub fn last_mean(&self) -> &[f32] {
        &self.mean
    }

    /// Plans for environment `env` (whose belief `model` holds) over
    /// `horizon` steps and writes the first action of the final mean into
    /// `out` (`[action_dim]`). `agent` is the actor (proposals, the action
    /// at the horizon) and the critic (the horizon value): SAC is both.
    /// [`PlanOutcome::NotFinite`] (with `out` untouched) when the imagined
    /// returns were not finite.
    pub fn plan_env<A: Policy + QFunction + ?Sized>(
        &mut self,
        model: &mut dyn WorldModel,
        agent: &mut A,
        env: usize,
        horizon: usize,
        out: &mut [f32],
    ) -> Result<PlanOutcome> {
        let (l, ad) = (self.config.candidates, self.action_dim);
        if horizon == 0 {
            return Err(Error::Config("planning horizon must be at least 1".into()));
        }
        if out.len() != ad {
            return Err(Error::Shape {
                what: "planned action",
                expected: ad,
                got: out.len(),
            });
        }
        let width = horizon * ad;
        // 1. The actor's imagined rollout seeds the mean.
        let mut act = |obs: &ObsBatch, a: &mut [f32]| agent.act(obs, ActMode::Deterministic, a);
        let seed = model.imagine_with_policy(env, 1, horizon, &mut act)?;
        if seed.actions.len() != width {
            return Err(Error::Shape {
                what: "actor rollout actions",
                expected: width,
                got: seed.actions.len(),
            });
        }
        self.mean.clear();
        self.mean.extend_from_slice(&seed.actions);
        self.std.clear();
        self.std.resize(width, self.config.max_std);
        self.samples.resize(l * width, 0.0);
        self.scores.resize(l, 0.0);
        self.values.resize(l, 0.0);
        for _ in 0..self.config.iterations {
            // 2. Sample, imagine, score.
            for c in 0..l {
                for j in 0..width {
                    let z: f32 = StandardNormal.sample(&mut self.rng);
                    self.samples[c * width + j] = (self.mean[j] + self.std[j] * z).clamp(-1.0, 1.0);
                }
            }
            let im = model.imagine(env, &self.samples, l, horizon)?;
            self.final_actions.resize(l * ad, 0.0);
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
        // 4. The first action of the final mean.
        if !self.mean[..ad].iter().all(|m| m.is_finite()) {
            return Ok(PlanOutcome::NotFinite);
        }
        for (o, m) in out.iter_mut().zip(&self.mean[..ad]) {
            *o = m.clamp(-1.0, 1.0);
        }
        Ok(PlanOutcome::Planned)
    }
}

/// A plan is a function of the models and the generator's position (the
/// sampling buffers are scratch), so the generator is the whole state.
impl mm_core::Resumable for Cem {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        state.put_rng(&mm_core::state::key(prefix, "rng"), &self.rng);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        self.rng = state.rng(&mm_core::state::key(prefix, "rng"))?;
        Ok(())
    }
}
