//! [`MapEncoder`](crate::MapEncoder) on flat buffers: three `conv3x3 (pad
//! 1) -> ReLU -> maxpool 2x2` stages on NHWC activations, then the MLP over
//! `[map features, state]` with a ReLU after it.

use std::ops::Range;

use rayon::prelude::*;

use super::gemm::matmul;
use super::mlp::{MlpLayout, MlpTape};
use super::{Layout, expect_at_least, expect_len};
use crate::{Activation, MapEncoderConfig, MlpConfig, Result};

/// Samples per chunk of the convolution stages: small enough for one
/// chunk's im2col patches to stay in L2.
const CHUNK: usize = 8;

/// One convolution's parameters: weight `[9 * c_in, c_out]` with row
/// `(ky * 3 + kx) * c_in + ci`, and bias.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ConvSlots {
    pub(crate) weight: Range<usize>,
    pub(crate) bias: Range<usize>,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
    /// Side of its input (and output) map.
    pub(crate) side: usize,
}

impl ConvSlots {
    pub(crate) fn k(&self) -> usize {
        9 * self.c_in
    }
    pub(crate) fn pooled(&self) -> usize {
        self.side / 2
    }
}

/// Where a map encoder's parameters are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderLayout {
    pub(crate) convs: Vec<ConvSlots>,
    pub(crate) mlp: MlpLayout,
    pub(crate) map_side: usize,
    pub(crate) state_dim: usize,
}

/// What an encoder's forward pass keeps for its backward pass.
#[derive(Debug, Clone, Default)]
pub struct EncoderTape {
    rows: usize,
    maps: Vec<f32>,
    /// Each stage's pooled output `[rows, side / 2, side / 2, c_out]`.
    pooled: Vec<Vec<f32>>,
    /// Which of the 4 pooled cells won (row-major in the window).
    argmax: Vec<Vec<u8>>,
    /// The MLP's pass.
    pub mlp: MlpTape,
    dmlp_in: Vec<f32>,
    conv_grads: Vec<f32>,
}

impl EncoderTape {
    /// The features of the last forward pass, `[rows, output]`.
    pub fn output(&self) -> &[f32] {
        self.mlp.output()
    }
}

