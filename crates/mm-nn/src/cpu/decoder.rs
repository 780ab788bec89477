//! [`MapDecoder`](crate::MapDecoder) on flat buffers: its forward pass
//! for inference ([`MapDecoderCpu`], a copy of the module's parameters)
//! and its forward and backward passes for training ([`MapDecoderLayout`],
//! parameters in a flat vector like the other layers of this module).
//!
//! A transposed convolution is a product and a scatter: `cols = W^T x`
//! gives, for every input cell, its contribution to each output channel at
//! each of the `k x k` kernel offsets, and `col2im` adds them onto the
//! output grid at `stride * y - padding + ky`. Activations are kept
//! channel-major across a chunk of rows (`[c, rows, h, w]`) so each layer is
//! one product per chunk; at inference chunks run in parallel on rayon's
//! threads and write disjoint output rows, so results do not depend on the
//! thread count. The backward pass gathers where the forward pass
//! scatters, chunk after chunk, so its gradients add up in a fixed order.

use std::ops::Range;

use rayon::prelude::*;

use super::convert::map_decoder_from_burn;
use super::gemm::matmul;
use super::mlp::{LinearSlots, NormSlots, act, act_grad, norm_backward, norm_forward};
use super::{Layout, expect_at_least, expect_len};
use crate::decoder::DECONV_KERNEL;
use crate::{Activation, MapDecoder, MapDecoderConfig, Result};

/// Rows decoded together: each chunk's columns (`c1 * 16` x `rows * b * b`)
/// stay in cache.
const CHUNK: usize = 8;

