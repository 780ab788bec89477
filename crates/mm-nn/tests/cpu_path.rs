//! The dedicated CPU path against burn's autodiff on the same parameters:
//! outputs, parameter and input gradients, and Adam steps.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Gradients, Tensor, TensorData};
use mm_nn::cpu::{
    Adam, EncoderLayout, EncoderTape, Layout, MapDecoderCpu, MapDecoderLayout, MapDecoderTape,
    MlpLayout, MlpTape, encoder_from_burn, encoder_to_burn, map_decoder_from_burn,
    map_decoder_to_burn, mlp_from_burn, mlp_to_burn,
};
use mm_nn::{
    Activation, ClipNorm, LrSchedule, MapDecoder, MapDecoderConfig, MapEncoder, MapEncoderConfig,
    Mlp, MlpConfig, Optimizer, OptimizerConfig, burn, flat_params, init_params,
};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

fn encoder_config(map_side: usize) -> MapEncoderConfig {
    MapEncoderConfig {
        map_side,
        channels: [4, 6, 5],
        state_dim: 7,
        hidden: vec![9],
        output: 8,
        layer_norm: false,
    }
}

/// Maps with rooms: blocks of occupied cells, so that pooling windows
/// hold ties (all-free and all-occupied patches) as real maps do.
fn maps(rows: usize, side: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut m = vec![0.0f32; rows * side * side];
    for r in 0..rows * usize::from(side > 0) {
        for _ in 0..4 {
            let (y0, x0) = (rng.random_range(0..side), rng.random_range(0..side));
            let (h, w) = (rng.random_range(1..8), rng.random_range(1..8));
            for y in y0..(y0 + h).min(side) {
                for x in x0..(x0 + w).min(side) {
                    m[(r * side + y) * side + x] = 1.0;
                }
            }
        }
    }
    m
}

fn uniform(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

fn tensor(v: &[f32], cols: usize, device: &burn::tensor::Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len() / cols, cols]), device)
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// `module` with every parameter replaced by its gradient in `grads`.
fn gradient_module<M: Module>(module: M, grads: &Gradients) -> M {
    struct G<'a>(&'a Gradients);
    impl ModuleMapper for G<'_> {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let grads = self.0;
            param.map(|t| {
                let dims = t.shape().dims::<D>();
                let device = t.device();
                let g = t
                    .grad(grads)
                    .map(to_vec)
                    .unwrap_or_else(|| vec![0.0; dims.iter().product()]);
                Tensor::from_data(TensorData::new(g, dims), &device)
            })
        }
    }
    module.map(&mut G(grads))
}

fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * scale,
            "{what}[{i}]: {g} vs {w} (scale {scale})"
        );
    }
}

#[test]
fn encoder_forward_and_gradients_match_burn() {
    // Observed maps (0/1: the first convolution skips empty cells) and
    // decoded ones (occupancy probabilities, every cell non-zero: im2col
    // and a product).
    for (side, decoded) in [(30, false), (12, false), (0, false), (30, true), (12, true)] {
        let device = mm_nn::train_device();
        let cfg = encoder_config(side);
        let mut rng = ChaCha8Rng::seed_from_u64(3 + side as u64);
        let enc: MapEncoder = init_params(cfg.init(&device).expect("config"), &mut rng);
        // 19 rows: two full chunks of 8 and a partial one.
        let rows = 19;
        let mut m = maps(rows, side, &mut rng);
        if decoded {
            for v in &mut m {
                *v = 0.02 + 0.9 * *v + rng.random_range(0.0f32..0.05);
            }
        }
        let s = uniform(rows * cfg.state_dim, &mut rng);
        let dy = uniform(rows * cfg.output, &mut rng);

        let out = enc.forward(
            tensor(&m, (side * side).max(1), &device),
            tensor(&s, cfg.state_dim, &device),
        );
        let want_out = to_vec(out.clone());
        let loss = (out * tensor(&dy, cfg.output, &device)).sum();
        let grads = loss.backward();

        let mut layout = Layout::default();
        let lay = EncoderLayout::new(&cfg, "encoder", &mut layout).expect("layout");
        let mut params = vec![0.0; layout.len];
        encoder_from_burn(&enc, &lay, &mut params).expect("from burn");
        let mut tape = EncoderTape::default();
        let maps_in = if side == 0 { Vec::new() } else { m.clone() };
        lay.forward(&params, &maps_in, &s, rows, &mut tape)
            .expect("forward");
        assert_close("features", tape.output(), &want_out, 1e-5);

        let mut cpu_grads = vec![0.0; layout.len];
        lay.backward(&params, &mut cpu_grads, &mut tape, &dy)
            .expect("backward");
        let mut burn_grads = vec![0.0; layout.len];
        encoder_from_burn(&gradient_module(enc.clone(), &grads), &lay, &mut burn_grads)
            .expect("gradients");
        for slot in &layout.slots {
            assert_close(
                &format!("side {side}, decoded {decoded}: gradient of {}", slot.name),
                &cpu_grads[slot.range.clone()],
                &burn_grads[slot.range.clone()],
                1e-4,
            );
        }

        // The round trip leaves burn's parameters as they were.
        let back = encoder_to_burn(enc.clone(), &lay, &params);
        assert_eq!(flat_params(&back), flat_params(&enc), "round trip");
    }
}

