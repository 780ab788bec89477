//! [`Mlp`](crate::Mlp) on flat buffers.

use std::ops::Range;

use super::gemm::matmul;
use super::{Layout, expect_at_least, expect_len};
use crate::{Activation, MlpConfig, Result};

/// One linear layer's parameters: weight `[fan_in, fan_out]` (burn's
/// layout, `y = x W + b`) and bias.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct LinearSlots {
    pub(crate) weight: Range<usize>,
    pub(crate) bias: Range<usize>,
    pub(crate) fan_in: usize,
    pub(crate) fan_out: usize,
}

impl LinearSlots {
    /// `out = x W + b` for `rows` rows of `x` (a layer with an empty bias
    /// slot has none).
    pub(crate) fn forward(&self, params: &[f32], x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        if self.bias.is_empty() {
            out.resize(rows * self.fan_out, 0.0);
        } else {
            let bias = &params[self.bias.clone()];
            for _ in 0..rows {
                out.extend_from_slice(bias);
            }
        }
        matmul(
            out,
            x,
            &params[self.weight.clone()],
            [rows, self.fan_in, self.fan_out],
            false,
            false,
            true,
            true,
        );
    }

    /// Adds the weight's and the bias's gradients for the output gradient
    /// `g` of the pass whose input was `x` into `grads`.
    pub(crate) fn add_param_grads(&self, grads: &mut [f32], x: &[f32], g: &[f32], rows: usize) {
        matmul(
            &mut grads[self.weight.clone()],
            x,
            g,
            [self.fan_in, rows, self.fan_out],
            true,
            false,
            true,
            true,
        );
        if !self.bias.is_empty() {
            let db = &mut grads[self.bias.clone()];
            for row in g.chunks_exact(self.fan_out) {
                for (d, &v) in db.iter_mut().zip(row) {
                    *d += v;
                }
            }
        }
    }

    /// The input gradient `dx = g W^T` of the output gradient `g`.
    pub(crate) fn input_grad(&self, params: &[f32], g: &[f32], rows: usize, dx: &mut Vec<f32>) {
        dx.clear();
        dx.resize(rows * self.fan_in, 0.0);
        matmul(
            dx,
            g,
            &params[self.weight.clone()],
            [rows, self.fan_out, self.fan_in],
            false,
            true,
            false,
            true,
        );
    }
}

/// One LayerNorm's parameters: scale and shift over `width` features.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct NormSlots {
    pub(crate) gamma: Range<usize>,
    pub(crate) beta: Range<usize>,
    pub(crate) width: usize,
}

/// burn's LayerNorm epsilon.
const LN_EPSILON: f32 = 1e-5;

/// Where an MLP's parameters are and how it computes: linear layers with
/// the activation between them (after a LayerNorm of each hidden layer
/// when the config asks for one), and optionally after the last one too.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpLayout {
    pub(crate) layers: Vec<LinearSlots>,
    pub(crate) norms: Vec<NormSlots>,
    activation: Activation,
    final_activation: bool,
}

/// What a forward pass keeps for the backward pass: each layer's input
/// and pre-activation output; the output is [`MlpTape::output`].
#[derive(Debug, Clone, Default)]
pub struct MlpTape {
    /// Rows of the last pass.
    pub rows: usize,
    /// `inputs[i]`: layer `i`'s input; `inputs[layers]`: the output.
    inputs: Vec<Vec<f32>>,
    /// Layer `i`'s `x W + b`, then (with LayerNorm) its normalised value
    /// times the scale plus the shift: the activation's input.
    pre: Vec<Vec<f32>>,
    /// With LayerNorm: layer `i`'s `(x W + b - mean) / std` per row.
    normed: Vec<Vec<f32>>,
    /// With LayerNorm: layer `i`'s `1 / std` per row.
    rstd: Vec<Vec<f32>>,
    grad: Vec<f32>,
    grad_next: Vec<f32>,
}

impl MlpTape {
    /// The output of the last forward pass, `[rows, output]`.
    pub fn output(&self) -> &[f32] {
        self.inputs.last().map_or(&[], Vec::as_slice)
    }

