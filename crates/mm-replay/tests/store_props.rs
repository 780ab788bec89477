//! Properties of the store on random episode sequences: eviction keeps the
//! newest episodes within the capacity, transitions and windows come from
//! held episodes only, in order, never across an episode's end, and the
//! local outlier factor equals a naive transcription of its definition.
//!
//! Every transition is tagged: its state holds `(episode id, step)`, its
//! reward `1000 * id + step`, so a sample says exactly where it came from.

use mm_core::{Episode, Observation, StepInfo};
use mm_replay::{Store, StoreConfig, TransitionBatch, WindowBatch, WindowConfig};
use proptest::prelude::*;
use rand::SeedableRng as _;

fn tagged(id: u64, len: usize, terminated: bool) -> Episode {
    let obs = |t: usize| Observation {
        map: vec![0.0; 4],
        state: vec![id as f32, t as f32],
    };
    let mut e = Episode::start(obs(0));
    for t in 0..len {
        e.observations.push(obs(t + 1));
        e.actions.push(vec![t as f32]);
        e.rewards.push((1000 * id as usize + t) as f32);
        e.infos.push(StepInfo::default());
    }
    e.terminated = terminated;
    e
}

fn store(capacity: usize, windows: Option<usize>) -> Store {
    Store::new(StoreConfig {
        capacity,
        map_cells: 4,
        state_dim: 2,
        action_dim: 1,
        windows: windows.map(|length| WindowConfig { length, aes: None }),
    })
    .expect("valid store")
}

