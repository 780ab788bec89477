//! Parameters between burn modules and the flat layouts.

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Tensor, TensorData};

use super::decoder::MapDecoderLayout;
use super::encoder::{ConvSlots, EncoderLayout};
use super::mlp::{LinearSlots, MlpLayout, NormLinearLayout, NormSlots};
use crate::{Error, MapDecoder, MapEncoder, Mlp, Result};

/// A parameter's values on the host.
pub(super) fn values<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().into_data().try_to_vec::<f32>().unwrap_or_default()
}

fn replace<const D: usize>(p: Param<Tensor<D>>, v: Vec<f32>) -> Param<Tensor<D>> {
    p.map(|t| {
        let dims = t.shape().dims::<D>();
        let device = t.device();
        let grad = t.is_require_grad();
        Tensor::<D>::from_data(TensorData::new(v, dims), &device).set_require_grad(grad)
    })
}

fn check(what: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{what}: the burn module has {got} values where the layout has {expected}"
        )))
    }
}

/// Copies a bias into `out[range]` (zeros for a layer without one).
fn bias_from(
    what: &str,
    b: Option<&Param<Tensor<1>>>,
    range: &std::ops::Range<usize>,
    out: &mut [f32],
) -> Result<()> {
    match b {
        Some(b) => {
            let b = values(b);
            check(what, b.len(), range.len())?;
            out[range.clone()].copy_from_slice(&b);
        }
        None => out[range.clone()].fill(0.0),
    }
    Ok(())
}

fn linear_from(l: &Linear, s: &LinearSlots, out: &mut [f32]) -> Result<()> {
    let w = values(&l.weight);
    check("linear weight", w.len(), s.weight.len())?;
    out[s.weight.clone()].copy_from_slice(&w);
    bias_from("linear bias", l.bias.as_ref(), &s.bias, out)
}

fn linear_to(mut l: Linear, s: &LinearSlots, params: &[f32]) -> Linear {
    l.weight = replace(l.weight, params[s.weight.clone()].to_vec());
    l.bias = l.bias.map(|b| replace(b, params[s.bias.clone()].to_vec()));
    l
}

/// Copies `mlp`'s parameters into `out` at `layout`'s places.
pub fn mlp_from_burn(mlp: &Mlp, layout: &MlpLayout, out: &mut [f32]) -> Result<()> {
    check("MLP layers", mlp.layers.len(), layout.layers.len())?;
    check("MLP LayerNorms", mlp.norms.len(), layout.norms.len())?;
    for (l, s) in mlp.layers.iter().zip(&layout.layers) {
        linear_from(l, s, out)?;
    }
    for (n, s) in mlp.norms.iter().zip(&layout.norms) {
        norm_from(n, s, out)?;
    }
    Ok(())
}

fn norm_from(n: &LayerNorm, s: &NormSlots, out: &mut [f32]) -> Result<()> {
    let gamma = values(&n.gamma);
    check("LayerNorm scale", gamma.len(), s.width)?;
    out[s.gamma.clone()].copy_from_slice(&gamma);
    bias_from("LayerNorm shift", n.beta.as_ref(), &s.beta, out)
}

fn norm_to(mut n: LayerNorm, s: &NormSlots, params: &[f32]) -> LayerNorm {
    n.gamma = replace(n.gamma, params[s.gamma.clone()].to_vec());
    n.beta = n.beta.map(|b| replace(b, params[s.beta.clone()].to_vec()));
    n
}

/// Copies a linear layer and its LayerNorm into `out` at `layout`'s
/// places (a layer without a bias for a layout without one).
pub fn norm_linear_from_burn(
    linear: &Linear,
    norm: &LayerNorm,
    layout: &NormLinearLayout,
    out: &mut [f32],
) -> Result<()> {
    check(
        "linear bias",
        linear.bias.as_ref().map_or(0, |b| values(b).len()),
        layout.lin.bias.len(),
    )?;
    linear_from(linear, &layout.lin, out)?;
    norm_from(norm, &layout.norm, out)
}

/// The linear layer and its LayerNorm with their parameters replaced by
/// those in `params`.
pub fn norm_linear_to_burn(
    linear: Linear,
    norm: LayerNorm,
    layout: &NormLinearLayout,
    params: &[f32],
) -> (Linear, LayerNorm) {
    (
        linear_to(linear, &layout.lin, params),
        norm_to(norm, &layout.norm, params),
    )
}

/// `mlp` with its parameters replaced by those in `params`.
pub fn mlp_to_burn(mut mlp: Mlp, layout: &MlpLayout, params: &[f32]) -> Mlp {
    mlp.layers = mlp
        .layers
        .into_iter()
        .zip(&layout.layers)
        .map(|(l, s)| linear_to(l, s, params))
        .collect();
    mlp.norms = mlp
        .norms
        .into_iter()
        .zip(&layout.norms)
        .map(|(n, s)| norm_to(n, s, params))
        .collect();
    mlp
}

/// burn `[c_out, c_in, 3, 3]` index of the flat `[(ky * 3 + kx) * c_in + ci, co]`.
fn conv_index(s: &ConvSlots, row: usize, co: usize) -> usize {
    let (kk, ci) = (row / s.c_in, row % s.c_in);
    ((co * s.c_in + ci) * 3 + kk / 3) * 3 + kk % 3
}