    /// The input buffer of the next pass, to be filled in place with
    /// `rows * input` values (then call [`MlpLayout::forward_in_place`]).
    pub fn input_mut(&mut self, len: usize) -> &mut Vec<f32> {
        if self.inputs.is_empty() {
            self.inputs.push(Vec::new());
        }
        let x = &mut self.inputs[0];
        x.clear();
        x.resize(len, 0.0);
        x
    }
}

/// The logistic function `1 / (1 + e^-x)`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// SiLU, `x sigmoid(x)` (computed as `x / (1 + e^-x)`).
pub fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

pub(crate) fn act(a: Activation, x: f32) -> f32 {
    match a {
        Activation::Relu => x.max(0.0),
        Activation::Silu => silu(x),
        Activation::Tanh => x.tanh(),
    }
}

/// `d act(x) / dx` from the pre-activation `x` and the activation `y`
/// (read by tanh only).
pub(crate) fn act_grad(a: Activation, x: f32, y: f32) -> f32 {
    match a {
        Activation::Relu => f32::from(u8::from(x > 0.0)),
        Activation::Silu => {
            let s = sigmoid(x);
            s * (1.0 + x * (1.0 - s))
        }
        Activation::Tanh => 1.0 - y * y,
    }
}

/// The sum of `f` over `row` in eight lanes, added pairwise at the end:
/// a sequential float sum cannot be reordered, so the compiler would not
/// vectorise it.
#[inline]
fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += f(v);
        }
    }
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    lanes_total(&acc, tail)
}

/// The dot product of `a` and `b` in eight lanes, in [`lane_sum`]'s order.
#[inline]
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (mut ac, mut bc) = (a.chunks_exact(8), b.chunks_exact(8));
    for (a8, b8) in (&mut ac).zip(&mut bc) {
        for ((s, &x), &y) in acc.iter_mut().zip(a8).zip(b8) {
            *s += x * y;
        }
    }
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    lanes_total(&acc, tail)
}

/// Eight lanes' partial sums added pairwise, then the tail's.
#[inline]
fn lanes_total(acc: &[f32; 8], tail: f32) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// The mean and the biased variance of `row` (LayerNorm's statistics),
/// summed in vector lanes.
pub fn mean_var(row: &[f32]) -> (f32, f32) {
    let n = row.len().max(1) as f32;
    let mean = lane_sum(row, |v| v) / n;
    let var = lane_sum(row, |v| (v - mean) * (v - mean)) / n;
    (mean, var)
}

/// LayerNorm of each `n.width`-wide row of `pre` in place (then times the
/// scale plus the shift), keeping the normalised values and `1 / std`.
pub(crate) fn norm_forward(
    n: &NormSlots,
    params: &[f32],
    pre: &mut [f32],
    normed: &mut Vec<f32>,
    rstd: &mut Vec<f32>,
) {
    normed.clear();
    normed.resize(pre.len(), 0.0);
    rstd.clear();
    let (gamma, beta) = (&params[n.gamma.clone()], &params[n.beta.clone()]);
    for (row, nrow) in pre
        .chunks_exact_mut(n.width)
        .zip(normed.chunks_exact_mut(n.width))
    {
        let (mean, var) = mean_var(row);
        let r = 1.0 / (var + LN_EPSILON).sqrt();
        rstd.push(r);
        for (((v, xh), g), b) in row.iter_mut().zip(nrow).zip(gamma).zip(beta) {
            *xh = (*v - mean) * r;
            *v = *xh * g + b;
        }
    }
}

/// The disjoint sub-slices `a` and `b` of `v` (`a` before or after `b`).
fn split_pair<'a>(
    v: &'a mut [f32],
    a: &std::ops::Range<usize>,
    b: &std::ops::Range<usize>,
) -> (&'a mut [f32], &'a mut [f32]) {
    if a.end <= b.start {
        let (lo, hi) = v.split_at_mut(b.start);
        (&mut lo[a.clone()], &mut hi[..b.len()])
    } else {
        let (lo, hi) = v.split_at_mut(a.start);
        let bb = &mut lo[b.clone()];
        (&mut hi[..a.len()], bb)
    }
}