/// The episodes a store of `capacity` must hold after `lens` were added:
/// the longest run of the newest ones within the capacity, at least one.
fn expected_kept(lens: &[usize], capacity: usize) -> Vec<u64> {
    let mut kept = Vec::new();
    let mut total = 0;
    for (id, &len) in lens.iter().enumerate().rev() {
        if !kept.is_empty() && total + len > capacity {
            break;
        }
        total += len;
        kept.push(id as u64);
    }
    kept.reverse();
    kept
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn eviction_keeps_the_newest_episodes_within_capacity(
        lens in prop::collection::vec(1usize..40, 1..30),
        capacity in 1usize..120,
        seed in any::<u64>(),
    ) {
        let mut s = store(capacity, None);
        for (id, &len) in lens.iter().enumerate() {
            let got = s.add(&tagged(id as u64, len, id % 3 == 0)).expect("add");
            prop_assert_eq!(got, id as u64);
            let kept = expected_kept(&lens[..=id], capacity);
            let held: usize = kept.iter().map(|&k| lens[k as usize]).sum();
            prop_assert_eq!(s.episodes(), kept.len());
            prop_assert_eq!(s.len(), held);
            prop_assert!(s.len() <= capacity.max(len));
        }
        // Sampled transitions come from held episodes, each with its own
        // next observation, reward and terminal flag.
        let kept = expected_kept(&lens, capacity);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut batch = TransitionBatch::default();
        s.sample_transitions(256, &mut rng, &mut batch).expect("sample");
        prop_assert_eq!(batch.len(), 256);
        for i in 0..batch.len() {
            let (id, t) = (batch.states[2 * i] as u64, batch.states[2 * i + 1] as usize);
            prop_assert!(kept.contains(&id), "episode {} was evicted", id);
            let len = lens[id as usize];
            prop_assert!(t < len);
            prop_assert_eq!(batch.rewards[i], (1000 * id as usize + t) as f32);
            prop_assert_eq!(batch.actions[i], t as f32);
            prop_assert_eq!(batch.next_states[2 * i], id as f32);
            prop_assert_eq!(batch.next_states[2 * i + 1], (t + 1) as f32);
            let terminal = t + 1 == len && id % 3 == 0;
            prop_assert_eq!(batch.terminals[i], f32::from(u8::from(terminal)));
        }
    }

    #[test]
    fn uniform_windows_are_consecutive_stretches_of_one_held_episode(
        lens in prop::collection::vec(1usize..40, 1..20),
        capacity in 20usize..150,
        length in 1usize..12,
        seed in any::<u64>(),
    ) {
        let mut s = store(capacity, Some(length));
        for (id, &len) in lens.iter().enumerate() {
            s.add(&tagged(id as u64, len, id % 2 == 0)).expect("add");
        }
        let kept = expected_kept(&lens, capacity);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut w = WindowBatch::default();
        s.sample_windows(32, &mut rng, &mut w).expect("windows");
        prop_assert_eq!(w.batch, 32);
        prop_assert_eq!(w.length, length);
        for b in 0..w.batch {
            let r = w.windows[b];
            prop_assert!(kept.contains(&r.episode), "episode {} was evicted", r.episode);
            let len = lens[r.episode as usize];
            // A full window where the episode is long enough, the whole
            // episode where it is shorter.
            prop_assert_eq!(r.len, length.min(len));
            prop_assert!(r.start + r.len <= len);
            prop_assert_eq!(w.first[b], f32::from(u8::from(r.start == 0)));
            for k in 0..=length {
                let state = &w.states[(b * (length + 1) + k) * 2..][..2];
                if k <= r.len {
                    prop_assert_eq!(state, &[r.episode as f32, (r.start + k) as f32][..]);
                }
            }
            for k in 0..length {
                let valid = k < r.len;
                prop_assert_eq!(w.valid[b * length + k], f32::from(u8::from(valid)));
                if valid {
                    let t = r.start + k;
                    prop_assert_eq!(w.rewards[b * length + k], (1000 * r.episode as usize + t) as f32);
                    let terminal = t + 1 == len && r.episode % 2 == 0;
                    prop_assert_eq!(w.terminals[b * length + k], f32::from(u8::from(terminal)));
                } else {
                    prop_assert_eq!(w.rewards[b * length + k], 0.0);
                }
            }
            prop_assert_eq!(w.weights[b], 1.0);
        }
    }

    #[test]
    fn lof_equals_its_definition_on_random_points(
        points in prop::collection::vec((-10.0f64..10.0, -10.0f64..10.0, -10.0f64..10.0), 4..40),
        k_pick in 1usize..1000,
    ) {
        let n = points.len();
        let k = 1 + k_pick % (n - 1);
        let d = |i: usize, j: usize| {
            let (a, b) = (points[i], points[j]);
            ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2) + (a.2 - b.2).powi(2)).sqrt()
        };
        let matrix: Vec<f32> = (0..n * n).map(|ij| d(ij / n, ij % n) as f32).collect();
        let got = mm_replay::lof::local_outlier_factor(&matrix, n, k).expect("lof");
        // Naive, in f64 on the same f32 distances: N_k(p), k-distance,
        // reach-dist, lrd and LOF as the module's docs define them.
        let dist = |i: usize, j: usize| f64::from(matrix[i * n + j]);
        let neighbours: Vec<Vec<usize>> = (0..n)
            .map(|p| {
                let mut o: Vec<usize> = (0..n).filter(|&o| o != p).collect();
                o.sort_by(|&a, &b| dist(p, a).total_cmp(&dist(p, b)).then(a.cmp(&b)));
                o.truncate(k);
                o
            })
            .collect();
        let k_distance: Vec<f64> = (0..n).map(|o| dist(o, neighbours[o][k - 1])).collect();
        let lrd: Vec<f64> = (0..n)
            .map(|p| {
                let mean = neighbours[p]
                    .iter()
                    .map(|&o| k_distance[o].max(dist(p, o)))
                    .sum::<f64>()
                    / k as f64;
                1.0 / (mean + 1e-10)
            })
            .collect();
        for p in 0..n {
            let lof = neighbours[p].iter().map(|&o| lrd[o] / lrd[p]).sum::<f64>() / k as f64;
            let g = f64::from(got[p]);
            prop_assert!(
                (g - lof).abs() <= 1e-3 * lof.abs().max(1.0),
                "point {}: {} != {} (n {}, k {})", p, g, lof, n, k
            );
        }
    }
}
