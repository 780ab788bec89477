//! Small SAC configurations and random observations for SAC's tests and
//! for `mm-method`'s agent tests (included there by path).
#![allow(dead_code, reason = "each test binary uses a part")]

use mm_core::{ObsBatch, ObsSpec, Observation, StepInfo};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_replay::{Store, StoreConfig, TransitionBatch};
use mm_sac::SacConfig;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

/// A small SAC on 8 x 8 maps and 3-value states.
pub(crate) fn config() -> SacConfig {
    SacConfig {
        encoder: MapEncoderConfig {
            map_side: 8,
            channels: [2, 2, 2],
            state_dim: 3,
            hidden: vec![16],
            output: 16,
            layer_norm: false,
        },
        hidden: vec![16],
        action_dim: 2,
        gamma: 0.9,
        tau: 0.05,
        lr: LrSchedule::constant(3e-3),
        init_alpha: 0.5,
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

pub(crate) fn obs(rng: &mut ChaCha8Rng) -> Observation {
    Observation {
        map: (0..64)
            .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.2)))
            .collect(),
        state: (0..3).map(|_| rng.random::<f32>() - 0.5).collect(),
    }
}

/// A batch from a store of random transitions whose reward is the first
/// state value (learnable).
pub(crate) fn batch(n: usize, seed: u64) -> TransitionBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut store = Store::new(StoreConfig {
        capacity: 10_000,
        map_cells: 64,
        state_dim: 3,
        action_dim: 2,
        windows: None,
    })
    .expect("store");
    for _ in 0..4 {
        let mut e = mm_core::Episode::start(obs(&mut rng));
        for _ in 0..50 {
            let o = obs(&mut rng);
            let r = o.state[0];
            e.push(
                vec![rng.random_range(-1.0..1.0), 0.3],
                r,
                o,
                StepInfo::default(),
            );
        }
        store.add(&e).expect("add");
    }
    let mut b = TransitionBatch::default();
    store
        .sample_transitions(n, &mut rng, &mut b)
        .expect("sample");
    b
}

pub(crate) fn obs_batch(n: usize, seed: u64) -> ObsBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = ObsSpec {
        map_side: 8,
        map_resolution: 0.1,
        state_dim: 3,
    };
    let mut b = ObsBatch::with_capacity(spec, n);
    for _ in 0..n {
        b.push(&obs(&mut rng)).expect("push");
    }
    b
}
