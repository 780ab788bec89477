//! The SAC learner: networks, optimisers, one update, acting.

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use mm_core::{ActMode, ObsBatch};
use mm_nn::checkpoint::Checkpoint;
use mm_nn::{
    LrSchedule, MapEncoderConfig, Optimizer, OptimizerConfig, init_params, polyak,
    squashed_gaussian,
};
use mm_replay::TransitionBatch;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::cpu::{CpuSac, Inputs, Squashed, squash};
use crate::nets::{Actor, Critic, LogAlpha};
use crate::{Error, Result};

/// Which implementation runs the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// `mm_nn::cpu`: the dedicated CPU path (no LayerNorm), several times
    /// faster than burn-flex on these small layers (docs/PERFORMANCE.md).
    #[default]
    Cpu,
    /// burn's autodiff on [`mm_nn::device`] (flex, or a GPU with mm-nn's
    /// `cuda` / `wgpu` feature): the reference, and the route to a GPU.
    Burn,
}

/// The critic's regression loss on the TD error `e = Q - y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CriticLoss {
    /// `e^2 / 2` (Haarnoja et al.; Stable-Baselines3).
    #[default]
    Mse,
    /// Huber with delta 1: `e^2 / 2` for `|e| <= 1`, `|e| - 1/2` beyond
    /// (RLlib's SAC, which N^2M^2 trains with: mobile-rl
    /// `scripts/modulation/myray/custom_sac.py`, `huber_loss`).
    Huber,
}

impl CriticLoss {
    /// The loss of one TD error and its derivative.
    pub fn value_and_slope(self, e: f32) -> (f32, f32) {
        match self {
            CriticLoss::Mse => (0.5 * e * e, e),
            CriticLoss::Huber if e.abs() <= 1.0 => (0.5 * e * e, e),
            CriticLoss::Huber => (e.abs() - 0.5, e.signum()),
        }
    }
}

/// How the state vector enters the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StateInput {
    /// As the environment gives it (N^2M^2).
    #[default]
    Raw,
    /// `symlog(x) = sign(x) ln(1 + |x|)` per value (Dreamer V3's squashing
    /// of vector inputs): near-identity below 1, logarithmic beyond, so
    /// distances of metres do not dominate values of centimetres.
    Symlog,
}

impl StateInput {
    /// `states` as the networks take them (borrowed when unchanged).
    pub fn apply<'a>(self, states: &'a [f32]) -> std::borrow::Cow<'a, [f32]> {
        match self {
            StateInput::Raw => std::borrow::Cow::Borrowed(states),
            StateInput::Symlog => std::borrow::Cow::Owned(
                states
                    .iter()
                    .map(|&x| x.signum() * x.abs().ln_1p())
                    .collect(),
            ),
        }
    }
}

/// Sizes and hyperparameters of [`Sac`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SacConfig {
    /// The observation encoder (the actor and the critic each have one).
    pub encoder: MapEncoderConfig,
    /// Hidden widths of the actor's and each Q head's MLP.
    pub hidden: Vec<usize>,
    /// Action components.
    pub action_dim: usize,
    /// Discount.
    pub gamma: f32,
    /// Polyak rate of the target critic.
    pub tau: f32,
    /// Learning rate of all three optimisers, over updates.
    pub lr: LrSchedule,
    /// Initial entropy temperature.
    pub init_alpha: f32,
    /// Target entropy (`None`: `-action_dim`).
    pub target_entropy: Option<f32>,
    /// Gradient clipping norm of each optimiser, or none.
    pub grad_clip: Option<f32>,
    /// Which norm `grad_clip` bounds (N^2M^2: the global norm).
    #[serde(default)]
    pub clip_norm: mm_nn::ClipNorm,
    /// The critic's loss.
    #[serde(default)]
    pub critic_loss: CriticLoss,
    /// LayerNorm on the hidden layers of the Q heads (RLPD's critics: they
    /// keep Q from extrapolating on actions far from the data).
    #[serde(default)]
    pub critic_layer_norm: bool,
    /// How the state vector enters the actor and the critic.
    #[serde(default)]
    pub state_input: StateInput,
    /// Behaviour cloning on demonstration rows, TD3+BC's way (Fujimoto and
    /// Gu 2021): the actor's loss adds `mean|Q| / bc_alpha * mean (tanh(mu)
    /// - a_demo)^2` over the rows [`Sac::update_with_demonstrations`] names
    /// (TD3+BC: 2.5). `None`: no such term (SAC, RLPD).
    #[serde(default)]
    pub bc_alpha: Option<f32>,
    /// Nair et al. (2018)'s Q-filter on the cloning term: a demonstration
    /// row is cloned only where the updated critic ranks its action above
    /// the policy's own sample, `min Q(o, a_demo) > min Q(o, a_pi)`, so
    /// the actor copies a demonstrator only where, by its own critic, the
    /// demonstrated action beats what it would do (the rows left out still
    /// count in the mean). Needs `bc_alpha`; not written when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub bc_q_filter: bool,
}

