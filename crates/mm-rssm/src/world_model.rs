//! Training on replay windows, online filtering and batched imagination.

use std::path::Path;

use burn::module::Module as _;
use burn::tensor::activation::{log_softmax, softplus};
use burn::tensor::{Device, Tensor, TensorData};
use mm_core::{Imagination, ObsBatch};
use mm_nn::checkpoint::Checkpoint;
use mm_nn::{Optimizer, OptimizerConfig, TwoHot, init_params, symlog};
use mm_replay::{Store, WindowBatch};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

use crate::cpu_train::{CpuTrainer, Losses, Targets};
use crate::dist::{kl_losses, straight_through, unimix_probs};
use crate::error::check_len;
use crate::fast::{FastNet, Scratch};
use crate::model::RssmNet;
use crate::rollout::{self, BurnKernels, CpuKernels, Kernels, cat_rows};
use crate::{Error, ImaginationMode, Result, RssmConfig, TrainEngine};

/// Losses of one training step (means over the real transitions).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainStats {
    /// The weighted total that was minimised.
    pub loss: f32,
    /// Map reconstruction, binary cross-entropy summed over cells.
    pub map: f32,
    /// State reconstruction, squared error in symlog space summed over values.
    pub state: f32,
    /// Reward, two-hot cross-entropy.
    pub reward: f32,
    /// Continuation, binary cross-entropy.
    pub cont: f32,
    /// `KL[post || prior]` before free bits, nats.
    pub kl: f32,
    /// Each transition's loss, `[batch, length]` (0 on padding): the
    /// world model's prediction error `P_per` for AES.
    pub per_transition: Vec<f32>,
    /// With [`WorldModel::set_keep_posterior`]: the posterior states of
    /// every real (window, step) of the batch (padding left out), in
    /// window-major order, step 0 the window's first observation (where
    /// Dreamer V3 starts its imagined rollouts); `None` otherwise.
    pub posterior: Option<Belief>,
}

/// The filtered model state `(h, z)` of some environments (or imagined
/// candidates), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Belief {
    /// Rows.
    pub len: usize,
    /// `h`, `[len, deter]`.
    pub deter: Vec<f32>,
    /// `z` one-hot, `[len, stoch * classes]`.
    pub stoch: Vec<f32>,
}

impl Belief {
    /// The rows `rows` of this belief, in that order (each index below
    /// `len`, as the caller has checked).
    pub fn select(&self, rows: &[usize]) -> Belief {
        let n = self.len.max(1);
        let (dw, sw) = (self.deter.len() / n, self.stoch.len() / n);
        let mut out = Belief {
            len: rows.len(),
            deter: Vec::with_capacity(rows.len() * dw),
            stoch: Vec::with_capacity(rows.len() * sw),
        };
        for &r in rows {
            out.deter
                .extend_from_slice(&self.deter[r * dw..(r + 1) * dw]);
            out.stoch
                .extend_from_slice(&self.stoch[r * sw..(r + 1) * sw]);
        }
        out
    }

    /// Each row repeated `times` times in place (row `i` becomes rows
    /// `i * times .. (i + 1) * times`): the start of `times` candidates per
    /// environment.
    pub fn repeat_rows(&self, times: usize) -> Belief {
        let rep = |v: &[f32], w: usize| {
            let mut out = Vec::with_capacity(v.len() * times);
            for row in v.chunks_exact(w.max(1)) {
                for _ in 0..times {
                    out.extend_from_slice(row);
                }
            }
            out
        };
        let dw = self.deter.len() / self.len.max(1);
        let sw = self.stoch.len() / self.len.max(1);
        Belief {
            len: self.len * times,
            deter: rep(&self.deter, dw),
            stoch: rep(&self.stoch, sw),
        }
    }
}

/// A policy on model features, `(features [rows, feature_dim], actions out
/// [rows, action_dim])` ([`Actions::Features`]).
pub type FeaturePolicy<'a> = dyn FnMut(&[f32], &mut [f32]) -> Result<()> + 'a;

/// Where the actions of an imagined rollout come from.
pub enum Actions<'a> {
    /// Given sequences, `[rows, horizon, action_dim]`.
    Given(&'a [f32]),
    /// A policy on the decoded observation of every imagined step
    /// (including the start): `(observations, actions out [rows,
    /// action_dim])`.
    Policy(&'a mut dyn FnMut(&ObsBatch, &mut [f32]) -> Result<()>),
    /// A policy on the model state of every imagined step (including the
    /// start): `(features [rows, deter + stoch * classes], actions out
    /// [rows, action_dim])`, Dreamer V3's actor. The features of every
    /// step come back in [`Imagined::features`].
    Features(&'a mut FeaturePolicy<'a>),
}

impl std::fmt::Debug for Actions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Actions::Given(a) => f.debug_tuple("Given").field(&a.len()).finish(),
            Actions::Policy(_) => f.write_str("Policy(..)"),
            Actions::Features(_) => f.write_str("Features(..)"),
        }
    }
}

