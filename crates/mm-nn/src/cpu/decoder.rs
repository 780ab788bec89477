//! The forward pass of [`MapDecoder`](crate::MapDecoder) on flat buffers.
//!
//! A transposed convolution is a product and a scatter: `cols = W^T x`
//! gives, for every input cell, its contribution to each output channel at
//! each of the `k x k` kernel offsets, and `col2im` adds them onto the
//! output grid at `stride * y - padding + ky`. Activations are kept
//! channel-major across a chunk of rows (`[c, rows, h, w]`) so each layer is
//! one product per chunk; chunks run in parallel on rayon's threads and
//! write disjoint output rows, so results do not depend on the thread count.

use rayon::prelude::*;

use super::convert::values;
use super::expect_len;
use super::gemm::matmul;
use crate::decoder::DECONV_KERNEL;
use crate::{MapDecoder, Result};

/// Rows decoded together: each chunk's columns (`c1 * 16` x `rows * b * b`)
/// stay in cache.
const CHUNK: usize = 8;

/// One 4x4 stride-2 padding-1 transposed convolution.
#[derive(Debug, Clone)]
struct Deconv {
    /// `[c_in, c_out * k * k]` (burn's `[c_in, c_out, k, k]`).
    w: Vec<f32>,
    b: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

impl Deconv {
    /// `x` `[c_in, rows, side, side]` -> `out` `[c_out, rows, 2 side, 2
    /// side]`; `cols` is scratch.
    fn forward(
        &self,
        x: &[f32],
        rows: usize,
        side: usize,
        cols: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) {
        let k = DECONV_KERNEL;
        let (p_in, o_side) = (rows * side * side, 2 * side);
        let m = self.c_out * k * k;
        cols.resize(m * p_in, 0.0);
        matmul(
            cols,
            &self.w,
            x,
            [m, self.c_in, p_in],
            true,
            false,
            false,
            false,
        );
        let plane = rows * o_side * o_side;
        out.clear();
        for &b in &self.b {
            out.extend(std::iter::repeat_n(b, plane));
        }
        for co in 0..self.c_out {
            let dst = &mut out[co * plane..(co + 1) * plane];
            for ky in 0..k {
                for kx in 0..k {
                    let src = &cols[((co * k + ky) * k + kx) * p_in..][..p_in];
                    for r in 0..rows {
                        let src = &src[r * side * side..][..side * side];
                        let dst = &mut dst[r * o_side * o_side..][..o_side * o_side];
                        for y in 0..side {
                            // oy = 2 y - 1 + ky, inside [0, 2 side).
                            let Some(oy) = (2 * y + ky).checked_sub(1).filter(|&v| v < o_side)
                            else {
                                continue;
                            };
                            let srow = &src[y * side..][..side];
                            let drow = &mut dst[oy * o_side..][..o_side];
                            for (x, &v) in srow.iter().enumerate() {
                                if let Some(ox) =
                                    (2 * x + kx).checked_sub(1).filter(|&v| v < o_side)
                                {
                                    drow[ox] += v;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Scratch of one chunk.
#[derive(Debug, Default)]
struct Buffers {
    x: Vec<f32>,
    mid: Vec<f32>,
    top: Vec<f32>,
    cols: Vec<f32>,
}

thread_local! {
    static BUFFERS: std::cell::RefCell<Buffers> = std::cell::RefCell::default();
    static DENSE: std::cell::RefCell<Vec<f32>> = std::cell::RefCell::default();
}

/// [`MapDecoder`](crate::MapDecoder)'s parameters, copied out, and its
/// forward pass.
#[derive(Debug, Clone)]
pub struct MapDecoderCpu {
    dense_w: Vec<f32>,
    dense_b: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    deconvs: [Deconv; 2],
    input: usize,
    side: usize,
    base: usize,
    crop: usize,
}

impl MapDecoderCpu {
    /// A copy of `decoder`'s parameters.
    pub fn from_burn(decoder: &MapDecoder) -> Result<Self> {
        let [input, _] = decoder.dense.weight.val().dims();
        let deconv = |i: usize| -> Result<Deconv> {
            let d = decoder.deconvs.get(i).ok_or_else(|| {
                crate::Error::Config(format!("map decoder: transposed convolution {i} missing"))
            })?;
            let [c_in, c_out, kh, kw] = d.weight.val().dims();
            if [kh, kw] != [DECONV_KERNEL; 2] || d.stride != [2, 2] || d.padding != [1, 1] {
                return Err(crate::Error::Config(format!(
                    "map decoder: transposed convolution {i} is not 4x4, stride 2, padding 1"
                )));
            }
            Ok(Deconv {
                w: values(&d.weight),
                b: d.bias.as_ref().map_or_else(|| vec![0.0; c_out], values),
                c_in,
                c_out,
            })
        };
        let gamma = values(&decoder.norm.gamma);
        Ok(Self {
            dense_w: values(&decoder.dense.weight),
            dense_b: decoder
                .dense
                .bias
                .as_ref()
                .map_or_else(|| vec![0.0; gamma.len()], values),
            beta: decoder
                .norm
                .beta
                .as_ref()
                .map_or_else(|| vec![0.0; gamma.len()], values),
            gamma,
            deconvs: [deconv(0)?, deconv(1)?],
            input,
            side: decoder.map_side,
            base: decoder.base_side,
            crop: decoder.crop,
        })
    }

    /// Features in.
    pub fn input(&self) -> usize {
        self.input
    }

    /// Logits `[rows, side * side]` of features `[rows, input]` into `out`
    /// (wrong lengths are a shape error).
    pub fn forward(&self, features: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        expect_len("map decoder features", features.len(), rows * self.input)?;
        let (b, s) = (self.base, self.side);
        let grid = self.gamma.len();
        // Dense layer, LayerNorm and SiLU over all rows at once (into this
        // thread's buffer, given back at the end: no allocation once warm).
        let mut dense = DENSE.with_borrow_mut(std::mem::take);
        dense.clear();
        for _ in 0..rows {
            dense.extend_from_slice(&self.dense_b);
        }
        matmul(
            &mut dense,
            features,
            &self.dense_w,
            [rows, self.input, grid],
            false,
            false,
            true,
            false,
        );
        for row in dense.chunks_exact_mut(grid) {
            let mean = row.iter().sum::<f32>() / grid as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / grid as f32;
            let inv = 1.0 / (var + 1e-5).sqrt();
            for ((v, g), be) in row.iter_mut().zip(&self.gamma).zip(&self.beta) {
                let y = (*v - mean) * inv * g + be;
                *v = y / (1.0 + (-y).exp());
            }
        }
        out.resize(rows * s * s, 0.0);
        let c0 = self.deconvs[0].c_in;
        dense
            .par_chunks(CHUNK * grid)
            .zip(out.par_chunks_mut(CHUNK * s * s))
            .for_each(|(dense, out)| {
                BUFFERS.with_borrow_mut(|buf| {
                    let r = dense.len() / grid;
                    // [r, c0, b, b] -> [c0, r, b, b].
                    buf.x.resize(grid * r, 0.0);
                    let plane = b * b;
                    for (row, src) in dense.chunks_exact(grid).enumerate() {
                        for c in 0..c0 {
                            buf.x[(c * r + row) * plane..][..plane]
                                .copy_from_slice(&src[c * plane..][..plane]);
                        }
                    }
                    let [d0, d1] = &self.deconvs;
                    d0.forward(&buf.x, r, b, &mut buf.cols, &mut buf.mid);
                    for v in &mut buf.mid {
                        *v /= 1.0 + (-*v).exp();
                    }
                    d1.forward(&buf.mid, r, 2 * b, &mut buf.cols, &mut buf.top);
                    // [1, r, 4b, 4b] -> crop -> [r, s, s].
                    let (t, o) = (4 * b, self.crop);
                    for (row, dst) in out.chunks_exact_mut(s * s).enumerate() {
                        for y in 0..s {
                            dst[y * s..][..s]
                                .copy_from_slice(&buf.top[(row * t + y + o) * t + o..][..s]);
                        }
                    }
                });
            });
        DENSE.with_borrow_mut(|d| *d = dense);
        Ok(())
    }
}
