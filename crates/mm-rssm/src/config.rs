//! Sizes, loss scales and optimiser settings of the world model.

use mm_nn::{LrSchedule, MapDecoderConfig, MapEncoderConfig};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// How imagined steps get their stochastic state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ImaginationMode {
    /// Paper equation 7: decode the observation from the model state,
    /// re-encode it and take the posterior's latent, so that the actor acts
    /// on decoded observations and the next step starts from them.
    #[default]
    DecodeReencode,
    /// Dreamer's imagination: the latent is drawn from the prior; the
    /// observation is decoded only where a policy or critic needs it.
    Latent,
}

/// Which implementation takes the world model's training steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TrainEngine {
    /// burn's autodiff and optimiser (the route to a GPU backend; every
    /// map decoder).
    #[default]
    Burn,
    /// `mm-nn`'s CPU kernels with a hand-written backward pass through
    /// time (tested equal to burn's gradients; both map decoders).
    Cpu,
}

impl TrainEngine {
    /// Whether this is burn (the default, left out of serialised configs so
    /// that their hashes hold).
    pub fn is_burn(&self) -> bool {
        *self == Self::Burn
    }
}

/// The network that decodes the occupancy map from the model state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MapDecoderKind {
    /// An MLP (two hidden layers of `hidden`, LayerNorm, SiLU) to one
    /// logit per cell, as the state and reward heads.
    #[default]
    Mlp,
    /// Dreamer's image decoder sized for the grid: a dense layer onto a
    /// coarse grid and two 4x4 stride-2 transposed convolutions
    /// ([`mm_nn::MapDecoder`], channels [`RssmConfig::deconv_channels`]).
    Conv,
}

/// The weights of Dreamer V3's three loss terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossScales {
    /// Prediction (map, state, reward, continuation): 1.0.
    pub prediction: f32,
    /// Dynamics, `KL[sg(post) || prior]`: 0.5 (Dreamer V3 paper, v1 and
    /// the current repository agree).
    pub dynamics: f32,
    /// Representation, `KL[post || sg(prior)]`: 0.1.
    pub representation: f32,
    /// The state vector's term inside the prediction loss: 1.0 (Dreamer
    /// V3 weighs every decoder alike). The map's term is summed over its
    /// cells (900 at 30 x 30) and the state's over its values (41), so at
    /// 1.0 the map's gradient dominates what the shared latent keeps; a
    /// larger weight buys a more precise state (`docs/PAPER-READINGS.md`).
    pub state: f32,
}

impl Default for LossScales {
    fn default() -> Self {
        Self {
            prediction: 1.0,
            dynamics: 0.5,
            representation: 0.1,
            state: 1.0,
        }
    }
}

/// A recurrent state-space model's sizes and training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RssmConfig {
    /// Observation encoder `e(o)`: the map CNN and the state MLP of
    /// `mm-nn`; its `output` is the embedding width.
    pub encoder: MapEncoderConfig,
    /// Action values.
    pub action_dim: usize,
    /// Width of the deterministic state `h` (GRU).
    pub deter: usize,
    /// Number of categorical latents in `z`.
    pub stoch: usize,
    /// Classes of each categorical latent.
    pub classes: usize,
    /// Width of the hidden layers (GRU input, prior and posterior heads,
    /// decoders).
    pub hidden: usize,
    /// Share of the uniform distribution mixed into every categorical
    /// (Dreamer V3: 1%).
    pub unimix: f32,
    /// Free bits: each KL term is clipped below at this many nats.
    pub free_bits: f32,
    /// Loss weights.
    pub loss: LossScales,
    /// The map decoder's design.
    #[serde(default)]
    pub map_decoder: MapDecoderKind,
    /// Channels of the transposed-convolution decoder's base grid and
    /// middle layer (used with [`MapDecoderKind::Conv`]).
    #[serde(default = "default_deconv_channels")]
    pub deconv_channels: [usize; 2],
    /// Two-hot bins of the reward head (symlog space, `[-20, 20]`).
    pub reward_bins: usize,
    /// Learning rate over training steps.
    pub lr: LrSchedule,
    /// Gradient clipping per parameter tensor (L2 norm), or none.
    pub grad_clip: Option<f32>,
    /// Adam's epsilon.
    pub epsilon: f32,
    /// Which implementation trains the model.
    #[serde(default, skip_serializing_if = "TrainEngine::is_burn")]
    pub train_engine: TrainEngine,
}

