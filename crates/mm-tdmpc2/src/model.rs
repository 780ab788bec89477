//! The networks, their losses and the update.

use mm_nn::cpu::{
    Adam, EncoderLayout, EncoderTape, Ensemble, Layout, NormedHead, NormedMlpLayout, NormedMlpTape,
    polyak_flat, sigmoid,
};
use mm_nn::{ClipNorm, LrSchedule, OptimizerConfig, TwoHot};
use rand::seq::index::sample;
use rand::{Rng, RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};

use crate::{Error, Result, TdMpc2Config, check_len};

/// A batch of sub-trajectories, batch first and time second (the layout of
/// `mm_replay::WindowBatch`): `maps` `[batch, horizon + 1, cells]` (empty
/// without a map), `states` `[batch, horizon + 1, state_dim]`, `actions`
/// `[batch, horizon, action_dim]`, `rewards`, `terminals` and `valid`
/// `[batch, horizon]`.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    /// Sub-trajectories.
    pub batch: usize,
    /// Observation maps (0.0 / 1.0).
    pub maps: &'a [f32],
    /// Observation states.
    pub states: &'a [f32],
    /// Actions.
    pub actions: &'a [f32],
    /// Rewards.
    pub rewards: &'a [f32],
    /// 1.0 where the transition ended its episode in a terminal state.
    pub terminals: &'a [f32],
    /// 1.0 for a real (not padded) transition.
    pub valid: &'a [f32],
}

/// What one update measured.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateReport {
    /// The model's weighted loss (consistency, reward and value terms).
    pub model_loss: f32,
    /// Mean latent consistency loss over the horizon.
    pub consistency: f32,
    /// Mean reward cross-entropy.
    pub reward_loss: f32,
    /// Mean value cross-entropy (per member).
    pub value_loss: f32,
    /// Mean termination cross-entropy (0 unless `episodic`).
    pub termination_loss: f32,
    /// The policy's loss.
    pub pi_loss: f32,
    /// Mean value target.
    pub td_target: f32,
    /// The running value scale.
    pub scale: f32,
    /// The model's gradient norm before clipping.
    pub grad_norm: f32,
}

/// The model's losses and gradients on one batch.
#[derive(Debug, Clone)]
pub(crate) struct ModelPass {
    /// `consistency_coef * consistency + reward_coef * reward_loss +
    /// termination_coef * termination_loss + value_coef * value_loss`.
    pub(crate) loss: f32,
    pub(crate) consistency: f32,
    pub(crate) reward_loss: f32,
    pub(crate) value_loss: f32,
    pub(crate) termination_loss: f32,
    pub(crate) td_mean: f32,
    /// The rollout's latents `z_0 ..= z_h`, `[batch, latent]` each.
    pub(crate) zs: Vec<Vec<f32>>,
    /// Gradients of the encoder, dynamics, reward head and Q-functions.
    pub(crate) grads: [Vec<f32>; 4],
    /// Gradient of the termination head (empty unless `episodic`).
    pub(crate) term_grads: Vec<f32>,
}

/// The termination head (`episodic` only): a latent to one logit.
#[derive(Debug, Clone)]
struct TermHead {
    layout: NormedMlpLayout,
    net: Net,
}

/// One network: layout, parameters, gradients and optimiser.
#[derive(Debug, Clone)]
struct Net {
    layout: Layout,
    params: Vec<f32>,
    grads: Vec<f32>,
    adam: Adam,
}

impl Net {
    fn new(layout: Layout, lr: f64, epsilon: f32) -> Result<Self> {
        let adam = Adam::new(
            OptimizerConfig {
                lr: LrSchedule::constant(lr),
                grad_clip: None,
                clip_norm: ClipNorm::Global,
                epsilon,
            },
            layout.len,
        )?;
        Ok(Self {
            params: vec![0.0; layout.len],
            grads: vec![0.0; layout.len],
            layout,
            adam,
        })
    }

    fn sq_norm(&self) -> f32 {
        self.grads.iter().map(|g| g * g).sum()
    }

    fn step(&mut self, what: &str, scale: f32) -> Result<()> {
        if scale < 1.0 {
            self.grads.iter_mut().for_each(|g| *g *= scale);
        }
        self.adam
            .step(what, &self.layout, &mut self.params, &mut self.grads)?;
        Ok(())
    }
}

/// The encoder: the map encoder's trunk (with a map) and a SimNorm MLP.
#[derive(Debug, Clone)]
struct Encoder {
    trunk: Option<EncoderLayout>,
    head: NormedMlpLayout,
}

#[derive(Debug, Clone, Default)]
struct EncoderTapes {
    trunk: EncoderTape,
    head: NormedMlpTape,
}

impl Encoder {
    fn forward(
        &self,
        params: &[f32],
        maps: &[f32],
        states: &[f32],
        rows: usize,
        tapes: &mut EncoderTapes,
    ) -> Result<()> {
        match &self.trunk {
            Some(t) => {
                t.forward(params, maps, states, rows, &mut tapes.trunk)?;
                let features = tapes.trunk.output().to_vec();
                self.head
                    .forward(params, &features, rows, None, &mut tapes.head)?;
            }
            None => self
                .head
                .forward(params, states, rows, None, &mut tapes.head)?,
        }
        Ok(())
    }

    fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        tapes: &mut EncoderTapes,
        dy: &[f32],
    ) -> Result<()> {
        match &self.trunk {
            Some(t) => {
                let mut dx = Vec::new();
                self.head
                    .backward(params, Some(grads), &mut tapes.head, dy, Some(&mut dx))?;
                t.backward(params, grads, &mut tapes.trunk, &dx)?;
            }
            None => self
                .head
                .backward(params, Some(grads), &mut tapes.head, dy, None)?,
        }
        Ok(())
    }
}

/// The TD-MPC2 agent's model and learner.
#[derive(Debug, Clone)]
pub struct TdMpc2 {
    config: TdMpc2Config,
    encoder: Encoder,
    enc: Net,
    dynamics: NormedMlpLayout,
    dyn_net: Net,
    reward: NormedMlpLayout,
    rew: Net,
    qs: Ensemble,
    q: Net,
    q_target: Vec<f32>,
    policy: NormedMlpLayout,
    pi: Net,
    termination: Option<TermHead>,
    twohot: TwoHot,
    /// The running 5-95% range of the policy's values (starts at 1).
    scale: f32,
    updates: u64,
    rng: ChaCha8Rng,
}

/// `[a | b]` row by row.
pub(crate) fn concat_rows(a: &[f32], wa: usize, b: &[f32], wb: usize, out: &mut Vec<f32>) {
    out.clear();
    for (ra, rb) in a.chunks_exact(wa).zip(b.chunks_exact(wb)) {
        out.extend_from_slice(ra);
        out.extend_from_slice(rb);
    }
}

/// Softmax of one row into `out`.
fn softmax(logits: &[f32], out: &mut [f32]) {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut total = 0.0;
    for (o, &v) in out.iter_mut().zip(logits) {
        *o = (v - m).exp();
        total += *o;
    }
    out.iter_mut().for_each(|o| *o /= total);
}

/// The reference's percentile with linear interpolation (`RunningScale`).
fn percentile(sorted: &[f32], q: f32) -> f32 {
    let pos = q * (sorted.len() - 1) as f32 / 100.0;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let w = pos - lo as f32;
    sorted[lo] * (1.0 - w) + sorted[hi] * w
}

