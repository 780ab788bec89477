//! `cargo bench -p mm-planner`: one planning call for one environment with
//! the paper's L = 50, H = 8 and 6 iterations on the world model at its
//! CPU-sized defaults (`mm-rssm`), and with the default profile's smaller
//! planner and model, both with the SAC actor and critic of the 8/16/16
//! encoder (`mm-sac`), in both imagination modes.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{ObsBatch, ObsSpec, Observation, WorldModel as _};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_planner::{Cem, CemConfig, PlanOutcome};
use mm_rssm::{Filtered, ImaginationMode, MapDecoderKind, RssmConfig, WorldModel};
use mm_sac::{Backend, Sac, SacConfig};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 30;
const STATE: usize = 41;

/// SAC's actor and critic at the policy's default sizes: the planner's
/// proposals and horizon values.
fn agent() -> Sac {
    Sac::with_backend(
        SacConfig {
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
            clip_norm: mm_nn::ClipNorm::PerTensor,
            critic_loss: mm_sac::CriticLoss::Mse,
            critic_layer_norm: false,
            state_input: mm_sac::StateInput::Raw,
            bc_alpha: None,
            bc_q_filter: false,
        },
        0,
        Backend::Cpu,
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
    // The paper's planner on the CPU-sized world model, and the default
    // (quick) profile's: h 128, z 16 x 8, hidden 128, the 8/16/16 encoder
    // and the MLP map decoder; L 32, K 6, 2 iterations, H 4.
    let quick_model = || {
        let mut c = RssmConfig::cpu_default(SIDE, STATE, 2);
        c.encoder.channels = [8, 16, 16];
        c.map_decoder = MapDecoderKind::Mlp;
        c.deter = 128;
        c.classes = 8;
        c.hidden = 128;
        c.encoder.output = 128;
        c
    };
    let quick_cem = CemConfig {
        candidates: 32,
        elites: 6,
        iterations: 2,
        ..CemConfig::default()
    };
    for (group, model_config, cem_config, horizon) in [
        (
            "plan/L50_H8_I6",
            RssmConfig::cpu_default(SIDE, STATE, 2),
            CemConfig::default(),
            8,
        ),
        ("plan/quick_L32_H4_I2", quick_model(), quick_cem, 4),
    ] {
        let mut g = c.benchmark_group(group);
        g.sample_size(10).measurement_time(Duration::from_secs(10));
        for (name, mode) in [
            ("decode-reencode", ImaginationMode::DecodeReencode),
            ("latent", ImaginationMode::Latent),
        ] {
            let model = WorldModel::new(model_config.clone(), 1).unwrap();
            let mut filtered = Filtered::new(model, 1, mode);
            filtered.observe(&obs, &[0.0, 0.0]).unwrap();
            let mut sac = agent();
            let mut cem = Cem::new(cem_config, 2, 3).unwrap();
            let mut out = [0.0f32; 2];
            g.bench_function(name, |b| {
                b.iter(|| {
                    let outcome = cem
                        .plan_env(&mut filtered, &mut sac, 0, &obs, horizon, &mut out)
                        .unwrap();
                    assert_eq!(outcome, PlanOutcome::Planned);
                });
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
