//! A dedicated CPU path for the networks of this crate: forward and
//! backward passes of [`MapEncoder`](crate::MapEncoder) and [`Mlp`](crate::Mlp)
//! on flat `f32` buffers, and Adam over them.
//!
//! burn defines the networks (and their checkpoints and GPU route); this
//! module runs the same arithmetic without a tensor framework's per-call
//! overhead, which on 2 cores costs as much as the arithmetic for these
//! small layers (see `docs/PERFORMANCE.md`). Its outputs and gradients are
//! tested equal to burn's autodiff on the same parameters
//! (`tests/cpu_path.rs`).
//!
//! Layout: every network owns one flat parameter vector described by a
//! [`Layout`] of named [`Slot`]s; the layer layouts ([`EncoderLayout`],
//! [`MlpLayout`]) refer to ranges of it. Gradients use the same layout.
//! Convolutions run as im2col + GEMM (the `gemm` crate, the kernels under
//! faer) on NHWC activations, a few samples at a time so that each chunk's
//! patches stay in cache, chunks in parallel with per-chunk gradients
//! summed in a fixed order: results do not depend on the thread count.
//! Supported: ReLU, SiLU and tanh MLPs with or without LayerNorm, a
//! linear layer with its LayerNorm ([`NormLinearLayout`], the world
//! model's GRU), the map encoder, the map decoder (its inference copy
//! [`MapDecoderCpu`], and [`MapDecoderLayout`] for training), TD-MPC2's simplicial normalisation ([`simnorm`],
//! [`simnorm_backward`]); anything else is refused by the constructors
//! with [`Error::Config`](crate::Error::Config).

mod adam;
mod convert;
mod decoder;
mod encoder;
mod gemm;
mod mlp;
mod normed;
mod simnorm;

use std::ops::Range;

pub use adam::Adam;
pub use convert::{
    encoder_from_burn, encoder_to_burn, map_decoder_from_burn, map_decoder_to_burn, mlp_from_burn,
    mlp_to_burn, norm_linear_from_burn, norm_linear_to_burn,
};
pub use decoder::{MapDecoderCpu, MapDecoderLayout, MapDecoderTape};
pub use encoder::{EncoderLayout, EncoderTape};
pub use gemm::matmul;
pub use mlp::{MlpLayout, MlpTape, NormLinearLayout, NormLinearTape, mean_var, sigmoid, silu};
pub use normed::{Ensemble, NormedHead, NormedMlpLayout, NormedMlpTape, mish, mish_grad};
pub use simnorm::{simnorm, simnorm_backward};

/// One parameter tensor inside a flat parameter vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    /// Dotted path, for messages (`encoder.conv0.weight`).
    pub name: String,
    /// Where its values are.
    pub range: Range<usize>,
}

/// The parameter tensors of one network, in order, and their total size.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Layout {
    /// The tensors.
    pub slots: Vec<Slot>,
    /// Values in all.
    pub len: usize,
}

impl Layout {
    /// Appends a tensor of `len` values named `name`.
    pub fn add(&mut self, name: impl Into<String>, len: usize) -> Range<usize> {
        let range = self.len..self.len + len;
        self.slots.push(Slot {
            name: name.into(),
            range: range.clone(),
        });
        self.len += len;
        range
    }
}

/// `Ok` when `got == expected`, else a shape error naming `what`.
pub(crate) fn expect_len(what: &'static str, got: usize, expected: usize) -> crate::Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(crate::Error::Shape {
            what,
            expected,
            got,
        })
    }
}

/// `Ok` when `got >= needed` (a parameter or gradient vector reaching the
/// layout's last slot), else a shape error naming `what`.
pub(crate) fn expect_at_least(what: &'static str, got: usize, needed: usize) -> crate::Result<()> {
    if got >= needed {
        Ok(())
    } else {
        Err(crate::Error::Shape {
            what,
            expected: needed,
            got,
        })
    }
}

/// `target <- tau * online + (1 - tau) * target`, value by value.
pub fn polyak_flat(target: &mut [f32], online: &[f32], tau: f32) {
    for (t, &o) in target.iter_mut().zip(online) {
        *t += tau * (o - *t);
    }
}
