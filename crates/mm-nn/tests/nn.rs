//! The building blocks against their definitions.

use std::path::Path;

use burn::tensor::{Tensor, TensorData};
use mm_nn::checkpoint::Checkpoint;
use mm_nn::{
    LrSchedule, MapEncoder, MapEncoderConfig, Mlp, MlpConfig, Optimizer, OptimizerConfig, TwoHot,
    burn, flat_params, init_params, polyak, squashed_gaussian, squashed_mode, symexp, symlog,
};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

fn small_encoder() -> MapEncoderConfig {
    MapEncoderConfig {
        map_side: 8,
        channels: [2, 3, 2],
        state_dim: 3,
        hidden: vec![5],
        output: 4,
        layer_norm: true,
    }
}

fn encoder(seed: u64, device: &burn::tensor::Device) -> MapEncoder {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    init_params(
        small_encoder().init(device).expect("valid config"),
        &mut rng,
    )
}

fn input(batch: usize, device: &burn::tensor::Device) -> (Tensor<2>, Tensor<2>) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let maps: Vec<f32> = (0..batch * 64)
        .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.3)))
        .collect();
    let states: Vec<f32> = (0..batch * 3).map(|_| rng.random::<f32>() - 0.5).collect();
    (
        Tensor::from_data(TensorData::new(maps, [batch, 64]), device),
        Tensor::from_data(TensorData::new(states, [batch, 3]), device),
    )
}

