//! Dreamer V3's behaviour learning (Hafner et al. 2025; the reference is
//! danijar/dreamerv3, `dreamerv3/agent.py`): an actor and a critic that
//! learn purely from rollouts imagined in a world model's latent space,
//! independent of which world model imagined them.
//!
//! - The **critic** reads a model state's features and predicts the
//!   distribution of its return as a softmax over 255 bins equally spaced
//!   in symlog space (two-hot targets, [`mm_nn::TwoHot`]); it regresses
//!   the lambda-returns of the imagined rollouts and, with weight
//!   `slow_reg`, the predictions of a slow copy of itself that follows it
//!   by an exponential moving average (`slowvalue: {rate: 0.02}`).
//! - The **actor** outputs a Gaussian per action dimension with mean
//!   `tanh(m)` and spread `(max - min) sigmoid(s + 2) + min` (the
//!   reference's `bounded_normal`) and learns by REINFORCE on the
//!   advantages `(R - v) / max(1, P95 - P5)` (percentiles of the returns
//!   as moving averages, [`returns::ReturnNorm`]) with an entropy bonus.
//! - Every step's losses are weighted by the imagined probability that the
//!   episode still runs there ([`returns::step_weights`]).
//!
//! Both networks are MLPs on `mm-nn`'s CPU path (forward with a tape,
//! backward, Adam with global-norm clipping); their gradients are written
//! out by hand and checked against finite differences in the tests.
//! Deviations from the reference, each named in docs/PAPER-READINGS.md
//! ("Dreamer V3"): LayerNorm where it has RMSNorm, Adam where it has
//! LaProp with adaptive clipping, two-hot bins in symlog space (its 2023
//! release) instead of symexp-spaced bins, no replay value loss.

pub mod params;
pub mod returns;

use mm_nn::cpu::{Adam, Layout, MlpLayout, MlpTape, polyak_flat, sigmoid};
use mm_nn::{Activation, ClipNorm, LrSchedule, MlpConfig, OptimizerConfig, TwoHot};
use rand::{Rng, RngExt as _};
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

pub use params::DreamerParams;
pub use returns::{ReturnNorm, ReturnStats, lambda_returns, percentile, step_weights};

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting out of its range.
    #[error("actor-critic config: {0}")]
    Config(String),
    /// Buffers whose lengths do not fit the shapes.
    #[error("actor-critic: {what}: expected {expected} values, got {got}")]
    Shape {
        /// What was checked.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A network or optimiser error (a non-finite gradient, named).
    #[error(transparent)]
    Nn(#[from] mm_nn::Error),
    /// A resume state that does not fit.
    #[error(transparent)]
    State(#[from] mm_core::Error),
}

/// The crate's results.
pub type Result<T> = std::result::Result<T, Error>;

impl From<Error> for mm_core::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::State(e) => e,
            other => mm_core::Error::other(other),
        }
    }
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Shape {
            what,
            expected,
            got,
        })
    }
}

