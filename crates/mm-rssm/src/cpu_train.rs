//! The world model's training step on flat buffers: the forward pass, the
//! backward pass through time and Adam of [`WorldModel::train_step`]
//! computed with `mm-nn`'s CPU kernels instead of burn's autodiff
//! ([`TrainEngine::Cpu`](crate::TrainEngine)). The same arithmetic as the
//! burn path (Dreamer V3's losses, straight-through categorical samples
//! drawn from the same RNG in the same order, per-tensor gradient
//! clipping), tested equal to it on the same parameters and windows
//! (`tests/rssm.rs`, `cpu_training_equals_burn`). The parameters live here
//! while training and are written back into the burn modules after every
//! step, so checkpoints, the burn inference path and the CPU inference copy
//! all see them.
//!
//! Both map decoders: the MLP and the transposed-convolution one
//! (`mm_nn::cpu::MapDecoderLayout`).
//!
//! [`WorldModel::train_step`]: crate::WorldModel::train_step

use mm_nn::cpu::{
    Adam, EncoderLayout, EncoderTape, Layout, MapDecoderLayout, MapDecoderTape, MlpLayout, MlpTape,
    NormLinearLayout, NormLinearTape, encoder_from_burn, encoder_to_burn, map_decoder_from_burn,
    map_decoder_to_burn, mlp_from_burn, mlp_to_burn, norm_linear_from_burn, norm_linear_to_burn,
    sigmoid,
};
use mm_nn::{MlpConfig, OptimizerConfig};
use rand::Rng;

use crate::dist::sample_one_hot;
use crate::model::{RssmNet, head_config as head};
use crate::world_model::Belief;
use crate::{Error, Result, RssmConfig, TrainStats};
use mm_replay::WindowBatch;

/// Per-row targets and weights of one window batch, window-major
/// (`row = window * steps + step`), as the training step derives them.
#[derive(Debug)]
pub(crate) struct Targets<'a> {
    pub maps: &'a [f32],
    pub states: &'a [f32],
    pub actions: &'a [f32],
    pub twohot: &'a [f32],
    pub reward_mask: &'a [f32],
    pub cont: &'a [f32],
    /// Importance weight of a real step, 0 for padding.
    pub mask: &'a [f32],
    /// Number of real steps (the loss's divisor).
    pub real: f32,
    pub batch: usize,
    pub steps: usize,
}

/// Each row's loss terms (window-major), from either engine.
#[derive(Debug, Default)]
pub(crate) struct Losses {
    pub total: f32,
    pub map: Vec<f32>,
    pub state: Vec<f32>,
    pub reward: Vec<f32>,
    pub cont: Vec<f32>,
    pub kl: Vec<f32>,
    pub per_step: Vec<f32>,
}

impl Losses {
    /// The step's report: each term's mean over the real steps (the reward
    /// over the steps with a transition), and each transition's loss for
    /// AES (the loss of the step it leads to, 0 for padding).
    pub(crate) fn stats(
        &self,
        batch: &WindowBatch,
        real_step: &[f32],
        reward_mask: &[f32],
    ) -> TrainStats {
        let (t, steps) = (batch.length, batch.length + 1);
        let mean_masked = |v: &[f32], m: &[f32]| {
            v.iter().zip(m).map(|(x, w)| x * w).sum::<f32>() / m.iter().sum::<f32>().max(1.0)
        };
        TrainStats {
            loss: self.total,
            map: mean_masked(&self.map, real_step),
            state: mean_masked(&self.state, real_step),
            reward: mean_masked(&self.reward, reward_mask),
            cont: mean_masked(&self.cont, real_step),
            kl: mean_masked(&self.kl, real_step),
            per_transition: (0..batch.batch * t)
                .map(|i| {
                    let (w, j) = (i / t, i % t);
                    self.per_step[w * steps + j + 1] * batch.valid[i]
                })
                .collect(),
            posterior: None,
        }
    }
}

/// `log(1 + e^x)`, stably.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn symlog(x: f32) -> f32 {
    x.signum() * x.abs().ln_1p()
}