impl SacConfig {
    /// Checks the settings, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| Err(Error::Config(format!("{what} = {v}")));
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma (must be in [0, 1])", f64::from(self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau (must be in (0, 1])", f64::from(self.tau));
        }
        if !(self.init_alpha.is_finite() && self.init_alpha > 0.0) {
            return bad("init_alpha (must be positive)", f64::from(self.init_alpha));
        }
        if self.action_dim == 0 {
            return bad("action_dim", 0.0);
        }
        if self.hidden.contains(&0) {
            return Err(Error::Config(format!("hidden widths {:?}", self.hidden)));
        }
        if let Some(a) = self.bc_alpha
            && !(a.is_finite() && a > 0.0)
        {
            return bad("bc_alpha (must be positive)", f64::from(a));
        }
        if self.bc_q_filter && self.bc_alpha.is_none() {
            return Err(Error::Config(
                "bc_q_filter filters the cloning term: it needs bc_alpha".into(),
            ));
        }
        if self.target_entropy.is_some_and(|t| !t.is_finite()) {
            return Err(Error::Config("target_entropy is not finite".into()));
        }
        self.encoder.validate()?;
        Ok(())
    }
}

/// SAC: actor, twin critic, target critic, temperature, and an optimiser
/// for each of the three learned parts.
///
/// The burn modules define the networks and their checkpoints. With
/// [`Backend::Cpu`] the parameters live in the CPU path while learning and
/// are written back into the modules when saved; both backends read and
/// write the same checkpoints, and take the same update from the same
/// state (tested).
#[derive(Debug)]
pub struct Sac {
    config: SacConfig,
    /// The one switch between the two implementations.
    engine: Engine,
    maps: Vec<f32>,
    next_maps: Vec<f32>,
    train_device: Device,
    device: Device,
    // `Option` because an optimiser step consumes and returns its module;
    // always `Some` between calls.
    actor: Option<Actor>,
    critic: Option<Critic>,
    target: Critic,
    log_alpha: Option<LogAlpha>,
    actor_opt: Optimizer,
    critic_opt: Optimizer,
    alpha_opt: Optimizer,
    target_entropy: f32,
    rng: ChaCha8Rng,
    updates: u64,
}

/// Losses and diagnostics of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// The critic loss: `0.5 (MSE(Q1, y) + MSE(Q2, y))`, or the two heads' mean Huber losses summed.
    pub critic_loss: f32,
    /// `E[alpha log pi - min Q]`.
    pub actor_loss: f32,
    /// The temperature after the update.
    pub alpha: f32,
    /// `-E[log pi]` of the batch.
    pub entropy: f32,
    /// Mean `Q1` on the batch.
    pub q_mean: f32,
    /// Share of the demonstration rows the cloning term cloned (1 without
    /// [`SacConfig::bc_q_filter`]); `None` without a cloning term or rows.
    pub bc_kept: Option<f32>,
}

/// Which implementation does the work, with what it needs: with
/// [`Engine::Cpu`] the CPU path owns the parameters and Adam moments while
/// learning and the burn modules are the checkpoints' templates (written
/// when saved); with [`Engine::Burn`] the modules and burn's optimisers are
/// the live state.
#[derive(Debug)]
enum Engine {
    Burn,
    Cpu(Box<CpuSac>),
}