#[test]
fn map_decoder_forward_matches_burn() {
    // 30 crops one cell a side of 32; 28 fills 28 exactly; 13 crops 16 to
    // 13 (one cell on top and left, two at the bottom and right).
    for side in [30, 28, 13] {
        let device = mm_nn::device();
        let cfg = MapDecoderConfig {
            input: 11,
            map_side: side,
            channels: [5, 3],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(40 + side as u64);
        let dec: MapDecoder = init_params(cfg.init(&device).expect("config"), &mut rng);
        // Biases and LayerNorm parameters away from 0 and 1, so that a
        // misplaced one shows.
        let dec = dec.map(&mut Perturb(&mut rng));
        // 19 rows: two full chunks of 8 and a partial one.
        let rows = 19;
        let x = uniform(rows * cfg.input, &mut rng);
        let want = to_vec(dec.forward(tensor(&x, cfg.input, &device)));
        assert_eq!(want.len(), rows * side * side);
        let cpu = MapDecoderCpu::from_burn(&dec).expect("from burn");
        let mut got = Vec::new();
        cpu.forward(&x, rows, &mut got).expect("forward");
        assert_close(&format!("side {side}: logits"), &got, &want, 1e-5);
        assert!(cpu.forward(&x[1..], rows, &mut got).is_err(), "short input");
    }
}

/// The training layout of the transposed-convolution decoder: logits,
/// every parameter's gradient and the features' gradient equal burn's
/// autodiff, over sides that crop differently and a row count that leaves
/// a partial chunk; the round trip leaves burn's parameters as they were.
#[test]
fn map_decoder_training_pass_matches_burn() {
    for side in [30, 28, 13] {
        let device = mm_nn::train_device();
        let cfg = MapDecoderConfig {
            input: 11,
            map_side: side,
            channels: [5, 3],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(60 + side as u64);
        let dec: MapDecoder = init_params(cfg.init(&device).expect("config"), &mut rng);
        let dec = dec.map(&mut Perturb(&mut rng));
        // 37 rows: two full chunks of 16 and a partial one.
        let rows = 37;
        let x = uniform(rows * cfg.input, &mut rng);
        let dy = uniform(rows * side * side, &mut rng);
        let xt = tensor(&x, cfg.input, &device).require_grad();
        let out = dec.forward(xt.clone());
        let want_out = to_vec(out.clone());
        let grads = (out * tensor(&dy, side * side, &device)).sum().backward();
        let want_dx = xt.grad(&grads).map(to_vec).unwrap_or_default();

        let mut layout = Layout::default();
        let lay = MapDecoderLayout::new(&cfg, "map_conv", &mut layout).expect("layout");
        assert_eq!(
            (lay.input(), lay.side(), lay.output()),
            (11, side, side * side)
        );
        let mut params = vec![0.0; layout.len];
        map_decoder_from_burn(&dec, &lay, &mut params).expect("from burn");
        let mut tape = MapDecoderTape::default();
        lay.forward(&params, &x, rows, &mut tape).expect("forward");
        assert_close(
            &format!("side {side}: logits"),
            tape.output(),
            &want_out,
            1e-5,
        );
        let mut g = vec![0.0; layout.len];
        let mut dx = Vec::new();
        lay.backward(&params, &mut g, &mut tape, &dy, &mut dx)
            .expect("backward");
        assert_close(
            &format!("side {side}: features' gradient"),
            &dx,
            &want_dx,
            1e-4,
        );
        let mut want_g = vec![0.0; layout.len];
        map_decoder_from_burn(&gradient_module(dec.clone(), &grads), &lay, &mut want_g)
            .expect("gradients");
        for slot in &layout.slots {
            assert_close(
                &format!("side {side}: gradient of {}", slot.name),
                &g[slot.range.clone()],
                &want_g[slot.range.clone()],
                1e-4,
            );
        }
        let back = map_decoder_to_burn(dec.clone(), &lay, &params);
        assert_eq!(flat_params(&back), flat_params(&dec), "round trip");

        // Bad lengths are shape errors; a decoder of another size is refused.
        assert!(lay.forward(&params, &x[1..], rows, &mut tape).is_err());
        assert!(
            lay.backward(&params, &mut g, &mut tape, &dy[1..], &mut dx)
                .is_err()
        );
        let other = MapDecoderConfig {
            map_side: side + 1,
            ..cfg.clone()
        };
        let mut other_layout = Layout::default();
        let other_lay =
            MapDecoderLayout::new(&other, "map_conv", &mut other_layout).expect("layout");
        let mut out = vec![0.0; other_layout.len];
        assert!(map_decoder_from_burn(&dec, &other_lay, &mut out).is_err());
    }
}

/// Adds noise in `[-0.5, 0.5]` to every parameter (still tracked by
/// autodiff when it was).
struct Perturb<'a>(&'a mut ChaCha8Rng);

impl ModuleMapper for Perturb<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let rng = &mut *self.0;
        param.map(|t| {
            let dims = t.shape().dims::<D>();
            let device = t.device();
            let grad = t.is_require_grad();
            let v: Vec<f32> = to_vec(t)
                .into_iter()
                .map(|v| v + rng.random_range(-0.5f32..0.5))
                .collect();
            Tensor::from_data(TensorData::new(v, dims), &device).set_require_grad(grad)
        })
    }
}

