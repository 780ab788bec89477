//! The world model's inference path on flat buffers: the same networks as
//! [`RssmNet`] (its parameters copied out after every training step),
//! computed with `mm-nn`'s CPU kernels (`gemm` products, the map encoder of
//! `mm_nn::cpu`) instead of burn's tensor ops. Filtering and imagination run
//! here by default: a planning call makes thousands of small products, where
//! a framework's per-op cost dominates. Tests hold it equal to the burn path
//! (`tests/rssm.rs`, `cpu_inference_equals_burn`); [`Inference::Burn`](crate::Inference) keeps the burn
//! path for a GPU backend.

use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::Tensor;
use mm_nn::cpu::{
    EncoderLayout, EncoderTape, Layout, MapDecoderCpu, encoder_from_burn, matmul, sigmoid, silu,
};
use mm_nn::{Mlp, TwoHot};

use crate::model::RssmNet;
use crate::{Result, RssmConfig};

fn values<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// `y = x W + b`, `W` `[fan_in, fan_out]` (burn's layout).
#[derive(Debug, Clone)]
struct Lin {
    w: Vec<f32>,
    b: Vec<f32>,
    fan_in: usize,
    fan_out: usize,
}

impl Lin {
    fn from_burn(l: &Linear) -> Self {
        let [fan_in, fan_out] = l.weight.val().dims();
        Self {
            w: values(&l.weight),
            b: l.bias.as_ref().map_or_else(|| vec![0.0; fan_out], values),
            fan_in,
            fan_out,
        }
    }

    /// `out = x W + b` for `rows` rows of `x`.
    fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        for _ in 0..rows {
            out.extend_from_slice(&self.b);
        }
        matmul(
            out,
            x,
            &self.w,
            [rows, self.fan_in, self.fan_out],
            false,
            false,
            true,
            false,
        );
    }
}

/// LayerNorm over the last dimension (burn's epsilon, 1e-5).
#[derive(Debug, Clone)]
struct Norm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl Norm {
    fn from_burn(n: &LayerNorm) -> Self {
        let gamma = values(&n.gamma);
        let beta = n
            .beta
            .as_ref()
            .map_or_else(|| vec![0.0; gamma.len()], values);
        Self { gamma, beta }
    }

    fn apply(&self, x: &mut [f32]) {
        let w = self.gamma.len();
        for row in x.chunks_exact_mut(w) {
            let (mean, var) = mm_nn::cpu::mean_var(row);
            let inv = 1.0 / (var + 1e-5).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gamma).zip(&self.beta) {
                *v = (*v - mean) * inv * g + b;
            }
        }
    }
}

/// An `mm_nn::Mlp` with LayerNorm and SiLU after every hidden layer.
#[derive(Debug, Clone)]
struct Head {
    layers: Vec<Lin>,
    norms: Vec<Norm>,
}

impl Head {
    fn from_burn(m: &Mlp) -> Self {
        Self {
            layers: m.layers.iter().map(Lin::from_burn).collect(),
            norms: m.norms.iter().map(Norm::from_burn).collect(),
        }
    }

    /// The head on `rows` rows of `x` into `out`; `tmp` is scratch.
    fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, tmp: &mut Vec<f32>) {
        let last = self.layers.len() - 1;
        let mut cur = std::mem::take(tmp);
        let mut next = std::mem::take(out);
        for (i, layer) in self.layers.iter().enumerate() {
            if i == 0 {
                layer.forward(x, rows, &mut cur);
            } else {
                layer.forward(&cur, rows, &mut next);
                std::mem::swap(&mut cur, &mut next);
            }
            if i < last {
                if let Some(n) = self.norms.get(i) {
                    n.apply(&mut cur);
                }
                for v in &mut cur {
                    *v = silu(*v);
                }
            }
        }
        *out = cur;
        *tmp = next;
    }
}