/// What an imagined rollout predicts: `mm-core`'s [`Imagination`]
/// (rewards and continuation probabilities `[rows, horizon]`, the actions
/// taken `[rows, horizon, action_dim]`, the decoded observation after the
/// last step, maps as occupancy probabilities, for the critic of paper
/// equation 8), every step's decoded observation when asked for, and the
/// model state after the last step.
#[derive(Debug, Clone, PartialEq)]
pub struct Imagined {
    /// The rollout as the planner sees it.
    pub imagination: Imagination,
    /// The decoded observation after every step, when asked for.
    pub steps: Vec<ObsBatch>,
    /// The model state after the last step.
    pub belief: Belief,
    /// With [`Actions::Features`]: the features of the start and of every
    /// imagined step, `horizon + 1` blocks of `[rows, deter + stoch *
    /// classes]` (step-major); empty otherwise.
    pub features: Vec<f32>,
}

/// A recurrent state-space world model with its optimiser.
#[derive(Debug)]
pub struct WorldModel {
    config: RssmConfig,
    net: Option<RssmNet>,
    /// The inference copy, refreshed after training.
    infer: Option<RssmNet>,
    opt: Optimizer,
    /// Parameters' initialisation, training's samples and the latent
    /// samples of filtering and imagination ([`WorldModel::fork_noise`]).
    rng: mm_core::ForkableRng,
    twohot: TwoHot,
    device: Device,
    train_device: Device,
    steps: u64,
    window: WindowBatch,
    inference: Inference,
    /// The flat copy of the networks for the CPU inference path, refreshed
    /// after training.
    fast: Option<FastNet>,
    scratch: Scratch,
    /// The CPU training path's parameters and Adam
    /// ([`TrainEngine::Cpu`]), built from the networks at the first step.
    cpu: Option<Box<CpuTrainer>>,
    /// Whether training steps report their posterior states
    /// ([`TrainStats::posterior`]).
    keep_posterior: bool,
}

/// Which implementation filters and imagines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Inference {
    /// `mm-rssm`'s flat-buffer path on `mm-nn`'s CPU kernels (the default;
    /// equal to burn's outputs within float rounding).
    #[default]
    Cpu,
    /// burn's tensor ops (the route to a GPU backend).
    Burn,
}

/// The rows of `belief` whose `real` flag is set (a window's padding
/// dropped).
fn real_rows(belief: Belief, real: &[f32]) -> Belief {
    if real.iter().all(|&r| r > 0.0) {
        return belief;
    }
    let kept: Vec<usize> = (0..real.len()).filter(|&i| real[i] > 0.0).collect();
    belief.select(&kept)
}

/// The error of a CPU inference copy missing after it was built.
fn not_built() -> Error {
    Error::Config("the CPU inference copy is not built".into())
}

pub(crate) fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// `-log sigmoid(x)` for target 1 and `-log(1 - sigmoid(x))` for 0,
/// stably: `softplus(x) - x y`, summed over the last dimension: `[n, 1]`.
fn bce_with_logits(logits: Tensor<2>, targets: Tensor<2>) -> Tensor<2> {
    (softplus(logits.clone(), 1.0) - logits * targets).sum_dim(1)
}

/// The config as checkpoints record it: the training engine left out (it
/// does not change the networks, so either engine loads either's files).
fn network_json(config: &RssmConfig) -> Result<String> {
    let networks = RssmConfig {
        train_engine: TrainEngine::Burn,
        ..config.clone()
    };
    serde_json::to_string(&networks).map_err(|e| Error::Config(e.to_string()))
}

/// The world model's Adam settings (both engines).
fn optimizer_config(config: &RssmConfig) -> OptimizerConfig {
    OptimizerConfig {
        lr: config.lr,
        grad_clip: config.grad_clip,
        clip_norm: mm_nn::ClipNorm::PerTensor,
        epsilon: config.epsilon,
    }
}