/// The actor's and critic's sizes and the behaviour-learning settings
/// (defaults: the reference's `configs.yaml`, at the widths of its
/// smallest model, `size1m`, where it names them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorCriticConfig {
    /// Features of a model state (the world model's `deter + stoch *
    /// classes`).
    pub feature_dim: usize,
    /// Action dimensions.
    pub action_dim: usize,
    /// Hidden widths of both MLPs (reference: 3 layers).
    pub hidden: Vec<usize>,
    /// LayerNorm on the hidden layers (the reference normalises with RMSNorm).
    pub layer_norm: bool,
    /// Learning rate of both (reference 4e-5 with LaProp; Dreamer V3's
    /// 2023 paper 3e-5 with Adam).
    pub lr: f64,
    /// Global gradient-norm clip of each network (the 2023 paper: 100).
    pub grad_clip: f32,
    /// Adam's epsilon (the 2023 paper: 1e-5).
    pub epsilon: f32,
    /// Imagined steps per rollout (`imag_length: 15`).
    pub horizon: usize,
    /// The discount's horizon, `gamma = 1 - 1 / horizon` (`horizon: 333`).
    pub discount_horizon: f32,
    /// `lam: 0.95`.
    pub lambda: f32,
    /// Entropy bonus `actent: 3e-4`.
    pub entropy: f32,
    /// The slow critic's EMA rate per update (`slowvalue: {rate: 0.02}`).
    pub slow_rate: f32,
    /// Weight of the regression towards the slow critic (`slowreg: 1.0`).
    pub slow_reg: f32,
    /// Bounds of the actor's spread (`minstd: 0.1, maxstd: 1.0`).
    pub min_std: f32,
    /// See `min_std`.
    pub max_std: f32,
    /// The advantages' scale.
    pub return_norm: ReturnNorm,
    /// Critic bins (`bins: 255`, on `[-20, 20]` in symlog space).
    pub bins: usize,
    /// Scale of the actor's output layer at initialisation (`outscale:
    /// 0.01`); the critic's output layer starts at zero (`outscale: 0.0`),
    /// so every value starts at 0.
    pub actor_outscale: f32,
}

impl ActorCriticConfig {
    /// The reference's settings for features of `feature_dim` values and
    /// `action_dim` actions, with hidden layers of `width`.
    pub fn dreamer(feature_dim: usize, action_dim: usize, width: usize) -> Self {
        Self {
            feature_dim,
            action_dim,
            hidden: vec![width; 3],
            layer_norm: true,
            lr: 3e-5,
            grad_clip: 100.0,
            epsilon: 1e-5,
            horizon: 15,
            discount_horizon: 333.0,
            lambda: 0.95,
            entropy: 3e-4,
            slow_rate: 0.02,
            slow_reg: 1.0,
            min_std: 0.1,
            max_std: 1.0,
            return_norm: ReturnNorm::default(),
            bins: 255,
            actor_outscale: 0.01,
        }
    }

    /// `1 - 1 / discount_horizon`.
    pub fn gamma(&self) -> f32 {
        1.0 - 1.0 / self.discount_horizon
    }

    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Error::Config(m.to_owned()));
        if self.feature_dim == 0 || self.action_dim == 0 {
            return bad("feature_dim and action_dim must be positive");
        }
        if self.hidden.contains(&0) {
            return bad("hidden widths must be positive");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr must be positive");
        }
        if !(self.grad_clip.is_finite() && self.grad_clip > 0.0) {
            return bad("grad_clip must be positive");
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return bad("epsilon must be positive");
        }
        if self.horizon == 0 {
            return bad("horizon must be at least 1");
        }
        if !(self.discount_horizon.is_finite() && self.discount_horizon >= 1.0) {
            return bad("discount_horizon must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.lambda) {
            return bad("lambda must lie in [0, 1]");
        }
        if !(self.entropy.is_finite() && self.entropy >= 0.0) {
            return bad("entropy must be finite and non-negative");
        }
        if !(0.0..=1.0).contains(&self.slow_rate) {
            return bad("slow_rate must lie in [0, 1]");
        }
        if !(self.slow_reg.is_finite() && self.slow_reg >= 0.0) {
            return bad("slow_reg must be finite and non-negative");
        }
        if !(self.min_std > 0.0 && self.max_std >= self.min_std && self.max_std.is_finite()) {
            return bad("the spread bounds must satisfy 0 < min_std <= max_std");
        }
        let n = self.return_norm;
        if !((0.0..=1.0).contains(&n.rate)
            && n.limit > 0.0
            && (0.0..=100.0).contains(&n.low)
            && (0.0..=100.0).contains(&n.high)
            && n.low < n.high)
        {
            return bad(
                "return_norm needs a rate in [0, 1], a positive limit and 0 <= low < high <= 100",
            );
        }
        if self.bins < 2 {
            return bad("bins must be at least 2");
        }
        if !(self.actor_outscale.is_finite() && self.actor_outscale >= 0.0) {
            return bad("actor_outscale must be finite and non-negative");
        }
        Ok(())
    }

    fn optimizer(&self) -> OptimizerConfig {
        OptimizerConfig {
            lr: LrSchedule::constant(self.lr),
            grad_clip: Some(self.grad_clip),
            clip_norm: ClipNorm::Global,
            epsilon: self.epsilon,
        }
    }
}

