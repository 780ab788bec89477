//! A transposed-convolution decoder of occupancy maps (Dreamer's image
//! decoder, sized for a robot-centric grid).

use burn::module::Module;
use burn::nn::conv::{ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Kernel of both transposed convolutions.
pub const DECONV_KERNEL: usize = 4;

/// Sizes of a [`MapDecoder`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MapDecoderConfig {
    /// Features in.
    pub input: usize,
    /// Side of the square map out, in cells.
    pub map_side: usize,
    /// Channels of the base grid (`ceil(side / 4)` cells a side) and after
    /// the first transposed convolution.
    pub channels: [usize; 2],
}

impl MapDecoderConfig {
    /// Side of the base grid the dense layer fills: two doublings reach
    /// `4 * base >= map_side`.
    pub fn base_side(&self) -> usize {
        self.map_side.div_ceil(4)
    }

    /// Cells cropped from the top and the left of the `4 * base` square.
    pub fn crop(&self) -> usize {
        (4 * self.base_side() - self.map_side) / 2
    }

    /// Checks the sizes, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        if self.input == 0 || self.channels.contains(&0) {
            return Err(Error::Config(format!(
                "map decoder: widths must be positive, got {self:?}"
            )));
        }
        if self.map_side < 4 {
            return Err(Error::Config(format!(
                "map decoder: a {0} x {0} map is too small for two doublings (at least 4)",
                self.map_side
            )));
        }
        Ok(())
    }

    /// The module on `device`.
    pub fn init(&self, device: &Device) -> Result<MapDecoder> {
        self.validate()?;
        let b = self.base_side();
        let [c0, c1] = self.channels;
        let deconv = |ch: [usize; 2]| {
            ConvTranspose2dConfig::new(ch, [DECONV_KERNEL, DECONV_KERNEL])
                .with_stride([2, 2])
                .with_padding([1, 1])
                .init(device)
        };
        Ok(MapDecoder {
            dense: LinearConfig::new(self.input, c0 * b * b).init(device),
            norm: LayerNormConfig::new(c0 * b * b).init(device),
            deconvs: vec![deconv([c0, c1]), deconv([c1, 1])],
            map_side: self.map_side,
            base_side: b,
            crop: self.crop(),
            channels: self.channels,
        })
    }
}

/// Features to one Bernoulli logit per map cell: a dense layer onto a
/// `[c0, b, b]` grid (LayerNorm, SiLU), a 4x4 stride-2 transposed
/// convolution to `[c1, 2b, 2b]` (SiLU), another to `[1, 4b, 4b]`, and the
/// centre `side x side` crop, flattened row-major like the encoder's input.
/// Neighbouring cells share weights, so walls come out as lines instead of
/// the blur a dense layer onto 900 logits gives (`docs/PAPER-READINGS.md`).
#[derive(Module, Debug)]
pub struct MapDecoder {
    /// Features to the base grid.
    pub dense: Linear,
    /// LayerNorm over the base grid.
    pub norm: LayerNorm,
    /// The two transposed convolutions (4x4, stride 2, padding 1).
    pub deconvs: Vec<ConvTranspose2d>,
    /// Side of the map out.
    #[module(skip)]
    pub map_side: usize,
    /// Side of the base grid.
    #[module(skip)]
    pub base_side: usize,
    /// Cells cropped at the top and left.
    #[module(skip)]
    pub crop: usize,
    /// Channels of the base grid and the middle layer.
    #[module(skip)]
    pub channels: [usize; 2],
}

impl MapDecoder {
    /// `[batch, input]` -> logits `[batch, side * side]`.
    pub fn forward(&self, features: Tensor<2>) -> Tensor<2> {
        let n = features.dims()[0];
        let (b, c0) = (self.base_side, self.channels[0]);
        let mut x: Tensor<4> =
            silu(self.norm.forward(self.dense.forward(features))).reshape([n, c0, b, b]);
        let last = self.deconvs.len() - 1;
        for (i, deconv) in self.deconvs.iter().enumerate() {
            x = deconv.forward(x);
            if i < last {
                x = silu(x);
            }
        }
        let (o, s) = (self.crop, self.map_side);
        x.slice([0..n, 0..1, o..o + s, o..o + s])
            .reshape([n, s * s])
    }
}