/// Softmax of each `classes`-wide group of `logits` into `soft`, then the
/// unimix probabilities `(1 - u) soft + u / classes` into `probs`.
fn unimix(logits: &[f32], classes: usize, u: f32, soft: &mut Vec<f32>, probs: &mut Vec<f32>) {
    soft.clear();
    probs.clear();
    for group in logits.chunks_exact(classes) {
        let max = group.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let start = soft.len();
        let mut sum = 0.0;
        for &l in group {
            let e = (l - max).exp();
            sum += e;
            soft.push(e);
        }
        for s in &mut soft[start..] {
            *s /= sum;
        }
    }
    if u > 0.0 {
        probs.extend(soft.iter().map(|&s| (1.0 - u) * s + u / classes as f32));
    } else {
        probs.extend_from_slice(soft);
    }
}

/// The logits' gradient from the unimix probabilities' gradient `dp`
/// (in place), given the softmax values `soft`.
fn unimix_backward(dp: &mut [f32], soft: &[f32], classes: usize, u: f32) {
    for (g, s) in dp.chunks_exact_mut(classes).zip(soft.chunks_exact(classes)) {
        let scale = 1.0 - u.max(0.0);
        let dot: f32 = g.iter().zip(s).map(|(g, s)| g * s).sum::<f32>() * scale;
        for (g, &s) in g.iter_mut().zip(s) {
            *g = s * (*g * scale - dot);
        }
    }
}

/// The flat parameters, Adam and the layers of the world model.
#[derive(Debug)]
pub(crate) struct CpuTrainer {
    layout: Layout,
    params: Vec<f32>,
    grads: Vec<f32>,
    pub(crate) adam: Adam,
    enc: EncoderLayout,
    img_in: NormLinearLayout,
    gru: NormLinearLayout,
    prior: MlpLayout,
    post: MlpLayout,
    map_dec: MapHead,
    state_dec: MlpLayout,
    reward_dec: MlpLayout,
    cont_dec: MlpLayout,
    tapes: Tapes,
}

/// What the forward pass keeps for the backward pass.
#[derive(Debug, Default)]
struct Tapes {
    enc: EncoderTape,
    /// Per step (from step 1): the GRU input layer, its SiLU output, the
    /// gate layer, the gates' sigmoid / tanh values.
    img_in: Vec<NormLinearTape>,
    x: Vec<Vec<f32>>,
    gru: Vec<NormLinearTape>,
    reset: Vec<Vec<f32>>,
    cand: Vec<Vec<f32>>,
    update: Vec<Vec<f32>>,
    /// Per step: `h` `[batch, deter]`, the posterior head, its softmax
    /// and unimix probabilities, the one-hot sample.
    h: Vec<Vec<f32>>,
    post: Vec<MlpTape>,
    post_soft: Vec<Vec<f32>>,
    post_probs: Vec<Vec<f32>>,
    z: Vec<Vec<f32>>,
    /// Batched over all rows (window-major).
    prior: MlpTape,
    prior_soft: Vec<f32>,
    prior_probs: Vec<f32>,
    map_dec: MapHeadTape,
    state_dec: MlpTape,
    reward_dec: MlpTape,
    cont_dec: MlpTape,
}

/// The map decoder of either design, on the flat parameters.
#[derive(Debug)]
enum MapHead {
    Mlp(MlpLayout),
    Conv(MapDecoderLayout),
}

/// What a [`MapHead`]'s forward pass keeps.
#[derive(Debug, Default)]
struct MapHeadTape {
    mlp: MlpTape,
    conv: MapDecoderTape,
}

impl MapHead {
    fn forward(&self, p: &[f32], feat: &[f32], rows: usize, t: &mut MapHeadTape) -> Result<()> {
        match self {
            Self::Mlp(m) => m.forward(p, feat, rows, &mut t.mlp)?,
            Self::Conv(c) => c.forward(p, feat, rows, &mut t.conv)?,
        }
        Ok(())
    }