fn values(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

#[test]
fn encoder_shapes_and_a_state_only_encoder() {
    let device = mm_nn::device();
    let enc = encoder(1, &device);
    let (maps, states) = input(5, &device);
    assert_eq!(enc.forward(maps, states).dims(), [5, 4]);
    assert_eq!(small_encoder().map_features(), 2);
    let state_only = MapEncoderConfig {
        map_side: 0,
        ..small_encoder()
    }
    .init(&device)
    .expect("valid");
    let (_, states) = input(5, &device);
    let empty = Tensor::<2>::zeros([5, 0], &device);
    assert_eq!(state_only.forward(empty, states).dims(), [5, 4]);
    let bad = MapEncoderConfig {
        map_side: 6,
        ..small_encoder()
    };
    assert!(bad.init(&device).is_err());
}

#[test]
fn initialisation_is_a_function_of_the_seed() {
    let device = mm_nn::device();
    let (a, b, c) = (
        encoder(7, &device),
        encoder(7, &device),
        encoder(8, &device),
    );
    assert_eq!(flat_params(&a), flat_params(&b));
    assert_ne!(flat_params(&a), flat_params(&c));
    // LayerNorm starts as the identity; weights lie within 1/sqrt(fan_in).
    let p = flat_params(&a);
    let first_conv = &p[0]; // [2, 1, 3, 3]: fan-in 9
    assert!(first_conv.iter().all(|w| w.abs() <= 1.0 / 3.0));
    assert!(p.iter().any(|v| v.iter().all(|&x| x == 1.0)));
}

/// Every parameter gets a gradient: one Adam step changes all of them.
#[test]
fn gradients_reach_every_parameter() {
    let device = mm_nn::train_device();
    let enc = encoder(3, &device);
    let before = flat_params(&enc);
    let (maps, states) = input(6, &device);
    let loss = enc.forward(maps, states).powf_scalar(2.0).mean();
    let mut opt = Optimizer::new(OptimizerConfig::adam(LrSchedule::constant(1e-2))).expect("ok");
    let enc = opt.minimise("loss", loss, enc).expect("finite");
    let after = flat_params(&enc);
    assert_eq!(before.len(), after.len());
    for (i, (b, a)) in before.iter().zip(&after).enumerate() {
        assert!(b != a, "parameter {i} did not change");
    }
    assert_eq!(opt.steps(), 1);
}

/// The encoder's gradient (conv, max-pool, LayerNorm, ReLU) against central
/// finite differences in f32 on a few weights of the first convolution.
#[test]
fn encoder_gradient_matches_finite_differences() {
    let device = mm_nn::train_device();
    let enc = encoder(5, &device);
    let (maps, states) = input(4, &device);
    let loss_of = |e: &MapEncoder| -> f64 {
        let out = e.forward(maps.clone(), states.clone());
        f64::from(out.sum().into_scalar::<f32>())
    };
    let loss = enc.forward(maps.clone(), states.clone()).sum();
    let grads = loss.backward();
    let weight = enc.convs[0].weight.val();
    let analytic = weight
        .grad(&grads)
        .map(|g| g.into_data().try_to_vec::<f32>().unwrap_or_default())
        .unwrap_or_default();
    assert_eq!(analytic.len(), 18);
    let base = weight.into_data().try_to_vec::<f32>().unwrap_or_default();
    let h = 1e-2f32;
    let mut checked = 0;
    for i in [0usize, 4, 9, 13, 17] {
        let shifted = |delta: f32| {
            let mut w = base.clone();
            w[i] += delta;
            let mut e = enc.clone();
            e.convs[0].weight = e.convs[0]
                .weight
                .clone()
                .map(|t| Tensor::from_data(TensorData::new(w, [2, 1, 3, 3]), &t.device()));
            loss_of(&e)
        };
        let numeric = (shifted(h) - shifted(-h)) / (2.0 * f64::from(h));
        let a = f64::from(analytic[i]);
        assert!(
            (a - numeric).abs() <= 2e-2 * a.abs().max(1.0),
            "weight {i}: analytic {a}, numeric {numeric}"
        );
        checked += 1;
    }
    assert_eq!(checked, 5);
}

#[test]
fn squashed_gaussian_log_prob_is_the_change_of_variables() {
    let device = mm_nn::device();
    let head = [0.3f32, -1.2, 0.5, -0.7]; // mean (2), raw log-std (2)
    let noise = [0.8f32, -1.5];
    let s = squashed_gaussian(
        Tensor::from_data(TensorData::new(head.to_vec(), [1, 4]), &device),
        Tensor::from_data(TensorData::new(noise.to_vec(), [1, 2]), &device),
    );
    let mut expected = 0.0f64;
    let mut actions = Vec::new();
    for d in 0..2 {
        let (mean, raw, eps) = (
            f64::from(head[d]),
            f64::from(head[d + 2]),
            f64::from(noise[d]),
        );
        let log_std = -5.0 + 0.5 * 7.0 * (raw.tanh() + 1.0);
        let u = mean + log_std.exp() * eps;
        let a = u.tanh();
        actions.push(a as f32);
        expected += -0.5 * eps * eps
            - log_std
            - 0.5 * (2.0 * std::f64::consts::PI).ln()
            - (1.0 - a * a).ln();
    }
    let got = values(s.action);
    for (g, e) in got.iter().zip(&actions) {
        assert!((g - e).abs() < 1e-5);
    }
    let lp = f64::from(values(s.log_prob)[0]);
    assert!((lp - expected).abs() < 1e-4, "{lp} vs {expected}");
    let mode = values(squashed_mode(Tensor::from_data(
        TensorData::new(head.to_vec(), [1, 4]),
        &device,
    )));
    assert!((mode[0] - 0.3f32.tanh()).abs() < 1e-6);
}

#[test]
fn symlog_two_hot_round_trip() {
    let device = mm_nn::device();
    let xs = [-1000.0f32, -3.5, -0.1, 0.0, 0.25, 7.0, 400.0];
    let t = Tensor::<1>::from_floats(xs.as_slice(), &device);
    let back = symexp(symlog(t))
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default();
    for (a, b) in xs.iter().zip(&back) {
        assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
    }
    let two = TwoHot::dreamer();
    let enc = two.encode(&xs);
    for row in enc.chunks_exact(255) {
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(row.iter().filter(|&&w| w > 0.0).count() <= 2);
    }
    let probs = Tensor::<2>::from_data(TensorData::new(enc, [xs.len(), 255]), &device);
    let decoded = values(two.decode(probs));
    for (a, b) in xs.iter().zip(&decoded) {
        assert!((a - b).abs() <= 1e-3 * a.abs().max(1.0), "{a} vs {b}");
    }
    // Outside the range: the end bin.
    let far = TwoHot::new(5, -1.0, 1.0).encode(&[1e6]);
    assert_eq!(far, vec![0.0, 0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn polyak_blends_parameters() {
    let device = mm_nn::device();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let cfg = MlpConfig::new(3, &[4], 2);
    let a: Mlp = init_params(cfg.init(&device), &mut rng);
    let b: Mlp = init_params(cfg.init(&device), &mut rng);
    let (pa, pb) = (flat_params(&a), flat_params(&b));
    let half = flat_params(&polyak(a.clone(), &b, 0.5));
    for ((x, y), z) in pa
        .iter()
        .flatten()
        .zip(pb.iter().flatten())
        .zip(half.iter().flatten())
    {
        assert!((0.5 * (x + y) - z).abs() < 1e-6);
    }
    assert_eq!(flat_params(&polyak(a.clone(), &b, 1.0)), pb);
    assert_eq!(flat_params(&polyak(a, &b, 0.0)), pa);
}

#[test]
fn learning_rate_schedule_and_non_finite_losses() {
    let s = LrSchedule::paper(100);
    assert_eq!(s.at(0), 1e-4);
    assert!((s.at(50) - (1e-4 + 1e-6) / 2.0).abs() < 1e-12);
    assert_eq!(s.at(1000), 1e-6);
    let device = mm_nn::train_device();
    let enc = encoder(1, &device);
    let (maps, states) = input(2, &device);
    let loss = enc.forward(maps, states).sum() * f32::NAN;
    let mut opt = Optimizer::new(OptimizerConfig::adam(s)).expect("ok");
    let err = opt
        .minimise("critic loss", loss, enc)
        .err()
        .map(|e| e.to_string());
    assert_eq!(
        err.as_deref(),
        Some("critic loss (NaN) is not finite at step 0")
    );
    assert!(Optimizer::new(OptimizerConfig::adam(LrSchedule::constant(f64::NAN))).is_err());
}

#[test]
fn checkpoints_round_trip_and_refuse_other_architectures() {
    let device = mm_nn::device();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("net.safetensors");
    let a = encoder(11, &device);
    let mut ck = Checkpoint::new();
    ck.add_module("actor", &a);
    ck.set_meta("step", "42");
    ck.write(&path).expect("write");
    assert!(!dir.path().join("net.safetensors.partial").exists());
    let back = Checkpoint::read(&path).expect("read");
    assert_eq!(back.meta("step", &path).ok(), Some("42"));
    let b = back
        .load_module("actor", encoder(12, &device), &path)
        .expect("same architecture");
    assert_eq!(flat_params(&a), flat_params(&b));
    // Another width: refused, naming the tensor.
    let wider = MapEncoderConfig {
        hidden: vec![6],
        ..small_encoder()
    }
    .init(&device)
    .expect("valid");
    let err = back
        .load_module("actor", wider, &path)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("actor.mlp.layers.0.weight"), "{err}");
    // A missing prefix, a missing key, a file that is not a checkpoint.
    assert!(
        back.load_module("critic", encoder(1, &device), &path)
            .is_err()
    );
    assert!(back.meta("config", &path).is_err());
    std::fs::write(dir.path().join("junk.safetensors"), b"not a checkpoint").expect("write");
    assert!(Checkpoint::read(&dir.path().join("junk.safetensors")).is_err());
    assert!(Checkpoint::read(Path::new("/nonexistent/x.safetensors")).is_err());
}