#[test]
fn map_decoder_sizes_are_checked() {
    let device = mm_nn::device();
    let ok = MapDecoderConfig {
        input: 8,
        map_side: 30,
        channels: [4, 4],
    };
    assert_eq!((ok.base_side(), ok.crop()), (8, 1));
    for bad in [
        MapDecoderConfig {
            input: 0,
            ..ok.clone()
        },
        MapDecoderConfig {
            map_side: 3,
            ..ok.clone()
        },
        MapDecoderConfig {
            channels: [4, 0],
            ..ok.clone()
        },
    ] {
        let err = bad.init(&device).expect_err("bad sizes").to_string();
        assert!(err.contains("map decoder"), "{err}");
    }
}

#[test]
fn mlp_forward_and_gradients_match_burn_for_each_activation() {
    for activation in [Activation::Relu, Activation::Silu, Activation::Tanh] {
        let device = mm_nn::train_device();
        let cfg = MlpConfig {
            activation,
            ..MlpConfig::new(6, &[10, 7], 3)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mlp: Mlp = init_params(cfg.init(&device), &mut rng);
        let rows = 13;
        let x = uniform(rows * 6, &mut rng);
        let dy = uniform(rows * 3, &mut rng);
        let xt = tensor(&x, 6, &device).require_grad();
        let out = mlp.forward(xt.clone());
        let want_out = to_vec(out.clone());
        let grads = (out * tensor(&dy, 3, &device)).sum().backward();
        let want_dx = xt.grad(&grads).map(to_vec).unwrap_or_default();

        let mut layout = Layout::default();
        let lay = MlpLayout::new(&cfg, false, "mlp", &mut layout).expect("layout");
        let mut params = vec![0.0; layout.len];
        mlp_from_burn(&mlp, &lay, &mut params).expect("from burn");
        let mut tape = MlpTape::default();
        lay.forward(&params, &x, rows, &mut tape).expect("forward");
        assert_close("mlp output", tape.output(), &want_out, 1e-5);
        let mut g = vec![0.0; layout.len];
        let mut dx = Vec::new();
        lay.backward(&params, Some(&mut g), &mut tape, &dy, Some(&mut dx))
            .expect("backward");
        assert_close("mlp input gradient", &dx, &want_dx, 1e-5);
        let mut want_g = vec![0.0; layout.len];
        mlp_from_burn(&gradient_module(mlp.clone(), &grads), &lay, &mut want_g).expect("grads");
        assert_close(&format!("{activation:?} gradients"), &g, &want_g, 1e-5);
        let back = mlp_to_burn(mlp.clone(), &lay, &params);
        assert_eq!(flat_params(&back), flat_params(&mlp));
    }
}

/// Three Adam steps with clipping (per tensor and by the global norm) and
/// a decaying rate: the flat optimiser and burn's land on the same
/// parameters.
#[test]
fn adam_steps_match_burn() {
    for clip_norm in [ClipNorm::PerTensor, ClipNorm::Global] {
        adam_steps_match_burn_with(clip_norm);
    }
}

fn adam_steps_match_burn_with(clip_norm: ClipNorm) {
    let device = mm_nn::train_device();
    let cfg = MlpConfig::new(4, &[5], 2);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut mlp: Mlp = init_params(cfg.init(&device), &mut rng);
    let opt_cfg = OptimizerConfig {
        grad_clip: Some(0.5),
        clip_norm,
        ..OptimizerConfig::adam(LrSchedule {
            start: 1e-2,
            end: 1e-3,
            steps: 3,
        })
    };
    let mut opt = Optimizer::new(opt_cfg).expect("optimiser");
    let mut layout = Layout::default();
    let lay = MlpLayout::new(&cfg, false, "mlp", &mut layout).expect("layout");
    let mut params = vec![0.0; layout.len];
    mlp_from_burn(&mlp, &lay, &mut params).expect("from burn");
    let mut adam = Adam::new(opt_cfg, layout.len).expect("adam");
    let mut tape = MlpTape::default();
    let mut clipped = false;
    for step in 0..3 {
        let x = uniform(8 * 4, &mut rng);
        let dy = uniform(8 * 2, &mut rng);
        let loss = (mlp.forward(tensor(&x, 4, &device)) * tensor(&dy, 2, &device)).sum();
        mlp = opt.minimise("loss", loss, mlp).expect("finite");
        lay.forward(&params, &x, 8, &mut tape).expect("forward");
        let mut g = vec![0.0; layout.len];
        lay.backward(&params, Some(&mut g), &mut tape, &dy, None)
            .expect("backward");
        clipped |= g.iter().map(|v| v * v).sum::<f32>().sqrt() > 0.5;
        adam.step("mlp", &layout, &mut params, &mut g)
            .expect("finite");
        if clip_norm == ClipNorm::Global {
            let norm = g.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!(norm <= 0.5 + 1e-5, "global norm after clipping {norm}");
        }
        let mut want = vec![0.0; layout.len];
        mlp_from_burn(&mlp, &lay, &mut want).expect("from burn");
        assert_close(
            &format!("parameters after step {step} ({clip_norm:?})"),
            &params,
            &want,
            1e-5,
        );
    }
    assert!(clipped, "the clip bound at least once ({clip_norm:?})");
    let mut g = vec![f32::NAN; layout.len];
    let before = params.clone();
    let err = adam
        .step("mlp", &layout, &mut params, &mut g)
        .expect_err("NaN refused");
    assert!(err.to_string().contains("mlp.layers.0.weight"), "{err}");
    assert_eq!(params, before, "nothing changed");
}

/// An MLP with LayerNorm on its hidden layers (RLPD's critics): outputs,
/// every parameter's gradient (scales and shifts perturbed away from 1 and
/// 0) and the input gradient equal burn's autodiff.
#[test]
fn layer_norm_mlp_forward_and_gradients_match_burn() {
    for activation in [Activation::Relu, Activation::Silu] {
        let device = mm_nn::train_device();
        let cfg = MlpConfig {
            layer_norm: true,
            activation,
            ..MlpConfig::new(7, &[9, 6], 3)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mlp: Mlp = init_params(cfg.init(&device), &mut rng);
        let mlp = mlp.map(&mut Perturb(&mut rng));
        let rows = 13;
        let x = uniform(rows * 7, &mut rng);
        let dy = uniform(rows * 3, &mut rng);
        let xt = tensor(&x, 7, &device).require_grad();
        let out = mlp.forward(xt.clone());
        let want_out = to_vec(out.clone());
        let grads = (out * tensor(&dy, 3, &device)).sum().backward();
        let want_dx = xt.grad(&grads).map(to_vec).expect("input gradient");

        let mut layout = Layout::default();
        let lay = MlpLayout::new(&cfg, false, "mlp", &mut layout).expect("layout");
        let mut params = vec![0.0; layout.len];
        mlp_from_burn(&mlp, &lay, &mut params).expect("from burn");
        let mut tape = MlpTape::default();
        lay.forward(&params, &x, rows, &mut tape).expect("forward");
        assert_close("outputs", tape.output(), &want_out, 1e-5);
        let mut g = vec![0.0; layout.len];
        let mut dx = Vec::new();
        lay.backward(&params, Some(&mut g), &mut tape, &dy, Some(&mut dx))
            .expect("backward");
        let mut want = vec![0.0; layout.len];
        mlp_from_burn(&gradient_module(mlp.clone(), &grads), &lay, &mut want).expect("gradients");
        assert!(
            layout
                .slots
                .iter()
                .any(|s| s.name.contains("norms.1.gamma"))
        );
        for slot in &layout.slots {
            assert_close(
                &format!("{activation:?}: gradient of {}", slot.name),
                &g[slot.range.clone()],
                &want[slot.range.clone()],
                1e-4,
            );
        }
        assert_close("input gradient", &dx, &want_dx, 1e-4);
        let back = mlp_to_burn(mlp.clone(), &lay, &params);
        assert_eq!(flat_params(&back), flat_params(&mlp), "round trip");
    }
}

#[test]
fn wrong_lengths_are_shape_errors_not_panics() {
    let cfg = encoder_config(12);
    let mut layout = Layout::default();
    let lay = EncoderLayout::new(&cfg, "encoder", &mut layout).expect("layout");
    let params = vec![0.0; layout.len];
    let mut tape = EncoderTape::default();
    let maps = vec![0.0; 2 * 144];
    let states = vec![0.0; 2 * cfg.state_dim];
    let err = lay
        .forward(&params, &maps[..100], &states, 2, &mut tape)
        .expect_err("short maps");
    assert!(err.to_string().contains("encoder maps"), "{err}");
    let err = lay
        .forward(&params[..10], &maps, &states, 2, &mut tape)
        .expect_err("short parameters");
    assert!(err.to_string().contains("parameters"), "{err}");
    lay.forward(&params, &maps, &states, 2, &mut tape)
        .expect("forward");
    let mut grads = vec![0.0; layout.len];
    let err = lay
        .backward(&params, &mut grads, &mut tape, &[0.0; 3])
        .expect_err("short output gradient");
    assert!(err.to_string().contains("output gradient"), "{err}");
    // A fresh tape has no forward pass to go back through.
    let err = lay
        .backward(&params, &mut grads, &mut EncoderTape::default(), &[0.0; 16])
        .expect_err("no forward pass");
    assert!(err.to_string().contains("tape"), "{err}");
}
