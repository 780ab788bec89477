//! `cargo bench -p mm-tdmpc2`: one TD-MPC2 update (batch of 3-step
//! sub-trajectories, model and policy steps, target update) and one MPPI
//! plan in the latent, at the pendulum check's sizes (`small`: latent 64,
//! MLPs 128, 2 Q-functions, batch 128; MPPI 4 x 256) and at the
//! reference's smallest published model (`size1`: latent 128, MLPs 384,
//! batch 256; MPPI 6 x 512, `config.yaml`), on a 3-value state.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_planner::{Mppi, MppiConfig};
use mm_tdmpc2::{Batch, LatentPlanner, TdMpc2, TdMpc2Config};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

fn sizes() -> [(&'static str, TdMpc2Config, usize, MppiConfig); 2] {
    let reference = TdMpc2Config::reference(3, 1, 200);
    [
        (
            "small",
            TdMpc2Config {
                latent_dim: 64,
                mlp_dim: 128,
                enc_dim: 128,
                num_q: 2,
                ..reference.clone()
            },
            128,
            MppiConfig {
                iterations: 4,
                samples: 256,
                elites: 32,
                policy_samples: 12,
                ..MppiConfig::default()
            },
        ),
        (
            "size1",
            TdMpc2Config {
                latent_dim: 128,
                mlp_dim: 384,
                enc_dim: 256,
                num_q: 2,
                ..reference
            },
            256,
            MppiConfig::default(),
        ),
    ]
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("tdmpc2");
    group.sample_size(10);
    for (name, config, b, mppi_config) in sizes() {
        let h = config.horizon;
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut v =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let states = v(b * (h + 1) * 3);
        let actions = v(b * h);
        let rewards = v(b * h);
        let zeros = vec![0.0; b * h];
        let ones = vec![1.0; b * h];
        let mut model = TdMpc2::new(config, 0).unwrap();
        group.bench_function(format!("update/{name}"), |bench| {
            bench.iter(|| {
                let batch = Batch {
                    batch: b,
                    maps: &[],
                    states: &states,
                    actions: &actions,
                    rewards: &rewards,
                    terminals: &zeros,
                    valid: &ones,
                };
                black_box(model.update(&batch).unwrap())
            });
        });
        let z = model.encode(&[], &[0.1, 0.2, 0.3], 1).unwrap();
        let mut mppi = Mppi::new(mppi_config, 1).unwrap();
        let mut warm = vec![0.0; h];
        let mut prng = ChaCha8Rng::seed_from_u64(1);
        let mut mrng = ChaCha8Rng::seed_from_u64(2);
        group.bench_function(format!("plan/{name}"), |bench| {
            bench.iter(|| {
                let mut planner = LatentPlanner::new(&model, z.clone(), &mut prng).unwrap();
                let mut a = [0.0f32];
                mppi.plan(&mut planner, &mut warm, false, true, &mut mrng, &mut a)
                    .unwrap();
                black_box(a)
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