impl TdMpc2 {
    /// Fresh networks for `config`, every random choice from `seed`.
    pub fn new(config: TdMpc2Config, seed: u64) -> Result<Self> {
        config.validate()?;
        let c = &config;
        let (l, ad, m) = (c.latent_dim, c.action_dim, c.mlp_dim);
        let simnorm = NormedHead::SimNorm {
            group: c.simnorm_dim,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0x7d3c]));
        let mut el = Layout::default();
        let encoder = match &c.map {
            Some(map) => {
                let trunk = EncoderLayout::new(map, "encoder.trunk", &mut el)?;
                let head = NormedMlpLayout::new(
                    trunk.output(),
                    &[],
                    l,
                    simnorm,
                    0.0,
                    "encoder.head",
                    &mut el,
                )?;
                Encoder {
                    trunk: Some(trunk),
                    head,
                }
            }
            None => Encoder {
                trunk: None,
                head: NormedMlpLayout::new(
                    c.state_dim,
                    &[c.enc_dim],
                    l,
                    simnorm,
                    0.0,
                    "encoder.head",
                    &mut el,
                )?,
            },
        };
        let mut enc = Net::new(el, c.lr * c.enc_lr_scale, 1e-8)?;
        if let (Some(map), Some(trunk)) = (&c.map, &encoder.trunk) {
            // The trunk starts as burn initialises the project's map encoder.
            // (burn's initialisers, redrawn from the seed: `init_params`).
            let burn = mm_nn::init_params(map.init(&mm_nn::device())?, &mut rng);
            mm_nn::cpu::encoder_from_burn(&burn, trunk, &mut enc.params)?;
        }
        encoder.head.init(&mut enc.params, false, &mut rng)?;

        let mut dl = Layout::default();
        let dynamics = NormedMlpLayout::new(l + ad, &[m, m], l, simnorm, 0.0, "dynamics", &mut dl)?;
        let mut dyn_net = Net::new(dl, c.lr, 1e-8)?;
        dynamics.init(&mut dyn_net.params, false, &mut rng)?;

        let mut rl = Layout::default();
        let reward = NormedMlpLayout::new(
            l + ad,
            &[m, m],
            c.bins,
            NormedHead::Linear,
            0.0,
            "reward",
            &mut rl,
        )?;
        let mut rew = Net::new(rl, c.lr, 1e-8)?;
        reward.init(&mut rew.params, true, &mut rng)?;

        let mut ql = Layout::default();
        let qs = Ensemble::new(
            c.num_q,
            l + ad,
            &[m, m],
            c.bins,
            NormedHead::Linear,
            c.dropout,
            "q",
            &mut ql,
        )?;
        let mut q = Net::new(ql, c.lr, 1e-8)?;
        qs.init(&mut q.params, true, &mut rng)?;
        let q_target = q.params.clone();

        let mut pl = Layout::default();
        let policy =
            NormedMlpLayout::new(l, &[m, m], 2 * ad, NormedHead::Linear, 0.0, "pi", &mut pl)?;
        let mut pi = Net::new(pl, c.lr, 1e-5)?;
        policy.init(&mut pi.params, false, &mut rng)?;

        // Drawn last, so that the other networks start the same either way.
        let termination = if c.episodic {
            let mut tl = Layout::default();
            let layout = NormedMlpLayout::new(
                l,
                &[m, m],
                1,
                NormedHead::Linear,
                0.0,
                "termination",
                &mut tl,
            )?;
            let mut net = Net::new(tl, c.lr, 1e-8)?;
            layout.init(&mut net.params, false, &mut rng)?;
            Some(TermHead { layout, net })
        } else {
            None
        };

        Ok(Self {
            twohot: TwoHot::new(c.bins, c.vmin, c.vmax),
            config,
            encoder,
            enc,
            dynamics,
            dyn_net,
            reward,
            rew,
            qs,
            q,
            q_target,
            policy,
            pi,
            termination,
            scale: 1.0,
            updates: 0,
            rng,
        })
    }

    /// The settings.
    pub fn config(&self) -> &TdMpc2Config {
        &self.config
    }

    /// Updates taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The running value scale of the policy loss.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    fn cells(&self) -> usize {
        self.config
            .map
            .as_ref()
            .map_or(0, |m| m.map_side * m.map_side)
    }

    /// The latents of `rows` observations (`maps` `[rows, cells]`, empty
    /// without a map; `states` `[rows, state_dim]`).
    pub fn encode(&self, maps: &[f32], states: &[f32], rows: usize) -> Result<Vec<f32>> {
        check_len("maps", rows * self.cells(), maps.len())?;
        check_len("states", rows * self.config.state_dim, states.len())?;
        let mut t = EncoderTapes::default();
        self.encoder
            .forward(&self.enc.params, maps, states, rows, &mut t)?;
        Ok(t.head.output().to_vec())
    }

    /// The next latents of `rows` latents and actions.
    pub fn next(&self, z: &[f32], actions: &[f32], rows: usize) -> Result<Vec<f32>> {
        let c = &self.config;
        let mut x = Vec::new();
        concat_rows(z, c.latent_dim, actions, c.action_dim, &mut x);
        let mut t = NormedMlpTape::default();
        self.dynamics
            .forward(&self.dyn_net.params, &x, rows, None, &mut t)?;
        Ok(t.output().to_vec())
    }

    /// The predicted rewards of `rows` latents and actions.
    pub fn rewards(&self, z: &[f32], actions: &[f32], rows: usize) -> Result<Vec<f32>> {
        let c = &self.config;
        let mut x = Vec::new();
        concat_rows(z, c.latent_dim, actions, c.action_dim, &mut x);
        let mut t = NormedMlpTape::default();
        self.reward
            .forward(&self.rew.params, &x, rows, None, &mut t)?;
        Ok(t.output()
            .chunks_exact(c.bins)
            .map(|r| self.twohot.mean_of_logits(r))
            .collect())
    }

    /// The predicted probabilities that the transitions into `rows`
    /// latents ended their episodes; `None` unless `episodic`.
    pub fn terminations(&self, z: &[f32], rows: usize) -> Result<Option<Vec<f32>>> {
        let Some(head) = &self.termination else {
            return Ok(None);
        };
        check_len("latents", rows * self.config.latent_dim, z.len())?;
        let mut t = NormedMlpTape::default();
        head.layout
            .forward(&head.net.params, z, rows, None, &mut t)?;
        Ok(Some(t.output().iter().map(|&x| sigmoid(x)).collect()))
    }

    /// The policy's actions on `rows` latents: samples drawn from `rng`,
    /// or the means when `rng` is `None`.
    pub fn policy_actions(
        &self,
        z: &[f32],
        rows: usize,
        rng: Option<&mut ChaCha8Rng>,
    ) -> Result<Vec<f32>> {
        let mut t = NormedMlpTape::default();
        self.policy
            .forward(&self.pi.params, z, rows, None, &mut t)?;
        let ad = self.config.action_dim;
        let mut out = Vec::with_capacity(rows * ad);
        let mut rng = rng;
        for row in t.output().chunks_exact(2 * ad) {
            for d in 0..ad {
                let mean = row[d];
                let u = match rng.as_deref_mut() {
                    Some(r) => {
                        let e: f32 = StandardNormal.sample(r);
                        mean + e * self.log_std(row[ad + d]).exp()
                    }
                    None => mean,
                };
                out.push(u.tanh());
            }
        }
        Ok(out)
    }

    fn log_std(&self, raw: f32) -> f32 {
        let c = &self.config;
        c.log_std_min + 0.5 * (c.log_std_max - c.log_std_min) * (raw.tanh() + 1.0)
    }

    /// The mean of two random online Q-functions (no dropout) at `rows`
    /// latents and actions: the planner's value at the horizon.
    pub fn value(
        &self,
        z: &[f32],
        actions: &[f32],
        rows: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<f32>> {
        let members = self.two_members(rng);
        let values = self.q_values(&self.q.params, z, actions, rows, &members)?;
        Ok(values[0]
            .iter()
            .zip(&values[1])
            .map(|(a, b)| 0.5 * (a + b))
            .collect())
    }

    fn two_members(&self, rng: &mut impl Rng) -> [usize; 2] {
        let idx = sample(rng, self.config.num_q, 2);
        [idx.index(0), idx.index(1)]
    }

    /// Decoded values of `members` under `params` (no dropout).
    fn q_values(
        &self,
        params: &[f32],
        z: &[f32],
        actions: &[f32],
        rows: usize,
        members: &[usize],
    ) -> Result<Vec<Vec<f32>>> {
        let c = &self.config;
        let mut x = Vec::new();
        concat_rows(z, c.latent_dim, actions, c.action_dim, &mut x);
        let mut tapes = vec![NormedMlpTape::default(); members.len()];
        self.qs
            .forward(params, &x, rows, members, None, &mut tapes)?;
        Ok(tapes
            .iter()
            .map(|t| {
                t.output()
                    .chunks_exact(c.bins)
                    .map(|r| self.twohot.mean_of_logits(r))
                    .collect()
            })
            .collect())
    }

    /// One update on `batch` (the reference's `_update`): the model's
    /// losses and step, then the policy's, then the target Q-functions.
    pub fn update(&mut self, batch: &Batch<'_>) -> Result<UpdateReport> {
        let mut rng = self.rng.clone();
        let pass = self.model_objective(batch, &mut rng)?;
        let c = &self.config;
        let norm = pass
            .grads
            .iter()
            .chain([&pass.term_grads])
            .map(|g| g.iter().map(|v| v * v).sum::<f32>())
            .sum::<f32>()
            .sqrt();
        let clip = mm_nn::global_clip_factor(norm, c.grad_clip);
        let [g_enc, g_dyn, g_rew, g_q] = pass.grads;
        self.enc.grads = g_enc;
        self.dyn_net.grads = g_dyn;
        self.rew.grads = g_rew;
        self.q.grads = g_q;
        self.enc.step("tdmpc2 encoder", clip)?;
        self.dyn_net.step("tdmpc2 dynamics", clip)?;
        self.rew.step("tdmpc2 reward", clip)?;
        self.q.step("tdmpc2 Q-functions", clip)?;
        if let Some(head) = &mut self.termination {
            head.net.grads = pass.term_grads;
            head.net.step("tdmpc2 termination", clip)?;
        }
        // The policy on every latent of the rollout (detached, as computed
        // before the model's step, as the reference does).
        let z = pass.zs.concat();
        let (pi_loss, grads, scale) = self.policy_objective(&z, batch.batch, &mut rng, None)?;
        self.scale = scale;
        self.pi.grads = grads;
        let clip = mm_nn::global_clip_factor(self.pi.sq_norm().sqrt(), self.config.grad_clip);
        self.pi.step("tdmpc2 policy", clip)?;
        polyak_flat(&mut self.q_target, &self.q.params, self.config.tau);
        self.rng = rng;
        self.updates += 1;
        Ok(UpdateReport {
            model_loss: pass.loss,
            consistency: pass.consistency,
            reward_loss: pass.reward_loss,
            value_loss: pass.value_loss,
            termination_loss: pass.termination_loss,
            pi_loss,
            td_target: pass.td_mean,
            scale: self.scale,
            grad_norm: norm,
        })
    }

    /// The model's losses on `batch` and their gradients for the encoder,
    /// the dynamics, the reward head, the Q-functions and the termination
    /// head (the encoded next
    /// observations and the TD targets held constant, as the reference's
    /// `no_grad` does); dropout and the policy's samples from `rng`.
    pub(crate) fn model_objective(
        &self,
        batch: &Batch<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<ModelPass> {
        let c = self.config.clone();
        let (b, h, sd, ad, l, nb) = (
            batch.batch,
            c.horizon,
            c.state_dim,
            c.action_dim,
            c.latent_dim,
            c.bins,
        );
        let cells = self.cells();
        check_len("batch maps", b * (h + 1) * cells, batch.maps.len())?;
        check_len("batch states", b * (h + 1) * sd, batch.states.len())?;
        check_len("batch actions", b * h * ad, batch.actions.len())?;
        for (what, v) in [
            ("batch rewards", batch.rewards),
            ("batch terminals", batch.terminals),
            ("batch valid", batch.valid),
        ] {
            check_len(what, b * h, v.len())?;
        }
        if b == 0 {
            return Err(Error::Config("an empty batch".into()));
        }
        // Time-major copies: row t * b + i.
        let tm = |src: &[f32], steps: usize, width: usize| {
            let mut out = vec![0.0; src.len()];
            for i in 0..b {
                for t in 0..steps {
                    let from = (i * steps + t) * width;
                    let to = (t * b + i) * width;
                    out[to..to + width].copy_from_slice(&src[from..from + width]);
                }
            }
            out
        };
        let maps = tm(batch.maps, h + 1, cells);
        let states = tm(batch.states, h + 1, sd);
        let actions = tm(batch.actions, h, ad);
        let rewards = tm(batch.rewards, h, 1);
        let terminals = tm(batch.terminals, h, 1);
        let valid = tm(batch.valid, h, 1);

        // Targets: the encoded next observations and the TD targets.
        let next_z = self.encode(&maps[b * cells..], &states[b * sd..], h * b)?;
        let next_a = self.policy_actions(&next_z, h * b, Some(&mut *rng))?;
        let members = self.two_members(rng);
        let tq = self.q_values(&self.q_target, &next_z, &next_a, h * b, &members)?;
        let td: Vec<f32> = (0..h * b)
            .map(|r| rewards[r] + c.gamma * (1.0 - terminals[r]) * tq[0][r].min(tq[1][r]))
            .collect();

        // The latent rollout.
        let mut enc_tapes = EncoderTapes::default();
        self.encoder.forward(
            &self.enc.params,
            &maps[..b * cells],
            &states[..b * sd],
            b,
            &mut enc_tapes,
        )?;
        let mut zs: Vec<Vec<f32>> = vec![enc_tapes.head.output().to_vec()];
        let mut dyn_tapes = vec![NormedMlpTape::default(); h];
        let mut x = Vec::new();
        let mut consistency = 0.0f32;
        for t in 0..h {
            concat_rows(
                &zs[t],
                l,
                &actions[t * b * ad..(t + 1) * b * ad],
                ad,
                &mut x,
            );
            self.dynamics
                .forward(&self.dyn_net.params, &x, b, None, &mut dyn_tapes[t])?;
            let z = dyn_tapes[t].output().to_vec();
            let target = &next_z[t * b * l..(t + 1) * b * l];
            let mut s = 0.0;
            for i in 0..b {
                if valid[t * b + i] > 0.0 {
                    s += z[i * l..(i + 1) * l]
                        .iter()
                        .zip(&target[i * l..(i + 1) * l])
                        .map(|(a, y)| (a - y) * (a - y))
                        .sum::<f32>();
                }
            }
            consistency += c.rho.powi(t as i32) * s / (b * l) as f32;
            zs.push(z);
        }
        consistency /= h as f32;

        // Terminations predicted from z_1 ..= z_h (the reference's
        // `termination(zs[1:])`, a plain mean: no rho), and the gradient
        // they send into those latents.
        let (mut termination_loss, mut term_grads, mut d_term) = (0.0f32, Vec::new(), Vec::new());
        if let Some(head) = &self.termination {
            let znext = zs[1..].concat();
            let mut tape = NormedMlpTape::default();
            head.layout
                .forward(&head.net.params, &znext, h * b, None, &mut tape)?;
            let mut dlogit = vec![0.0; h * b];
            for (r, (&x, d)) in tape.output().iter().zip(&mut dlogit).enumerate() {
                let (y, w) = (terminals[r], valid[r] / (b * h) as f32);
                termination_loss += w * (x.max(0.0) - x * y + (-x.abs()).exp().ln_1p());
                *d = c.termination_coef * w * (sigmoid(x) - y);
            }
            term_grads = vec![0.0; head.net.params.len()];
            head.layout.backward(
                &head.net.params,
                Some(&mut term_grads),
                &mut tape,
                &dlogit,
                Some(&mut d_term),
            )?;
        }

        // Reward and value predictions at z_0 .. z_{h-1}.
        let mut zin = Vec::with_capacity(h * b * l);
        for z in &zs[..h] {
            zin.extend_from_slice(z);
        }
        concat_rows(&zin, l, &actions, ad, &mut x);
        let mut rew_tape = NormedMlpTape::default();
        self.reward
            .forward(&self.rew.params, &x, h * b, None, &mut rew_tape)?;
        let all: Vec<usize> = (0..c.num_q).collect();
        let mut q_tapes = vec![NormedMlpTape::default(); c.num_q];
        self.qs.forward(
            &self.q.params,
            &x,
            h * b,
            &all,
            Some(&mut *rng),
            &mut q_tapes,
        )?;
        let reward_targets = self.twohot.encode(&rewards);
        let td_targets = self.twohot.encode(&td);
        let (mut reward_loss, mut value_loss) = (0.0f32, 0.0f32);
        let mut p = vec![0.0; nb];
        let ce_grad = |logits: &[f32], target: &[f32], w: f32, p: &mut [f32], g: &mut [f32]| {
            softmax(logits, p);
            let mut loss = 0.0;
            for ((gv, &pv), &tv) in g.iter_mut().zip(p.iter()).zip(target) {
                loss -= tv * pv.max(1e-30).ln();
                *gv = w * (pv - tv);
            }
            loss
        };
        let mut d_rew = vec![0.0; h * b * nb];
        for (r, &v) in valid.iter().enumerate() {
            let t = r / b;
            let w = v * c.rho.powi(t as i32) / (b * h) as f32;
            let range = r * nb..(r + 1) * nb;
            let loss = ce_grad(
                &rew_tape.output()[range.clone()],
                &reward_targets[range.clone()],
                c.reward_coef * w,
                &mut p,
                &mut d_rew[range],
            );
            reward_loss += w * loss;
        }
        let mut d_q: Vec<Vec<f32>> = vec![vec![0.0; h * b * nb]; c.num_q];
        for (k, tape) in q_tapes.iter().enumerate() {
            for (r, &v) in valid.iter().enumerate() {
                let t = r / b;
                let w = v * c.rho.powi(t as i32) / (b * h * c.num_q) as f32;
                let range = r * nb..(r + 1) * nb;
                let loss = ce_grad(
                    &tape.output()[range.clone()],
                    &td_targets[range.clone()],
                    c.value_coef * w,
                    &mut p,
                    &mut d_q[k][range],
                );
                value_loss += w * loss;
            }
        }

        // Backward: the heads, then through the rollout to the encoder.
        let mut g_enc = vec![0.0; self.enc.params.len()];
        let mut g_dyn = vec![0.0; self.dyn_net.params.len()];
        let mut g_rew = vec![0.0; self.rew.params.len()];
        let mut g_q = vec![0.0; self.q.params.len()];
        let mut d_in = Vec::new();
        self.reward.backward(
            &self.rew.params,
            Some(&mut g_rew),
            &mut rew_tape,
            &d_rew,
            Some(&mut d_in),
        )?;
        let mut d_heads = d_in.clone();
        for (k, tape) in q_tapes.iter_mut().enumerate() {
            self.qs.members()[k].backward(
                &self.q.params,
                Some(&mut g_q),
                tape,
                &d_q[k],
                Some(&mut d_in),
            )?;
            for (a, v) in d_heads.iter_mut().zip(&d_in) {
                *a += v;
            }
        }
        // d_heads rows are [latent | action]; keep the latent part per step.
        let head_dz = |t: usize, i: usize, j: usize| d_heads[(t * b + i) * (l + ad) + j];
        let consistency_grad = |t: usize, z: &[f32], out: &mut [f32]| {
            // d/dz_{t+1} of coef rho^t / h * sum (z - y)^2 / (b l).
            let k = c.consistency_coef * c.rho.powi(t as i32) * 2.0 / (h * b * l) as f32;
            let target = &next_z[t * b * l..(t + 1) * b * l];
            for i in 0..b {
                let v = valid[t * b + i];
                for j in 0..l {
                    out[i * l + j] += k * v * (z[i * l + j] - target[i * l + j]);
                }
            }
        };
        // d loss / d z_{t+1} from the termination head, added in place.
        let term_grad = |t: usize, out: &mut [f32]| {
            if let Some(d) = d_term.get(t * b * l..(t + 1) * b * l) {
                out.iter_mut().zip(d).for_each(|(o, v)| *o += v);
            }
        };
        let mut dz = vec![0.0; b * l];
        consistency_grad(h - 1, &zs[h], &mut dz);
        term_grad(h - 1, &mut dz);
        let mut dx = Vec::new();
        for t in (0..h).rev() {
            self.dynamics.backward(
                &self.dyn_net.params,
                Some(&mut g_dyn),
                &mut dyn_tapes[t],
                &dz,
                Some(&mut dx),
            )?;
            let mut prev = vec![0.0; b * l];
            for i in 0..b {
                for j in 0..l {
                    prev[i * l + j] = dx[i * (l + ad) + j] + head_dz(t, i, j);
                }
            }
            if t > 0 {
                consistency_grad(t - 1, &zs[t], &mut prev);
                term_grad(t - 1, &mut prev);
            }
            dz = prev;
        }
        self.encoder
            .backward(&self.enc.params, &mut g_enc, &mut enc_tapes, &dz)?;
        Ok(ModelPass {
            loss: c.consistency_coef * consistency
                + c.reward_coef * reward_loss
                + c.termination_coef * termination_loss
                + c.value_coef * value_loss,
            consistency,
            reward_loss,
            value_loss,
            termination_loss,
            td_mean: td.iter().sum::<f32>() / td.len() as f32,
            zs,
            grads: [g_enc, g_dyn, g_rew, g_q],
            term_grads,
        })
    }

    /// The reference's `update_pi` objective on latents `z` (time-major,
    /// steps of `b` rows): its loss, its gradient for the policy and the
    /// value scale it uses (the running scale moved towards this batch's
    /// first-step 5-95% range, or `scale` when given); the samples and the
    /// value members from `rng`.
    pub(crate) fn policy_objective(
        &self,
        z: &[f32],
        b: usize,
        rng: &mut ChaCha8Rng,
        scale: Option<f32>,
    ) -> Result<(f32, Vec<f32>, f32)> {
        let c = &self.config;
        let (l, ad, nb) = (c.latent_dim, c.action_dim, c.bins);
        let rows = z.len() / l;
        if rows == 0 || !rows.is_multiple_of(b) || rows * l != z.len() {
            return Err(Error::Config(format!(
                "policy update: {} latent values for batches of {b}",
                z.len()
            )));
        }
        let mut tape = NormedMlpTape::default();
        self.policy
            .forward(&self.pi.params, z, rows, None, &mut tape)?;
        let out = tape.output().to_vec();
        let (mut eps, mut log_std, mut a) = (
            vec![0.0; rows * ad],
            vec![0.0; rows * ad],
            vec![0.0; rows * ad],
        );
        for r in 0..rows {
            for d in 0..ad {
                let e: f32 = StandardNormal.sample(rng);
                let ls = self.log_std(out[r * 2 * ad + ad + d]);
                let u = out[r * 2 * ad + d] + e * ls.exp();
                eps[r * ad + d] = e;
                log_std[r * ad + d] = ls;
                a[r * ad + d] = u.tanh();
            }
        }
        let members = self.two_members(rng);
        let mut x = Vec::new();
        concat_rows(z, l, &a, ad, &mut x);
        let mut tapes = vec![NormedMlpTape::default(); 2];
        self.qs
            .forward(&self.q.params, &x, rows, &members, Some(rng), &mut tapes)?;
        let mut q = vec![0.0; rows];
        let mut dv: Vec<Vec<f32>> = vec![vec![0.0; rows * nb]; 2];
        let mut p = vec![0.0; nb];
        // d value / d logits_i = p_i (b_i - y) exp(|y|), y the expected bin.
        let mut dlogits: Vec<Vec<f32>> = vec![vec![0.0; rows * nb]; 2];
        for (k, t) in tapes.iter().enumerate() {
            for r in 0..rows {
                let logits = &t.output()[r * nb..(r + 1) * nb];
                softmax(logits, &mut p);
                let y: f32 = p
                    .iter()
                    .zip(&self.twohot.bins)
                    .map(|(pv, bv)| pv * bv)
                    .sum();
                q[r] += 0.5 * y.signum() * (y.abs().exp() - 1.0);
                let dsym = y.abs().exp();
                for ((g, &pv), &bv) in dlogits[k][r * nb..(r + 1) * nb]
                    .iter_mut()
                    .zip(&p)
                    .zip(&self.twohot.bins)
                {
                    *g = pv * (bv - y) * dsym;
                }
            }
        }
        // The running scale from the first step's values.
        let mut first: Vec<f32> = q[..b].to_vec();
        first.sort_by(f32::total_cmp);
        let range = (percentile(&first, 95.0) - percentile(&first, 5.0)).max(1.0);
        let scale = scale.unwrap_or(self.scale + c.tau * (range - self.scale));
        let ent_scale = ad as f32;
        let mut loss = 0.0;
        let mut dq = vec![0.0; rows];
        for r in 0..rows {
            let t = r / b;
            let w = c.rho.powi(t as i32) / rows as f32;
            // scaled entropy: -A * log N(eps; 0, std) summed over dimensions.
            let lp: f32 = (0..ad)
                .map(|d| -0.5 * eps[r * ad + d].powi(2) - log_std[r * ad + d] - 0.918_938_5)
                .sum();
            loss -= w * (c.entropy_coef * (-ent_scale * lp) + q[r] / scale);
            dq[r] = -w / scale;
        }
        for k in 0..2 {
            for r in 0..rows {
                for i in 0..nb {
                    dv[k][r * nb + i] = 0.5 * dq[r] * dlogits[k][r * nb + i];
                }
            }
        }
        let mut da = vec![0.0; rows * ad];
        let mut dx = Vec::new();
        for (k, &m) in members.iter().enumerate() {
            self.qs.members()[m].backward(
                &self.q.params,
                None,
                &mut tapes[k],
                &dv[k],
                Some(&mut dx),
            )?;
            for r in 0..rows {
                for d in 0..ad {
                    da[r * ad + d] += dx[r * (l + ad) + l + d];
                }
            }
        }
        let dif = c.log_std_max - c.log_std_min;
        let mut dout = vec![0.0; rows * 2 * ad];
        for r in 0..rows {
            let t = r / b;
            let w = c.rho.powi(t as i32) / rows as f32;
            for d in 0..ad {
                let i = r * ad + d;
                let du = da[i] * (1.0 - a[i] * a[i]);
                // loss has -w * entropy_coef * A * sum(log_std) (+ const).
                let dls = du * eps[i] * log_std[i].exp() - w * c.entropy_coef * ent_scale;
                let raw = out[r * 2 * ad + ad + d];
                let th = raw.tanh();
                dout[r * 2 * ad + d] = du;
                dout[r * 2 * ad + ad + d] = dls * 0.5 * dif * (1.0 - th * th);
            }
        }
        let mut grads = vec![0.0; self.pi.params.len()];
        self.policy
            .backward(&self.pi.params, Some(&mut grads), &mut tape, &dout, None)?;
        Ok((loss, grads, scale))
    }

    /// Every network by name (the termination head last, when there is
    /// one).
    fn nets(&self) -> Vec<(&'static str, &Net)> {
        let mut nets = vec![
            ("encoder", &self.enc),
            ("dynamics", &self.dyn_net),
            ("reward", &self.rew),
            ("q", &self.q),
            ("pi", &self.pi),
        ];
        nets.extend(self.termination.as_ref().map(|t| ("termination", &t.net)));
        nets
    }

    /// See [`TdMpc2::nets`].
    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        let mut nets = vec![
            ("encoder", &mut self.enc),
            ("dynamics", &mut self.dyn_net),
            ("reward", &mut self.rew),
            ("q", &mut self.q),
            ("pi", &mut self.pi),
        ];
        nets.extend(
            self.termination
                .as_mut()
                .map(|t| ("termination", &mut t.net)),
        );
        nets
    }

    /// Writes every network, the target Q-functions and the value scale to
    /// `path` (safetensors, atomically), with the config and the kind
    /// `mm-tdmpc2` in its metadata.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let mut ck = mm_nn::checkpoint::Checkpoint::new();
        for (name, net) in self.nets() {
            ck.tensors.insert(
                name.to_owned(),
                (vec![net.params.len()], net.params.clone()),
            );
        }
        ck.tensors.insert(
            "q_target".to_owned(),
            (vec![self.q_target.len()], self.q_target.clone()),
        );
        ck.tensors
            .insert("scale".to_owned(), (vec![1], vec![self.scale]));
        ck.set_meta("kind", CHECKPOINT_KIND);
        let config = serde_json::to_string(&self.config)
            .map_err(|e| Error::Config(format!("cannot describe the config: {e}")))?;
        ck.set_meta("config", config);
        ck.set_meta("updates", self.updates.to_string());
        Ok(ck.write(path)?)
    }

    /// Loads what [`TdMpc2::save`] wrote; refused, naming the file and
    /// why, for another kind of file, another config, or tensors of other
    /// sizes or with non-finite values (nothing changed then). The
    /// optimisers keep their state.
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        let ck = mm_nn::checkpoint::Checkpoint::read_expecting_config(
            path,
            CHECKPOINT_KIND,
            "a TD-MPC2 checkpoint",
            &self.config,
        )?;
        let take = |name: &str, len: usize| -> Result<Vec<f32>> {
            Ok(ck.flat_tensor(name, len, "model", path)?)
        };
        let mut loaded = Vec::new();
        for (name, net) in self.nets() {
            loaded.push(take(name, net.params.len())?);
        }
        let q_target = take("q_target", self.q_target.len())?;
        let scale = take("scale", 1)?[0];
        for ((_, net), values) in self.nets_mut().into_iter().zip(loaded) {
            net.params = values;
        }
        self.q_target = q_target;
        self.scale = scale;
        Ok(())
    }

    /// Parameters of net `i` (encoder, dynamics, reward, Q-functions,
    /// policy, termination head).
    #[cfg(test)]
    pub(crate) fn params(&self, i: usize) -> &[f32] {
        &self.nets()[i].1.params
    }

    /// See [`TdMpc2::params`].
    #[cfg(test)]
    pub(crate) fn params_mut(&mut self, i: usize) -> &mut [f32] {
        self.nets_mut().swap_remove(i).1.params.as_mut_slice()
    }

    /// Adds uniform noise of `spread` to every parameter (the zero-started
    /// heads pass no gradient to their hidden layers).
    #[cfg(test)]
    pub(crate) fn perturb_heads(&mut self, spread: f32, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for (_, net) in self.nets_mut() {
            for v in &mut net.params {
                *v += rng.random_range(-spread..spread);
            }
        }
        self.q_target.clone_from(&self.q.params);
    }

    /// Draws a uniform action in `[-1, 1]` per dimension (the seed steps).
    pub fn random_action(rng: &mut impl Rng, out: &mut [f32]) {
        for v in out {
            *v = rng.random_range(-1.0..=1.0);
        }
    }
}

