//! `cargo bench -p mm-rssm`: the world model at its CPU-sized defaults
//! (deterministic 256, stochastic 16 x 16, hidden 256, map encoder
//! 8/16/16 with a 256-wide embedding) on the paper's observation (30 x 30
//! map, 41-value state, 2 actions):
//! - `train_step/16x32/<decoder>/<engine>`: one training step on 16
//!   windows of 32 transitions (forward, backward and Adam) on burn's
//!   autodiff (`burn`) or the CPU path (`cpu`, the MLP decoder only);
//! - `train_step/profile-8x32/mlp/<engine>`: the same at the default
//!   profile's sizes (8 windows; deterministic 128, stochastic 16 x 8,
//!   hidden 128, map encoder 8/16/16, the MLP decoder);
//! - `imagine_step/50/<mode>/<decoder>`: one imagined step for 50
//!   candidates with given actions, in both imagination modes (the
//!   planner's inner loop);
//!
//! each with the MLP map decoder (`mlp`) and the transposed-convolution one
//! (`conv`).
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{Episode, ObsBatch, ObsSpec, Observation, StepInfo};
use mm_replay::{Store, StoreConfig, WindowBatch, WindowConfig};
use mm_rssm::{Actions, ImaginationMode, MapDecoderKind, RssmConfig, TrainEngine, WorldModel};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 30;
const STATE: usize = 41;

fn obs(rng: &mut ChaCha8Rng) -> Observation {
    Observation {
        map: (0..SIDE * SIDE)
            .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.15)))
            .collect(),
        state: (0..STATE).map(|_| rng.random_range(-1.0..1.0)).collect(),
    }
}

fn store(rng: &mut ChaCha8Rng) -> Store {
    let mut s = Store::new(StoreConfig {
        capacity: 100_000,
        map_cells: SIDE * SIDE,
        state_dim: STATE,
        action_dim: 2,
        windows: Some(WindowConfig {
            length: 32,
            aes: None,
        }),
    })
    .unwrap();
    for _ in 0..4 {
        let mut e = Episode::start(obs(rng));
        for _ in 0..200 {
            let a = vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            e.push(a, -0.1, obs(rng), StepInfo::default());
        }
        s.add(&e).unwrap();
    }
    s
}

fn bench(c: &mut Criterion) {
    bench_train(c);
    // Both map decoders: the MLP (`mlp`) and the transposed convolutions
    // (`conv`); the rest of the model is the same.
    for (kind, label) in [(MapDecoderKind::Mlp, "mlp"), (MapDecoderKind::Conv, "conv")] {
        bench_decoder(c, kind, label);
    }
}

fn bench_decoder(c: &mut Criterion, kind: MapDecoderKind, label: &str) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut config = RssmConfig::cpu_default(SIDE, STATE, 2);
    config.map_decoder = kind;
    let mut model = WorldModel::new(config, 1).unwrap();
    let s = store(&mut rng);
    let mut batch = WindowBatch::default();
    s.sample_windows(16, &mut rng, &mut batch).unwrap();
    model.train_step(&batch).unwrap();

    let spec = ObsSpec {
        map_side: SIDE,
        map_resolution: 0.1,
        state_dim: STATE,
    };
    let o = obs(&mut rng);
    let batch_obs = ObsBatch::from_observations(spec, [&o]).unwrap();
    let mut belief = model.initial_belief(1);
    model
        .observe(&mut belief, &batch_obs, &[0.0, 0.0], &[true])
        .unwrap();
    let start = belief.repeat_rows(50);
    let actions: Vec<f32> = (0..100).map(|i| ((i as f32) * 0.1).sin()).collect();
    let mut g = c.benchmark_group("imagine_step/50");
    g.sample_size(20);
    for (name, mode) in [
        ("decode-reencode", ImaginationMode::DecodeReencode),
        ("latent", ImaginationMode::Latent),
    ] {
        g.bench_function(format!("{name}/{label}"), |b| {
            b.iter(|| {
                black_box(
                    model
                        .imagine(&start, 1, mode, Actions::Given(&actions), false)
                        .unwrap(),
                )
            });
        });
    }
    g.finish();
}

/// The training step on both engines, at the CPU defaults' sizes and at
/// the default profile's.
fn bench_train(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let s = store(&mut rng);
    let defaults = RssmConfig::cpu_default(SIDE, STATE, 2);
    let mut profile = defaults.clone();
    profile.encoder.channels = [8, 16, 16];
    profile.encoder.output = 128;
    (
        profile.deter,
        profile.stoch,
        profile.classes,
        profile.hidden,
    ) = (128, 16, 8, 128);
    profile.map_decoder = MapDecoderKind::Mlp;
    let cases = [
        (
            "16x32/conv/burn",
            &defaults,
            MapDecoderKind::Conv,
            TrainEngine::Burn,
            16,
        ),
        (
            "16x32/mlp/burn",
            &defaults,
            MapDecoderKind::Mlp,
            TrainEngine::Burn,
            16,
        ),
        (
            "16x32/conv/cpu",
            &defaults,
            MapDecoderKind::Conv,
            TrainEngine::Cpu,
            16,
        ),
        (
            "16x32/mlp/cpu",
            &defaults,
            MapDecoderKind::Mlp,
            TrainEngine::Cpu,
            16,
        ),
        (
            "profile-8x32/mlp/burn",
            &profile,
            MapDecoderKind::Mlp,
            TrainEngine::Burn,
            8,
        ),
        (
            "profile-8x32/mlp/cpu",
            &profile,
            MapDecoderKind::Mlp,
            TrainEngine::Cpu,
            8,
        ),
        (
            "profile-8x32/conv/cpu",
            &profile,
            MapDecoderKind::Conv,
            TrainEngine::Cpu,
            8,
        ),
    ];
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, base, kind, engine, windows) in cases {
        let config = RssmConfig {
            map_decoder: kind,
            train_engine: engine,
            ..base.clone()
        };
        let mut model = WorldModel::new(config, 1).unwrap();
        let mut batch = WindowBatch::default();
        s.sample_windows(windows, &mut rng, &mut batch).unwrap();
        g.bench_function(name, |b| {
            b.iter(|| black_box(model.train_step(&batch).unwrap()));
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
