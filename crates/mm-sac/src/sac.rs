//! The SAC learner: networks, optimisers, one update, acting.

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use mm_core::{ActMode, ObsBatch};
use mm_nn::checkpoint::Checkpoint;
use mm_nn::{
    LrSchedule, MapEncoderConfig, Optimizer, OptimizerConfig, init_params, polyak,
    squashed_gaussian, squashed_mode,
};
use mm_replay::TransitionBatch;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::nets::{Actor, Critic, LogAlpha};
use crate::{Error, Result};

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
    /// Per-tensor gradient clipping norm, or none.
    pub grad_clip: Option<f32>,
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
        if self.target_entropy.is_some_and(|t| !t.is_finite()) {
            return Err(Error::Config("target_entropy is not finite".into()));
        }
        self.encoder.validate()?;
        Ok(())
    }
}

/// SAC: actor, twin critic, target critic, temperature, and an optimiser
/// for each of the three learned parts.
#[derive(Debug)]
pub struct Sac {
    config: SacConfig,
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
    /// `0.5 (MSE(Q1, y) + MSE(Q2, y))`.
    pub critic_loss: f32,
    /// `E[alpha log pi - min Q]`.
    pub actor_loss: f32,
    /// The temperature after the update.
    pub alpha: f32,
    /// `-E[log pi]` of the batch.
    pub entropy: f32,
    /// Mean `Q1` on the batch.
    pub q_mean: f32,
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
    /// update drawn from it too).
    pub fn new(config: SacConfig, seed: u64) -> Result<Self> {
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
                &train_device,
            )?,
            &mut rng,
        );
        let target = critic.clone().no_grad();
        let optim = || {
            Optimizer::new(OptimizerConfig {
                grad_clip: config.grad_clip,
                ..OptimizerConfig::adam(config.lr)
            })
        };
        Ok(Self {
            target_entropy: config.target_entropy.unwrap_or(-(config.action_dim as f32)),
            log_alpha: Some(LogAlpha::new(config.init_alpha, &train_device)),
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

    /// The current entropy temperature.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.as_ref().map_or(0.0, |a| scalar(a.alpha()))
    }

    fn noise(&mut self, rows: usize, device: &Device) -> Tensor<2> {
        let dim = self.config.action_dim;
        let values: Vec<f32> = (0..rows * dim).map(|_| normal(&mut self.rng)).collect();
        tensor2(&values, dim, device)
    }

    /// One update of critic, actor and temperature on `batch`, then the
    /// target critic. A non-finite loss is an error naming it and the step;
    /// the networks are then those before the failed part of the update.
    pub fn update(&mut self, batch: &TransitionBatch) -> Result<UpdateReport> {
        let n = batch.len();
        let cfg = &self.config;
        let (ad, sd) = (cfg.action_dim, cfg.encoder.state_dim);
        let cells = cfg.encoder.map_side * cfg.encoder.map_side;
        for (what, got, expected) in [
            ("batch actions", batch.actions.len(), n * ad),
            ("batch states", batch.states.len(), n * sd),
            ("batch map cells", batch.map_cells, cells),
        ] {
            if got != expected {
                return Err(Error::Shape {
                    what,
                    expected,
                    got,
                });
            }
        }
        let dev = self.train_device.clone();
        let (mut maps, mut next_maps) = (Vec::new(), Vec::new());
        batch.unpack_maps(&batch.maps, &mut maps);
        batch.unpack_maps(&batch.next_maps, &mut next_maps);
        let o_m = tensor2(&maps, cells, &dev);
        let o_s = tensor2(&batch.states, sd, &dev);
        let n_m = tensor2(&next_maps, cells, &dev);
        let n_s = tensor2(&batch.next_states, sd, &dev);
        let act = tensor2(&batch.actions, ad, &dev);
        let rew = tensor2(&batch.rewards, 1, &dev);
        let not_done = tensor2(&batch.terminals, 1, &dev).neg() + 1.0;
        let (gamma, tau) = (cfg.gamma, cfg.tau);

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
        let y = (rew + not_done * soft * gamma).detach();

        // Critic.
        let (q1, q2) = critic.heads(critic.encoder.forward(o_m.clone(), o_s.clone()), act);
        let q_mean = scalar(q1.clone().mean().detach());
        let critic_loss =
            ((q1 - y.clone()).powf_scalar(2.0).mean() + (q2 - y).powf_scalar(2.0).mean()) * 0.5;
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
        let pi = squashed_gaussian(actor.forward(o_m, o_s), noise);
        let (q1, q2) = critic.heads(features, pi.action);
        let actor_loss = (pi.log_prob.clone() * alpha_value - q1.min_pair(q2)).mean();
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
        self.updates += 1;
        Ok(UpdateReport {
            critic_loss: critic_loss_value,
            actor_loss: actor_loss_value,
            alpha,
            entropy,
            q_mean,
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
        let dev = self.device.clone();
        let action = match mode {
            ActMode::Deterministic => squashed_mode(head),
            ActMode::Stochastic => {
                let noise = self.noise(n, &dev);
                squashed_gaussian(head, noise).action
            }
        };
        let values = action.into_data().try_to_vec::<f32>().unwrap_or_default();
        if values.len() != out.len() {
            return Err(Error::Shape {
                what: "actions",
                expected: out.len(),
                got: values.len(),
            });
        }
        out.copy_from_slice(&values);
        Ok(())
    }

    /// The actor's head output `[batch, 2 * action_dim]` for maps `[batch,
    /// cells]` and states `[batch, state_dim]` (for planners: the mean is
    /// the first half, `tanh` of it the deterministic action).
    pub fn policy_head(&self, maps: &[f32], states: &[f32]) -> Result<Tensor<2>> {
        let (m, s) = self.inputs(maps, states)?;
        let actor = self
            .actor
            .as_ref()
            .ok_or(Error::Config("no actor".into()))?;
        Ok(actor.valid().forward(m, s))
    }

    /// `min(Q1, Q2)` of each `(o, a)` pair (maps `[batch, cells]`, states
    /// `[batch, state_dim]`, actions `[batch, action_dim]`), no gradient.
    pub fn q_values(&self, maps: &[f32], states: &[f32], actions: &[f32]) -> Result<Vec<f32>> {
        let (m, s) = self.inputs(maps, states)?;
        let n = m.dims()[0];
        let ad = self.config.action_dim;
        if actions.len() != n * ad {
            return Err(Error::Shape {
                what: "actions",
                expected: n * ad,
                got: actions.len(),
            });
        }
        let critic = self
            .critic
            .as_ref()
            .ok_or(Error::Config("no critic".into()))?;
        let q = critic
            .valid()
            .q_min(m, s, tensor2(actions, ad, &self.device));
        Ok(q.into_data().try_to_vec::<f32>().unwrap_or_default())
    }

    fn inputs(&self, maps: &[f32], states: &[f32]) -> Result<(Tensor<2>, Tensor<2>)> {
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
        Ok((
            Tensor::from_data(TensorData::new(maps.to_vec(), [n, cells]), &self.device),
            Tensor::from_data(TensorData::new(states.to_vec(), [n, sd]), &self.device),
        ))
    }

    /// Writes the networks and the temperature (not the optimiser moments)
    /// to `path`, with the config and the update count as metadata.
    pub fn save(&self, path: &Path) -> Result<()> {
        let (Some(actor), Some(critic), Some(log_alpha)) =
            (&self.actor, &self.critic, &self.log_alpha)
        else {
            return Err(Error::Config("SAC is in a failed state".into()));
        };
        let mut ck = Checkpoint::new();
        ck.add_module("actor", actor);
        ck.add_module("critic", critic);
        ck.add_module("target", &self.target);
        ck.add_module("log_alpha", log_alpha);
        ck.set_meta("kind", "mm-sac");
        ck.set_meta("config", config_json(&self.config)?);
        ck.set_meta("updates", self.updates.to_string());
        Ok(ck.write(path)?)
    }

    /// Loads networks saved by [`Sac::save`]. Refused, naming why: a file
    /// of another kind, another config, or other tensor names or shapes.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let ck = Checkpoint::read(path)?;
        let bad = |why: String| {
            Error::Nn(mm_nn::Error::Checkpoint {
                path: path.display().to_string(),
                why,
            })
        };
        if ck.meta("kind", path)? != "mm-sac" {
            return Err(bad("not a SAC checkpoint".into()));
        }
        let ours = config_json(&self.config)?;
        let theirs = ck.meta("config", path)?;
        if theirs != ours {
            return Err(bad(format!(
                "saved with another SAC config: {theirs} (this one: {ours})"
            )));
        }
        let (Some(actor), Some(critic), Some(log_alpha)) =
            (self.actor.take(), self.critic.take(), self.log_alpha.take())
        else {
            return Err(Error::Config("SAC is in a failed state".into()));
        };
        let loaded = (|| -> Result<(Actor, Critic, Critic, LogAlpha)> {
            Ok((
                ck.load_module("actor", actor.clone(), path)?,
                ck.load_module("critic", critic.clone(), path)?,
                ck.load_module("target", self.target.clone(), path)?,
                ck.load_module("log_alpha", log_alpha.clone(), path)?,
            ))
        })();
        match loaded {
            Ok((a, c, t, l)) => {
                self.target = t;
                self.updates = ck.meta("updates", path)?.parse().unwrap_or(0);
                self.restore(a, c, l);
                Ok(())
            }
            Err(e) => {
                self.restore(actor, critic, log_alpha);
                Err(e)
            }
        }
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
