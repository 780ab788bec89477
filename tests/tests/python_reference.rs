//! The reference the Python package's tests compare against
//! (`python/tests/data/reference.json`): the rewards of a fixed action
//! sequence on cross-room, and the oracle's outcomes on the first 20
//! evaluation episodes of seed 0, as `mm-env` computes them. The Python
//! tests replay both through the `sgmm` bindings and must agree exactly.
//! `UPDATE_EXPECT=1 cargo test --test python_reference` rewrites the file.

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