/// The map decoder of either design.
#[derive(Debug, Clone)]
enum MapHead {
    Mlp(Head),
    Conv(Box<MapDecoderCpu>),
}

impl MapHead {
    fn from_burn(net: &RssmNet) -> Result<Self> {
        match (&net.map_conv, &net.map_dec) {
            (Some(conv), _) => Ok(Self::Conv(Box::new(MapDecoderCpu::from_burn(conv)?))),
            (None, Some(mlp)) => Ok(Self::Mlp(Head::from_burn(mlp))),
            (None, None) => Err(crate::Error::Config(
                "the network has no map decoder".into(),
            )),
        }
    }
}

/// Reused buffers of the inference path (no allocation once warm).
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    input: Vec<f32>,
    states: Vec<f32>,
    tape: EncoderTape,
}

/// The world model's networks on flat buffers.
#[derive(Debug)]
pub(crate) struct FastNet {
    enc_layout: EncoderLayout,
    enc_params: Vec<f32>,
    img_in: Lin,
    img_in_norm: Norm,
    gru: Lin,
    gru_norm: Norm,
    prior: Head,
    post: Head,
    map_dec: MapHead,
    state_dec: Head,
    reward_dec: Head,
    cont_dec: Head,
    twohot: TwoHot,
    deter: usize,
    classes: usize,
    unimix: f32,
}

impl FastNet {
    /// A copy of `net`'s parameters.
    pub(crate) fn from_burn(net: &RssmNet, config: &RssmConfig, twohot: &TwoHot) -> Result<Self> {
        let mut layout = Layout::default();
        let enc_layout = EncoderLayout::new(&config.encoder, "encoder", &mut layout)?;
        let mut enc_params = vec![0.0; layout.len];
        encoder_from_burn(&net.encoder, &enc_layout, &mut enc_params)?;
        Ok(Self {
            enc_layout,
            enc_params,
            img_in: Lin::from_burn(&net.img_in),
            img_in_norm: Norm::from_burn(&net.img_in_norm),
            gru: Lin::from_burn(&net.gru),
            gru_norm: Norm::from_burn(&net.gru_norm),
            prior: Head::from_burn(&net.prior),
            post: Head::from_burn(&net.post),
            map_dec: MapHead::from_burn(net)?,
            state_dec: Head::from_burn(&net.state_dec),
            reward_dec: Head::from_burn(&net.reward_dec),
            cont_dec: Head::from_burn(&net.cont_dec),
            twohot: twohot.clone(),
            deter: config.deter,
            classes: config.classes,
            unimix: config.unimix,
        })
    }

    /// `h <- GRU(h, [z, a])` in place for `rows` rows (see
    /// [`RssmNet::step`]).
    pub(crate) fn step(&self, h: &mut [f32], z: &[f32], a: &[f32], rows: usize, s: &mut Scratch) {
        let d = self.deter;
        let (zw, aw) = (z.len() / rows.max(1), a.len() / rows.max(1));
        s.input.clear();
        for r in 0..rows {
            s.input.extend_from_slice(&z[r * zw..(r + 1) * zw]);
            s.input.extend_from_slice(&a[r * aw..(r + 1) * aw]);
        }
        self.img_in.forward(&s.input, rows, &mut s.a);
        self.img_in_norm.apply(&mut s.a);
        let hw = self.img_in.fan_out;
        s.input.clear();
        for r in 0..rows {
            s.input
                .extend(s.a[r * hw..(r + 1) * hw].iter().map(|&v| silu(v)));
            s.input.extend_from_slice(&h[r * d..(r + 1) * d]);
        }
        self.gru.forward(&s.input, rows, &mut s.b);
        self.gru_norm.apply(&mut s.b);
        for r in 0..rows {
            let g = &s.b[r * 3 * d..(r + 1) * 3 * d];
            let row = &mut h[r * d..(r + 1) * d];
            for j in 0..d {
                let reset = sigmoid(g[j]);
                let cand = (reset * g[d + j]).tanh();
                let update = sigmoid(g[2 * d + j] - 1.0);
                row[j] = update * cand + (1.0 - update) * row[j];
            }
        }
    }