/// One 4x4 stride-2 padding-1 transposed convolution with weights `w`
/// `[c_in, c_out * k * k]` and bias `b` `[c_out]`: `x` `[c_in, rows, side,
/// side]` -> `out` `[c_out, rows, 2 side, 2 side]` (overwritten); `cols`
/// is scratch.
#[allow(clippy::too_many_arguments)]
fn deconv_forward(
    w: &[f32],
    b: &[f32],
    [c_in, c_out]: [usize; 2],
    x: &[f32],
    rows: usize,
    side: usize,
    cols: &mut Vec<f32>,
    out: &mut [f32],
) {
    let k = DECONV_KERNEL;
    let (p_in, o_side) = (rows * side * side, 2 * side);
    let m = c_out * k * k;
    cols.resize(m * p_in, 0.0);
    matmul(cols, w, x, [m, c_in, p_in], true, false, false, false);
    let plane = rows * o_side * o_side;
    for (dst, &b) in out.chunks_exact_mut(plane).zip(b) {
        dst.fill(b);
    }
    for co in 0..c_out {
        let dst = &mut out[co * plane..(co + 1) * plane];
        for ky in 0..k {
            for kx in 0..k {
                let src = &cols[((co * k + ky) * k + kx) * p_in..][..p_in];
                for r in 0..rows {
                    let src = &src[r * side * side..][..side * side];
                    let dst = &mut dst[r * o_side * o_side..][..o_side * o_side];
                    for y in 0..side {
                        // oy = 2 y - 1 + ky, inside [0, 2 side).
                        let Some(oy) = (2 * y + ky).checked_sub(1).filter(|&v| v < o_side) else {
                            continue;
                        };
                        let srow = &src[y * side..][..side];
                        let drow = &mut dst[oy * o_side..][..o_side];
                        for (x, &v) in srow.iter().enumerate() {
                            if let Some(ox) = (2 * x + kx).checked_sub(1).filter(|&v| v < o_side) {
                                drow[ox] += v;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The backward pass of [`deconv_forward`] for the output gradient `dout`
/// `[c_out, rows, 2 side, 2 side]` of the pass whose input was `x`: the
/// weights' and the bias's gradients added into `dw` and `db`, the input
/// gradient written to `dx` (`[c_in, rows, side, side]`). The
/// scatter's transpose is a gather: `cols` holds, for every input cell and
/// kernel offset, the output gradient the cell's contribution landed on.
#[allow(clippy::too_many_arguments)]
fn deconv_backward(
    w: &[f32],
    [c_in, c_out]: [usize; 2],
    x: &[f32],
    rows: usize,
    side: usize,
    dout: &[f32],
    cols: &mut Vec<f32>,
    dw: &mut [f32],
    db: &mut [f32],
    dx: &mut Vec<f32>,
) {
    let k = DECONV_KERNEL;
    let (p_in, o_side) = (rows * side * side, 2 * side);
    let m = c_out * k * k;
    let plane = rows * o_side * o_side;
    cols.clear();
    cols.resize(m * p_in, 0.0);
    for co in 0..c_out {
        let src = &dout[co * plane..(co + 1) * plane];
        db[co] += src.iter().sum::<f32>();
        for ky in 0..k {
            for kx in 0..k {
                let dst = &mut cols[((co * k + ky) * k + kx) * p_in..][..p_in];
                for r in 0..rows {
                    let src = &src[r * o_side * o_side..][..o_side * o_side];
                    let dst = &mut dst[r * side * side..][..side * side];
                    for y in 0..side {
                        let Some(oy) = (2 * y + ky).checked_sub(1).filter(|&v| v < o_side) else {
                            continue;
                        };
                        let srow = &src[oy * o_side..][..o_side];
                        let drow = &mut dst[y * side..][..side];
                        for (x, d) in drow.iter_mut().enumerate() {
                            if let Some(ox) = (2 * x + kx).checked_sub(1).filter(|&v| v < o_side) {
                                *d = srow[ox];
                            }
                        }
                    }
                }
            }
        }
    }
    // dW [c_in, m] += x [c_in, p_in] cols^T; dx [c_in, p_in] = W cols.
    matmul(dw, x, cols, [c_in, p_in, m], false, true, true, true);
    dx.clear();
    dx.resize(c_in * p_in, 0.0);
    matmul(dx, w, cols, [c_in, m, p_in], false, false, false, true);
}

/// Scratch of one inference chunk.
#[derive(Debug, Default)]
struct Buffers {
    x: Vec<f32>,
    mid: Vec<f32>,
    top: Vec<f32>,
    cols: Vec<f32>,
}

/// Scratch of an inference pass's dense layer and LayerNorm (all rows).
#[derive(Debug, Default)]
struct DenseBuffers {
    pre: Vec<f32>,
    normed: Vec<f32>,
    rstd: Vec<f32>,
}

thread_local! {
    static BUFFERS: std::cell::RefCell<Buffers> = std::cell::RefCell::default();
    static DENSE: std::cell::RefCell<DenseBuffers> = std::cell::RefCell::default();
}

/// [`MapDecoder`](crate::MapDecoder)'s parameters, copied out into a
/// [`MapDecoderLayout`], and its forward pass for inference (chunks of
/// rows on rayon's threads).
#[derive(Debug, Clone)]
pub struct MapDecoderCpu {
    layout: MapDecoderLayout,
    params: Vec<f32>,
}

impl MapDecoderCpu {
    /// A copy of `decoder`'s parameters. Refused: a decoder whose
    /// transposed convolutions are not two 4x4, stride-2, padding-1 ones,
    /// or whose grid does not follow from its sizes.
    pub fn from_burn(decoder: &MapDecoder) -> Result<Self> {
        let config_err = |m: String| crate::Error::Config(format!("map decoder: {m}"));
        if decoder.deconvs.len() != 2 {
            return Err(config_err(format!(
                "{} transposed convolutions, expected 2",
                decoder.deconvs.len()
            )));
        }
        let mut channels = [0; 2];
        for (i, d) in decoder.deconvs.iter().enumerate() {
            let [c_in, _, kh, kw] = d.weight.val().dims();
            if [kh, kw] != [DECONV_KERNEL; 2] || d.stride != [2, 2] || d.padding != [1, 1] {
                return Err(config_err(format!(
                    "transposed convolution {i} is not 4x4, stride 2, padding 1"
                )));
            }
            channels[i] = c_in;
        }
        let [input, _] = decoder.dense.weight.val().dims();
        let config = MapDecoderConfig {
            input,
            map_side: decoder.map_side,
            channels,
        };
        let mut slots = Layout::default();
        let layout = MapDecoderLayout::new(&config, "map_decoder", &mut slots)?;
        if (layout.base, layout.crop) != (decoder.base_side, decoder.crop) {
            return Err(config_err(format!(
                "base grid {} cropped by {} for a {} x {} map, expected {} and {}",
                decoder.base_side,
                decoder.crop,
                decoder.map_side,
                decoder.map_side,
                layout.base,
                layout.crop
            )));
        }
        let mut params = vec![0.0; slots.len];
        map_decoder_from_burn(decoder, &layout, &mut params)?;
        Ok(Self { layout, params })
    }

    /// Features in.
    pub fn input(&self) -> usize {
        self.layout.input()
    }

    /// Logits `[rows, side * side]` of features `[rows, input]` into `out`
    /// (wrong lengths are a shape error).
    pub fn forward(&self, features: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        self.layout.infer(&self.params, features, rows, out)
    }
}

/// `src` `[r, c, plane]` (rows of the dense layer's output) into `dst`
/// `[c, r, plane]` through SiLU: the transposed convolutions' channel-major
/// input.
fn silu_channel_major(src: &[f32], r: usize, c: usize, plane: usize, dst: &mut [f32]) {
    let grid = c * plane;
    for (row, src) in src.chunks_exact(grid).take(r).enumerate() {
        for ch in 0..c {
            for (d, &v) in dst[(ch * r + row) * plane..][..plane]
                .iter_mut()
                .zip(&src[ch * plane..][..plane])
            {
                *d = act(Activation::Silu, v);
            }
        }
    }
}

/// The last convolution's output `top` `[r, t, t]` cropped by `o` cells
/// at the top and the left into `out` `[r, s, s]`.
fn crop_into(top: &[f32], r: usize, t: usize, s: usize, o: usize, out: &mut [f32]) {
    for (row, dst) in out.chunks_exact_mut(s * s).take(r).enumerate() {
        for y in 0..s {
            dst[y * s..][..s].copy_from_slice(&top[(row * t + y + o) * t + o..][..s]);
        }
    }
}

/// One transposed convolution's parameters in a flat vector: weight
/// `[c_in, c_out, k, k]` (burn's layout) and bias `[c_out]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct DeconvSlots {
    pub(crate) weight: Range<usize>,
    pub(crate) bias: Range<usize>,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
}

impl DeconvSlots {
    /// [`deconv_forward`] with this convolution's weights and bias in
    /// `params`.
    fn forward(
        &self,
        params: &[f32],
        x: &[f32],
        rows: usize,
        side: usize,
        cols: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        deconv_forward(
            &params[self.weight.clone()],
            &params[self.bias.clone()],
            [self.c_in, self.c_out],
            x,
            rows,
            side,
            cols,
            out,
        );
    }

    /// [`deconv_backward`] with this convolution's weights in `params`,
    /// its gradients added into their slots of `grads`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        x: &[f32],
        rows: usize,
        side: usize,
        dout: &[f32],
        cols: &mut Vec<f32>,
        dx: &mut Vec<f32>,
    ) {
        let (dw, db) = split_weight_bias(grads, self);
        deconv_backward(
            &params[self.weight.clone()],
            [self.c_in, self.c_out],
            x,
            rows,
            side,
            dout,
            cols,
            dw,
            db,
            dx,
        );
    }
}

/// Rows a training pass takes through the transposed convolutions
/// together: each chunk's columns (`c1 * 16` x `rows * b * b`) stay near
/// the cache, and the chunks run one after the other, so the weights'
/// gradients add up in a fixed order.
const TRAIN_CHUNK: usize = 16;

/// Where a [`MapDecoder`](crate::MapDecoder)'s parameters are in a flat
/// vector, and its forward and backward passes for training: the same
/// arithmetic as burn's module (tested equal to its autodiff in
/// `tests/cpu_path.rs`), so the world model's CPU training path can train
/// the transposed-convolution decoder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapDecoderLayout {
    pub(crate) dense: LinearSlots,
    pub(crate) norm: NormSlots,
    pub(crate) deconvs: [DeconvSlots; 2],
    side: usize,
    base: usize,
    crop: usize,
}

/// What a [`MapDecoderLayout`] forward pass keeps for its backward pass.
/// The convolutions' activations are stored chunk after chunk, each chunk
/// channel-major (`[c, chunk rows, h, w]`).
#[derive(Debug, Clone, Default)]
pub struct MapDecoderTape {
    rows: usize,
    input: Vec<f32>,
    /// The LayerNorm's output `[rows, grid]` (SiLU's input), its
    /// normalised values and `1 / std`.
    pre: Vec<f32>,
    normed: Vec<f32>,
    rstd: Vec<f32>,
    /// SiLU of the base grid, the first convolution's output and its SiLU.
    x0: Vec<f32>,
    mid_pre: Vec<f32>,
    mid: Vec<f32>,
    out: Vec<f32>,
    cols: Vec<f32>,
    top: Vec<f32>,
    grad: Vec<f32>,
    grad_mid: Vec<f32>,
    grad_x0: Vec<f32>,
}

impl MapDecoderTape {
    /// The logits of the last forward pass, `[rows, side * side]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }
}

impl MapDecoderLayout {
    /// Lays out `config`'s parameters in `layout` under `prefix`.
    /// Refused: the sizes [`MapDecoderConfig::validate`] refuses.
    pub fn new(config: &MapDecoderConfig, prefix: &str, layout: &mut Layout) -> Result<Self> {
        config.validate()?;
        let b = config.base_side();
        let [c0, c1] = config.channels;
        let grid = c0 * b * b;
        let dense = LinearSlots {
            weight: layout.add(format!("{prefix}.dense.weight"), config.input * grid),
            bias: layout.add(format!("{prefix}.dense.bias"), grid),
            fan_in: config.input,
            fan_out: grid,
        };
        let norm = NormSlots {
            gamma: layout.add(format!("{prefix}.norm.gamma"), grid),
            beta: layout.add(format!("{prefix}.norm.beta"), grid),
            width: grid,
        };
        let k2 = DECONV_KERNEL * DECONV_KERNEL;
        let mut deconv = |i: usize, c_in: usize, c_out: usize| DeconvSlots {
            weight: layout.add(format!("{prefix}.deconvs.{i}.weight"), c_in * c_out * k2),
            bias: layout.add(format!("{prefix}.deconvs.{i}.bias"), c_out),
            c_in,
            c_out,
        };
        let deconvs = [deconv(0, c0, c1), deconv(1, c1, 1)];
        Ok(Self {
            dense,
            norm,
            deconvs,
            side: config.map_side,
            base: b,
            crop: config.crop(),
        })
    }

    /// Features in.
    pub fn input(&self) -> usize {
        self.dense.fan_in
    }

    /// Side of the map out, in cells.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Logits out (cells of the map).
    pub fn output(&self) -> usize {
        self.side * self.side
    }

    fn params_end(&self) -> usize {
        [
            self.dense.weight.end,
            self.dense.bias.end,
            self.norm.beta.end,
            self.deconvs[0].weight.end,
            self.deconvs[0].bias.end,
            self.deconvs[1].weight.end,
            self.deconvs[1].bias.end,
        ]
        .into_iter()
        .max()
        .unwrap_or(0)
    }

    fn chunks(rows: usize) -> impl Iterator<Item = (usize, usize)> {
        (0..rows)
            .step_by(TRAIN_CHUNK)
            .map(move |r0| (r0, TRAIN_CHUNK.min(rows - r0)))
    }

    /// Forward pass of `rows` rows of `features`; the logits are
    /// [`MapDecoderTape::output`]. Wrong lengths are a shape error.
    pub fn forward(
        &self,
        params: &[f32],
        features: &[f32],
        rows: usize,
        tape: &mut MapDecoderTape,
    ) -> Result<()> {
        expect_len("map decoder features", features.len(), rows * self.input())?;
        expect_at_least("map decoder parameters", params.len(), self.params_end())?;
        let (b, s, o) = (self.base, self.side, self.crop);
        let (grid, plane) = (self.norm.width, b * b);
        let [d0, d1] = &self.deconvs;
        let c0 = d0.c_in;
        tape.rows = rows;
        tape.input.clear();
        tape.input.extend_from_slice(features);
        self.dense.forward(params, features, rows, &mut tape.pre);
        norm_forward(
            &self.norm,
            params,
            &mut tape.pre,
            &mut tape.normed,
            &mut tape.rstd,
        );
        // SiLU, [rows, c0, b, b] -> chunks of [c0, r, b, b].
        tape.x0.clear();
        tape.x0.resize(rows * grid, 0.0);
        for (r0, r) in Self::chunks(rows) {
            silu_channel_major(
                &tape.pre[r0 * grid..][..r * grid],
                r,
                c0,
                plane,
                &mut tape.x0[r0 * grid..][..r * grid],
            );
        }
        let mid_len = d0.c_out * 4 * plane;
        let top_side = 4 * b;
        tape.mid_pre.clear();
        tape.mid_pre.resize(rows * mid_len, 0.0);
        tape.mid.clear();
        tape.mid.resize(rows * mid_len, 0.0);
        tape.out.clear();
        tape.out.resize(rows * s * s, 0.0);
        for (r0, r) in Self::chunks(rows) {
            d0.forward(
                params,
                &tape.x0[r0 * grid..][..r * grid],
                r,
                b,
                &mut tape.cols,
                &mut tape.mid_pre[r0 * mid_len..][..r * mid_len],
            );
            for (m, &v) in tape.mid[r0 * mid_len..][..r * mid_len]
                .iter_mut()
                .zip(&tape.mid_pre[r0 * mid_len..][..r * mid_len])
            {
                *m = act(Activation::Silu, v);
            }
            tape.top.resize(r * top_side * top_side, 0.0);
            d1.forward(
                params,
                &tape.mid[r0 * mid_len..][..r * mid_len],
                r,
                2 * b,
                &mut tape.cols,
                &mut tape.top,
            );
            // [1, r, 4b, 4b] -> crop -> [r, s, s].
            crop_into(
                &tape.top,
                r,
                top_side,
                s,
                o,
                &mut tape.out[r0 * s * s..][..r * s * s],
            );
        }
        Ok(())
    }

    /// Logits `[rows, side * side]` of `rows` rows of `features` into
    /// `out`, keeping nothing for a backward pass: the dense layer and its
    /// LayerNorm over all rows, then chunks of rows through the
    /// transposed convolutions on rayon's threads, each writing its own
    /// rows (the result does not depend on the thread count). Wrong
    /// lengths are a shape error.
    pub fn infer(
        &self,
        params: &[f32],
        features: &[f32],
        rows: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        expect_len("map decoder features", features.len(), rows * self.input())?;
        expect_at_least("map decoder parameters", params.len(), self.params_end())?;
        let (b, s, o) = (self.base, self.side, self.crop);
        let (grid, plane) = (self.norm.width, b * b);
        let [d0, d1] = &self.deconvs;
        // This thread's buffers, given back at the end: no allocation once
        // warm.
        let mut dense = DENSE.with_borrow_mut(std::mem::take);
        self.dense.forward(params, features, rows, &mut dense.pre);
        let DenseBuffers { pre, normed, rstd } = &mut dense;
        norm_forward(&self.norm, params, pre, normed, rstd);
        out.resize(rows * s * s, 0.0);
        dense
            .pre
            .par_chunks(CHUNK * grid)
            .zip(out.par_chunks_mut(CHUNK * s * s))
            .for_each(|(pre, out)| {
                BUFFERS.with_borrow_mut(|buf| {
                    let r = pre.len() / grid;
                    buf.x.resize(r * grid, 0.0);
                    silu_channel_major(pre, r, d0.c_in, plane, &mut buf.x);
                    buf.mid.resize(r * d0.c_out * 4 * plane, 0.0);
                    d0.forward(params, &buf.x, r, b, &mut buf.cols, &mut buf.mid);
                    for v in &mut buf.mid {
                        *v = act(Activation::Silu, *v);
                    }
                    buf.top.resize(r * 16 * plane, 0.0);
                    d1.forward(params, &buf.mid, r, 2 * b, &mut buf.cols, &mut buf.top);
                    crop_into(&buf.top, r, 4 * b, s, o, out);
                });
            });
        DENSE.with_borrow_mut(|d| *d = dense);
        Ok(())
    }

    /// Backward pass of the last forward pass in `tape` for the logits'
    /// gradient `dy` (`[rows, side * side]`): parameter gradients added
    /// into `grads`, the features' gradient written to `dx`. Wrong lengths,
    /// or a tape without a forward pass of this decoder, are a shape error.
    pub fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        tape: &mut MapDecoderTape,
        dy: &[f32],
        dx: &mut Vec<f32>,
    ) -> Result<()> {
        let rows = tape.rows;
        let (b, s, o) = (self.base, self.side, self.crop);
        let (grid, plane) = (self.norm.width, b * b);
        let [d0, d1] = &self.deconvs;
        let c0 = d0.c_in;
        let mid_len = d0.c_out * 4 * plane;
        let top_side = 4 * b;
        expect_at_least("map decoder parameters", params.len(), self.params_end())?;
        expect_at_least("map decoder gradients", grads.len(), self.params_end())?;
        expect_len("map decoder logits' gradient", dy.len(), rows * s * s)?;
        expect_len(
            "map decoder passes in the tape",
            tape.mid.len(),
            rows * mid_len,
        )?;
        let mut g = std::mem::take(&mut tape.grad);
        g.clear();
        g.resize(rows * grid, 0.0);
        let mut top = std::mem::take(&mut tape.top);
        let mut dmid = std::mem::take(&mut tape.grad_mid);
        let mut dx0 = std::mem::take(&mut tape.grad_x0);
        for (r0, r) in Self::chunks(rows) {
            // The crop's transpose: the logits' gradient inside the
            // `4b x 4b` square, 0 on its border.
            top.clear();
            top.resize(r * top_side * top_side, 0.0);
            for row in 0..r {
                let src = &dy[(r0 + row) * s * s..][..s * s];
                for y in 0..s {
                    top[(row * top_side + y + o) * top_side + o..][..s]
                        .copy_from_slice(&src[y * s..][..s]);
                }
            }
            d1.backward(
                params,
                grads,
                &tape.mid[r0 * mid_len..][..r * mid_len],
                r,
                2 * b,
                &top,
                &mut tape.cols,
                &mut dmid,
            );
            for (d, &v) in dmid
                .iter_mut()
                .zip(&tape.mid_pre[r0 * mid_len..][..r * mid_len])
            {
                *d *= act_grad(Activation::Silu, v, 0.0);
            }
            d0.backward(
                params,
                grads,
                &tape.x0[r0 * grid..][..r * grid],
                r,
                b,
                &dmid,
                &mut tape.cols,
                &mut dx0,
            );
            // [c0, r, b, b] -> [r, c0, b, b], through SiLU.
            for row in 0..r {
                let dst = &mut g[(r0 + row) * grid..][..grid];
                let pre = &tape.pre[(r0 + row) * grid..][..grid];
                for c in 0..c0 {
                    let src = &dx0[(c * r + row) * plane..][..plane];
                    for ((d, &v), &p) in dst[c * plane..][..plane]
                        .iter_mut()
                        .zip(src)
                        .zip(&pre[c * plane..][..plane])
                    {
                        *d = v * act_grad(Activation::Silu, p, 0.0);
                    }
                }
            }
        }
        norm_backward(
            &self.norm,
            params,
            Some(&mut *grads),
            &mut g,
            &tape.normed,
            &tape.rstd,
        );
        self.dense.add_param_grads(grads, &tape.input, &g, rows);
        self.dense.input_grad(params, &g, rows, dx);
        tape.grad = g;
        tape.top = top;
        tape.grad_mid = dmid;
        tape.grad_x0 = dx0;
        Ok(())
    }
}

/// The weight's and the bias's gradients of `d` inside `grads` (the
/// weight's slot before the bias's, as [`MapDecoderLayout::new`] lays
/// them out).
fn split_weight_bias<'a>(grads: &'a mut [f32], d: &DeconvSlots) -> (&'a mut [f32], &'a mut [f32]) {
    debug_assert!(d.weight.end <= d.bias.start);
    let (lo, hi) = grads.split_at_mut(d.bias.start);
    (&mut lo[d.weight.clone()], &mut hi[..d.bias.len()])
}