/// One MLP's flat parameters, their gradient buffer and its optimiser.
#[derive(Debug, Clone)]
struct Net {
    layout: Layout,
    mlp: MlpLayout,
    params: Vec<f32>,
    grads: Vec<f32>,
    adam: Adam,
}

impl Net {
    /// PyTorch's default initialisation (uniform in `+-1/sqrt(fan_in)`),
    /// LayerNorm scales 1 and shifts 0, the output layer's weights times
    /// `outscale` and its bias 0.
    fn new(
        config: &ActorCriticConfig,
        prefix: &str,
        output: usize,
        outscale: f32,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        let mlp_config = MlpConfig {
            input: config.feature_dim,
            hidden: config.hidden.clone(),
            output,
            layer_norm: config.layer_norm,
            activation: Activation::Silu,
        };
        let mut layout = Layout::default();
        let mlp = MlpLayout::new(&mlp_config, false, prefix, &mut layout)?;
        let mut params = vec![0.0f32; layout.len];
        let mut sizes = vec![config.feature_dim];
        sizes.extend(&config.hidden);
        let last = sizes.len() - 1;
        for slot in &layout.slots {
            let values = &mut params[slot.range.clone()];
            let name = slot.name.strip_prefix(prefix).unwrap_or(&slot.name);
            if name.ends_with(".gamma") {
                values.fill(1.0);
            } else if name.ends_with(".beta") {
                values.fill(0.0);
            } else {
                let layer: usize = name
                    .trim_start_matches(".layers.")
                    .split('.')
                    .next()
                    .and_then(|i| i.parse().ok())
                    .ok_or_else(|| Error::Config(format!("unexpected parameter {}", slot.name)))?;
                let bound = 1.0 / (sizes[layer.min(last)] as f32).sqrt();
                let is_weight = name.ends_with(".weight");
                for v in values.iter_mut() {
                    *v = rng.random_range(-bound..bound);
                }
                if layer == last {
                    let scale = if is_weight { outscale } else { 0.0 };
                    values.iter_mut().for_each(|v| *v *= scale);
                }
            }
        }
        let adam = Adam::new(config.optimizer(), layout.len)?;
        Ok(Self {
            grads: vec![0.0; layout.len],
            layout,
            mlp,
            params,
            adam,
        })
    }

    fn step(&mut self, what: &str) -> Result<()> {
        self.adam
            .step(what, &self.layout, &mut self.params, &mut self.grads)?;
        Ok(())
    }
}

/// An imagined batch of rollouts for [`ActorCritic::update`], in the
/// layouts `mm_rssm::WorldModel::imagine` returns with
/// `mm_rssm::Actions::Features`.
#[derive(Debug, Clone, Copy)]
pub struct Rollouts<'a> {
    /// Rollouts.
    pub rows: usize,
    /// Imagined steps of each.
    pub horizon: usize,
    /// The features of the start and of every step: `horizon + 1`
    /// step-major blocks of `[rows, feature_dim]`.
    pub features: &'a [f32],
    /// The actions the actor sampled, `[rows, horizon, action_dim]`.
    pub actions: &'a [f32],
    /// Predicted reward of each step, `[rows, horizon]`.
    pub rewards: &'a [f32],
    /// Predicted continuation probability of each step, `[rows, horizon]`.
    pub conts: &'a [f32],
}

/// What one update measured (means over the weighted steps).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateReport {
    /// The actor's loss.
    pub policy_loss: f32,
    /// The critic's loss (both terms).
    pub value_loss: f32,
    /// Mean lambda-return.
    pub ret: f32,
    /// Mean critic value at the steps.
    pub value: f32,
    /// The advantages' scale.
    pub return_scale: f32,
    /// Mean entropy of the actor's Gaussians (nats, summed over dimensions).
    pub entropy: f32,
    /// Mean imagined reward.
    pub reward: f32,
}