fn conv_from(c: &Conv2d, s: &ConvSlots, out: &mut [f32]) -> Result<()> {
    let w = values(&c.weight);
    check("convolution weight", w.len(), s.weight.len())?;
    let flat = &mut out[s.weight.clone()];
    for row in 0..9 * s.c_in {
        for co in 0..s.c_out {
            flat[row * s.c_out + co] = w[conv_index(s, row, co)];
        }
    }
    bias_from("convolution bias", c.bias.as_ref(), &s.bias, out)
}

fn conv_to(mut c: Conv2d, s: &ConvSlots, params: &[f32]) -> Conv2d {
    let flat = &params[s.weight.clone()];
    let mut w = vec![0.0; flat.len()];
    for row in 0..9 * s.c_in {
        for co in 0..s.c_out {
            w[conv_index(s, row, co)] = flat[row * s.c_out + co];
        }
    }
    c.weight = replace(c.weight, w);
    c.bias = c.bias.map(|b| replace(b, params[s.bias.clone()].to_vec()));
    c
}

/// Row of the first MLP layer in burn's order (`[c, y, x]` flattened map
/// features, then the state) for the flat layout's row (`[y, x, c]`).
fn burn_row(layout: &EncoderLayout, row: usize) -> usize {
    let Some(last) = layout.convs.last() else {
        return row;
    };
    let (side, c) = (last.pooled(), last.c_out);
    let features = side * side * c;
    if row >= features {
        return row;
    }
    let (yx, ci) = (row / c, row % c);
    ci * side * side + yx
}

/// Copies `encoder`'s parameters into `out` at `layout`'s places.
pub fn encoder_from_burn(
    encoder: &MapEncoder,
    layout: &EncoderLayout,
    out: &mut [f32],
) -> Result<()> {
    check("convolutions", encoder.convs.len(), layout.convs.len())?;
    for (c, s) in encoder.convs.iter().zip(&layout.convs) {
        conv_from(c, s, out)?;
    }
    mlp_from_burn(&encoder.mlp, &layout.mlp, out)?;
    // The first layer's rows come in burn's flatten order: permute.
    if let Some(first) = layout.mlp.layers.first() {
        let w = values(&encoder.mlp.layers[0].weight);
        let flat = &mut out[first.weight.clone()];
        for row in 0..first.fan_in {
            let src = burn_row(layout, row);
            flat[row * first.fan_out..][..first.fan_out]
                .copy_from_slice(&w[src * first.fan_out..][..first.fan_out]);
        }
    }
    Ok(())
}

/// `encoder` with its parameters replaced by those in `params`.
pub fn encoder_to_burn(
    mut encoder: MapEncoder,
    layout: &EncoderLayout,
    params: &[f32],
) -> MapEncoder {
    encoder.convs = encoder
        .convs
        .into_iter()
        .zip(&layout.convs)
        .map(|(c, s)| conv_to(c, s, params))
        .collect();
    let mut mlp = mlp_to_burn(encoder.mlp, &layout.mlp, params);
    if let Some(first) = layout.mlp.layers.first() {
        let flat = &params[first.weight.clone()];
        let mut w = vec![0.0; flat.len()];
        for row in 0..first.fan_in {
            let dst = burn_row(layout, row);
            w[dst * first.fan_out..][..first.fan_out]
                .copy_from_slice(&flat[row * first.fan_out..][..first.fan_out]);
        }
        mlp.layers[0].weight = replace(mlp.layers[0].weight.clone(), w);
    }
    encoder.mlp = mlp;
    encoder
}

/// Copies `decoder`'s parameters into `out` at `layout`'s places (burn's
/// transposed-convolution weights `[c_in, c_out, k, k]` are the flat
/// layout's order already). A decoder of other sizes is refused.
pub fn map_decoder_from_burn(
    decoder: &MapDecoder,
    layout: &MapDecoderLayout,
    out: &mut [f32],
) -> Result<()> {
    check("map decoder side", decoder.map_side, layout.side())?;
    linear_from(&decoder.dense, &layout.dense, out)?;
    norm_from(&decoder.norm, &layout.norm, out)?;
    check(
        "map decoder transposed convolutions",
        decoder.deconvs.len(),
        layout.deconvs.len(),
    )?;
    for (d, s) in decoder.deconvs.iter().zip(&layout.deconvs) {
        let w = values(&d.weight);
        check("transposed convolution weight", w.len(), s.weight.len())?;
        out[s.weight.clone()].copy_from_slice(&w);
        bias_from("transposed convolution bias", d.bias.as_ref(), &s.bias, out)?;
    }
    Ok(())
}

/// `decoder` with its parameters replaced by those in `params`.
pub fn map_decoder_to_burn(
    mut decoder: MapDecoder,
    layout: &MapDecoderLayout,
    params: &[f32],
) -> MapDecoder {
    decoder.dense = linear_to(decoder.dense, &layout.dense, params);
    decoder.norm = norm_to(decoder.norm, &layout.norm, params);
    decoder.deconvs = decoder
        .deconvs
        .into_iter()
        .zip(&layout.deconvs)
        .map(|(mut d, s)| {
            d.weight = replace(d.weight, params[s.weight.clone()].to_vec());
            d.bias = d.bias.map(|b| replace(b, params[s.bias.clone()].to_vec()));
            d
        })
        .collect();
    decoder
}
