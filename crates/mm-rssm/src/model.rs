//! The networks of the world model (burn modules).

use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{sigmoid, silu, tanh};
use burn::tensor::{Device, Tensor};
use mm_nn::{Activation, MapDecoder, MapEncoder, Mlp, MlpConfig, symlog};

use crate::{MapDecoderKind, Result, RssmConfig};

/// Encoder, recurrent core, prior and posterior heads, and decoders.
#[derive(Module, Debug)]
pub struct RssmNet {
    /// `e(o)`: map CNN and state MLP (the state symlog-squashed first).
    pub encoder: MapEncoder,
    /// `[z, a]` to the GRU's input.
    pub img_in: Linear,
    /// Its LayerNorm.
    pub img_in_norm: LayerNorm,
    /// The GRU's gates from `[x, h]` (no bias: the LayerNorm has one).
    pub gru: Linear,
    /// LayerNorm over the three gates.
    pub gru_norm: LayerNorm,
    /// `p(z | h)`: logits of the prior.
    pub prior: Mlp,
    /// `q(z | h, e(o))`: logits of the posterior.
    pub post: Mlp,
    /// Map decoder, MLP design ([`MapDecoderKind::Mlp`]): a Bernoulli
    /// logit per cell.
    pub map_dec: Option<Mlp>,
    /// Map decoder, transposed-convolution design
    /// ([`MapDecoderKind::Conv`]).
    pub map_conv: Option<MapDecoder>,
    /// State decoder: `symlog(state)`.
    pub state_dec: Mlp,
    /// Reward decoder: two-hot logits.
    pub reward_dec: Mlp,
    /// Continuation decoder: a Bernoulli logit.
    pub cont_dec: Mlp,
    /// Width of `h`.
    #[module(skip)]
    pub deter: usize,
}

/// A head of the world model: LayerNorm and SiLU after every hidden
/// layer (Dreamer V3's).
pub(crate) fn head_config(input: usize, hidden: &[usize], output: usize) -> MlpConfig {
    MlpConfig {
        input,
        hidden: hidden.to_vec(),
        output,
        layer_norm: true,
        activation: Activation::Silu,
    }
}

fn head(input: usize, hidden: &[usize], output: usize, device: &Device) -> Mlp {
    head_config(input, hidden, output).init(device)
}

impl RssmNet {
    /// The networks of `config` on `device` (burn's initialisers; see
    /// [`mm_nn::init_params`] for seeded ones).
    pub fn new(config: &RssmConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let (d, h, f, sf) = (
            config.deter,
            config.hidden,
            config.feature_dim(),
            config.stoch_flat(),
        );
        let embed = config.encoder.output;
        Ok(Self {
            encoder: config.encoder.init(device)?,
            img_in: LinearConfig::new(sf + config.action_dim, h).init(device),
            img_in_norm: LayerNormConfig::new(h).init(device),
            gru: LinearConfig::new(h + d, 3 * d)
                .with_bias(false)
                .init(device),
            gru_norm: LayerNormConfig::new(3 * d).init(device),
            prior: head(d, &[h], sf, device),
            post: head(d + embed, &[h], sf, device),
            map_dec: (config.map_decoder == MapDecoderKind::Mlp)
                .then(|| head(f, &[h, h], config.map_cells(), device)),
            map_conv: match config.map_decoder {
                MapDecoderKind::Conv => Some(config.conv_decoder().init(device)?),
                MapDecoderKind::Mlp => None,
            },
            state_dec: head(f, &[h, h], config.encoder.state_dim, device),
            reward_dec: head(f, &[h, h], config.reward_bins, device),
            cont_dec: head(f, &[h, h], 1, device),
            deter: d,
        })
    }

    /// Map logits `[n, cells]` of model states `[n, deter + stoch *
    /// classes]`, from whichever decoder the config chose.
    pub fn map_logits(&self, feat: Tensor<2>) -> Tensor<2> {
        match (&self.map_conv, &self.map_dec) {
            (Some(conv), _) => conv.forward(feat),
            (None, Some(mlp)) => mlp.forward(feat),
            (None, None) => unreachable!("RssmNet::new builds one map decoder"),
        }
    }

    /// `e(o)` of maps `[n, cells]` and raw states `[n, state_dim]`.
    pub fn embed(&self, maps: Tensor<2>, states: Tensor<2>) -> Tensor<2> {
        self.encoder.forward(maps, symlog(states))
    }

    /// `h' = GRU(h, [z, a])` with Dreamer V3's LayerNorm GRU: gates from
    /// one linear layer over `[x, h]` and a LayerNorm, the update gate
    /// biased towards keeping `h` (`sigmoid(u - 1)`).
    pub fn step(&self, h: Tensor<2>, z: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        let x = silu(
            self.img_in_norm
                .forward(self.img_in.forward(Tensor::cat(vec![z, a], 1))),
        );
        let gates = self
            .gru_norm
            .forward(self.gru.forward(Tensor::cat(vec![x, h.clone()], 1)));
        let d = self.deter;
        let reset = sigmoid(gates.clone().narrow(1, 0, d));
        let cand = tanh(reset * gates.clone().narrow(1, d, d));
        let update = sigmoid(gates.narrow(1, 2 * d, d) - 1.0);
        update.clone() * cand + (update.neg() + 1.0) * h
    }

    /// Prior logits `[n, stoch * classes]` from `h`.
    pub fn prior_logits(&self, h: Tensor<2>) -> Tensor<2> {
        self.prior.forward(h)
    }

    /// Posterior logits `[n, stoch * classes]` from `h` and `e(o)`.
    pub fn post_logits(&self, h: Tensor<2>, embed: Tensor<2>) -> Tensor<2> {
        self.post.forward(Tensor::cat(vec![h, embed], 1))
    }
}