thread_local! {
    /// Each worker thread's scratch, kept between calls (no allocation
    /// after the first call of a size).
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// Per-chunk scratch of the convolution stages.
#[derive(Default)]
struct Scratch {
    patches: Vec<f32>,
    conv: Vec<f32>,
    dinput: Vec<f32>,
}

fn im2col(input: &[f32], rows: usize, side: usize, c: usize, patches: &mut Vec<f32>) {
    let k = 9 * c;
    // Every value is written below (a copy or a padding zero): no clearing.
    patches.resize(rows * side * side * k, 0.0);
    match c {
        8 => im2col_fixed::<8>(input, rows, side, patches),
        16 => im2col_fixed::<16>(input, rows, side, patches),
        32 => im2col_fixed::<32>(input, rows, side, patches),
        _ => im2col_any(input, rows, side, c, patches),
    }
}

/// [`im2col`] for any channel count, into `patches` of the right length.
fn im2col_any(input: &[f32], rows: usize, side: usize, c: usize, patches: &mut [f32]) {
    let k = 9 * c;
    for b in 0..rows {
        let img = &input[b * side * side * c..][..side * side * c];
        for y in 0..side {
            for x in 0..side {
                let row = &mut patches[((b * side + y) * side + x) * k..][..k];
                for ky in 0..3 {
                    let iy = (y + ky).checked_sub(1).filter(|&v| v < side);
                    for kx in 0..3 {
                        let ix = (x + kx).checked_sub(1).filter(|&v| v < side);
                        let dst = &mut row[(ky * 3 + kx) * c..][..c];
                        // Element loops, not copy_from_slice: a call to
                        // memmove per 8-32 values costs more than the copy.
                        match (iy, ix) {
                            (Some(iy), Some(ix)) => {
                                for (d, &v) in dst.iter_mut().zip(&img[(iy * side + ix) * c..][..c])
                                {
                                    *d = v;
                                }
                            }
                            _ => dst.iter_mut().for_each(|d| *d = 0.0),
                        }
                    }
                }
            }
        }
    }
}

/// [`im2col`] for `C` input channels: each tap's `C` values move as one
/// fixed-size array (a few vector moves), where a loop over a run-time
/// width became a `memmove` call per tap (16% of a SAC update at the
/// default profile's sizes, 2026-12-24). The same values in the same
/// places.
fn im2col_fixed<const C: usize>(input: &[f32], rows: usize, side: usize, patches: &mut [f32]) {
    let (pixels, _) = input.as_chunks::<C>();
    let (taps, _) = patches.as_chunks_mut::<C>();
    let cells = side * side;
    for b in 0..rows {
        let img = &pixels[b * cells..][..cells];
        let out = &mut taps[b * cells * 9..][..cells * 9];
        for y in 0..side {
            for x in 0..side {
                let row = &mut out[(y * side + x) * 9..][..9];
                for ky in 0..3 {
                    let iy = (y + ky).checked_sub(1).filter(|&v| v < side);
                    for kx in 0..3 {
                        let ix = (x + kx).checked_sub(1).filter(|&v| v < side);
                        row[ky * 3 + kx] = match (iy, ix) {
                            (Some(iy), Some(ix)) => img[iy * side + ix],
                            _ => [0.0; C],
                        };
                    }
                }
            }
        }
    }
}

/// Calls `f(value, tap, output pixel)` for every non-zero cell of the
/// one-channel `input` (`[rows, side, side]`) and every output of a 3x3
/// padded convolution reading it: output `(y, x)` reads the cell through
/// tap `(iy - y + 1, ix - x + 1)`; pixels count over all rows.
fn occupied_taps(input: &[f32], rows: usize, side: usize, mut f: impl FnMut(f32, usize, usize)) {
    for b in 0..rows {
        let img = &input[b * side * side..][..side * side];
        for (cell, &v) in img.iter().enumerate() {
            if v == 0.0 {
                continue;
            }
            let (iy, ix) = (cell / side, cell % side);
            for ky in 0..3 {
                let Some(y) = (iy + 1).checked_sub(ky).filter(|&v| v < side) else {
                    continue;
                };
                for kx in 0..3 {
                    let Some(x) = (ix + 1).checked_sub(kx).filter(|&v| v < side) else {
                        continue;
                    };
                    f(v, ky * 3 + kx, (b * side + y) * side + x);
                }
            }
        }
    }
}

/// The first convolution (one input channel, 0/1 cells mostly zero):
/// direct, skipping empty cells, into `out` `[rows * side * side, c_out]`
/// (which holds the bias).
fn conv1_direct(input: &[f32], rows: usize, side: usize, w: &[f32], c_out: usize, out: &mut [f32]) {
    let cells = side * side;
    for b in 0..rows {
        let img = &input[b * cells..][..cells];
        let o = &mut out[b * cells * c_out..][..cells * c_out];
        // A map with many non-zero cells (a decoded one: occupancy
        // probabilities) is gathered per output pixel with the sum in
        // registers; a sparse 0/1 map is scattered from its occupied cells.
        // Both add each output's terms in the same order (taps 0..9, the
        // input cells in raster order), so they agree bit for bit.
        let dense = img.iter().filter(|&&v| v != 0.0).count() * 4 > cells;
        match (dense, c_out) {
            (true, 8) => conv1_gather::<8>(img, side, w, o),
            (true, 16) => conv1_gather::<16>(img, side, w, o),
            (true, 32) => conv1_gather::<32>(img, side, w, o),
            (false, 8) => conv1_scatter::<8>(img, side, w, o),
            (false, 16) => conv1_scatter::<16>(img, side, w, o),
            (false, 32) => conv1_scatter::<32>(img, side, w, o),
            _ => conv1_scatter_any(img, 1, side, w, c_out, o),
        }
    }
}

/// [`conv1_direct`] for any channel count, scattered from the occupied
/// cells of `rows` maps (whatever their density): the reference the
/// specialised paths are tested against.
fn conv1_scatter_any(
    input: &[f32],
    rows: usize,
    side: usize,
    w: &[f32],
    c_out: usize,
    out: &mut [f32],
) {
    occupied_taps(input, rows, side, |v, tap, pixel| {
        let o = &mut out[pixel * c_out..][..c_out];
        for (o, &wv) in o.iter_mut().zip(&w[tap * c_out..][..c_out]) {
            *o += v * wv;
        }
    });
}

/// [`conv1_direct`] for one sparse map and `C` output channels, scattered
/// from its occupied cells as the run-time-width loop does (the same terms
/// in the same order), each tap's `C` weights as one array.
fn conv1_scatter<const C: usize>(img: &[f32], side: usize, w: &[f32], out: &mut [f32]) {
    let (w, _) = w.as_chunks::<C>();
    let (out, _) = out.as_chunks_mut::<C>();
    occupied_taps(img, 1, side, |v, tap, pixel| {
        for (o, &wv) in out[pixel].iter_mut().zip(&w[tap]) {
            *o += v * wv;
        }
    });
}

/// [`conv1_direct`] for one map, gathered: each output pixel's `C`
/// channels accumulate its non-zero input cells through taps 0..9 in
/// order, on top of the bias already in `out`.
fn conv1_gather<const C: usize>(img: &[f32], side: usize, w: &[f32], out: &mut [f32]) {
    for y in 0..side {
        for x in 0..side {
            let o = &mut out[(y * side + x) * C..][..C];
            let mut acc = [0.0f32; C];
            acc.copy_from_slice(o);
            for ky in 0..3 {
                let Some(iy) = (y + ky).checked_sub(1).filter(|&v| v < side) else {
                    continue;
                };
                for kx in 0..3 {
                    let Some(ix) = (x + kx).checked_sub(1).filter(|&v| v < side) else {
                        continue;
                    };
                    let v = img[iy * side + ix];
                    if v == 0.0 {
                        continue;
                    }
                    let wt = &w[(ky * 3 + kx) * C..][..C];
                    for (a, &wv) in acc.iter_mut().zip(wt) {
                        *a += v * wv;
                    }
                }
            }
            o.copy_from_slice(&acc);
        }
    }
}

/// The first convolution's weight gradient, direct: `dw[tap, co] += sum of
/// input(cell) * dconv(output reading the cell through tap, co)`.
fn conv1_weight_grad(
    input: &[f32],
    rows: usize,
    side: usize,
    dconv: &[f32],
    c_out: usize,
    dw: &mut [f32],
) {
    match c_out {
        8 => conv1_weight_grad_fixed::<8>(input, rows, side, dconv, dw),
        16 => conv1_weight_grad_fixed::<16>(input, rows, side, dconv, dw),
        32 => conv1_weight_grad_fixed::<32>(input, rows, side, dconv, dw),
        _ => conv1_weight_grad_any(input, rows, side, dconv, c_out, dw),
    }
}

/// [`conv1_weight_grad`] for any channel count.
fn conv1_weight_grad_any(
    input: &[f32],
    rows: usize,
    side: usize,
    dconv: &[f32],
    c_out: usize,
    dw: &mut [f32],
) {
    occupied_taps(input, rows, side, |v, tap, pixel| {
        let g = &dconv[pixel * c_out..][..c_out];
        for (d, &gv) in dw[tap * c_out..][..c_out].iter_mut().zip(g) {
            *d += v * gv;
        }
    });
}

/// [`conv1_weight_grad`] for `C` output channels: the same terms in the
/// same order, each tap's and pixel's `C` values as one array.
fn conv1_weight_grad_fixed<const C: usize>(
    input: &[f32],
    rows: usize,
    side: usize,
    dconv: &[f32],
    dw: &mut [f32],
) {
    let (dconv, _) = dconv.as_chunks::<C>();
    let (dw, _) = dw.as_chunks_mut::<C>();
    occupied_taps(input, rows, side, |v, tap, pixel| {
        for (d, &gv) in dw[tap].iter_mut().zip(&dconv[pixel]) {
            *d += v * gv;
        }
    });
}

/// Adds each patch row back onto the input positions it was copied from.
fn col2im(dpatches: &[f32], rows: usize, side: usize, c: usize, dinput: &mut Vec<f32>) {
    let k = 9 * c;
    dinput.clear();
    dinput.resize(rows * side * side * c, 0.0);
    for b in 0..rows {
        let img = &mut dinput[b * side * side * c..][..side * side * c];
        for y in 0..side {
            for x in 0..side {
                let row = &dpatches[((b * side + y) * side + x) * k..][..k];
                for ky in 0..3 {
                    let Some(iy) = (y + ky).checked_sub(1).filter(|&v| v < side) else {
                        continue;
                    };
                    for kx in 0..3 {
                        let Some(ix) = (x + kx).checked_sub(1).filter(|&v| v < side) else {
                            continue;
                        };
                        let dst = &mut img[(iy * side + ix) * c..][..c];
                        for (d, &v) in dst.iter_mut().zip(&row[(ky * 3 + kx) * c..][..c]) {
                            *d += v;
                        }
                    }
                }
            }
        }
    }
}

/// Conv + bias + ReLU + 2x2 max pool of `rows` samples.
fn conv_stage(
    conv: &ConvSlots,
    params: &[f32],
    input: &[f32],
    rows: usize,
    s: &mut Scratch,
    pooled: &mut [f32],
    argmax: &mut [u8],
) {
    let (side, c_out) = (conv.side, conv.c_out);
    let m = rows * side * side;
    let bias = &params[conv.bias.clone()];
    s.conv.resize(m * c_out, 0.0);
    for row in s.conv.chunks_exact_mut(c_out) {
        for (o, &b) in row.iter_mut().zip(bias) {
            *o = b;
        }
    }
    if conv.c_in == 1 {
        let w = &params[conv.weight.clone()];
        conv1_direct(input, rows, side, w, c_out, &mut s.conv);
    } else {
        im2col(input, rows, side, conv.c_in, &mut s.patches);
        matmul(
            &mut s.conv,
            &s.patches,
            &params[conv.weight.clone()],
            [m, conv.k(), c_out],
            false,
            false,
            true,
            false,
        );
    }
    pool(&s.conv, rows, side, conv.pooled(), c_out, pooled, argmax);
}

/// ReLU + 2x2 max pool of `conv` (`[rows, side, side, c_out]`) into
/// `pooled` (`[rows, ps, ps, c_out]`), each maximum's window position in
/// `argmax`.
fn pool(
    conv: &[f32],
    rows: usize,
    side: usize,
    ps: usize,
    c_out: usize,
    pooled: &mut [f32],
    argmax: &mut [u8],
) {
    for b in 0..rows {
        for py in 0..ps {
            for px in 0..ps {
                let at =
                    |dy: usize, dx: usize| ((b * side + 2 * py + dy) * side + 2 * px + dx) * c_out;
                let o = ((b * ps + py) * ps + px) * c_out;
                let cell = |dy, dx| &conv[at(dy, dx)..][..c_out];
                let (c0, c1, c2, c3) = (cell(0, 0), cell(0, 1), cell(1, 0), cell(1, 1));
                let out = &mut pooled[o..o + c_out];
                let arg = &mut argmax[o..o + c_out];
                // The first maximum in window order wins a tie, as a scan
                // with a strict `>` would pick it; branch-free pairs so
                // that the channel loop vectorises.
                for ci in 0..c_out {
                    let (a, b1, c, d) = (c0[ci], c1[ci], c2[ci], c3[ci]);
                    let (m01, i01) = if b1 > a { (b1, 1u8) } else { (a, 0u8) };
                    let (m23, i23) = if d > c { (d, 3u8) } else { (c, 2u8) };
                    let (m, i) = if m23 > m01 { (m23, i23) } else { (m01, i01) };
                    out[ci] = m.max(0.0);
                    arg[ci] = i;
                }
            }
        }
    }
}

impl EncoderLayout {
    /// Lays out `config`'s parameters in `layout` under `prefix`.
    pub fn new(config: &MapEncoderConfig, prefix: &str, layout: &mut Layout) -> Result<Self> {
        config.validate()?;
        let mut convs = Vec::new();
        if config.map_side != 0 {
            let c = config.channels;
            let mut side = config.map_side;
            for (i, (c_in, c_out)) in [(1, c[0]), (c[0], c[1]), (c[1], c[2])]
                .into_iter()
                .enumerate()
            {
                convs.push(ConvSlots {
                    weight: layout.add(format!("{prefix}.convs.{i}.weight"), 9 * c_in * c_out),
                    bias: layout.add(format!("{prefix}.convs.{i}.bias"), c_out),
                    c_in,
                    c_out,
                    side,
                });
                side /= 2;
            }
        }
        let mlp = MlpLayout::new(
            &MlpConfig {
                input: config.map_features() + config.state_dim,
                hidden: config.hidden.clone(),
                output: config.output,
                layer_norm: config.layer_norm,
                activation: Activation::Relu,
            },
            true,
            &format!("{prefix}.mlp"),
            layout,
        )?;
        Ok(Self {
            convs,
            mlp,
            map_side: config.map_side,
            state_dim: config.state_dim,
        })
    }

    /// Features per row.
    pub fn output(&self) -> usize {
        self.mlp.output()
    }

    fn map_features(&self) -> usize {
        self.convs
            .last()
            .map_or(0, |c| c.pooled() * c.pooled() * c.c_out)
    }

    /// Forward pass of `rows` observations: `maps` `[rows, side * side]`
    /// (0/1, row-major), `states` `[rows, state_dim]`. The features are
    /// [`EncoderTape::output`]. Wrong lengths are a shape error.
    pub fn forward(
        &self,
        params: &[f32],
        maps: &[f32],
        states: &[f32],
        rows: usize,
        tape: &mut EncoderTape,
    ) -> Result<()> {
        let cells = self.map_side * self.map_side;
        expect_len("encoder maps", maps.len(), rows * cells)?;
        expect_len("encoder states", states.len(), rows * self.state_dim)?;
        expect_at_least("encoder parameters", params.len(), self.mlp.params_end())?;
        tape.rows = rows;
        tape.maps.clear();
        tape.maps.extend_from_slice(&maps[..rows * cells]);
        let n_convs = self.convs.len();
        tape.pooled.resize_with(n_convs, Vec::new);
        tape.argmax.resize_with(n_convs, Vec::new);
        for (i, conv) in self.convs.iter().enumerate() {
            let len = rows * conv.pooled() * conv.pooled() * conv.c_out;
            tape.pooled[i].resize(len, 0.0);
            tape.argmax[i].resize(len, 0);
        }
        if n_convs > 0 {
            let per: Vec<usize> = self
                .convs
                .iter()
                .map(|c| c.pooled() * c.pooled() * c.c_out)
                .collect();
            let [p0, p1, p2] = &mut tape.pooled[..] else {
                unreachable!("three convolution stages")
            };
            let [a0, a1, a2] = &mut tape.argmax[..] else {
                unreachable!("three convolution stages")
            };
            let chunks: Vec<_> = tape
                .maps
                .chunks(CHUNK * cells)
                .zip(p0.chunks_mut(CHUNK * per[0]))
                .zip(p1.chunks_mut(CHUNK * per[1]))
                .zip(p2.chunks_mut(CHUNK * per[2]))
                .zip(a0.chunks_mut(CHUNK * per[0]))
                .zip(a1.chunks_mut(CHUNK * per[1]))
                .zip(a2.chunks_mut(CHUNK * per[2]))
                .collect();
            chunks
                .into_par_iter()
                .for_each(|((((((m, p0), p1), p2), a0), a1), a2)| {
                    SCRATCH.with_borrow_mut(|s| {
                        let r = m.len() / cells;
                        let c = &self.convs;
                        conv_stage(&c[0], params, m, r, s, p0, a0);
                        conv_stage(&c[1], params, p0, r, s, p1, a1);
                        conv_stage(&c[2], params, p1, r, s, p2, a2);
                    });
                });
        }
        let (mf, sd) = (self.map_features(), self.state_dim);
        let x = tape.mlp.input_mut(rows * (mf + sd));
        for (r, row) in x.chunks_exact_mut(mf + sd).enumerate() {
            if mf > 0 {
                row[..mf].copy_from_slice(&tape.pooled[n_convs - 1][r * mf..][..mf]);
            }
            row[mf..].copy_from_slice(&states[r * sd..][..sd]);
        }
        self.mlp.forward_in_place(params, rows, &mut tape.mlp)
    }

    /// Backward pass of the last forward pass in `tape` for the feature
    /// gradient `dy` (`[rows, output]`); parameter gradients are added
    /// into `grads`. The map needs no gradient; the state's is not kept.
    /// Wrong lengths, or a tape without a forward pass, are a shape error.
    pub fn backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        tape: &mut EncoderTape,
        dy: &[f32],
    ) -> Result<()> {
        let rows = tape.rows;
        expect_at_least("encoder gradients", grads.len(), self.mlp.params_end())?;
        expect_len(
            "encoder passes in the tape",
            tape.pooled.len(),
            self.convs.len(),
        )?;
        let mut dmlp = std::mem::take(&mut tape.dmlp_in);
        let want_dx = !self.convs.is_empty();
        let done = self.mlp.backward(
            params,
            Some(grads),
            &mut tape.mlp,
            dy,
            want_dx.then_some(&mut dmlp),
        );
        if done.is_ok() && want_dx {
            self.conv_backward(params, grads, tape, &dmlp, rows);
        }
        tape.dmlp_in = dmlp;
        done
    }

    fn conv_backward(
        &self,
        params: &[f32],
        grads: &mut [f32],
        tape: &mut EncoderTape,
        dmlp: &[f32],
        rows: usize,
    ) {
        let (mf, sd) = (self.map_features(), self.state_dim);
        let cells = self.map_side * self.map_side;
        // The conv parameters are contiguous: first weight to last bias.
        let start = self.convs[0].weight.start;
        let end = self.convs[2].bias.end;
        let span = end - start;
        let n_chunks = rows.div_ceil(CHUNK);
        let mut per_chunk = std::mem::take(&mut tape.conv_grads);
        per_chunk.clear();
        per_chunk.resize(n_chunks * span, 0.0);
        let view = &*tape;
        per_chunk
            .par_chunks_mut(span)
            .enumerate()
            .for_each(|(ci, g)| {
                SCRATCH.with_borrow_mut(|s| {
                    let r0 = ci * CHUNK;
                    let r = CHUNK.min(rows - r0);
                    // Gradient of the last stage's pooled output.
                    let mut dpooled: Vec<f32> = Vec::with_capacity(r * mf);
                    for row in r0..r0 + r {
                        dpooled.extend_from_slice(&dmlp[row * (mf + sd)..][..mf]);
                    }
                    for (i, conv) in self.convs.iter().enumerate().rev() {
                        let per = conv.pooled() * conv.pooled() * conv.c_out;
                        let pooled = &view.pooled[i][r0 * per..][..r * per];
                        let argmax = &view.argmax[i][r0 * per..][..r * per];
                        let input: &[f32] = if i == 0 {
                            &view.maps[r0 * cells..][..r * cells]
                        } else {
                            let prev = &self.convs[i - 1];
                            let per_in = conv.side * conv.side * prev.c_out;
                            &view.pooled[i - 1][r0 * per_in..][..r * per_in]
                        };
                        let dinput = stage_backward(
                            conv,
                            params,
                            g,
                            start,
                            input,
                            pooled,
                            argmax,
                            &dpooled,
                            r,
                            s,
                            i > 0,
                        );
                        dpooled.clear();
                        dpooled.extend_from_slice(dinput);
                    }
                })
            });
        for chunk in per_chunk.chunks_exact(span) {
            for (d, &v) in grads[start..end].iter_mut().zip(chunk) {
                *d += v;
            }
        }
        tape.conv_grads = per_chunk;
    }
}