/// The backward pass of [`norm_forward`]: `g` (the gradient of its
/// output) becomes the gradient of its input; the scale's and the
/// shift's gradients are added into `grads` when given.
pub(crate) fn norm_backward(
    n: &NormSlots,
    params: &[f32],
    grads: Option<&mut [f32]>,
    g: &mut [f32],
    normed: &[f32],
    rstd: &[f32],
) {
    let gamma = &params[n.gamma.clone()];
    if let Some(grads) = grads {
        let (dgamma, dbeta) = split_pair(grads, &n.gamma, &n.beta);
        for (grow, xrow) in g.chunks_exact(n.width).zip(normed.chunks_exact(n.width)) {
            for (((dg, db), &gv), &xh) in
                dgamma.iter_mut().zip(dbeta.iter_mut()).zip(grow).zip(xrow)
            {
                *dg += gv * xh;
                *db += gv;
            }
        }
    }
    // d pre = rstd (d xhat - mean(d xhat) - xhat mean(d xhat xhat)).
    let w = n.width as f32;
    for ((grow, xrow), &r) in g
        .chunks_exact_mut(n.width)
        .zip(normed.chunks_exact(n.width))
        .zip(rstd)
    {
        for (gv, &ga) in grow.iter_mut().zip(gamma) {
            *gv *= ga;
        }
        let mean_d = lane_sum(grow, |v| v) / w;
        let mean_dx = lane_dot(grow, xrow) / w;
        for (gv, &xh) in grow.iter_mut().zip(xrow) {
            *gv = r * (*gv - mean_d - xh * mean_dx);
        }
    }
}

