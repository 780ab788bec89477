//! `cargo bench -p mm-replay`: the LOF of AES on an episode-sized input and
//! SumTree sampling.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{Episode, Observation, StepInfo};
use mm_replay::lof::{Observations, local_outlier_factor_obs, pack_map};
use mm_replay::{Store, StoreConfig, SumTree, TransitionBatch};
use rand::SeedableRng as _;

/// A 1,000-step episode: 30 x 30 maps that drift with the robot, 41-value
/// states (the simulator's sizes).
fn episode(n: usize) -> (Vec<u64>, Vec<f32>) {
    let (cells, dim) = (900, 41);
    let words = cells / 64 + 1;
    let mut maps = vec![0u64; n * words];
    let mut map = vec![0.0f32; cells];
    let mut states = vec![0.0f32; n * dim];
    for i in 0..n {
        for (c, m) in map.iter_mut().enumerate() {
            let (r, col) = (c / 30, c % 30);
            *m = f32::from(u8::from(
                (r + i / 10) % 12 < 2 || (col * 7 + i / 25) % 19 == 0,
            ));
        }
        pack_map(&map, &mut maps[i * words..(i + 1) * words]);
        for s in 0..dim {
            states[i * dim + s] = ((i * (s + 3)) as f32 * 0.01).sin();
        }
    }
    (maps, states)
}

fn benches(c: &mut Criterion) {
    let (maps, states) = episode(1000);
    let obs = Observations {
        maps: &maps,
        words: 15,
        states: &states,
        dim: 41,
    };
    c.bench_function("lof_obs_1000_steps_k20", |b| {
        b.iter(|| black_box(local_outlier_factor_obs(black_box(&obs), 1.0, 20).unwrap()))
    });

    let mut tree = SumTree::new(100_000);
    for i in 0..100_000 {
        tree.set(i, 0.1 + (i % 17) as f64).unwrap();
    }
    let mut m = 0.0;
    let total = tree.total();
    c.bench_function("sumtree_find_256_of_100k", |b| {
        b.iter(|| {
            for _ in 0..256 {
                m = (m + 0.618_033_988_749_895 * total) % total;
                black_box(tree.find(m).unwrap());
            }
        })
    });
}

/// Uniform transition batches of 256 from 100,000 transitions of
/// simulator-sized observations (30 x 30 maps, 41-value states).
fn sampling(c: &mut Criterion) {
    let config = StoreConfig {
        capacity: 100_000,
        map_cells: 900,
        state_dim: 41,
        action_dim: 2,
    };
    let mut store = Store::new(config).unwrap();
    for e in 0..200 {
        let obs = |t: usize| Observation {
            map: (0..900)
                .map(|c| f32::from(u8::from((c + t + e).is_multiple_of(7))))
                .collect(),
            state: (0..41).map(|s| (s * t) as f32 * 1e-3).collect(),
        };
        let mut ep = Episode::start(obs(0));
        for t in 0..500 {
            ep.push(vec![0.1, -0.2], -1.0, obs(t + 1), StepInfo::default());
        }
        store.add(&ep).unwrap();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut batch = TransitionBatch::default();
    c.bench_function("sample_transitions_256", |b| {
        b.iter(|| {
            store.sample_transitions(256, &mut rng, &mut batch).unwrap();
            black_box(&batch);
        })
    });
}

criterion_group!(replay, benches, sampling);
criterion_main!(replay);