impl WorldModel {
    /// A fresh model whose parameters and samples come from `seed`.
    pub fn new(config: RssmConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let train_device = mm_nn::train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = init_params(RssmNet::new(&config, &train_device)?, &mut rng);
        let opt = Optimizer::new(optimizer_config(&config))?;
        Ok(Self {
            twohot: TwoHot::new(config.reward_bins, -20.0, 20.0),
            infer: None,
            net: Some(net),
            opt,
            rng: mm_core::ForkableRng::from_main(rng),
            device: mm_nn::device(),
            train_device,
            steps: 0,
            window: WindowBatch::default(),
            inference: Inference::default(),
            fast: None,
            scratch: Scratch::default(),
            cpu: None,
            keep_posterior: false,
            config,
        })
    }

    /// Whether each training step reports the posterior states of its
    /// batch ([`TrainStats::posterior`]; off by default: a copy of
    /// `batch * (length + 1)` model states per step).
    pub fn set_keep_posterior(&mut self, on: bool) {
        self.keep_posterior = on;
    }

    /// The features `[h, z]` of each row of `belief` (`len` rows of
    /// `deter + stoch_flat` values): what the decoders, and Dreamer V3's
    /// actor and critic, read.
    pub fn features(&self, belief: &Belief) -> Result<Vec<f32>> {
        let c = &self.config;
        let (d, sf, n) = (c.deter, c.stoch_flat(), belief.len);
        check_len("features: h", n * d, belief.deter.len())?;
        check_len("features: z", n * sf, belief.stoch.len())?;
        let mut feat = Vec::with_capacity(n * (d + sf));
        cat_rows(&belief.deter, d, &belief.stoch, sf, n, &mut feat);
        Ok(feat)
    }

    /// The config.
    pub fn config(&self) -> &RssmConfig {
        &self.config
    }

    /// Draws the latent samples (of filtering, imagination and training)
    /// from a stream seeded with `seed` until [`WorldModel::rejoin_noise`],
    /// the model's own stream parked where it was: an evaluation's own
    /// noise, so that evaluating never moves what training draws next. A
    /// checkpoint holds the parked stream.
    pub fn fork_noise(&mut self, seed: u64) {
        self.rng.fork(seed);
    }

    /// Back to the model's own stream ([`WorldModel::fork_noise`]).
    pub fn rejoin_noise(&mut self) {
        self.rng.rejoin();
    }

    /// Training steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Which implementation filters and imagines.
    pub fn inference(&self) -> Inference {
        self.inference
    }

    /// Switches the implementation of filtering and imagination (training
    /// is always burn's).
    pub fn set_inference(&mut self, inference: Inference) {
        self.inference = inference;
    }

    fn ensure_fast(&mut self) -> Result<()> {
        if self.fast.is_none() {
            self.fast = Some(FastNet::from_burn(self.net(), &self.config, &self.twohot)?);
        }
        Ok(())
    }

    /// Runs `f` on the kernels of the inference path in use and the
    /// sampling generator.
    fn with_kernels<T>(
        &mut self,
        f: impl FnOnce(&mut dyn Kernels, &mut ChaCha8Rng) -> Result<T>,
    ) -> Result<T> {
        match self.inference {
            Inference::Cpu => {
                self.ensure_fast()?;
                let Some(fast) = &self.fast else {
                    return Err(not_built());
                };
                let mut k = CpuKernels::new(&self.config, fast, &mut self.scratch);
                f(&mut k, self.rng.current())
            }
            Inference::Burn => {
                let net = self.infer().clone();
                let mut k = BurnKernels {
                    net: &net,
                    config: &self.config,
                    twohot: &self.twohot,
                    device: self.device.clone(),
                };
                f(&mut k, self.rng.current())
            }
        }
    }

    fn net(&self) -> &RssmNet {
        match &self.net {
            Some(n) => n,
            // The network is only out of its slot inside `train_step`.
            None => unreachable!("the world model's network is in place between calls"),
        }
    }

    fn infer(&mut self) -> &RssmNet {
        if self.infer.is_none() {
            self.infer = Some(self.net().valid());
        }
        match &self.infer {
            Some(n) => n,
            None => unreachable!("just set"),
        }
    }

    /// Samples `batch` windows from `store` (AES or uniform, as the store is
    /// configured), takes one training step on them and reports each
    /// transition's loss back to the store (AES's `P_per`).
    pub fn train_on(
        &mut self,
        store: &mut Store,
        batch: usize,
        rng: &mut impl rand::Rng,
    ) -> Result<TrainStats> {
        let mut window = std::mem::take(&mut self.window);
        let result = store
            .sample_windows(batch, rng, &mut window)
            .map_err(Error::from)
            .and_then(|()| self.train_step(&window));
        let result = result.and_then(|stats| {
            store.update_prediction_errors(&window, &stats.per_transition)?;
            Ok(stats)
        });
        self.window = window;
        result
    }

