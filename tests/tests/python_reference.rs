//! The reference the Python package's tests compare against
//! (`python/tests/data/reference.json`): the rewards of a fixed action
//! sequence on cross-room, and the oracle's outcomes on the first 20
//! evaluation episodes of seed 0, as `mm-env` computes them. The Python
//! tests replay both through the `sgmm` bindings and must agree exactly.
//! A tiny SAC checkpoint (`sac-tiny.safetensors`) and its actions on the
//! first observations of that episode (`sac-tiny.json`) are the reference
//! of the package's policy loader.
//! `UPDATE_EXPECT=1 cargo test --test python_reference` rewrites the files.

use mm_core::{Env as _, TcrCriterion, derive_seed};
use mm_env::{EnvConfig, MmEnv, SceneConfig};

const RESET_SEED: u64 = 3;
const STEPS: usize = 60;
const ORACLE_EPISODES: u64 = 20;
const THRESHOLD: u32 = 20;

fn cross_room() -> MmEnv {
    let scene: toml::Table =
        toml::from_str(include_str!("../../configs/scenes/cross-room.toml")).expect("scene file");
    let scene: SceneConfig = scene["scene"].clone().try_into().expect("scene section");
    MmEnv::new(EnvConfig::default(), scene, THRESHOLD).expect("valid config")
}

#[test]
fn the_python_packages_reference_is_what_mm_env_computes() {
    let mut env = cross_room();
    // `reset(seed=s)` in Python starts the simulator's episode
    // `derive_seed(s, [0])`.
    let episode_seed = derive_seed(RESET_SEED, &[0]);
    env.reset(episode_seed).expect("reset");
    let mut actions = Vec::new();
    let mut rewards = Vec::new();
    for k in 0..STEPS {
        let t = k as f32;
        let a = [0.6 * (0.3 * t).sin(), 0.8 * (0.17 * t).cos()];
        let step = env.step(&a).expect("step");
        actions.push(a);
        rewards.push(step.reward);
        if step.done() {
            break;
        }
    }
    let criterion = TcrCriterion {
        failure_threshold: THRESHOLD,
    };
    let mut seeds = Vec::new();
    let mut completed = Vec::new();
    for e in 0..ORACLE_EPISODES {
        let seed = mm_experiment::eval_episode_seed(0, e);
        env.reset(seed).expect("reset");
        let m = loop {
            let a = env.oracle_action();
            if env.step(&a).expect("step").done() {
                break env.episode_metrics();
            }
        };
        seeds.push(seed);
        completed.push(m.task_completed(criterion));
    }
    let tcr = 100.0 * completed.iter().filter(|&&c| c).count() as f64 / completed.len() as f64;
    let reference = serde_json::json!({
        "scene": "cross-room",
        "failure_threshold": THRESHOLD,
        "reset_seed": RESET_SEED,
        "actions": actions,
        "rewards": rewards,
        "oracle": {
            "episode_seeds": seeds,
            "task_completed": completed,
            "tcr": tcr,
        },
    });
    let text = serde_json::to_string_pretty(&reference).expect("json") + "\n";
    expect_test::expect_file!["../../python/tests/data/reference.json"].assert_eq(&text);
}

/// A SAC for cross-room's observations with tiny networks (a small file).
fn tiny_sac() -> mm_sac::Sac {
    let config = mm_sac::SacConfig {
        encoder: mm_nn::MapEncoderConfig {
            map_side: 30,
            channels: [2, 2, 2],
            state_dim: mm_env::STATE_DIM,
            hidden: vec![8],
            output: 8,
            layer_norm: false,
        },
        hidden: vec![8],
        action_dim: 2,
        gamma: 0.99,
        tau: 0.005,
        lr: mm_nn::LrSchedule::constant(3e-4),
        init_alpha: 0.1,
        target_entropy: None,
        grad_clip: None,
        clip_norm: mm_nn::ClipNorm::PerTensor,
        critic_loss: mm_sac::CriticLoss::Mse,
        critic_layer_norm: false,
        state_input: mm_sac::StateInput::Raw,
        bc_alpha: None,
        bc_q_filter: false,
    };
    mm_sac::Sac::new(config, 7).expect("valid config")
}

#[test]
fn the_python_packages_sac_fixture_is_what_mm_sac_computes() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/tests/data");
    let fixture = data.join("sac-tiny.safetensors");
    let mut fresh = tiny_sac();
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        fresh.save(&fixture).expect("write the fixture");
    }
    // Its deterministic actions on the reference episode's first steps,
    // which a freshly made SAC of the same seed shares (the file's header
    // order is not fixed, so the bytes are not compared).
    let mut sac = mm_sac::Sac::from_checkpoint(&fixture, 0)
        .expect("the fixture loads (UPDATE_EXPECT=1 writes it)");
    let mut env = cross_room();
    let first = env.reset(derive_seed(RESET_SEED, &[0])).expect("reset");
    let mut observations = vec![first];
    for a in [[0.5f32, 0.2], [0.4, -0.3]] {
        observations.push(env.step(&a).expect("step").obs);
    }
    let spec = env.spec().obs;
    let mut batch = mm_core::ObsBatch::with_capacity(spec, observations.len());
    for o in &observations {
        batch.push(o).expect("push");
    }
    let mut actions = vec![0.0; 2 * observations.len()];
    sac.act(&batch, mm_core::ActMode::Deterministic, &mut actions)
        .expect("act");
    let mut again = vec![0.0; actions.len()];
    fresh
        .act(&batch, mm_core::ActMode::Deterministic, &mut again)
        .expect("act");
    assert_eq!(
        actions, again,
        "the fixture is stale: UPDATE_EXPECT=1 rewrites it"
    );
    let reference = serde_json::json!({
        "maps": observations.iter().map(|o| o.map.clone()).collect::<Vec<_>>(),
        "states": observations.iter().map(|o| o.state.clone()).collect::<Vec<_>>(),
        "actions": actions.chunks(2).map(<[f32]>::to_vec).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string(&reference).expect("json") + "\n";
    expect_test::expect_file!["../../python/tests/data/sac-tiny.json"].assert_eq(&text);
}
