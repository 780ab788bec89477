//! Multi-layer perceptrons.

use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, silu, tanh};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// The nonlinearity between layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Activation {
    /// `max(0, x)` (SAC, N^2M^2).
    #[default]
    Relu,
    /// `x sigmoid(x)` (Dreamer V3).
    Silu,
    /// `tanh(x)`.
    Tanh,
}

impl Activation {
    /// Applies the nonlinearity.
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Self::Relu => relu(x),
            Self::Silu => silu(x),
            Self::Tanh => tanh(x),
        }
    }
}

/// Sizes and options of an [`Mlp`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Input features.
    pub input: usize,
    /// Widths of the hidden layers (may be empty: one linear layer).
    pub hidden: Vec<usize>,
    /// Output features (no activation after the last layer).
    pub output: usize,
    /// LayerNorm after each hidden linear layer, before the activation.
    pub layer_norm: bool,
    /// The hidden nonlinearity.
    pub activation: Activation,
}

impl MlpConfig {
    /// A ReLU MLP without normalisation.
    pub fn new(input: usize, hidden: &[usize], output: usize) -> Self {
        Self {
            input,
            hidden: hidden.to_vec(),
            output,
            layer_norm: false,
            activation: Activation::Relu,
        }
    }

    /// The module on `device` (parameters from burn's initialiser; see
    /// [`crate::init_params`] for deterministic ones).
    pub fn init(&self, device: &Device) -> Mlp {
        let mut sizes = vec![self.input];
        sizes.extend(&self.hidden);
        sizes.push(self.output);
        let layers = sizes
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        let norms = if self.layer_norm {
            self.hidden
                .iter()
                .map(|&h| LayerNormConfig::new(h).init(device))
                .collect()
        } else {
            Vec::new()
        };
        Mlp {
            layers,
            norms,
            activation: self.activation,
        }
    }
}

/// Linear layers with an activation (and optional LayerNorm) between them.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The linear layers, input first.
    pub layers: Vec<Linear>,
    /// One LayerNorm per hidden layer, or none.
    pub norms: Vec<LayerNorm>,
    /// The hidden nonlinearity.
    #[module(skip)]
    pub activation: Activation,
}

impl Mlp {
    /// `[batch, input] -> [batch, output]`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                if let Some(norm) = self.norms.get(i) {
                    x = norm.forward(x);
                }
                x = self.activation.apply(x);
            }
        }
        x
    }
}