    /// One training step on a window batch: Dreamer V3's prediction,
    /// dynamics and representation losses over every real transition,
    /// weighted by the batch's importance weights. A batch whose shapes do
    /// not match the config, or a non-finite loss, is an error with the
    /// model unchanged.
    pub fn train_step(&mut self, batch: &WindowBatch) -> Result<TrainStats> {
        let c = &self.config;
        let (b, t) = (batch.batch, batch.length);
        let steps = t + 1;
        let (cells, sd, ad) = (c.map_cells(), c.encoder.state_dim, c.action_dim);
        let (s, k, d) = (c.stoch, c.classes, c.deter);
        check_len("window map cells", cells, batch.map_cells)?;
        check_len("window states", b * steps * sd, batch.states.len())?;
        check_len("window actions", b * t * ad, batch.actions.len())?;
        check_len("window rewards", b * t, batch.rewards.len())?;
        check_len("window terminals", b * t, batch.terminals.len())?;
        check_len("window valid flags", b * t, batch.valid.len())?;
        check_len("window weights", b, batch.weights.len())?;
        if b == 0 || t == 0 {
            return Err(Error::Shape {
                what: "window batch (batch x length)".into(),
                expected: 1,
                got: 0,
            });
        }
        for (what, v) in [
            ("states", &batch.states),
            ("actions", &batch.actions),
            ("rewards", &batch.rewards),
            ("importance weights", &batch.weights),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::BadInput(format!(
                    "window {what}: value {i} is {} (windows must hold finite values)",
                    v[i]
                )));
            }
        }
        let mut maps = Vec::new();
        batch.unpack_maps(&mut maps);
        check_len("window maps", b * steps * cells, maps.len())?;

        // Targets per (window, step), step 0 being the window's first
        // observation: reward and continuation of the transition that led
        // to the step; the real steps (`real_step`, the first always), those
        // with a transition (`reward_mask`), and the real steps weighted by
        // their window's importance weight (`mask`).
        let mut reward_t = vec![0.0f32; b * steps];
        let mut cont_t = vec![1.0f32; b * steps];
        let mut real_step = vec![1.0f32; b * steps];
        let mut reward_mask = vec![0.0f32; b * steps];
        for w in 0..b {
            for j in 0..t {
                let i = w * steps + j + 1;
                let v = batch.valid[w * t + j];
                real_step[i] = v;
                reward_mask[i] = v;
                reward_t[i] = batch.rewards[w * t + j];
                cont_t[i] = 1.0 - batch.terminals[w * t + j];
            }
        }
        let mask: Vec<f32> = real_step
            .iter()
            .enumerate()
            .map(|(i, v)| v * batch.weights[i / steps])
            .collect();
        let real: f32 = real_step.iter().sum();
        let twohot = self.twohot.encode(&reward_t);
        if self.config.train_engine == TrainEngine::Cpu {
            let targets = Targets {
                maps: &maps,
                states: &batch.states,
                actions: &batch.actions,
                twohot: &twohot,
                reward_mask: &reward_mask,
                cont: &cont_t,
                mask: &mask,
                real,
                batch: b,
                steps,
            };
            return self.train_step_cpu(&targets, batch, &real_step);
        }

        let dev = self.train_device.clone();
        let Some(net) = self.net.take() else {
            unreachable!("the world model's network is in place between calls")
        };
        let n = b * steps;
        let maps_t = tensor2(maps, n, cells, &dev);
        let states_t = tensor2(batch.states.clone(), n, sd, &dev);
        let actions_t: Tensor<3> =
            Tensor::from_data(TensorData::new(batch.actions.clone(), [b, t, ad]), &dev);
        let embed: Tensor<3> =
            net.embed(maps_t.clone(), states_t.clone())
                .reshape([b, steps, c.encoder.output]);

        let mut h = Tensor::<2>::zeros([b, d], &dev);
        let mut z: Option<Tensor<2>> = None;
        let (mut hs, mut zs, mut posts, mut priors) = (
            Vec::with_capacity(steps),
            Vec::with_capacity(steps),
            Vec::with_capacity(steps),
            Vec::with_capacity(steps),
        );
        for step in 0..steps {
            if let Some(z_prev) = z.take() {
                let a = actions_t.clone().narrow(1, step - 1, 1).reshape([b, ad]);
                h = net.step(h, z_prev, a);
            }
            let e = embed
                .clone()
                .narrow(1, step, 1)
                .reshape([b, c.encoder.output]);
            let prior = unimix_probs(net.prior_logits(h.clone()).reshape([b, s, k]), c.unimix);
            let post = unimix_probs(net.post_logits(h.clone(), e).reshape([b, s, k]), c.unimix);
            let z_t = straight_through(post.clone(), self.rng.current());
            hs.push(h.clone());
            zs.push(z_t.clone());
            posts.push(post);
            priors.push(prior);
            z = Some(z_t);
        }
        // [b, steps, .] -> [b * steps, .] in window-major order.
        let h_all: Tensor<3> = Tensor::stack(hs, 1);
        let z_all: Tensor<3> = Tensor::stack(zs, 1);
        let (h_all_kept, z_all_kept) = (
            h_all.clone().detach().reshape([n, d]),
            z_all.clone().detach().reshape([n, c.stoch_flat()]),
        );
        let feat = Tensor::cat(vec![h_all, z_all], 2).reshape([n, c.feature_dim()]);
        let post_all: Tensor<4> = Tensor::stack(posts, 1);
        let prior_all: Tensor<4> = Tensor::stack(priors, 1);
        let (dyn_loss, rep_loss, kl_raw) = kl_losses(
            post_all.reshape([n, s, k]),
            prior_all.reshape([n, s, k]),
            c.free_bits,
        );

        let map_loss = bce_with_logits(net.map_logits(feat.clone()), maps_t);
        let state_loss = (net.state_dec.forward(feat.clone()) - symlog(states_t))
            .powf_scalar(2.0)
            .sum_dim(1);
        let twohot_t = tensor2(twohot, n, c.reward_bins, &dev);
        let reward_loss = (log_softmax(net.reward_dec.forward(feat.clone()), 1) * twohot_t)
            .sum_dim(1)
            .neg()
            * tensor2(reward_mask.clone(), n, 1, &dev);
        let cont_loss = bce_with_logits(net.cont_dec.forward(feat), tensor2(cont_t, n, 1, &dev));

        let prediction = map_loss.clone()
            + state_loss.clone() * c.loss.state
            + reward_loss.clone()
            + cont_loss.clone();
        let per_step = prediction * c.loss.prediction
            + dyn_loss.reshape([n, 1]) * c.loss.dynamics
            + rep_loss.reshape([n, 1]) * c.loss.representation;
        let mask_t = tensor2(mask, n, 1, &dev);
        let loss = (per_step.clone() * mask_t).sum().reshape([1]) / real;

        let total = to_vec(loss.clone().detach())
            .first()
            .copied()
            .unwrap_or(f32::NAN);
        if !total.is_finite() {
            self.net = Some(net);
            return Err(Error::NotFinite {
                what: format!("the world-model loss ({total})"),
                step: self.steps,
            });
        }
        let losses = Losses {
            total,
            map: to_vec(map_loss.detach()),
            state: to_vec(state_loss.detach()),
            reward: to_vec(reward_loss.detach()),
            cont: to_vec(cont_loss.detach()),
            kl: to_vec(kl_raw),
            per_step: to_vec(per_step.detach()),
        };
        let mut stats = losses.stats(batch, &real_step, &reward_mask);
        if self.keep_posterior {
            // The straight-through samples are one-hot up to float
            // rounding (`sample + p - sg(p)`): exact one-hot rows, as the
            // CPU path keeps them.
            let h_rows = to_vec(h_all_kept);
            let z_rows: Vec<f32> = to_vec(z_all_kept).iter().map(|v| v.round()).collect();
            stats.posterior = Some(real_rows(
                Belief {
                    len: n,
                    deter: h_rows,
                    stoch: z_rows,
                },
                &real_step,
            ));
        }
        match self.opt.minimise("world model", loss, net.clone()) {
            Ok(updated) => self.net = Some(updated),
            Err(e) => {
                self.net = Some(net);
                return Err(e.into());
            }
        }
        self.infer = None;
        self.fast = None;
        self.steps += 1;
        Ok(stats)
    }

    /// [`WorldModel::train_step`] on the CPU path (the batch checked).
    fn train_step_cpu(
        &mut self,
        targets: &Targets<'_>,
        batch: &WindowBatch,
        real_step: &[f32],
    ) -> Result<TrainStats> {
        if self.cpu.is_none() {
            let trainer =
                CpuTrainer::new(&self.config, self.net(), optimizer_config(&self.config))?;
            self.cpu = Some(Box::new(trainer));
        }
        let Some(cpu) = self.cpu.as_mut() else {
            unreachable!("just built")
        };
        let losses = cpu.loss_and_grads(&self.config, targets, self.rng.current())?;
        if !losses.total.is_finite() {
            return Err(Error::NotFinite {
                what: format!("the world-model loss ({})", losses.total),
                step: self.steps,
            });
        }
        cpu.apply()?;
        let mut stats = losses.stats(batch, real_step, targets.reward_mask);
        if self.keep_posterior {
            let c = &self.config;
            let all = cpu.posterior(targets.batch, targets.steps, c.deter, c.stoch_flat());
            stats.posterior = Some(real_rows(all, real_step));
        }
        let Some(net) = self.net.take() else {
            unreachable!("the world model's network is in place between calls")
        };
        self.net = Some(cpu.write_back(net));
        self.infer = None;
        self.fast = None;
        self.steps += 1;
        Ok(stats)
    }

    /// The state of `len` environments before their first observation.
    pub fn initial_belief(&self, len: usize) -> Belief {
        Belief {
            len,
            deter: vec![0.0; len * self.config.deter],
            stoch: vec![0.0; len * self.config.stoch_flat()],
        }
    }

    fn check_obs(&self, what: &str, obs: &ObsBatch) -> Result<()> {
        let spec = obs.spec();
        let c = &self.config;
        check_len(&format!("{what}: map cells"), c.map_cells(), spec.map_len())?;
        check_len(
            &format!("{what}: state values"),
            c.encoder.state_dim,
            spec.state_dim,
        )
    }

    /// Filtering while acting: folds each environment's new observation
    /// into its belief, `h = f(h, z, a_prev)` then `z ~ q(z | h, e(o))`;
    /// rows with `first` set start afresh (`h = 0`, no action) at an
    /// episode's first observation. Shapes are checked against the config.
    pub fn observe(
        &mut self,
        belief: &mut Belief,
        obs: &ObsBatch,
        prev_actions: &[f32],
        first: &[bool],
    ) -> Result<()> {
        self.check_obs("observe", obs)?;
        let n = belief.len;
        let (d, sf, ad) = (
            self.config.deter,
            self.config.stoch_flat(),
            self.config.action_dim,
        );
        check_len("observe: observations", n, obs.len())?;
        check_len("observe: previous actions", n * ad, prev_actions.len())?;
        check_len("observe: first flags", n, first.len())?;
        check_len("observe: belief h", n * d, belief.deter.len())?;
        check_len("observe: belief z", n * sf, belief.stoch.len())?;
        self.with_kernels(|k, rng| rollout::filter(k, rng, belief, obs, prev_actions, first))
    }

    /// The observations the model decodes from `belief` (occupancy
    /// probabilities and raw states, one row per belief row): after
    /// [`observe`](Self::observe), the reconstruction of the latest
    /// observation. Computed on the flat-buffer CPU path whatever the
    /// inference setting (the two are tested equal).
    pub fn decode(&mut self, belief: &Belief) -> Result<ObsBatch> {
        let c = &self.config;
        let n = belief.len;
        let (d, sf) = (c.deter, c.stoch_flat());
        check_len("decode: h", n * d, belief.deter.len())?;
        check_len("decode: z", n * sf, belief.stoch.len())?;
        let mut feat = Vec::new();
        cat_rows(&belief.deter, d, &belief.stoch, sf, n, &mut feat);
        self.ensure_fast()?;
        let Some(fast) = &self.fast else {
            return Err(not_built());
        };
        CpuKernels::new(&self.config, fast, &mut self.scratch).decode(&feat, n)
    }

    /// Imagines `horizon` steps from `start` (one row per candidate; see
    /// [`Belief::repeat_rows`]) with actions given or drawn from a policy on
    /// the decoded observations, in either mode (module docs). Returns the
    /// predicted rewards and continuation probabilities of every step, the
    /// decoded last observation, and every step's when `keep_steps`.
    pub fn imagine(
        &mut self,
        start: &Belief,
        horizon: usize,
        mode: ImaginationMode,
        actions: Actions<'_>,
        keep_steps: bool,
    ) -> Result<Imagined> {
        let c = self.config.clone();
        let n = start.len;
        let (d, sf, ad) = (c.deter, c.stoch_flat(), c.action_dim);
        if horizon == 0 {
            return Err(Error::Config(
                "imagination horizon must be at least 1".into(),
            ));
        }
        check_len("imagine: start h", n * d, start.deter.len())?;
        check_len("imagine: start z", n * sf, start.stoch.len())?;
        if let Actions::Given(a) = &actions {
            check_len("imagine: action sequences", n * horizon * ad, a.len())?;
        }
        self.with_kernels(|k, rng| {
            rollout::imagine(k, rng, start, horizon, mode, actions, keep_steps)
        })
    }

    /// Writes the networks with the config and the step count as metadata
    /// (the optimiser's moments are not saved).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut ck = Checkpoint::new();
        ck.add_module("rssm", self.net());
        ck.set_meta("kind", "mm-rssm");
        ck.set_meta("config", network_json(&self.config)?);
        ck.set_meta("steps", self.steps.to_string());
        Ok(ck.write(path)?)
    }

    /// Loads networks saved by [`WorldModel::save`]; refused, naming why,
    /// for another kind of file, another config, or other tensors.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let ours = network_json(&self.config)?;
        let ck = Checkpoint::read_expecting(path, "mm-rssm", "a world-model checkpoint", &ours)?;
        let net = ck.load_module("rssm", self.net().clone(), path)?;
        self.steps = ck.meta("steps", path)?.parse().unwrap_or(0);
        self.net = Some(net);
        self.infer = None;
        self.fast = None;
        self.cpu = None;
        Ok(())
    }
}

