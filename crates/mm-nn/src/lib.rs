//! Neural building blocks of the mobile-manipulation learners, on burn 0.22
//! with its `flex` CPU backend (`../shared/BURN-0.22.md` says why).
//!
//! - [`MapEncoder`]: the paper's observation encoder (section 5.1): a
//!   3-layer CNN with max pooling on the robot-centric occupancy map, its
//!   features concatenated with the state vector and passed through an MLP;
//! - [`MapDecoder`]: its counterpart for world models, a dense layer onto a
//!   coarse grid and two transposed convolutions to a logit per cell;
//! - [`Mlp`]: linear layers with optional LayerNorm and a chosen activation;
//! - [`squashed_gaussian`]: the tanh-squashed Gaussian policy head of SAC;
//! - [`symlog`], [`symexp`], [`TwoHot`]: the value transforms of Dreamer V3;
//! - [`Optimizer`]: Adam with the paper's learning-rate schedule (linear
//!   decay, 1e-4 to 1e-6) and gradient clipping;
//! - [`init_params`], [`polyak`], [`flat_params`]: deterministic
//!   initialisation from the caller's RNG, target-network blending, and
//!   parameter access for checks;
//! - [`checkpoint`]: safetensors files with the resolved config and step in
//!   their metadata, refused when the architecture differs;
//! - [`state`]: a run's resume state as one safetensors file, and the
//!   modules', burn optimisers' and CPU Adam's parts of it.
//!
//! Everything runs on [`device`] (the CPU); the `cuda` and `wgpu` features
//! switch on burn's GPU backends (not built or tested here). burn's types
//! are used by this crate and the learners built on it (`mm-sac`,
//! `mm-rssm`); they do not appear in `mm-core`.

pub mod checkpoint;
pub mod cpu;
mod decoder;
mod dist;
mod encoder;
mod error;
mod mlp;
mod optim;
mod params;
pub mod state;
mod twohot;

pub use burn;
pub use decoder::{DECONV_KERNEL, MapDecoder, MapDecoderConfig};
pub use dist::{LOG_STD_MAX, LOG_STD_MIN, SquashedSample, squashed_gaussian, squashed_mode};
pub use encoder::{MapEncoder, MapEncoderConfig};
pub use error::{Error, Result};
pub use mlp::{Activation, Mlp, MlpConfig};
pub use optim::{ClipNorm, LrSchedule, Optimizer, OptimizerConfig, global_clip_factor};
pub use params::{flat_params, init_params, polyak};
pub use twohot::{TwoHot, symexp, symlog};

use burn::tensor::Device;

/// The device networks run on: burn's `flex` CPU backend, or with the
/// `cuda` / `wgpu` feature the first GPU.
pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    {
        return Device::cuda(0);
    }
    #[cfg(all(feature = "wgpu", not(feature = "cuda")))]
    {
        return Device::wgpu(0);
    }
    #[cfg(not(any(feature = "cuda", feature = "wgpu")))]
    Device::flex()
}

/// The training device: [`device`] with gradient tracking.
pub fn train_device() -> Device {
    device().autodiff()
}