/// The `kind` of a [`TdMpc2::save`] file.
const CHECKPOINT_KIND: &str = "mm-tdmpc2";

/// Everything a [`TdMpc2`] carries between updates: the networks, the
/// target Q-functions, the optimisers' moments and step counts, the value
/// scale, the update count and the generator.
impl mm_core::Resumable for TdMpc2 {
    fn save_state(&self, prefix: &str, state: &mut mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::{Array, key};
        for (name, net) in self.nets() {
            state.put(key(prefix, name), Array::F32(net.params.clone()));
            net.adam
                .save_state(&key(prefix, &format!("{name}_adam")), state);
        }
        state.put(key(prefix, "q_target"), Array::F32(self.q_target.clone()));
        state.put(key(prefix, "scale"), Array::F32(vec![self.scale]));
        state.put_u64(key(prefix, "updates"), self.updates);
        state.put_rng(&key(prefix, "rng"), &self.rng);
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &mm_core::State) -> mm_core::Result<()> {
        use mm_core::state::key;
        for (name, net) in self.nets_mut() {
            state.copy_f32s(&key(prefix, name), &mut net.params)?;
            net.adam
                .load_state(&key(prefix, &format!("{name}_adam")), state)?;
        }
        state.copy_f32s(&key(prefix, "q_target"), &mut self.q_target)?;
        let mut scale = [0.0f32];
        state.copy_f32s(&key(prefix, "scale"), &mut scale)?;
        self.scale = scale[0];
        self.updates = state.u64(&key(prefix, "updates"))?;
        self.rng = state.rng(&key(prefix, "rng"))?;
        Ok(())
    }
}