/// [`WorldModel`] with one belief per environment, behind `mm-core`'s
/// [`WorldModel`](mm_core::WorldModel) trait (the planner's view): observing
/// filters every environment, imagining starts `batch` candidates from one
/// environment's belief in the chosen mode.
#[derive(Debug)]
pub struct Filtered {
    /// The model.
    pub model: WorldModel,
    /// One belief row per environment.
    pub belief: Belief,
    /// Environments whose next observation starts an episode.
    pub starting: Vec<bool>,
    /// How imagined steps get their latent.
    pub mode: ImaginationMode,
}

impl Filtered {
    /// `envs` environments, each waiting for its first observation.
    pub fn new(model: WorldModel, envs: usize, mode: ImaginationMode) -> Self {
        Self {
            belief: model.initial_belief(envs),
            starting: vec![true; envs],
            model,
            mode,
        }
    }

    /// Filters some environments only: row `i` of `obs` (and of
    /// `prev_actions`, `[rows, action_dim]`) is environment `rows[i]`'s
    /// newest observation; the other environments' beliefs are untouched.
    pub fn observe_rows(
        &mut self,
        rows: &[usize],
        obs: &ObsBatch,
        prev_actions: &[f32],
    ) -> mm_core::Result<()> {
        let (d, sf) = (self.model.config.deter, self.model.config.stoch_flat());
        if let Some(&bad) = rows.iter().find(|&&r| r >= self.belief.len) {
            return Err(env_out_of_range(bad));
        }
        let mut part = self.belief.select(rows);
        let first: Vec<bool> = rows.iter().map(|&r| self.starting[r]).collect();
        self.model
            .observe(&mut part, obs, prev_actions, &first)
            .map_err(core_err)?;
        for (i, &r) in rows.iter().enumerate() {
            self.belief.deter[r * d..(r + 1) * d].copy_from_slice(&part.deter[i * d..(i + 1) * d]);
            self.belief.stoch[r * sf..(r + 1) * sf]
                .copy_from_slice(&part.stoch[i * sf..(i + 1) * sf]);
            self.starting[r] = false;
        }
        Ok(())
    }

