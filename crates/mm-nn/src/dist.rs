//! The tanh-squashed Gaussian of SAC.

use burn::tensor::Tensor;
use burn::tensor::activation::{softplus, tanh};

/// Bounds of the log standard deviation: the head's raw output is mapped
/// into them smoothly (`tanh`), as in CleanRL's and SB3's SAC.
pub const LOG_STD_MIN: f32 = -5.0;
/// See [`LOG_STD_MIN`].
pub const LOG_STD_MAX: f32 = 2.0;

/// An action drawn from the squashed Gaussian, with its log-probability.
#[derive(Debug, Clone)]
pub struct SquashedSample {
    /// `tanh(mean + std * noise)`, `[batch, dim]`, in `(-1, 1)`.
    pub action: Tensor<2>,
    /// `log pi(action | obs)`, `[batch, 1]` (the change of variables through
    /// `tanh` included).
    pub log_prob: Tensor<2>,
}

/// Splits a head's output `[batch, 2 * dim]` into mean and bounded log-std.
fn mean_log_std(head: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let dim = head.dims()[1] / 2;
    let mut parts = head.split(dim, 1).into_iter();
    let (mean, raw) = match (parts.next(), parts.next()) {
        (Some(m), Some(r)) => (m, r),
        // `split` of an even width always gives two halves.
        _ => unreachable!("a squashed Gaussian head has an even width"),
    };
    let log_std = (tanh(raw) + 1.0) * (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) + LOG_STD_MIN;
    (mean, log_std)
}

/// Samples `tanh(mean + std * noise)` from a head's output `[batch, 2 *
/// dim]` (mean, then the raw log-std) with `noise` `[batch, dim]` drawn by
/// the caller (from its seeded RNG: no hidden randomness), and returns the
/// log-probability, differentiable in the head (reparameterisation).
pub fn squashed_gaussian(head: Tensor<2>, noise: Tensor<2>) -> SquashedSample {
    let (mean, log_std) = mean_log_std(head);
    let u = mean + log_std.clone().exp() * noise.clone();
    let action = tanh(u.clone());
    // log N(u; mean, std) = -noise^2 / 2 - log_std - log(2 pi) / 2, and
    // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
    let gauss = noise.powf_scalar(2.0) * -0.5 - log_std - 0.5 * (2.0 * std::f32::consts::PI).ln();
    let jacobian = (u.clone().neg() - softplus(u * -2.0, 1.0) + std::f32::consts::LN_2) * 2.0;
    let log_prob = (gauss - jacobian).sum_dim(1);
    SquashedSample { action, log_prob }
}

/// The deterministic action `tanh(mean)` (evaluation).
pub fn squashed_mode(head: Tensor<2>) -> Tensor<2> {
    tanh(mean_log_std(head).0)
}