    /// Unimix probabilities of `[rows, stoch * classes]` logits, in place.
    fn unimix_in_place(&self, logits: &mut [f32]) {
        let (k, u) = (self.classes, self.unimix);
        for g in logits.chunks_exact_mut(k) {
            let m = g.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut total = 0.0;
            for v in g.iter_mut() {
                *v = (*v - m).exp();
                total += *v;
            }
            for v in g.iter_mut() {
                *v = (1.0 - u) * *v / total + u / k as f32;
            }
        }
    }

    /// Prior probabilities `p(z | h)` into `out`.
    pub(crate) fn prior_probs(&self, h: &[f32], rows: usize, out: &mut Vec<f32>, s: &mut Scratch) {
        self.prior.forward(h, rows, out, &mut s.c);
        self.unimix_in_place(out);
    }

    /// Posterior probabilities `q(z | h, e)` into `out`.
    pub(crate) fn post_probs(
        &self,
        h: &[f32],
        embed: &[f32],
        rows: usize,
        out: &mut Vec<f32>,
        s: &mut Scratch,
    ) {
        let (d, e) = (self.deter, embed.len() / rows.max(1));
        s.input.clear();
        for r in 0..rows {
            s.input.extend_from_slice(&h[r * d..(r + 1) * d]);
            s.input.extend_from_slice(&embed[r * e..(r + 1) * e]);
        }
        let input = std::mem::take(&mut s.input);
        self.post.forward(&input, rows, out, &mut s.c);
        s.input = input;
        self.unimix_in_place(out);
    }

    /// `e(o)` of maps and raw states (symlog first) into `out`.
    pub(crate) fn embed(
        &self,
        maps: &[f32],
        states: &[f32],
        rows: usize,
        out: &mut Vec<f32>,
        s: &mut Scratch,
    ) -> Result<()> {
        s.states.clear();
        s.states
            .extend(states.iter().map(|&v| v.signum() * v.abs().ln_1p()));
        self.enc_layout
            .forward(&self.enc_params, maps, &s.states, rows, &mut s.tape)?;
        out.clear();
        out.extend_from_slice(s.tape.output());
        Ok(())
    }

    /// Decoded observations of features `[rows, deter + stoch * classes]`:
    /// occupancy probabilities and raw states.
    pub(crate) fn decode(
        &self,
        feat: &[f32],
        rows: usize,
        maps: &mut Vec<f32>,
        states: &mut Vec<f32>,
        s: &mut Scratch,
    ) -> Result<()> {
        match &self.map_dec {
            MapHead::Mlp(head) => head.forward(feat, rows, maps, &mut s.c),
            MapHead::Conv(conv) => conv.forward(feat, rows, maps)?,
        }
        for v in maps.iter_mut() {
            *v = sigmoid(*v);
        }
        self.state_dec.forward(feat, rows, states, &mut s.c);
        for v in states.iter_mut() {
            *v = v.signum() * (v.abs().exp() - 1.0);
        }
        Ok(())
    }

    /// Expected rewards and continuation probabilities of features.
    pub(crate) fn reward_cont(
        &self,
        feat: &[f32],
        rows: usize,
        rewards: &mut Vec<f32>,
        conts: &mut Vec<f32>,
        s: &mut Scratch,
    ) {
        let mut logits = std::mem::take(&mut s.b);
        self.reward_dec.forward(feat, rows, &mut logits, &mut s.c);
        rewards.clear();
        for row in logits.chunks_exact(self.twohot.bins.len()) {
            rewards.push(self.twohot.mean_of_logits(row));
        }
        self.cont_dec.forward(feat, rows, &mut logits, &mut s.c);
        conts.clear();
        conts.extend(logits.iter().map(|&v| sigmoid(v)));
        s.b = logits;
    }
}
