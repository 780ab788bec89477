//! `cargo bench -p mm-planner`: one planning call for one environment with
//! the paper's L = 50, H = 8 and 6 iterations, on the real networks: the
//! world model at its CPU-sized defaults (`mm-rssm`) and the SAC actor and
//! critic with the 8/16/16 encoder (`mm-sac`), in both imagination modes.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{ObsBatch, ObsSpec, Observation, WorldModel as _};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_planner::{Cem, CemConfig};
use mm_rssm::{Filtered, ImaginationMode, RssmConfig, WorldModel};
use mm_sac::{Backend, SacAgent, SacAgentConfig, SacConfig};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 30;
const STATE: usize = 41;

fn agent() -> SacAgent {
    SacAgent::new(
        SacAgentConfig {
            sac: SacConfig {
                encoder: MapEncoderConfig {
                    map_side: SIDE,
                    channels: [8, 16, 16],
                    state_dim: STATE,
                    hidden: Vec::new(),
                    output: 256,
                    layer_norm: false,
                },
                hidden: vec![256, 256],
                action_dim: 2,
                gamma: 0.99,
                tau: 0.005,
                lr: LrSchedule::paper(1_000),
                init_alpha: 0.1,
                target_entropy: None,
                grad_clip: None,
            },
            batch_size: 128,
            replay_size: 1_000,
            updates_per_step: 0.25,
            warmup_steps: 0,
            backend: Backend::Cpu,
        },
        0,
    )
    .unwrap()
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let spec = ObsSpec {
        map_side: SIDE,
        map_resolution: 0.1,
        state_dim: STATE,
    };
    let o = Observation {
        map: (0..SIDE * SIDE)
            .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.15)))
            .collect(),
        state: (0..STATE).map(|_| rng.random_range(-1.0..1.0)).collect(),
    };
    let obs = ObsBatch::from_observations(spec, [&o]).unwrap();
    let mut g = c.benchmark_group("plan/L50_H8_I6");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, mode) in [
        ("decode-reencode", ImaginationMode::DecodeReencode),
        ("latent", ImaginationMode::Latent),
    ] {
        let model = WorldModel::new(RssmConfig::cpu_default(SIDE, STATE, 2), 1).unwrap();
        let mut filtered = Filtered::new(model, 1, mode);
        filtered.observe(&obs, &[0.0, 0.0]).unwrap();
        let mut sac = agent();
        let mut cem = Cem::new(CemConfig::default(), 2, 3).unwrap();
        let mut out = [0.0f32; 2];
        g.bench_function(name, |b| {
            b.iter(|| {
                cem.plan_env(&mut filtered, &mut sac, 0, 8, &mut out)
                    .unwrap();
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