    fn row(&self, env: usize) -> mm_core::Result<Belief> {
        if env >= self.belief.len {
            return Err(env_out_of_range(env));
        }
        Ok(self.belief.select(&[env]))
    }

    /// The features `[h, z]` of environments `rows`' beliefs, one row each
    /// (what a policy on the model state reads, Dreamer V3's actor).
    pub fn features_of(&self, rows: &[usize]) -> mm_core::Result<Vec<f32>> {
        if let Some(&bad) = rows.iter().find(|&&r| r >= self.belief.len) {
            return Err(env_out_of_range(bad));
        }
        self.model
            .features(&self.belief.select(rows))
            .map_err(core_err)
    }
}

fn core_err(e: Error) -> mm_core::Error {
    mm_core::Error::other(e)
}

fn env_out_of_range(env: usize) -> mm_core::Error {
    mm_core::Error::OutOfRange {
        what: "environment index",
        value: env.to_string(),
        allowed: "below the number of environments the world model filters",
    }
}

impl mm_core::WorldModel for Filtered {
    fn reset_env(&mut self, env: usize) -> mm_core::Result<()> {
        match self.starting.get_mut(env) {
            Some(s) => {
                *s = true;
                Ok(())
            }
            None => Err(env_out_of_range(env)),
        }
    }