impl MlpLayout {
    /// Lays out `config`'s parameters in `layout` under `prefix`, in the
    /// order burn's module visits them. `final_activation` applies the
    /// activation after the last layer too (the encoder's embedding).
    pub fn new(
        config: &MlpConfig,
        final_activation: bool,
        prefix: &str,
        layout: &mut Layout,
    ) -> Result<Self> {
        let mut sizes = vec![config.input];
        sizes.extend(&config.hidden);
        sizes.push(config.output);
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| LinearSlots {
                weight: layout.add(format!("{prefix}.layers.{i}.weight"), w[0] * w[1]),
                bias: layout.add(format!("{prefix}.layers.{i}.bias"), w[1]),
                fan_in: w[0],
                fan_out: w[1],
            })
            .collect();
        // burn visits the norms after every linear layer.
        let norms = if config.layer_norm {
            config
                .hidden
                .iter()
                .enumerate()
                .map(|(i, &h)| NormSlots {
                    gamma: layout.add(format!("{prefix}.norms.{i}.gamma"), h),
                    beta: layout.add(format!("{prefix}.norms.{i}.beta"), h),
                    width: h,
                })
                .collect()
        } else {
            Vec::new()
        };
        Ok(Self {
            layers,
            norms,
            activation: config.activation,
            final_activation,
        })
    }

    /// Inputs per row.
    pub fn input(&self) -> usize {
        self.layers.first().map_or(0, |l| l.fan_in)
    }

    /// Outputs per row.
    pub fn output(&self) -> usize {
        self.layers.last().map_or(0, |l| l.fan_out)
    }

    /// End of the last parameter slot.
    pub(crate) fn params_end(&self) -> usize {
        let linear = self.layers.iter().map(|l| l.bias.end).max().unwrap_or(0);
        let norms = self.norms.iter().map(|n| n.beta.end).max().unwrap_or(0);
        linear.max(norms)
    }

    fn activated(&self, i: usize) -> bool {
        i + 1 < self.layers.len() || self.final_activation
    }

    /// Forward pass of `rows` rows of `x` (`[rows, input]`), keeping what
    /// the backward pass needs in `tape`. Wrong lengths are a shape error.
    pub fn forward(
        &self,
        params: &[f32],
        x: &[f32],
        rows: usize,
        tape: &mut MlpTape,
    ) -> Result<()> {
        expect_len("MLP input", x.len(), rows * self.input())?;
        tape.input_mut(x.len()).copy_from_slice(x);
        self.forward_in_place(params, rows, tape)
    }

    /// [`MlpLayout::forward`] on the input already in the tape
    /// ([`MlpTape::input_mut`]).
    pub fn forward_in_place(&self, params: &[f32], rows: usize, tape: &mut MlpTape) -> Result<()> {
        expect_at_least("MLP parameters", params.len(), self.params_end())?;
        let n_layers = self.layers.len();
        tape.inputs.resize_with(n_layers + 1, Vec::new);
        expect_len("MLP input", tape.inputs[0].len(), rows * self.input())?;
        tape.rows = rows;
        tape.pre.resize_with(n_layers, Vec::new);
        tape.normed.resize_with(self.norms.len(), Vec::new);
        tape.rstd.resize_with(self.norms.len(), Vec::new);
        for (i, l) in self.layers.iter().enumerate() {
            let (before, after) = tape.inputs.split_at_mut(i + 1);
            let x = &before[i];
            let pre = &mut tape.pre[i];
            l.forward(params, x, rows, pre);
            if let Some(n) = self.norms.get(i) {
                norm_forward(n, params, pre, &mut tape.normed[i], &mut tape.rstd[i]);
            }
            let y = &mut after[0];
            y.clear();
            if self.activated(i) {
                let a = self.activation;
                y.extend(pre.iter().map(|&v| act(a, v)));
            } else {
                y.extend_from_slice(pre);
            }
        }
        Ok(())
    }

    /// Backward pass of the last forward pass in `tape` for the output
    /// gradient `dy` (`[rows, output]`): parameter gradients added into
    /// `grads` (same layout as `params`; skipped when `None`), and the
    /// input gradient written to `dx` when given. Wrong lengths, or a tape
    /// without a forward pass of this MLP, are a shape error.
    pub fn backward(
        &self,
        params: &[f32],
        mut grads: Option<&mut [f32]>,
        tape: &mut MlpTape,
        dy: &[f32],
        dx: Option<&mut Vec<f32>>,
    ) -> Result<()> {
        let rows = tape.rows;
        expect_at_least("MLP parameters", params.len(), self.params_end())?;
        if let Some(g) = grads.as_deref() {
            expect_at_least("MLP gradients", g.len(), self.params_end())?;
        }
        expect_len(
            "MLP forward passes in the tape",
            tape.pre.len(),
            self.layers.len(),
        )?;
        expect_len("MLP output gradient", dy.len(), rows * self.output())?;
        let mut g = std::mem::take(&mut tape.grad);
        let mut g_next = std::mem::take(&mut tape.grad_next);
        g.clear();
        g.extend_from_slice(dy);
        let want_dx = dx.is_some();
        for (i, l) in self.layers.iter().enumerate().rev() {
            if self.activated(i) {
                let a = self.activation;
                for ((gv, &x), &y) in g.iter_mut().zip(&tape.pre[i]).zip(&tape.inputs[i + 1]) {
                    *gv *= act_grad(a, x, y);
                }
            }
            if let Some(n) = self.norms.get(i) {
                expect_len(
                    "MLP LayerNorm passes in the tape",
                    tape.normed.len(),
                    self.norms.len(),
                )?;
                norm_backward(
                    n,
                    params,
                    grads.as_deref_mut(),
                    &mut g,
                    &tape.normed[i],
                    &tape.rstd[i],
                );
            }
            if let Some(grads) = grads.as_deref_mut() {
                l.add_param_grads(grads, &tape.inputs[i], &g, rows);
            }
            if i > 0 || want_dx {
                l.input_grad(params, &g, rows, &mut g_next);
                std::mem::swap(&mut g, &mut g_next);
            }
        }
        if let Some(dx) = dx {
            dx.clear();
            dx.extend_from_slice(&g);
        }
        tape.grad = g;
        tape.grad_next = g_next;
        Ok(())
    }
}

/// A linear layer followed by a LayerNorm, `LN(x W + b)` (the bias
/// optional): Dreamer V3's GRU input and gate layers. The activation, if
/// any, is the caller's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NormLinearLayout {
    pub(crate) lin: LinearSlots,
    pub(crate) norm: NormSlots,
}

/// What a [`NormLinearLayout`] forward pass keeps for its backward pass.
#[derive(Debug, Clone, Default)]
pub struct NormLinearTape {
    rows: usize,
    input: Vec<f32>,
    out: Vec<f32>,
    normed: Vec<f32>,
    rstd: Vec<f32>,
    grad: Vec<f32>,
}