/// One stage's backward pass for `r` samples: gradients into `g` (the
/// conv parameters' span starting at `start`); returns the input gradient
/// (empty when `want_dinput` is false).
#[allow(clippy::too_many_arguments)]
fn stage_backward<'s>(
    conv: &ConvSlots,
    params: &[f32],
    g: &mut [f32],
    start: usize,
    input: &[f32],
    pooled: &[f32],
    argmax: &[u8],
    dpooled: &[f32],
    r: usize,
    s: &'s mut Scratch,
    want_dinput: bool,
) -> &'s [f32] {
    let (side, c_out) = (conv.side, conv.c_out);
    let ps = conv.pooled();
    let m = r * side * side;
    // Route each pooled gradient to its winning cell, through the ReLU.
    s.conv.clear();
    s.conv.resize(m * c_out, 0.0);
    for b in 0..r {
        for py in 0..ps {
            for px in 0..ps {
                let o = ((b * ps + py) * ps + px) * c_out;
                for ci in 0..c_out {
                    if pooled[o + ci] > 0.0 {
                        let j = usize::from(argmax[o + ci]);
                        let (dy, dx) = (j / 2, j % 2);
                        let cell = ((b * side + 2 * py + dy) * side + 2 * px + dx) * c_out;
                        s.conv[cell + ci] = dpooled[o + ci];
                    }
                }
            }
        }
    }
    let w = conv.weight.start - start..conv.weight.end - start;
    if conv.c_in == 1 {
        conv1_weight_grad(input, r, side, &s.conv, c_out, &mut g[w]);
    } else {
        im2col(input, r, side, conv.c_in, &mut s.patches);
        matmul(
            &mut g[w],
            &s.patches,
            &s.conv,
            [conv.k(), m, c_out],
            true,
            false,
            true,
            false,
        );
    }
    let db = &mut g[conv.bias.start - start..conv.bias.end - start];
    for row in s.conv.chunks_exact(c_out) {
        for (d, &v) in db.iter_mut().zip(row) {
            *d += v;
        }
    }
    if !want_dinput {
        return &[];
    }
    // Reuse `patches` for the patch gradients.
    let mut dpatches = std::mem::take(&mut s.patches);
    matmul(
        &mut dpatches,
        &s.conv,
        &params[conv.weight.clone()],
        [m, c_out, conv.k()],
        false,
        true,
        false,
        false,
    );
    col2im(&dpatches, r, side, conv.c_in, &mut s.dinput);
    s.patches = dpatches;
    &s.dinput
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first convolution's weight gradient for a specialised width
    /// equals the run-time-width scatter bit for bit.
    #[test]
    fn fixed_width_first_weight_gradient_equals_the_generic_one() {
        let (rows, side) = (2, 7);
        let cells = side * side;
        let input: Vec<f32> = (0..rows * cells)
            .map(|i| f32::from(u8::from(i % 3 == 0 || i % 7 == 1)))
            .collect();
        for c in [8, 16, 32] {
            let dconv: Vec<f32> = (0..rows * cells * c)
                .map(|i| (i as f32 * 0.37).sin())
                .collect();
            let mut got = vec![0.5f32; 9 * c];
            conv1_weight_grad(&input, rows, side, &dconv, c, &mut got);
            let mut want = vec![0.5f32; 9 * c];
            conv1_weight_grad_any(&input, rows, side, &dconv, c, &mut want);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "c = {c}"
            );
        }
    }

    /// The fixed-width im2col writes what the run-time-width one writes,
    /// padding included, for each specialised width (two samples, an odd
    /// side), and the dispatcher picks it.
    #[test]
    fn fixed_width_im2col_equals_the_generic_one() {
        let (rows, side) = (2, 7);
        for c in [8, 16, 32] {
            let input: Vec<f32> = (0..rows * side * side * c)
                .map(|i| i as f32 * 0.25 - 3.0)
                .collect();
            let len = rows * side * side * 9 * c;
            let mut want = vec![f32::NAN; len];
            im2col_any(&input, rows, side, c, &mut want);
            let mut got = vec![f32::NAN; len];
            match c {
                8 => im2col_fixed::<8>(&input, rows, side, &mut got),
                16 => im2col_fixed::<16>(&input, rows, side, &mut got),
                _ => im2col_fixed::<32>(&input, rows, side, &mut got),
            }
            assert_eq!(got, want, "c = {c}");
            let mut dispatched = vec![f32::NAN; len];
            im2col(&input, rows, side, c, &mut dispatched);
            assert_eq!(dispatched, want, "dispatched, c = {c}");
            // Padding taps are zeros: pixel (0, 0)'s first tap.
            assert!(want[..c].iter().all(|&v| v == 0.0));
        }
    }

    /// The first convolution gathered (dense maps) equals the scattered
    /// one bit for bit, for every specialised width and a generic one, on
    /// dense maps with some zeros and on a sparse 0/1 map.
    #[test]
    fn gathered_first_convolution_equals_the_scattered_one() {
        let side = 7;
        let cells = side * side;
        let mut seed = 12345u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32
        };
        for c_out in [8, 16, 32, 5] {
            let w: Vec<f32> = (0..9 * c_out).map(|_| next() - 0.5).collect();
            let bias: Vec<f32> = (0..c_out).map(|_| next() - 0.5).collect();
            let dense: Vec<f32> = (0..cells)
                .map(|_| {
                    let v = next();
                    if v < 0.1 { 0.0 } else { v }
                })
                .collect();
            let sparse: Vec<f32> = (0..cells)
                .map(|_| f32::from(u8::from(next() < 0.15)))
                .collect();
            let input = [dense, sparse].concat();
            let start: Vec<f32> = (0..2 * cells).flat_map(|_| bias.clone()).collect();
            let mut got = start.clone();
            conv1_direct(&input, 2, side, &w, c_out, &mut got);
            let mut want = start;
            conv1_scatter_any(&input, 2, side, &w, c_out, &mut want);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "c_out {c_out}"
            );
        }
    }
}