    fn observe(&mut self, obs: &ObsBatch, prev_actions: &[f32]) -> mm_core::Result<()> {
        let first = std::mem::take(&mut self.starting);
        let result = self
            .model
            .observe(&mut self.belief, obs, prev_actions, &first)
            .map_err(core_err);
        self.starting = if result.is_ok() {
            vec![false; first.len()]
        } else {
            first
        };
        result
    }

    fn imagine(
        &mut self,
        env: usize,
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> mm_core::Result<mm_core::Imagination> {
        self.imagine_envs(&[env], actions, batch, horizon)
    }

    /// One imagination from the stacked beliefs of `envs` (each repeated
    /// `batch` times): the products are `envs.len()` times taller than
    /// [`imagine`](mm_core::WorldModel::imagine)'s, the latent samples drawn
    /// row by row over the whole batch.
    fn imagine_envs(
        &mut self,
        envs: &[usize],
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> mm_core::Result<mm_core::Imagination> {
        let (d, sf) = (self.model.config.deter, self.model.config.stoch_flat());
        let mut start = Belief {
            len: 0,
            deter: Vec::with_capacity(envs.len() * batch * d),
            stoch: Vec::with_capacity(envs.len() * batch * sf),
        };
        for &env in envs {
            let rows = self.row(env)?.repeat_rows(batch);
            start.len += rows.len;
            start.deter.extend_from_slice(&rows.deter);
            start.stoch.extend_from_slice(&rows.stoch);
        }
        let im = self
            .model
            .imagine(&start, horizon, self.mode, Actions::Given(actions), false)
            .map_err(core_err)?;
        Ok(im.imagination)
    }

    fn imagine_with_policy(
        &mut self,
        env: usize,
        batch: usize,
        horizon: usize,
        policy: &mut dyn FnMut(&ObsBatch, &mut [f32]) -> mm_core::Result<()>,
    ) -> mm_core::Result<mm_core::Imagination> {
        let start = self.row(env)?.repeat_rows(batch);
        let mut wrapped = |obs: &ObsBatch, out: &mut [f32]| -> Result<()> {
            policy(obs, out).map_err(|e| Error::BadInput(format!("policy in imagination: {e}")))
        };
        let im = self
            .model
            .imagine(
                &start,
                horizon,
                self.mode,
                Actions::Policy(&mut wrapped),
                false,
            )
            .map_err(core_err)?;
        Ok(im.imagination)
    }
}

impl mm_core::Resumable for WorldModel {
    /// The parameters, the optimiser's moments, the step count and the
    /// generator of latent samples.
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        mm_nn::state::put_module(state, &key(prefix, "net"), self.net());
        self.opt
            .save_state(&key(prefix, "opt"), self.net(), state)?;
        if let Some(cpu) = &self.cpu {
            cpu.adam.save_state(&key(prefix, "cpu_opt"), state);
        }
        state.put_rng(&key(prefix, "rng"), self.rng.main());
        state.put_u64(key(prefix, "steps"), self.steps);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        let net = mm_nn::state::load_module(state, &key(prefix, "net"), self.net().clone())?;
        let net = self.opt.load_state(&key(prefix, "opt"), net, state)?;
        self.rng = mm_core::ForkableRng::from_main(state.rng(&key(prefix, "rng"))?);
        self.steps = state.u64(&key(prefix, "steps"))?;
        // The CPU path's moments, when it had taken steps: its trainer is
        // rebuilt from the restored networks.
        self.cpu = None;
        if self.config.train_engine == TrainEngine::Cpu && state.contains(&key(prefix, "cpu_opt.m"))
        {
            let mut cpu = CpuTrainer::new(&self.config, &net, optimizer_config(&self.config))
                .map_err(core_err)?;
            cpu.adam.load_state(&key(prefix, "cpu_opt"), state)?;
            self.cpu = Some(Box::new(cpu));
        }
        self.net = Some(net);
        self.infer = None;
        self.fast = None;
        Ok(())
    }
}

impl Belief {
    /// Stores the rows under `key`.
    pub fn save_state(&self, key: &str, state: &mut mm_core::State) {
        use mm_core::state::Array;
        state.put_u64(format!("{key}.len"), self.len as u64);
        state.put(format!("{key}.deter"), Array::F32(self.deter.clone()));
        state.put(format!("{key}.stoch"), Array::F32(self.stoch.clone()));
    }

    /// Restores the rows [`Belief::save_state`] stored under `key` (the
    /// same number of rows and sizes).
    pub fn load_state(&mut self, key: &str, state: &mm_core::State) -> mm_core::Result<()> {
        mm_core::state::check_len(
            &format!("{key}.len"),
            state.usize(&format!("{key}.len"))?,
            self.len,
        )?;
        state.copy_f32s(&format!("{key}.deter"), &mut self.deter)?;
        state.copy_f32s(&format!("{key}.stoch"), &mut self.stoch)
    }
}