fn tensor2(values: &[f32], cols: usize, device: &Device) -> Tensor<2> {
    let rows = values.len().checked_div(cols).unwrap_or(0);
    Tensor::from_data(TensorData::new(values.to_vec(), [rows, cols]), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

impl Sac {
    /// Networks initialised from `seed` (and the noise of every later
    /// update drawn from it too), on the default [`Backend`].
    pub fn new(config: SacConfig, seed: u64) -> Result<Self> {
        Self::with_backend(config, seed, Backend::default())
    }

    /// [`Sac::new`] on `backend`; the networks are the same for a seed
    /// whichever the backend. [`Backend::Cpu`] refuses LayerNorm.
    pub fn with_backend(config: SacConfig, seed: u64, backend: Backend) -> Result<Self> {
        config.validate()?;
        let train_device = mm_nn::train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actor = init_params(
            Actor::new(
                &config.encoder,
                &config.hidden,
                config.action_dim,
                &train_device,
            )?,
            &mut rng,
        );
        let critic = init_params(
            Critic::new(
                &config.encoder,
                &config.hidden,
                config.action_dim,
                config.critic_layer_norm,
                &train_device,
            )?,
            &mut rng,
        );
        let target = critic.clone().no_grad();
        let log_alpha = LogAlpha::new(config.init_alpha, &train_device);
        let engine = match backend {
            Backend::Cpu => Engine::Cpu(Box::new(CpuSac::new(
                &config, &actor, &critic, &target, &log_alpha,
            )?)),
            Backend::Burn => Engine::Burn,
        };
        let optim = || {
            Optimizer::new(OptimizerConfig {
                grad_clip: config.grad_clip,
                clip_norm: config.clip_norm,
                ..OptimizerConfig::adam(config.lr)
            })
        };
        Ok(Self {
            target_entropy: config.target_entropy.unwrap_or(-(config.action_dim as f32)),
            log_alpha: Some(log_alpha),
            engine,
            maps: Vec::new(),
            next_maps: Vec::new(),
            actor: Some(actor),
            critic: Some(critic),
            target,
            actor_opt: optim()?,
            critic_opt: optim()?,
            alpha_opt: optim()?,
            device: mm_nn::device(),
            train_device,
            config,
            rng,
            updates: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The backend running the networks.
    pub fn backend(&self) -> Backend {
        match self.engine {
            Engine::Burn => Backend::Burn,
            Engine::Cpu(_) => Backend::Cpu,
        }
    }

    /// The current entropy temperature.
    pub fn alpha(&self) -> f32 {
        match &self.engine {
            Engine::Cpu(cpu) => cpu.log_alpha.exp(),
            Engine::Burn => self.log_alpha.as_ref().map_or(0.0, |a| scalar(a.alpha())),
        }
    }

    fn noise_values(&mut self, rows: usize) -> Vec<f32> {
        let dim = self.config.action_dim;
        (0..rows * dim).map(|_| normal(&mut self.rng)).collect()
    }

    fn noise(&mut self, rows: usize, device: &Device) -> Tensor<2> {
        let values = self.noise_values(rows);
        tensor2(&values, self.config.action_dim, device)
    }

    /// One update of critic, actor and temperature on `batch`, then the
    /// target critic. A non-finite loss is an error naming it and the step;
    /// the networks are then those before the failed part of the update.
    pub fn update(&mut self, batch: &TransitionBatch) -> Result<UpdateReport> {
        self.update_with_demonstrations(batch, 0..0)
    }

    /// [`Sac::update`] where the rows `demo_rows` of `batch` are
    /// demonstrations: with [`SacConfig::bc_alpha`] set, the actor also
    /// clones their actions. An empty range is [`Sac::update`].
    pub fn update_with_demonstrations(
        &mut self,
        batch: &TransitionBatch,
        demo_rows: std::ops::Range<usize>,
    ) -> Result<UpdateReport> {
        let n = batch.len();
        if demo_rows.start > demo_rows.end || demo_rows.end > n {
            return Err(Error::Config(format!(
                "demonstration rows {demo_rows:?} outside a batch of {n}"
            )));
        }
        let cfg = &self.config;
        let (ad, sd) = (cfg.action_dim, cfg.encoder.state_dim);
        let cells = cfg.encoder.map_side * cfg.encoder.map_side;
        for (what, got, expected) in [
            ("batch actions", batch.actions.len(), n * ad),
            ("batch states", batch.states.len(), n * sd),
            ("batch map cells", batch.map_cells, cells),
            ("batch map words", batch.maps.len(), n * batch.words),
            (
                "batch next-map words",
                batch.next_maps.len(),
                n * batch.words,
            ),
            ("batch words per map", batch.words, cells.div_ceil(64)),
            ("batch next states", batch.next_states.len(), n * sd),
            ("batch terminals", batch.terminals.len(), n),
            ("batch horizons", batch.horizons.len(), n),
        ] {
            if got != expected {
                return Err(Error::Shape {
                    what,
                    expected,
                    got,
                });
            }
        }
        let transformed;
        let batch = match self.config.state_input {
            StateInput::Raw => batch,
            input => {
                let mut b = batch.clone();
                b.states = input.apply(&batch.states).into_owned();
                b.next_states = input.apply(&batch.next_states).into_owned();
                transformed = b;
                &transformed
            }
        };
        let mut maps = std::mem::take(&mut self.maps);
        let mut next_maps = std::mem::take(&mut self.next_maps);
        batch.unpack_maps(&batch.maps, &mut maps);
        batch.unpack_maps(&batch.next_maps, &mut next_maps);
        let report = match self.engine {
            Engine::Cpu(_) => self.cpu_update(batch, &maps, &next_maps, demo_rows),
            Engine::Burn => self.burn_update(batch, &maps, &next_maps, demo_rows),
        };
        self.maps = maps;
        self.next_maps = next_maps;
        if report.is_ok() {
            self.updates += 1;
        }
        report
    }

    fn cpu_update(
        &mut self,
        batch: &TransitionBatch,
        maps: &[f32],
        next_maps: &[f32],
        demo_rows: std::ops::Range<usize>,
    ) -> Result<UpdateReport> {
        let n = batch.len();
        let noise_next = self.noise_values(n);
        let noise_pi = self.noise_values(n);
        let step = self.updates;
        let target_entropy = self.target_entropy;
        let Engine::Cpu(cpu) = &mut self.engine else {
            return Err(Error::Config("no CPU learner".into()));
        };
        cpu.update(
            &self.config,
            target_entropy,
            &Inputs {
                maps,
                states: &batch.states,
                next_maps,
                next_states: &batch.next_states,
                actions: &batch.actions,
                rewards: &batch.rewards,
                terminals: &batch.terminals,
                horizons: &batch.horizons,
                noise_next: &noise_next,
                noise_pi: &noise_pi,
                demo_rows,
            },
            step,
        )
    }

    fn burn_update(
        &mut self,
        batch: &TransitionBatch,
        maps: &[f32],
        next_maps: &[f32],
        demo_rows: std::ops::Range<usize>,
    ) -> Result<UpdateReport> {
        let n = batch.len();
        let cfg = &self.config;
        let (ad, sd) = (cfg.action_dim, cfg.encoder.state_dim);
        let cells = cfg.encoder.map_side * cfg.encoder.map_side;
        let dev = self.train_device.clone();
        let o_m = tensor2(maps, cells, &dev);
        let o_s = tensor2(&batch.states, sd, &dev);
        let n_m = tensor2(next_maps, cells, &dev);
        let n_s = tensor2(&batch.next_states, sd, &dev);
        let act = tensor2(&batch.actions, ad, &dev);
        let rew = tensor2(&batch.rewards, 1, &dev);
        // gamma^k (1 - d): the bootstrap weight of a k-step transition.
        let bootstrap: Vec<f32> = batch
            .terminals
            .iter()
            .zip(&batch.horizons)
            .map(|(d, k)| (1.0 - d) * cfg.gamma.powf(*k))
            .collect();
        let bootstrap = tensor2(&bootstrap, 1, &dev);
        let tau = cfg.tau;

        let (Some(actor), Some(critic), Some(log_alpha)) =
            (self.actor.take(), self.critic.take(), self.log_alpha.take())
        else {
            return Err(Error::Config("SAC is in a failed state".into()));
        };
        let alpha = log_alpha.alpha().detach();
        let alpha_value = scalar(alpha.clone());
        // Target: y = r + gamma (1 - d) (min Q'(o', a') - alpha log pi(a'|o')).
        let noise = self.noise(n, &dev);
        let next = squashed_gaussian(actor.forward(n_m.clone(), n_s.clone()), noise);
        let next_q = self.target.q_min(n_m, n_s, next.action.detach()).detach();
        let soft = next_q - next.log_prob.detach() * alpha_value;
        let y = (rew + bootstrap * soft).detach();

        // Critic.
        let (q1, q2) = critic.heads(
            critic.encoder.forward(o_m.clone(), o_s.clone()),
            act.clone(),
        );
        let q_mean = scalar(q1.clone().mean().detach());
        let critic_loss = match self.config.critic_loss {
            CriticLoss::Mse => {
                ((q1 - y.clone()).powf_scalar(2.0).mean() + (q2 - y).powf_scalar(2.0).mean()) * 0.5
            }
            CriticLoss::Huber => {
                // 0.5 min(|e|, 1)^2 + (|e| - min(|e|, 1)): Huber with delta 1.
                let huber = |e: Tensor<2>| {
                    let a = e.abs();
                    let quad = a.clone().clamp_max(1.0);
                    (quad.clone().powf_scalar(2.0) * 0.5 + (a - quad)).mean()
                };
                huber(q1 - y.clone()) + huber(q2 - y)
            }
        };
        let critic_loss_value = scalar(critic_loss.clone().detach());
        let step = self.updates;
        let critic = match self
            .critic_opt
            .minimise("critic loss", critic_loss, critic.clone())
        {
            Ok(c) => c,
            Err(e) => {
                self.restore(actor, critic, log_alpha);
                return Err(e.into());
            }
        };

        // Actor, on the updated critic's features (no gradient into them).
        let features = critic.encoder.forward(o_m.clone(), o_s.clone()).detach();
        let noise = self.noise(n, &dev);
        let head = actor.forward(o_m, o_s);
        let pi = squashed_gaussian(head.clone(), noise);
        let (q1, q2) = critic.heads(features.clone(), pi.action);
        let q = q1.min_pair(q2);
        let mut actor_loss = (pi.log_prob.clone() * alpha_value - q.clone()).mean();
        let mut bc_kept = None;
        if let (Some(bc_alpha), false) = (self.config.bc_alpha, demo_rows.is_empty()) {
            // TD3+BC (the CPU path's comment): the coefficient is a constant.
            let coef = scalar(q.clone().abs().mean().detach()) / bc_alpha;
            let mean = head.slice([demo_rows.clone(), 0..ad]).tanh();
            let demo = act.slice([demo_rows.clone(), 0..ad]);
            let mut sq = (mean - demo.clone()).powf_scalar(2.0);
            if self.config.bc_q_filter {
                // Nair et al.'s Q-filter (the CPU path's comment).
                let rows = demo_rows.clone();
                let width = features.dims()[1];
                let (d1, d2) = critic.heads(features.slice([rows.clone(), 0..width]), demo);
                let q_demo = d1.min_pair(d2).detach();
                let keep = q_demo
                    .greater(q.clone().slice([rows, 0..1]).detach())
                    .float();
                bc_kept = Some(scalar(keep.clone().mean()));
                sq = sq * keep;
            } else {
                bc_kept = Some(1.0);
            }
            actor_loss = actor_loss + sq.mean() * coef;
        }
        let actor_loss_value = scalar(actor_loss.clone().detach());
        if !actor_loss_value.is_finite() {
            self.restore(actor, critic, log_alpha);
            return Err(mm_nn::Error::NotFinite {
                what: format!("actor loss ({actor_loss_value})"),
                step,
            }
            .into());
        }
        let actor = self.actor_opt.apply(actor_loss.backward(), actor);

        // Temperature: minimise -log alpha (log pi + target entropy).
        let log_prob = pi.log_prob.detach();
        let entropy = -scalar(log_prob.clone().mean());
        let alpha_loss = (log_alpha.value.val().reshape([1, 1]) * (log_prob + self.target_entropy))
            .mean()
            .neg();
        let log_alpha =
            match self
                .alpha_opt
                .minimise("temperature loss", alpha_loss, log_alpha.clone())
            {
                Ok(a) => a,
                Err(e) => {
                    self.restore(actor, critic, log_alpha);
                    return Err(e.into());
                }
            };

        self.target = polyak(
            std::mem::replace(&mut self.target, critic.clone()),
            &critic,
            tau,
        );
        let alpha = scalar(log_alpha.alpha());
        self.restore(actor, critic, log_alpha);
        Ok(UpdateReport {
            critic_loss: critic_loss_value,
            actor_loss: actor_loss_value,
            alpha,
            entropy,
            q_mean,
            bc_kept,
        })
    }

    fn restore(&mut self, actor: Actor, critic: Critic, log_alpha: LogAlpha) {
        self.actor = Some(actor);
        self.critic = Some(critic);
        self.log_alpha = Some(log_alpha);
    }

    /// Actions for a batch of observations (`[obs.len(), action_dim]` into
    /// `out`): sampled in [`ActMode::Stochastic`], `tanh(mean)` in
    /// [`ActMode::Deterministic`]. No gradient is tracked.
    pub fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> Result<()> {
        let n = obs.len();
        let ad = self.config.action_dim;
        if out.len() != n * ad {
            return Err(Error::Shape {
                what: "action output",
                expected: n * ad,
                got: out.len(),
            });
        }
        let head = self.policy_head(&obs.maps, &obs.states)?;
        match mode {
            ActMode::Deterministic => {
                for (r, o) in out.chunks_exact_mut(ad).enumerate() {
                    for (j, v) in o.iter_mut().enumerate() {
                        *v = head[r * 2 * ad + j].tanh();
                    }
                }
            }
            ActMode::Stochastic => {
                let noise = self.noise_values(n);
                let mut sample = Squashed::default();
                squash(&head, &noise, ad, &mut sample);
                out.copy_from_slice(&sample.action);
            }
        }
        Ok(())
    }

    /// The actor's head output `[batch, 2 * action_dim]` for maps `[batch,
    /// cells]` and states `[batch, state_dim]` (for planners: the mean is
    /// the first half, `tanh` of it the deterministic action).
    pub fn policy_head(&mut self, maps: &[f32], states: &[f32]) -> Result<Vec<f32>> {
        let n = self.rows(maps, states)?;
        let input = self.config.state_input.apply(states);
        let states = &*input;
        if let Engine::Cpu(cpu) = &mut self.engine {
            let mut out = Vec::new();
            cpu.policy_head(maps, states, n, &mut out)?;
            return Ok(out);
        }
        let (m, s) = self.inputs(maps, states, n);
        let actor = self
            .actor
            .as_ref()
            .ok_or(Error::Config("no actor".into()))?;
        Ok(actor
            .valid()
            .forward(m, s)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default())
    }

    /// `min(Q1, Q2)` of each `(o, a)` pair (maps `[batch, cells]`, states
    /// `[batch, state_dim]`, actions `[batch, action_dim]`), no gradient.
    pub fn q_values(&mut self, maps: &[f32], states: &[f32], actions: &[f32]) -> Result<Vec<f32>> {
        let n = self.rows(maps, states)?;
        let input = self.config.state_input.apply(states);
        let states = &*input;
        let ad = self.config.action_dim;
        if actions.len() != n * ad {
            return Err(Error::Shape {
                what: "actions",
                expected: n * ad,
                got: actions.len(),
            });
        }
        if let Engine::Cpu(cpu) = &mut self.engine {
            let mut out = Vec::new();
            cpu.q_min(maps, states, actions, n, ad, &mut out)?;
            return Ok(out);
        }
        let (m, s) = self.inputs(maps, states, n);
        let critic = self
            .critic
            .as_ref()
            .ok_or(Error::Config("no critic".into()))?;
        let q = critic
            .valid()
            .q_min(m, s, tensor2(actions, ad, &self.device));
        Ok(q.into_data().try_to_vec::<f32>().unwrap_or_default())
    }

    /// Rows of an observation batch, checked against the config.
    fn rows(&self, maps: &[f32], states: &[f32]) -> Result<usize> {
        let cfg = &self.config.encoder;
        let (cells, sd) = (cfg.map_side * cfg.map_side, cfg.state_dim);
        let n = states
            .len()
            .checked_div(sd)
            .unwrap_or_else(|| maps.len() / cells.max(1));
        for (what, expected, got) in [
            ("state vectors", n * sd, states.len()),
            ("maps", n * cells, maps.len()),
        ] {
            if expected != got {
                return Err(Error::Shape {
                    what,
                    expected,
                    got,
                });
            }
        }
        Ok(n)
    }

    fn inputs(&self, maps: &[f32], states: &[f32], n: usize) -> (Tensor<2>, Tensor<2>) {
        let cfg = &self.config.encoder;
        let (cells, sd) = (cfg.map_side * cfg.map_side, cfg.state_dim);
        (
            Tensor::from_data(TensorData::new(maps.to_vec(), [n, cells]), &self.device),
            Tensor::from_data(TensorData::new(states.to_vec(), [n, sd]), &self.device),
        )
    }

    /// The burn modules with the CPU path's current parameters written
    /// into them (the modules themselves with [`Backend::Burn`]).
    fn burn_modules(&self) -> Result<(Actor, Critic, Critic, LogAlpha)> {
        let (Some(actor), Some(critic), Some(log_alpha)) =
            (&self.actor, &self.critic, &self.log_alpha)
        else {
            return Err(Error::Config("SAC is in a failed state".into()));
        };
        let Engine::Cpu(cpu) = &self.engine else {
            return Ok((
                actor.clone(),
                critic.clone(),
                self.target.clone(),
                log_alpha.clone(),
            ));
        };
        Ok((
            cpu.actor_net.to_burn(actor.clone(), &cpu.actor),
            cpu.critic_net.to_burn(critic.clone(), &cpu.critic),
            cpu.critic_net.to_burn(self.target.clone(), &cpu.target),
            LogAlpha::new(cpu.log_alpha.exp(), &self.train_device),
        ))
    }

    /// Writes the networks and the temperature (not the optimiser moments)
    /// to `path`, with the config and the update count as metadata.
    pub fn save(&self, path: &Path) -> Result<()> {
        let (actor, critic, target, log_alpha) = self.burn_modules()?;
        let mut ck = Checkpoint::new();
        ck.add_module("actor", &actor);
        ck.add_module("critic", &critic);
        ck.add_module("target", &target);
        ck.add_module("log_alpha", &log_alpha);
        ck.set_meta("kind", "mm-sac");
        ck.set_meta("config", config_json(&self.config)?);
        ck.set_meta("updates", self.updates.to_string());
        Ok(ck.write(path)?)
    }

    /// Loads networks saved by [`Sac::save`] (by either backend). Refused,
    /// naming why: a file of another kind, another config, or other tensor
    /// names or shapes. The optimisers start afresh.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let ck =
            Checkpoint::read_expecting_config(path, "mm-sac", "a SAC checkpoint", &self.config)?;
        self.load_from(&ck, path)
    }

    /// The networks of `ck` (read from `path`, its config already checked).
    fn load_from(&mut self, ck: &Checkpoint, path: &Path) -> Result<()> {
        let (actor, critic, target, log_alpha) = self.burn_modules()?;
        let (a, c, t, l) = (
            ck.load_module("actor", actor, path)?,
            ck.load_module("critic", critic, path)?,
            ck.load_module("target", target, path)?,
            ck.load_module("log_alpha", log_alpha, path)?,
        );
        let updates = ck.meta("updates", path)?.parse().unwrap_or(0);
        if let Engine::Cpu(cpu) = &mut self.engine {
            **cpu = CpuSac::new(&self.config, &a, &c, &t, &l)?;
        }
        self.target = t;
        self.updates = updates;
        self.restore(a, c, l);
        Ok(())
    }

    /// The SAC a checkpoint of [`Sac::save`] holds, built with the config
    /// the file records (on the default backend; `seed` drives stochastic
    /// actions): a trained policy for use outside the run that made it.
    /// Refused, naming the file, when it is not a SAC checkpoint or its
    /// recorded config does not parse.
    pub fn from_checkpoint(path: &Path, seed: u64) -> Result<Self> {
        let ck = Checkpoint::read_of_kind(path, "mm-sac", "a SAC checkpoint")?;
        let json = ck.meta("config", path)?;
        let config: SacConfig = serde_json::from_str(json).map_err(|e| {
            Error::Config(format!(
                "{}: the config it records does not parse: {e}",
                path.display()
            ))
        })?;
        let mut sac = Self::new(config, seed)?;
        sac.load_from(&ck, path)?;
        Ok(sac)
    }
}

fn config_json(config: &SacConfig) -> Result<String> {
    serde_json::to_string(config).map_err(|e| Error::Config(format!("config to JSON: {e}")))
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// The actor as a policy (no warm-up: [`crate::SacLearner::act`] adds it),
/// for a planner's proposals.
impl mm_core::Policy for Sac {
    fn act(&mut self, obs: &ObsBatch, mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        Ok(Sac::act(self, obs, mode, out)?)
    }
}

/// The actor's squashed Gaussian summarised for a planner: the mean
/// `tanh(mu)` (the deterministic action) and the spread of the squashed
/// action to first order, `(1 - tanh(mu)^2) sigma` (the delta method: the
/// Gaussian's standard deviation through `tanh`'s slope at the mean).
impl mm_core::ActionDistribution for Sac {
    fn action_distribution(
        &mut self,
        obs: &ObsBatch,
        mean: &mut [f32],
        std: &mut [f32],
    ) -> mm_core::Result<()> {
        let ad = self.config.action_dim;
        let n = obs.len();
        for (what, got) in [("action means", mean.len()), ("action spreads", std.len())] {
            if got != n * ad {
                return Err(mm_core::Error::Shape {
                    what,
                    expected: n * ad,
                    got,
                });
            }
        }
        let head = self.policy_head(&obs.maps, &obs.states)?;
        let half = 0.5 * (mm_nn::LOG_STD_MAX - mm_nn::LOG_STD_MIN);
        for r in 0..n {
            let (mu, raw) = head[r * 2 * ad..][..2 * ad].split_at(ad);
            for j in 0..ad {
                let m = mu[j].tanh();
                let sigma = ((raw[j].tanh() + 1.0) * half + mm_nn::LOG_STD_MIN).exp();
                mean[r * ad + j] = m;
                std[r * ad + j] = (1.0 - m * m) * sigma;
            }
        }
        Ok(())
    }
}

/// The critic `min(Q1, Q2)(o, a)`, for a planner's horizon value (paper
/// equation 8).
impl mm_core::QFunction for Sac {
    fn q_values(
        &mut self,
        obs: &ObsBatch,
        actions: &[f32],
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let q = Sac::q_values(self, &obs.maps, &obs.states, actions)?;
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

impl mm_core::Resumable for Sac {
    /// The update count, the noise generator and, on [`Backend::Cpu`], the
    /// flat parameters and Adam moments of the CPU path; on
    /// [`Backend::Burn`], the modules and burn's optimiser records.
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        state.put_rng(&key(prefix, "rng"), &self.rng);
        state.put_u64(key(prefix, "updates"), self.updates);
        if let Engine::Cpu(cpu) = &self.engine {
            cpu.save_state(&key(prefix, "cpu"), state);
            return Ok(());
        }
        let (Some(actor), Some(critic), Some(log_alpha)) =
            (&self.actor, &self.critic, &self.log_alpha)
        else {
            return Err(mm_core::Error::other(Error::Config(
                "SAC is in a failed state".into(),
            )));
        };
        mm_nn::state::put_module(state, &key(prefix, "actor"), actor);
        mm_nn::state::put_module(state, &key(prefix, "critic"), critic);
        mm_nn::state::put_module(state, &key(prefix, "target"), &self.target);
        mm_nn::state::put_module(state, &key(prefix, "log_alpha"), log_alpha);
        self.actor_opt
            .save_state(&key(prefix, "actor_opt"), actor, state)?;
        self.critic_opt
            .save_state(&key(prefix, "critic_opt"), critic, state)?;
        self.alpha_opt
            .save_state(&key(prefix, "alpha_opt"), log_alpha, state)?;
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        use mm_nn::state::load_module;
        self.rng = state.rng(&key(prefix, "rng"))?;
        self.updates = state.u64(&key(prefix, "updates"))?;
        if let Engine::Cpu(cpu) = &mut self.engine {
            return cpu.load_state(&key(prefix, "cpu"), state);
        }
        let (Some(actor), Some(critic), Some(log_alpha)) =
            (self.actor.take(), self.critic.take(), self.log_alpha.take())
        else {
            return Err(mm_core::Error::other(Error::Config(
                "SAC is in a failed state".into(),
            )));
        };
        let actor = load_module(state, &key(prefix, "actor"), actor)?;
        let critic = load_module(state, &key(prefix, "critic"), critic)?;
        let log_alpha = load_module(state, &key(prefix, "log_alpha"), log_alpha)?;
        self.target = load_module(state, &key(prefix, "target"), self.target.clone())?;
        let actor = self
            .actor_opt
            .load_state(&key(prefix, "actor_opt"), actor, state)?;
        let critic = self
            .critic_opt
            .load_state(&key(prefix, "critic_opt"), critic, state)?;
        let log_alpha = self
            .alpha_opt
            .load_state(&key(prefix, "alpha_opt"), log_alpha, state)?;
        self.restore(actor, critic, log_alpha);
        Ok(())
    }
}