impl NormLinearTape {
    /// The normalised output of the last pass, `[rows, fan_out]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }
}

impl NormLinearLayout {
    /// Lays out a `fan_in -> fan_out` layer (with a bias when `bias`) and
    /// its LayerNorm in `layout`, under `linear` and `norm`.
    pub fn new(
        fan_in: usize,
        fan_out: usize,
        bias: bool,
        linear: &str,
        norm: &str,
        layout: &mut Layout,
    ) -> Self {
        let lin = LinearSlots {
            weight: layout.add(format!("{linear}.weight"), fan_in * fan_out),
            bias: layout.add(format!("{linear}.bias"), if bias { fan_out } else { 0 }),
            fan_in,
            fan_out,
        };
        let norm = NormSlots {
            gamma: layout.add(format!("{norm}.gamma"), fan_out),
            beta: layout.add(format!("{norm}.beta"), fan_out),
            width: fan_out,
        };
        Self { lin, norm }
    }

    /// Inputs per row.
    pub fn input(&self) -> usize {
        self.lin.fan_in
    }

    /// Outputs per row.
    pub fn output(&self) -> usize {
        self.lin.fan_out
    }

    fn params_end(&self) -> usize {
        self.lin
            .weight
            .end
            .max(self.lin.bias.end)
            .max(self.norm.beta.end)
    }

    /// Forward pass of `rows` rows of `x`; the output is
    /// [`NormLinearTape::output`]. Wrong lengths are a shape error.
    pub fn forward(
        &self,
        params: &[f32],
        x: &[f32],
        rows: usize,
        tape: &mut NormLinearTape,
    ) -> Result<()> {
        let l = &self.lin;
        expect_len("layer input", x.len(), rows * l.fan_in)?;
        expect_at_least("layer parameters", params.len(), self.params_end())?;
        tape.rows = rows;
        tape.input.clear();
        tape.input.extend_from_slice(x);
        l.forward(params, x, rows, &mut tape.out);
        norm_forward(
            &self.norm,
            params,
            &mut tape.out,
            &mut tape.normed,
            &mut tape.rstd,
        );
        Ok(())
    }

    /// Backward pass of the last forward pass in `tape` for the output
    /// gradient `dy`: parameter gradients added into `grads`, the input
    /// gradient written to `dx`. Wrong lengths are a shape error.
    pub fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        tape: &mut NormLinearTape,
        dy: &[f32],
        dx: &mut Vec<f32>,
    ) -> Result<()> {
        let (l, rows) = (&self.lin, tape.rows);
        expect_at_least("layer parameters", params.len(), self.params_end())?;
        expect_at_least("layer gradients", grads.len(), self.params_end())?;
        expect_len("layer output gradient", dy.len(), rows * l.fan_out)?;
        expect_len(
            "layer passes in the tape",
            tape.normed.len(),
            rows * l.fan_out,
        )?;
        let mut g = std::mem::take(&mut tape.grad);
        g.clear();
        g.extend_from_slice(dy);
        norm_backward(
            &self.norm,
            params,
            Some(&mut *grads),
            &mut g,
            &tape.normed,
            &tape.rstd,
        );
        l.add_param_grads(grads, &tape.input, &g, rows);
        l.input_grad(params, &g, rows, dx);
        tape.grad = g;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::mean_var;

    /// The lane sums agree with a sequential sum in f64 on rows that do and
    /// do not fill whole lanes.
    #[test]
    fn mean_var_matches_a_sequential_sum() {
        for n in [1usize, 5, 8, 13, 64, 129] {
            let row: Vec<f32> = (0..n)
                .map(|i| ((i * 37 % 11) as f32 - 4.0) * 0.37)
                .collect();
            let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64;
            let var = row
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            let (m, v) = mean_var(&row);
            assert!(
                (f64::from(m) - mean).abs() < 1e-5,
                "{n}: {m} against {mean}"
            );
            assert!(
                (f64::from(v) - var).abs() < 1e-4 * var.max(1.0),
                "{n}: {v} against {var}"
            );
        }
        assert_eq!(mean_var(&[]), (0.0, 0.0));
    }
}