/// Dreamer V3's actor, critic and slow critic, with their optimisers and
/// the running return percentiles.
#[derive(Debug, Clone)]
pub struct ActorCritic {
    config: ActorCriticConfig,
    actor: Net,
    critic: Net,
    slow: Vec<f32>,
    returns: ReturnStats,
    twohot: TwoHot,
    act_tape: MlpTape,
    actor_tape: MlpTape,
    /// The critic's forward pass of the last update, kept for its backward
    /// pass.
    critic_tape: MlpTape,
    /// Forward passes without a backward pass.
    value_tape: MlpTape,
}

/// `log(2 pi) / 2`.
const HALF_LOG_TAU: f32 = 0.918_938_5;

impl ActorCritic {
    /// Fresh networks from `rng`; the slow critic starts equal to the
    /// critic.
    pub fn new(config: ActorCriticConfig, rng: &mut impl Rng) -> Result<Self> {
        config.validate()?;
        let actor = Net::new(
            &config,
            "actor",
            2 * config.action_dim,
            config.actor_outscale,
            rng,
        )?;
        let critic = Net::new(&config, "critic", config.bins, 0.0, rng)?;
        Ok(Self {
            slow: critic.params.clone(),
            twohot: TwoHot::new(config.bins, -20.0, 20.0),
            config,
            actor,
            critic,
            returns: ReturnStats::default(),
            act_tape: MlpTape::default(),
            actor_tape: MlpTape::default(),
            critic_tape: MlpTape::default(),
            value_tape: MlpTape::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &ActorCriticConfig {
        &self.config
    }

    /// Updates taken (the critic's optimiser steps).
    pub fn updates(&self) -> u64 {
        self.critic.adam.steps()
    }

    /// The running return percentiles.
    pub fn return_stats(&self) -> ReturnStats {
        self.returns
    }

    fn gaussian(&self, raw_mean: f32, raw_std: f32) -> (f32, f32, f32) {
        let (lo, hi) = (self.config.min_std, self.config.max_std);
        let sg = sigmoid(raw_std + 2.0);
        (raw_mean.tanh(), (hi - lo) * sg + lo, sg)
    }

    /// The actor's actions for `rows` rows of features: sampled from its
    /// Gaussians when `sample` (training, and inside imagination), else
    /// their means. Samples are not bounded (the reference's imagination
    /// feeds them to the model as they are); clip them to the action range
    /// before an environment takes them.
    pub fn act(
        &mut self,
        features: &[f32],
        rows: usize,
        sample: bool,
        rng: &mut impl Rng,
        out: &mut [f32],
    ) -> Result<()> {
        let (f, a) = (self.config.feature_dim, self.config.action_dim);
        check_len("actor features", rows * f, features.len())?;
        check_len("actor actions", rows * a, out.len())?;
        let mut tape = std::mem::take(&mut self.act_tape);
        let done = self
            .actor
            .mlp
            .forward(&self.actor.params, features, rows, &mut tape);
        let result = done.map_err(Error::from).map(|()| {
            let y = tape.output();
            for r in 0..rows {
                for d in 0..a {
                    let (mean, std, _) = self.gaussian(y[r * 2 * a + d], y[r * 2 * a + a + d]);
                    out[r * a + d] = if sample {
                        let e: f32 = StandardNormal.sample(rng);
                        mean + std * e
                    } else {
                        mean
                    };
                }
            }
        });
        self.act_tape = tape;
        result
    }

    /// The critic's expected return of each row of `features` (the fast
    /// critic, or the slow one).
    pub fn values(&mut self, features: &[f32], rows: usize, slow: bool) -> Result<Vec<f32>> {
        check_len(
            "critic features",
            rows * self.config.feature_dim,
            features.len(),
        )?;
        let params = if slow {
            &self.slow
        } else {
            &self.critic.params
        };
        self.critic
            .mlp
            .forward(params, features, rows, &mut self.value_tape)?;
        Ok(self.expected_values(self.value_tape.output()))
    }

    /// The expected value of each row of critic logits.
    fn expected_values(&self, logits: &[f32]) -> Vec<f32> {
        logits
            .chunks_exact(self.config.bins)
            .map(|row| self.twohot.mean_of_logits(row))
            .collect()
    }

    /// The fast critic's values of `rows` rows of features, its forward
    /// pass kept for [`ActorCritic::critic_pass`].
    fn critic_forward(&mut self, features: &[f32], rows: usize) -> Result<Vec<f32>> {
        self.critic
            .mlp
            .forward(&self.critic.params, features, rows, &mut self.critic_tape)?;
        Ok(self.expected_values(self.critic_tape.output()))
    }

    /// One update of the critic and the actor on imagined rollouts
    /// (`rows * horizon` weighted steps): the lambda-returns bootstrap from
    /// the critic, the critic regresses them and the slow critic's
    /// predictions, the actor follows the normalised advantages (REINFORCE)
    /// plus the entropy bonus, then the slow critic moves towards the
    /// critic. Shapes are checked first; a non-finite gradient is refused
    /// (naming the tensor) with that network unchanged.
    pub fn update(&mut self, roll: &Rollouts<'_>) -> Result<UpdateReport> {
        let c = &self.config;
        let (n, h, f, a) = (roll.rows, roll.horizon, c.feature_dim, c.action_dim);
        check_len("rollout features", (h + 1) * n * f, roll.features.len())?;
        check_len("rollout actions", n * h * a, roll.actions.len())?;
        check_len("rollout rewards", n * h, roll.rewards.len())?;
        check_len("rollout continuations", n * h, roll.conts.len())?;
        if n == 0 || h == 0 {
            return Ok(UpdateReport::default());
        }
        let (gamma, lambda) = (c.gamma(), c.lambda);
        let steps = n * h;
        let values = self.critic_forward(roll.features, n * (h + 1))?;
        let slow_values = self.values(&roll.features[..steps * f], steps, true)?;
        let mut rets = Vec::new();
        lambda_returns(
            (n, h),
            roll.rewards,
            roll.conts,
            &values,
            gamma,
            lambda,
            &mut rets,
        );
        let mut weights = Vec::new();
        step_weights(n, h, roll.conts, gamma, &mut weights);
        let scale = self.config.return_norm.update(&mut self.returns, &rets);
        let advantages: Vec<f32> = rets
            .iter()
            .zip(&values)
            .map(|(r, v)| (r - v) / scale)
            .collect();
        let (policy_loss, entropy) = self.actor_pass(roll, &advantages, &weights)?;
        self.actor.step("actor")?;
        let value_loss = self.critic_pass(roll, &rets, &slow_values, &weights)?;
        self.critic.step("critic")?;
        polyak_flat(&mut self.slow, &self.critic.params, self.config.slow_rate);
        let count = steps as f64;
        let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
        Ok(UpdateReport {
            policy_loss: policy_loss as f32,
            value_loss: value_loss as f32,
            ret: mean(&rets) as f32,
            value: mean(&values[..steps]) as f32,
            return_scale: scale,
            entropy: (entropy / count) as f32,
            reward: mean(roll.rewards) as f32,
        })
    }

    /// The actor's loss (mean over the `rows * horizon` steps of
    /// `-w (adv log pi(a) + eta H)`, the advantages and weights
    /// step-major) with its gradient in the actor's gradient buffer; the
    /// summed entropy beside it.
    fn actor_pass(
        &mut self,
        roll: &Rollouts<'_>,
        advantages: &[f32],
        weights: &[f32],
    ) -> Result<(f64, f64)> {
        let c = &self.config;
        let (n, h, f, a) = (roll.rows, roll.horizon, c.feature_dim, c.action_dim);
        let (lo, hi, eta) = (c.min_std, c.max_std, c.entropy);
        let steps = n * h;
        let count = steps as f32;
        self.actor.mlp.forward(
            &self.actor.params,
            &roll.features[..steps * f],
            steps,
            &mut self.actor_tape,
        )?;
        let mut dy = vec![0.0f32; steps * 2 * a];
        let (mut loss, mut entropy) = (0.0f64, 0.0f64);
        let y = self.actor_tape.output();
        for t in 0..h {
            for r in 0..n {
                let i = t * n + r;
                let (w, adv) = (weights[i], advantages[i]);
                let (mut logp, mut ent) = (0.0f32, 0.0f32);
                for d in 0..a {
                    let (mr, sr) = (y[i * 2 * a + d], y[i * 2 * a + a + d]);
                    let (mean, std, sg) = self.gaussian(mr, sr);
                    let diff = roll.actions[(r * h + t) * a + d] - mean;
                    logp += -diff * diff / (2.0 * std * std) - std.ln() - HALF_LOG_TAU;
                    ent += std.ln() + HALF_LOG_TAU + 0.5;
                    let d_mean = -w * adv * diff / (std * std) / count;
                    let d_std = -w
                        * (adv * (diff * diff / (std * std * std) - 1.0 / std) + eta / std)
                        / count;
                    dy[i * 2 * a + d] = d_mean * (1.0 - mean * mean);
                    dy[i * 2 * a + a + d] = d_std * (hi - lo) * sg * (1.0 - sg);
                }
                loss += f64::from(-w * (adv * logp + eta * ent));
                entropy += f64::from(ent);
            }
        }
        self.actor.grads.fill(0.0);
        self.actor.mlp.backward(
            &self.actor.params,
            Some(&mut self.actor.grads),
            &mut self.actor_tape,
            &dy,
            None,
        )?;
        Ok((loss / f64::from(count), entropy))
    }

    /// The critic's loss (mean over the steps of `w (CE(p, twohot(R)) +
    /// slow_reg CE(p, twohot(v_slow)))`) with its gradient in the critic's
    /// gradient buffer, from the forward pass of
    /// [`ActorCritic::critic_forward`] over all `rows * (horizon + 1)`
    /// features (the last state's rows have no loss).
    fn critic_pass(
        &mut self,
        roll: &Rollouts<'_>,
        rets: &[f32],
        slow_values: &[f32],
        weights: &[f32],
    ) -> Result<f64> {
        let c = &self.config;
        let (bins, reg) = (c.bins, c.slow_reg);
        let steps = roll.rows * roll.horizon;
        let count = steps as f32;
        let target_ret = self.twohot.encode(rets);
        let target_slow = self.twohot.encode(slow_values);
        let mut dlogits = vec![0.0f32; self.critic_tape.rows * bins];
        let mut loss = 0.0f64;
        let mut p = Vec::with_capacity(bins);
        let logits = self.critic_tape.output();
        for i in 0..steps {
            let row = &logits[i * bins..(i + 1) * bins];
            let log_sum = softmax(row, &mut p);
            let w = weights[i] / count;
            let (yr, ys) = (
                &target_ret[i * bins..(i + 1) * bins],
                &target_slow[i * bins..(i + 1) * bins],
            );
            let g = &mut dlogits[i * bins..(i + 1) * bins];
            let mut ce = 0.0f32;
            for j in 0..bins {
                g[j] = w * ((p[j] - yr[j]) + reg * (p[j] - ys[j]));
                ce -= (yr[j] + reg * ys[j]) * (row[j] - log_sum);
            }
            loss += f64::from(weights[i] * ce);
        }
        self.critic.grads.fill(0.0);
        self.critic.mlp.backward(
            &self.critic.params,
            Some(&mut self.critic.grads),
            &mut self.critic_tape,
            &dlogits,
            None,
        )?;
        Ok(loss / f64::from(count))
    }
}

/// Numerically stable softmax of one row into `out`; returns the row's
/// log-sum-exp (so `log p_j = logits_j - lse`).
fn softmax(logits: &[f32], out: &mut Vec<f32>) -> f32 {
    out.clear();
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    out.extend(logits.iter().map(|&l| (l - max).exp()));
    let sum: f32 = out.iter().sum();
    out.iter_mut().for_each(|p| *p /= sum);
    sum.ln() + max
}

impl ActorCritic {
    /// Writes the actor, the critic, the slow critic and the return
    /// percentiles to `path` (atomically), with the config and the update
    /// count as metadata; the optimisers' moments are not saved (a run's
    /// resume file keeps them, [`mm_core::Resumable`]).
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let mut ck = mm_nn::checkpoint::Checkpoint::new();
        for (name, values) in [
            ("actor", &self.actor.params),
            ("critic", &self.critic.params),
            ("slow", &self.slow),
        ] {
            ck.tensors
                .insert(name.to_owned(), (vec![values.len()], values.clone()));
        }
        ck.tensors.insert(
            "returns".to_owned(),
            (vec![2], vec![self.returns.low, self.returns.high]),
        );
        ck.set_meta("kind", CHECKPOINT_KIND);
        let config = serde_json::to_string(&self.config)
            .map_err(|e| Error::Config(format!("cannot describe the config: {e}")))?;
        ck.set_meta("config", config);
        ck.set_meta("updates", self.updates().to_string());
        Ok(ck.write(path)?)
    }

    /// Loads what [`ActorCritic::save`] wrote; refused, naming the file
    /// and why, for another kind of file (a SAC or world-model
    /// checkpoint), another config, or tensors of other sizes or with
    /// non-finite values. The optimisers keep their state.
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        let ck = mm_nn::checkpoint::Checkpoint::read_expecting_config(
            path,
            CHECKPOINT_KIND,
            "a Dreamer actor-critic checkpoint",
            &self.config,
        )?;
        let take = |name: &str, len: usize| -> Result<Vec<f32>> {
            Ok(ck.flat_tensor(name, len, "actor-critic", path)?)
        };
        let actor = take("actor", self.actor.params.len())?;
        let critic = take("critic", self.critic.params.len())?;
        let slow = take("slow", self.slow.len())?;
        let returns = take("returns", 2)?;
        self.actor.params = actor;
        self.critic.params = critic;
        self.slow = slow;
        self.returns = ReturnStats {
            low: returns[0],
            high: returns[1],
        };
        Ok(())
    }
}

/// The `kind` of an [`ActorCritic::save`] file.
const CHECKPOINT_KIND: &str = "mm-dreamer";

/// Everything an [`ActorCritic`] carries between updates: both networks,
/// the slow critic, both optimisers' moments and step counts, and the
/// return percentiles.
impl mm_core::Resumable for ActorCritic {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        state.put(key(prefix, "actor"), Array::F32(self.actor.params.clone()));
        state.put(
            key(prefix, "critic"),
            Array::F32(self.critic.params.clone()),
        );
        state.put(key(prefix, "slow"), Array::F32(self.slow.clone()));
        self.actor
            .adam
            .save_state(&key(prefix, "actor_adam"), state);
        self.critic
            .adam
            .save_state(&key(prefix, "critic_adam"), state);
        state.put(
            key(prefix, "returns"),
            Array::F32(vec![self.returns.low, self.returns.high]),
        );
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        state.copy_f32s(&key(prefix, "actor"), &mut self.actor.params)?;
        state.copy_f32s(&key(prefix, "critic"), &mut self.critic.params)?;
        state.copy_f32s(&key(prefix, "slow"), &mut self.slow)?;
        self.actor
            .adam
            .load_state(&key(prefix, "actor_adam"), state)?;
        self.critic
            .adam
            .load_state(&key(prefix, "critic_adam"), state)?;
        let mut r = [0.0f32; 2];
        state.copy_f32s(&key(prefix, "returns"), &mut r)?;
        self.returns = ReturnStats {
            low: r[0],
            high: r[1],
        };
        Ok(())
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests;
