//! The actor and the twin critic.

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use mm_nn::{MapEncoder, MapEncoderConfig, Mlp, MlpConfig};

use crate::Result;

/// `pi(a | o)`: its own map encoder, then an MLP to the mean and raw
/// log-std of a tanh-squashed Gaussian.
#[derive(Module, Debug)]
pub struct Actor {
    /// The observation encoder.
    pub encoder: MapEncoder,
    /// Features to `[mean, raw log-std]`.
    pub head: Mlp,
}

impl Actor {
    /// The actor for `encoder` features and `hidden` head widths.
    pub fn new(
        encoder: &MapEncoderConfig,
        hidden: &[usize],
        action_dim: usize,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            encoder: encoder.init(device)?,
            head: MlpConfig::new(encoder.output, hidden, 2 * action_dim).init(device),
        })
    }

    /// `[batch, 2 * action_dim]`: the head's output.
    pub fn forward(&self, maps: Tensor<2>, states: Tensor<2>) -> Tensor<2> {
        self.head.forward(self.encoder.forward(maps, states))
    }
}

/// Twin `Q(o, a)`: one encoder pass shared by two MLP heads over
/// `[features, action]`.
#[derive(Module, Debug)]
pub struct Critic {
    /// The shared observation encoder.
    pub encoder: MapEncoder,
    /// The first Q head.
    pub q1: Mlp,
    /// The second Q head.
    pub q2: Mlp,
}

impl Critic {
    /// The critic for `encoder` features and `hidden` head widths, with a
    /// LayerNorm on each hidden layer of the heads when `layer_norm`.
    pub fn new(
        encoder: &MapEncoderConfig,
        hidden: &[usize],
        action_dim: usize,
        layer_norm: bool,
        device: &Device,
    ) -> Result<Self> {
        let head = MlpConfig {
            layer_norm,
            ..MlpConfig::new(encoder.output + action_dim, hidden, 1)
        };
        Ok(Self {
            encoder: encoder.init(device)?,
            q1: head.init(device),
            q2: head.init(device),
        })
    }

    /// Both Q values `[batch, 1]` from encoder `features` and `actions`.
    pub fn heads(&self, features: Tensor<2>, actions: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![features, actions], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }

    /// `min(Q1, Q2)` `[batch, 1]`.
    pub fn q_min(&self, maps: Tensor<2>, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let (q1, q2) = self.heads(self.encoder.forward(maps, states), actions);
        q1.min_pair(q2)
    }
}

/// `log alpha`, the entropy temperature, as a module of one parameter.
#[derive(Module, Debug)]
pub struct LogAlpha {
    /// The parameter, one value.
    pub value: Param<Tensor<1>>,
}

impl LogAlpha {
    /// `log alpha = ln(alpha)`.
    pub fn new(alpha: f32, device: &Device) -> Self {
        Self {
            value: Param::from_tensor(Tensor::from_floats([alpha.ln()], device)),
        }
    }

    /// `alpha = exp(log alpha)`, `[1]`.
    pub fn alpha(&self) -> Tensor<1> {
        self.value.val().exp()
    }
}