    fn output<'a>(&self, t: &'a MapHeadTape) -> &'a [f32] {
        match self {
            Self::Mlp(_) => t.mlp.output(),
            Self::Conv(_) => t.conv.output(),
        }
    }

    fn backward(
        &self,
        p: &[f32],
        g: &mut [f32],
        t: &mut MapHeadTape,
        dy: &[f32],
        dx: &mut Vec<f32>,
    ) -> Result<()> {
        match self {
            Self::Mlp(m) => m.backward(p, Some(g), &mut t.mlp, dy, Some(dx))?,
            Self::Conv(c) => c.backward(p, g, &mut t.conv, dy, dx)?,
        }
        Ok(())
    }
}

impl CpuTrainer {
    /// The layers of `config`, their parameters copied from `net`, and a
    /// fresh Adam with `opt`'s settings.
    pub(crate) fn new(config: &RssmConfig, net: &RssmNet, opt: OptimizerConfig) -> Result<Self> {
        let (d, h, f, sf) = (
            config.deter,
            config.hidden,
            config.feature_dim(),
            config.stoch_flat(),
        );
        let embed = config.encoder.output;
        let mut layout = Layout::default();
        let enc = EncoderLayout::new(&config.encoder, "encoder", &mut layout)?;
        let img_in = NormLinearLayout::new(
            sf + config.action_dim,
            h,
            true,
            "img_in",
            "img_in_norm",
            &mut layout,
        );
        let gru = NormLinearLayout::new(h + d, 3 * d, false, "gru", "gru_norm", &mut layout);
        let mut mlp = |cfg: MlpConfig, name: &str| MlpLayout::new(&cfg, false, name, &mut layout);
        let prior = mlp(head(d, &[h], sf), "prior")?;
        let post = mlp(head(d + embed, &[h], sf), "post")?;
        // The MLP decoder keeps its place in the layout (resume files'
        // optimiser moments follow it); the convolutional one comes last.
        let map_mlp = match &net.map_dec {
            Some(_) => Some(mlp(head(f, &[h, h], config.map_cells()), "map_dec")?),
            None => None,
        };
        let state_dec = mlp(head(f, &[h, h], config.encoder.state_dim), "state_dec")?;
        let reward_dec = mlp(head(f, &[h, h], config.reward_bins), "reward_dec")?;
        let cont_dec = mlp(head(f, &[h, h], 1), "cont_dec")?;
        let map_dec = match (map_mlp, &net.map_conv) {
            (Some(l), None) => MapHead::Mlp(l),
            (None, Some(_)) => MapHead::Conv(MapDecoderLayout::new(
                &config.conv_decoder(),
                "map_conv",
                &mut layout,
            )?),
            _ => {
                return Err(Error::Config(
                    "the world model has no map decoder, or two".into(),
                ));
            }
        };
        let mut params = vec![0.0; layout.len];
        encoder_from_burn(&net.encoder, &enc, &mut params)?;
        norm_linear_from_burn(&net.img_in, &net.img_in_norm, &img_in, &mut params)?;
        norm_linear_from_burn(&net.gru, &net.gru_norm, &gru, &mut params)?;
        mlp_from_burn(&net.prior, &prior, &mut params)?;
        mlp_from_burn(&net.post, &post, &mut params)?;
        let missing = || Error::Config("the world model's map decoder is missing".into());
        match &map_dec {
            MapHead::Mlp(l) => {
                mlp_from_burn(net.map_dec.as_ref().ok_or_else(missing)?, l, &mut params)?
            }
            MapHead::Conv(l) => {
                map_decoder_from_burn(net.map_conv.as_ref().ok_or_else(missing)?, l, &mut params)?;
            }
        }
        mlp_from_burn(&net.state_dec, &state_dec, &mut params)?;
        mlp_from_burn(&net.reward_dec, &reward_dec, &mut params)?;
        mlp_from_burn(&net.cont_dec, &cont_dec, &mut params)?;
        Ok(Self {
            grads: vec![0.0; layout.len],
            adam: Adam::new(opt, layout.len)?,
            params,
            layout,
            enc,
            img_in,
            gru,
            prior,
            post,
            map_dec,
            state_dec,
            reward_dec,
            cont_dec,
            tapes: Tapes::default(),
        })
    }

