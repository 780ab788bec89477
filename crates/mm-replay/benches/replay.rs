//! `cargo bench -p mm-replay`: the LOF of AES on an episode-sized input and
//! SumTree sampling.
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{Episode, Observation, StepInfo};
use mm_replay::aes::AesConfig;
use mm_replay::lof::{LofSettings, Observations, local_outlier_factor_obs, pack_map};
use mm_replay::{Store, StoreConfig, SumTree, TransitionBatch, WindowBatch, WindowConfig};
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
        b.iter(|| {
            black_box(local_outlier_factor_obs(black_box(&obs), &AesConfig::default().lof).unwrap())
        })
    });
    let plain = LofSettings::scikit_learn(200.0, 20);
    c.bench_function("lof_obs_1000_steps_k20_scikit_learn", |b| {
        b.iter(|| black_box(local_outlier_factor_obs(black_box(&obs), &plain).unwrap()))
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

/// A 500-step episode of simulator-sized observations (30 x 30 maps
/// drifting with the robot, 41-value states, IK failures now and then).
fn sim_episode(e: usize, len: usize) -> Episode {
    let obs = |t: usize| Observation {
        map: (0..900)
            .map(|c| {
                let (r, col) = (c / 30, c % 30);
                f32::from(u8::from(
                    (r + t / 10 + e) % 12 < 2 || (col * 7 + t / 25).is_multiple_of(19),
                ))
            })
            .collect(),
        state: (0..41)
            .map(|s| ((t * (s + 3) + e) as f32 * 0.01).sin())
            .collect(),
    };
    let mut ep = Episode::start(obs(0));
    for t in 0..len {
        let info = StepInfo {
            ik_failure: t % 97 < 3,
            ..StepInfo::default()
        };
        ep.push(vec![0.1, -0.2], -1.0, obs(t + 1), info);
    }
    ep
}

/// AES on, with the defaults of the configs.
fn aes() -> AesConfig {
    AesConfig::default()
}

fn store(aes: Option<AesConfig>) -> Store {
    let config = StoreConfig {
        capacity: 100_000,
        map_cells: 900,
        state_dim: 41,
        action_dim: 2,
        windows: Some(WindowConfig { length: 32, aes }),
    };
    let mut store = Store::new(config).unwrap();
    for e in 0..200 {
        store.add(&sim_episode(e, 500)).unwrap();
    }
    store
}

/// Batches from 100,000 transitions of simulator-sized observations:
/// uniform transitions (256) for SAC, AES and uniform windows (16 x 32) for
/// the world model, and the unpacking of their maps for a network.
fn sampling(c: &mut Criterion) {
    let with_aes = store(Some(aes()));
    let uniform = store(None);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut batch = TransitionBatch::default();
    c.bench_function("sample_transitions_256", |b| {
        b.iter(|| {
            with_aes
                .sample_transitions(256, &mut rng, &mut batch)
                .unwrap();
            black_box(&batch);
        })
    });
    with_aes
        .sample_transitions(256, &mut rng, &mut batch)
        .unwrap();
    let mut maps = Vec::new();
    c.bench_function("unpack_transition_maps_256x2", |b| {
        b.iter(|| {
            batch.unpack_maps(&batch.maps, &mut maps);
            batch.unpack_maps(&batch.next_maps, &mut maps);
            black_box(&maps);
        })
    });
    let mut windows = WindowBatch::default();
    c.bench_function("sample_windows_aes_16x32", |b| {
        b.iter(|| {
            with_aes.sample_windows(16, &mut rng, &mut windows).unwrap();
            black_box(&windows);
        })
    });
    c.bench_function("sample_windows_uniform_16x32", |b| {
        b.iter(|| {
            uniform.sample_windows(16, &mut rng, &mut windows).unwrap();
            black_box(&windows);
        })
    });
    with_aes.sample_windows(16, &mut rng, &mut windows).unwrap();
    c.bench_function("unpack_window_maps_16x33", |b| {
        b.iter(|| {
            windows.unpack_maps(&mut maps);
            black_box(&maps);
        })
    });
    let errors = vec![0.5f32; 16 * 32];
    let mut with_aes = with_aes;
    with_aes.sample_windows(16, &mut rng, &mut windows).unwrap();
    c.bench_function("update_prediction_errors_16x32", |b| {
        b.iter(|| {
            with_aes
                .update_prediction_errors(&windows, &errors)
                .unwrap()
        })
    });
    // AES of a finished 1,000-step episode as `add` runs it: packing, the
    // LOF (k = 20), equation 6, the best windows, the SumTree, eviction.
    let long = sim_episode(7, 1000);
    c.bench_function("add_with_aes_1000_steps", |b| {
        b.iter(|| with_aes.add(black_box(&long)).unwrap())
    });
    let mut plain = store(None);
    c.bench_function("add_without_aes_1000_steps", |b| {
        b.iter(|| plain.add(black_box(&long)).unwrap())
    });
}

criterion_group!(replay, benches, sampling);
criterion_main!(replay);
