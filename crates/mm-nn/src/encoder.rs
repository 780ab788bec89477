//! The observation encoder of paper section 5.1.

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::{Activation, Error, Mlp, MlpConfig, Result};

/// Sizes of a [`MapEncoder`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapEncoderConfig {
    /// Side of the square occupancy map in cells (0: no map, the state
    /// vector alone goes through the MLP).
    pub map_side: usize,
    /// Output channels of the three 3x3 convolutions (each followed by ReLU
    /// and 2x2 max pooling).
    pub channels: [usize; 3],
    /// Values of the state vector.
    pub state_dim: usize,
    /// Hidden widths of the MLP over `[map features, state]`.
    pub hidden: Vec<usize>,
    /// Features out.
    pub output: usize,
    /// LayerNorm in the MLP.
    pub layer_norm: bool,
}

impl MapEncoderConfig {
    /// Map features after the three conv + pool stages.
    pub fn map_features(&self) -> usize {
        if self.map_side == 0 {
            return 0;
        }
        let mut side = self.map_side;
        for _ in 0..3 {
            side /= 2;
        }
        side * side * self.channels[2]
    }

    /// Checks the sizes: three poolings must leave at least one cell.
    pub fn validate(&self) -> Result<()> {
        if self.map_side != 0 && self.map_side < 8 {
            return Err(Error::Config(format!(
                "encoder: a {0} x {0} map is too small for three 2x2 poolings (at least 8)",
                self.map_side
            )));
        }
        if self.channels.contains(&0) || self.output == 0 || self.hidden.contains(&0) {
            return Err(Error::Config(format!(
                "encoder: widths must be positive, got {self:?}"
            )));
        }
        if self.map_side == 0 && self.state_dim == 0 {
            return Err(Error::Config("encoder: no map and no state".into()));
        }
        Ok(())
    }

    /// The module on `device`.
    pub fn init(&self, device: &Device) -> Result<MapEncoder> {
        self.validate()?;
        let convs = if self.map_side == 0 {
            Vec::new()
        } else {
            let c = self.channels;
            [[1, c[0]], [c[0], c[1]], [c[1], c[2]]]
                .into_iter()
                .map(|ch| {
                    Conv2dConfig::new(ch, [3, 3])
                        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                        .init(device)
                })
                .collect()
        };
        let mlp = MlpConfig {
            input: self.map_features() + self.state_dim,
            hidden: self.hidden.clone(),
            output: self.output,
            layer_norm: self.layer_norm,
            activation: Activation::Relu,
        }
        .init(device);
        Ok(MapEncoder {
            convs,
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            mlp,
            map_side: self.map_side,
            state_dim: self.state_dim,
        })
    }
}

/// Occupancy map and state vector to features: `conv3x3 -> ReLU -> maxpool
/// 2x2` three times on the map, flattened, concatenated with the state, and
/// an MLP (ReLU after its last layer too: the features are an embedding).
#[derive(Module, Debug)]
pub struct MapEncoder {
    /// The three convolutions (none without a map).
    pub convs: Vec<Conv2d>,
    /// The 2x2 max pooling.
    pub pool: MaxPool2d,
    /// The MLP over `[map features, state]`.
    pub mlp: Mlp,
    /// Side of the map.
    pub map_side: usize,
    /// Values of the state vector.
    pub state_dim: usize,
}

impl MapEncoder {
    /// `maps` `[batch, side * side]` (0/1 cells, row-major), `states`
    /// `[batch, state_dim]` -> `[batch, output]`.
    pub fn forward(&self, maps: Tensor<2>, states: Tensor<2>) -> Tensor<2> {
        if self.convs.is_empty() {
            return relu(self.mlp.forward(states));
        }
        let batch = states.dims()[0];
        let side = self.map_side;
        let mut x: Tensor<4> = maps.reshape([batch, 1, side, side]);
        for conv in &self.convs {
            x = self.pool.forward(relu(conv.forward(x)));
        }
        let features = x.flatten::<2>(1, 3);
        let input = if self.state_dim == 0 {
            features
        } else {
            Tensor::cat(vec![features, states], 1)
        };
        relu(self.mlp.forward(input))
    }
}