    /// `net` with its parameters replaced by the trainer's.
    pub(crate) fn write_back(&self, mut net: RssmNet) -> RssmNet {
        let p = &self.params;
        net.encoder = encoder_to_burn(net.encoder, &self.enc, p);
        (net.img_in, net.img_in_norm) =
            norm_linear_to_burn(net.img_in, net.img_in_norm, &self.img_in, p);
        (net.gru, net.gru_norm) = norm_linear_to_burn(net.gru, net.gru_norm, &self.gru, p);
        net.prior = mlp_to_burn(net.prior, &self.prior, p);
        net.post = mlp_to_burn(net.post, &self.post, p);
        match &self.map_dec {
            MapHead::Mlp(l) => net.map_dec = net.map_dec.map(|m| mlp_to_burn(m, l, p)),
            MapHead::Conv(l) => net.map_conv = net.map_conv.map(|c| map_decoder_to_burn(c, l, p)),
        }
        net.state_dec = mlp_to_burn(net.state_dec, &self.state_dec, p);
        net.reward_dec = mlp_to_burn(net.reward_dec, &self.reward_dec, p);
        net.cont_dec = mlp_to_burn(net.cont_dec, &self.cont_dec, p);
        net
    }

    /// The loss and its gradient (in `self.grads`) on one window batch;
    /// the parameters are unchanged. `rng` draws the straight-through
    /// samples, as the burn path does.
    pub(crate) fn loss_and_grads(
        &mut self,
        config: &RssmConfig,
        tg: &Targets<'_>,
        rng: &mut impl Rng,
    ) -> Result<Losses> {
        let (b, steps) = (tg.batch, tg.steps);
        let n = b * steps;
        let (s, k, d) = (config.stoch, config.classes, config.deter);
        let (sf, ad, f) = (config.stoch_flat(), config.action_dim, config.feature_dim());
        let (cells, sd, bins) = (
            config.map_cells(),
            config.encoder.state_dim,
            config.reward_bins,
        );
        let embed = config.encoder.output;
        let u = config.unimix;
        let p = &self.params;
        let t = &mut self.tapes;

        // Embeddings of every observation (symlog of the state first).
        let sym: Vec<f32> = tg.states.iter().map(|&v| symlog(v)).collect();
        self.enc.forward(p, tg.maps, &sym, n, &mut t.enc)?;
        let e_all = t.enc.output().to_vec();

        for v in [
            &mut t.x,
            &mut t.reset,
            &mut t.cand,
            &mut t.update,
            &mut t.h,
            &mut t.post_soft,
            &mut t.post_probs,
            &mut t.z,
        ] {
            v.resize_with(steps, Vec::new);
        }
        t.img_in.resize_with(steps, Default::default);
        t.gru.resize_with(steps, Default::default);
        t.post.resize_with(steps, Default::default);

        let mut buf = Vec::new();
        let mut post_in = vec![0.0; b * (d + embed)];
        for step in 0..steps {
            let mut h = vec![0.0; b * d];
            if step > 0 {
                buf.clear();
                for w in 0..b {
                    buf.extend_from_slice(&t.z[step - 1][w * sf..][..sf]);
                    buf.extend_from_slice(&tg.actions[(w * (steps - 1) + step - 1) * ad..][..ad]);
                }
                self.img_in.forward(p, &buf, b, &mut t.img_in[step])?;
                let x: Vec<f32> = t.img_in[step]
                    .output()
                    .iter()
                    .map(|&v| v * sigmoid(v))
                    .collect();
                let hid = self.img_in.output();
                buf.clear();
                for w in 0..b {
                    buf.extend_from_slice(&x[w * hid..][..hid]);
                    buf.extend_from_slice(&t.h[step - 1][w * d..][..d]);
                }
                t.x[step] = x;
                self.gru.forward(p, &buf, b, &mut t.gru[step])?;
                let gates = t.gru[step].output();
                let (reset, cand, update) =
                    (&mut t.reset[step], &mut t.cand[step], &mut t.update[step]);
                reset.clear();
                cand.clear();
                update.clear();
                for w in 0..b {
                    let g = &gates[w * 3 * d..][..3 * d];
                    for j in 0..d {
                        let r = sigmoid(g[j]);
                        let c = (r * g[d + j]).tanh();
                        let up = sigmoid(g[2 * d + j] - 1.0);
                        reset.push(r);
                        cand.push(c);
                        update.push(up);
                        let prev = t.h[step - 1][w * d + j];
                        h[w * d + j] = up * c + (1.0 - up) * prev;
                    }
                }
            }
            for w in 0..b {
                post_in[w * (d + embed)..][..d].copy_from_slice(&h[w * d..][..d]);
                post_in[w * (d + embed) + d..][..embed]
                    .copy_from_slice(&e_all[(w * steps + step) * embed..][..embed]);
            }
            self.post.forward(p, &post_in, b, &mut t.post[step])?;
            unimix(
                t.post[step].output(),
                k,
                u,
                &mut t.post_soft[step],
                &mut t.post_probs[step],
            );
            t.z[step] = sample_one_hot(&t.post_probs[step], k, rng);
            t.h[step] = h;
        }

        // Window-major rows of h, the features and the prior.
        let mut h_rows = vec![0.0; n * d];
        let mut feat = vec![0.0; n * f];
        for w in 0..b {
            for step in 0..steps {
                let row = w * steps + step;
                let h = &t.h[step][w * d..][..d];
                h_rows[row * d..][..d].copy_from_slice(h);
                feat[row * f..][..d].copy_from_slice(h);
                feat[row * f + d..][..sf].copy_from_slice(&t.z[step][w * sf..][..sf]);
            }
        }
        self.prior.forward(p, &h_rows, n, &mut t.prior)?;
        unimix(
            t.prior.output(),
            k,
            u,
            &mut t.prior_soft,
            &mut t.prior_probs,
        );
        // The posterior's probabilities, window-major.
        let mut post_rows = vec![0.0; n * sf];
        for w in 0..b {
            for step in 0..steps {
                post_rows[(w * steps + step) * sf..][..sf]
                    .copy_from_slice(&t.post_probs[step][w * sf..][..sf]);
            }
        }
        let kl: Vec<f32> = post_rows
            .chunks_exact(sf)
            .zip(t.prior_probs.chunks_exact(sf))
            .map(|(p, q)| p.iter().zip(q).map(|(p, q)| p * (p.ln() - q.ln())).sum())
            .collect();
        debug_assert_eq!(sf, s * k);

        self.map_dec.forward(p, &feat, n, &mut t.map_dec)?;
        self.state_dec.forward(p, &feat, n, &mut t.state_dec)?;
        self.reward_dec.forward(p, &feat, n, &mut t.reward_dec)?;
        self.cont_dec.forward(p, &feat, n, &mut t.cont_dec)?;

        let sc = config.loss;
        let mut out = Losses::default();
        let mut dmap = vec![0.0; n * cells];
        let mut dstate = vec![0.0; n * sd];
        let mut dreward = vec![0.0; n * bins];
        let mut dcont = vec![0.0; n];
        for row in 0..n {
            let dps = tg.mask[row] / tg.real;
            let dpred = dps * sc.prediction;
            let l = &self.map_dec.output(&t.map_dec)[row * cells..][..cells];
            let y = &tg.maps[row * cells..][..cells];
            let mut map = 0.0;
            for ((&l, &y), g) in l.iter().zip(y).zip(&mut dmap[row * cells..][..cells]) {
                map += softplus(l) - l * y;
                *g = (sigmoid(l) - y) * dpred;
            }
            let o = &t.state_dec.output()[row * sd..][..sd];
            let mut state = 0.0;
            for ((&o, &s), g) in o
                .iter()
                .zip(&sym[row * sd..][..sd])
                .zip(&mut dstate[row * sd..][..sd])
            {
                state += (o - s) * (o - s);
                *g = 2.0 * (o - s) * sc.state * dpred;
            }
            let l = &t.reward_dec.output()[row * bins..][..bins];
            let y = &tg.twohot[row * bins..][..bins];
            let max = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let lse = max + l.iter().map(|&v| (v - max).exp()).sum::<f32>().ln();
            let rm = tg.reward_mask[row];
            let ysum: f32 = y.iter().sum();
            let mut reward = 0.0;
            for ((&l, &y), g) in l.iter().zip(y).zip(&mut dreward[row * bins..][..bins]) {
                reward -= y * (l - lse);
                *g = ((l - lse).exp() * ysum - y) * rm * dpred;
            }
            reward *= rm;
            let l = t.cont_dec.output()[row];
            let y = tg.cont[row];
            let cont = softplus(l) - l * y;
            dcont[row] = (sigmoid(l) - y) * dpred;
            let kl_row = kl[row];
            let clamped = kl_row.max(config.free_bits);
            let pred = map + state * sc.state + reward + cont;
            let per_step = pred * sc.prediction + clamped * (sc.dynamics + sc.representation);
            out.total += per_step * tg.mask[row];
            out.map.push(map);
            out.state.push(state);
            out.reward.push(reward);
            out.cont.push(cont);
            out.kl.push(kl_row);
            out.per_step.push(per_step);
        }
        out.total /= tg.real;
        if !out.total.is_finite() {
            return Ok(out);
        }

        self.grads.fill(0.0);
        let g = &mut self.grads;
        let mut dfeat = vec![0.0; n * f];
        let mut dx = Vec::new();
        self.map_dec
            .backward(p, &mut g[..], &mut t.map_dec, &dmap, &mut dx)?;
        for (a, v) in dfeat.iter_mut().zip(&dx) {
            *a += v;
        }
        for (net, tape, dy) in [
            (&self.state_dec, &mut t.state_dec, &dstate),
            (&self.reward_dec, &mut t.reward_dec, &dreward),
            (&self.cont_dec, &mut t.cont_dec, &dcont),
        ] {
            net.backward(p, Some(&mut g[..]), tape, dy, Some(&mut dx))?;
            for (a, v) in dfeat.iter_mut().zip(&dx) {
                *a += v;
            }
        }
        // The KL terms: the dynamics loss trains the prior, the
        // representation loss the posterior, each only above free bits.
        let mut dq = vec![0.0; n * sf];
        let mut dp_rep = vec![0.0; n * sf];
        for row in 0..n {
            if kl[row] <= config.free_bits {
                continue;
            }
            let dps = tg.mask[row] / tg.real;
            let (ps, qs) = (
                &post_rows[row * sf..][..sf],
                &t.prior_probs[row * sf..][..sf],
            );
            for j in 0..sf {
                dq[row * sf + j] = -sc.dynamics * dps * ps[j] / qs[j];
                dp_rep[row * sf + j] = sc.representation * dps * (ps[j].ln() - qs[j].ln() + 1.0);
            }
        }
        unimix_backward(&mut dq, &t.prior_soft, k, u);
        let mut dh_prior = Vec::new();
        self.prior
            .backward(p, Some(&mut g[..]), &mut t.prior, &dq, Some(&mut dh_prior))?;

        // Back through time.
        let mut de = vec![0.0; n * embed];
        let mut dh_next = vec![0.0; b * d];
        let mut dz_next = vec![0.0; b * sf];
        let mut dh = vec![0.0; b * d];
        let mut dlogits = vec![0.0; b * sf];
        let mut dpost_in = Vec::new();
        let mut dgates = vec![0.0; b * 3 * d];
        let mut dgin = Vec::new();
        let mut dxin = Vec::new();
        for step in (0..steps).rev() {
            for w in 0..b {
                let row = w * steps + step;
                for j in 0..d {
                    dh[w * d + j] = dfeat[row * f + j] + dh_prior[row * d + j] + dh_next[w * d + j];
                }
                for j in 0..sf {
                    dlogits[w * sf + j] =
                        dfeat[row * f + d + j] + dz_next[w * sf + j] + dp_rep[row * sf + j];
                }
            }
            unimix_backward(&mut dlogits, &t.post_soft[step], k, u);
            self.post.backward(
                p,
                Some(&mut g[..]),
                &mut t.post[step],
                &dlogits,
                Some(&mut dpost_in),
            )?;
            for w in 0..b {
                let row = w * steps + step;
                for j in 0..d {
                    dh[w * d + j] += dpost_in[w * (d + embed) + j];
                }
                de[row * embed..][..embed]
                    .copy_from_slice(&dpost_in[w * (d + embed) + d..][..embed]);
            }
            if step == 0 {
                break;
            }
            let gates = t.gru[step].output();
            for w in 0..b {
                for j in 0..d {
                    let i = w * d + j;
                    let (r, c, up) = (t.reset[step][i], t.cand[step][i], t.update[step][i]);
                    let prev = t.h[step - 1][i];
                    let g1 = gates[w * 3 * d + d + j];
                    let dhv = dh[i];
                    let dup = dhv * (c - prev);
                    let dc = dhv * up;
                    dh_next[i] = dhv * (1.0 - up);
                    let dpre = dc * (1.0 - c * c);
                    let dr = dpre * g1;
                    dgates[w * 3 * d + j] = dr * r * (1.0 - r);
                    dgates[w * 3 * d + d + j] = dpre * r;
                    dgates[w * 3 * d + 2 * d + j] = dup * up * (1.0 - up);
                }
            }
            self.gru
                .backward(p, &mut g[..], &mut t.gru[step], &dgates, &mut dgin)?;
            let hid = self.img_in.output();
            let mut du = vec![0.0; b * hid];
            let pre = t.img_in[step].output();
            for w in 0..b {
                for j in 0..d {
                    dh_next[w * d + j] += dgin[w * (hid + d) + hid + j];
                }
                for j in 0..hid {
                    let v = pre[w * hid + j];
                    let sg = sigmoid(v);
                    du[w * hid + j] = dgin[w * (hid + d) + j] * sg * (1.0 + v * (1.0 - sg));
                }
            }
            self.img_in
                .backward(p, &mut g[..], &mut t.img_in[step], &du, &mut dxin)?;
            for w in 0..b {
                dz_next[w * sf..][..sf].copy_from_slice(&dxin[w * (sf + ad)..][..sf]);
            }
        }
        self.enc.backward(p, &mut g[..], &mut t.enc, &de)?;
        Ok(out)
    }

    /// The posterior states `(h, z)` of the last
    /// [`CpuTrainer::loss_and_grads`], one row per (window, step) in
    /// window-major order (`batch * steps` rows).
    pub(crate) fn posterior(
        &self,
        batch: usize,
        steps: usize,
        deter: usize,
        stoch_flat: usize,
    ) -> Belief {
        let t = &self.tapes;
        let (mut h, mut z) = (
            Vec::with_capacity(batch * steps * deter),
            Vec::with_capacity(batch * steps * stoch_flat),
        );
        for w in 0..batch {
            for step in 0..steps {
                h.extend_from_slice(&t.h[step][w * deter..][..deter]);
                z.extend_from_slice(&t.z[step][w * stoch_flat..][..stoch_flat]);
            }
        }
        Belief {
            len: batch * steps,
            deter: h,
            stoch: z,
        }
    }

    /// One Adam step on the gradients of the last
    /// [`CpuTrainer::loss_and_grads`].
    pub(crate) fn apply(&mut self) -> Result<()> {
        self.adam.step(
            "world model",
            &self.layout,
            &mut self.params,
            &mut self.grads,
        )?;
        Ok(())
    }
}