fn default_deconv_channels() -> [usize; 2] {
    [32, 16]
}

impl RssmConfig {
    /// CPU-sized defaults (deterministic 256, stochastic 16 x 16, hidden
    /// 256, the 16/32/32 map encoder with a 256-wide embedding, the
    /// transposed-convolution map decoder) for `state_dim` state values, a
    /// `map_side` map and `action_dim` actions; Dreamer V3's loss weights
    /// (the state's weight among them: raise `loss.state` when the map has
    /// many more values than the state, as docs/PAPER-READINGS.md
    /// explains) and world-model optimiser (Adam, learning rate 1e-4,
    /// epsilon 1e-8, clipping at 1000).
    pub fn cpu_default(map_side: usize, state_dim: usize, action_dim: usize) -> Self {
        Self {
            encoder: MapEncoderConfig {
                map_side,
                channels: [16, 32, 32],
                state_dim,
                hidden: Vec::new(),
                output: 256,
                layer_norm: false,
            },
            action_dim,
            deter: 256,
            stoch: 16,
            classes: 16,
            hidden: 256,
            unimix: 0.01,
            free_bits: 1.0,
            loss: LossScales::default(),
            map_decoder: MapDecoderKind::Conv,
            deconv_channels: default_deconv_channels(),
            reward_bins: 255,
            lr: LrSchedule::constant(1e-4),
            grad_clip: Some(1000.0),
            epsilon: 1e-8,
            train_engine: TrainEngine::Burn,
        }
    }

    /// Values of the flattened stochastic state.
    pub fn stoch_flat(&self) -> usize {
        self.stoch * self.classes
    }

    /// Values of the model state `[h, z]` the decoders read.
    pub fn feature_dim(&self) -> usize {
        self.deter + self.stoch_flat()
    }

    /// The transposed-convolution map decoder's sizes.
    pub fn conv_decoder(&self) -> MapDecoderConfig {
        MapDecoderConfig {
            input: self.feature_dim(),
            map_side: self.encoder.map_side,
            channels: self.deconv_channels,
        }
    }

    /// Cells of the map.
    pub fn map_cells(&self) -> usize {
        self.encoder.map_side * self.encoder.map_side
    }

    /// Checks the sizes and settings, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        self.encoder.validate()?;
        let bad = |what: &str| Err(Error::Config(what.to_owned()));
        if self.action_dim == 0 {
            return bad("action_dim must be positive");
        }
        if self.deter == 0 || self.stoch == 0 || self.hidden == 0 {
            return bad("deter, stoch and hidden must be positive");
        }
        if self.classes < 2 {
            return bad("a categorical latent needs at least 2 classes");
        }
        if !(0.0..1.0).contains(&self.unimix) {
            return bad("unimix must lie in [0, 1)");
        }
        if !(self.free_bits.is_finite() && self.free_bits >= 0.0) {
            return bad("free_bits must be finite and non-negative");
        }
        let l = self.loss;
        if [l.prediction, l.dynamics, l.representation, l.state]
            .iter()
            .any(|w| !(w.is_finite() && *w >= 0.0))
        {
            return bad("loss scales must be finite and non-negative");
        }
        if self.map_decoder == MapDecoderKind::Conv {
            self.conv_decoder().validate()?;
        }
        if self.reward_bins < 2 {
            return bad("reward_bins must be at least 2");
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return bad("epsilon must be positive");
        }
        Ok(())
    }
}
