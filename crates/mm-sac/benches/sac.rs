//! `cargo bench -p mm-sac`: one SAC update at batch 256 on the paper's
//! observation (30 x 30 map, 41-value state) with the reference encoder
//! (conv widths 16/32/32, MLP 256), and batched action selection for 16
//! environments, on both backends (`MM_BENCH_BACKEND=cpu` or `burn` for
//! one). The PyTorch counterpart is `tools/sac_torch_bench.py`.
//! `update_default_profile_cpu` is the update the default profile's runs
//! make (`configs/profiles/default.toml`: batch 128, conv 8/16/16,
//! LayerNorm critics, Huber loss, global clipping at 10), on the CPU path.
//! `MM_BENCH_CLOCK=cpu` times the updates in process CPU time instead of
//! wall time (every thread's), which a machine shared with other work
//! disturbs far less: compare two builds with it.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{ActMode, ActionSpec, EnvSpec, Episode, ObsBatch, ObsSpec, Observation, StepInfo};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_replay::{Store, StoreConfig, TransitionBatch};
use mm_sac::{Backend, DemoMix, Sac, SacConfig, SacParams};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

fn config(channels: [usize; 3]) -> SacConfig {
    SacConfig {
        encoder: MapEncoderConfig {
            map_side: 30,
            channels,
            state_dim: 41,
            hidden: Vec::new(),
            output: 256,
            layer_norm: false,
        },
        hidden: vec![256, 256],
        action_dim: 2,
        gamma: 0.99,
        tau: 0.005,
        lr: LrSchedule::paper(1_000_000),
        init_alpha: 1.0,
        target_entropy: None,
        grad_clip: None,
        clip_norm: mm_nn::ClipNorm::PerTensor,
        critic_loss: mm_sac::CriticLoss::Mse,
        critic_layer_norm: false,
        state_input: mm_sac::StateInput::Raw,
        bc_alpha: None,
        bc_q_filter: false,
    }
}

/// The default profile's `[sac]` section, read from
/// `configs/profiles/default.toml` over the crate's defaults (no method
/// file sets `[sac]`), so that the benchmark follows the profile; the CPU
/// path whatever its backend.
fn default_profile() -> SacConfig {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/profiles/default.toml"
    );
    let profile: toml::Table = std::fs::read_to_string(path).unwrap().parse().unwrap();
    let mut params: SacParams = profile["sac"].clone().try_into().unwrap();
    params.backend = Backend::Cpu;
    let spec = EnvSpec {
        obs: ObsSpec {
            map_side: 30,
            map_resolution: 0.1,
            state_dim: 41,
        },
        action: ActionSpec { dim: 2 },
    };
    params.agent_config(&spec, 250_000, DemoMix::default()).sac
}

fn obs(rng: &mut ChaCha8Rng) -> Observation {
    Observation {
        map: (0..900)
            .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.2)))
            .collect(),
        state: (0..41).map(|_| rng.random::<f32>() - 0.5).collect(),
    }
}

fn batch(n: usize) -> TransitionBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut store = Store::new(StoreConfig {
        capacity: 10_000,
        map_cells: 900,
        state_dim: 41,
        action_dim: 2,
        windows: None,
    })
    .unwrap();
    for _ in 0..10 {
        let mut e = Episode::start(obs(&mut rng));
        for _ in 0..100 {
            e.push(vec![0.1, -0.3], -0.5, obs(&mut rng), StepInfo::default());
        }
        store.add(&e).unwrap();
    }
    let mut b = TransitionBatch::default();
    store.sample_transitions(n, &mut rng, &mut b).unwrap();
    b
}

/// Times `iters` calls of `f` in wall time, or in process CPU time under
/// `MM_BENCH_CLOCK=cpu`.
fn timed(iters: u64, mut f: impl FnMut()) -> Duration {
    let (wall, cpu) = (std::time::Instant::now(), cpu_time::ProcessTime::now());
    (0..iters).for_each(|_| f());
    if std::env::var("MM_BENCH_CLOCK").is_ok_and(|c| c == "cpu") {
        cpu.elapsed()
    } else {
        wall.elapsed()
    }
}

fn benches(c: &mut Criterion) {
    let b = batch(256);
    let mut group = c.benchmark_group("sac");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    let backends = [(Backend::Cpu, "cpu"), (Backend::Burn, "burn")];
    let only = std::env::var("MM_BENCH_BACKEND").ok();
    for ((name, channels), (backend, bname)) in
        [("16_32_32", [16, 32, 32]), ("8_16_16", [8, 16, 16])]
            .into_iter()
            .flat_map(|c| backends.map(move |b| (c, b)))
            .filter(|(_, (_, b))| only.as_deref().is_none_or(|o| o == *b))
    {
        let mut sac = Sac::with_backend(config(channels), 0, backend).unwrap();
        sac.update(&b).unwrap();
        let name = format!("{name}_{bname}");
        group.bench_function(format!("update_batch256_conv{name}"), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    black_box(sac.update(&b).unwrap());
                })
            })
        });
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let spec = ObsSpec {
            map_side: 30,
            map_resolution: 0.1,
            state_dim: 41,
        };
        let mut o = ObsBatch::with_capacity(spec, 16);
        for _ in 0..16 {
            o.push(&obs(&mut rng)).unwrap();
        }
        let mut out = vec![0.0; 32];
        group.bench_function(format!("act_16_envs_conv{name}"), |bench| {
            bench.iter(|| sac.act(&o, ActMode::Stochastic, &mut out).unwrap())
        });
    }
    if only.as_deref().is_none_or(|o| o == "cpu") {
        let b = batch(128);
        let mut sac = Sac::with_backend(default_profile(), 0, Backend::Cpu).unwrap();
        sac.update(&b).unwrap();
        group.bench_function("update_default_profile_cpu", |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    black_box(sac.update(&b).unwrap());
                })
            })
        });
    }
    group.finish();
}

criterion_group!(sac, benches);
criterion_main!(sac);
