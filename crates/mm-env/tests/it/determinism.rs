//! Same seed, same bits; 1 thread or 2, same bits.

use mm_core::{Env, VecEnv};
use mm_env::{EnvConfig, Layout, MmEnv, ParVecEnv, SceneConfig};

fn scene(layout: Layout) -> SceneConfig {
    SceneConfig {
        layout,
        dynamic_obstacles: if layout == Layout::DynamicScene { 3 } else { 0 },
        ..SceneConfig::default()
    }
}

fn actions(i: usize) -> [f32; 2] {
    let t = i as f32 * 0.37;
    [t.sin(), (1.3 * t).cos()]
}

/// Two cross-room training environments of `config` in a vector seeded 5.
fn training_pair(config: &EnvConfig) -> ParVecEnv<MmEnv> {
    let envs = (0..2)
        .map(|_| MmEnv::training(config.clone(), scene(Layout::CrossRoom)).expect("env"))
        .collect();
    ParVecEnv::new(envs, 5, 1).expect("vector")
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn same_seed_gives_bit_identical_scenes_and_steps() {
    for layout in [
        Layout::CrossRoom,
        Layout::Warehouse,
        Layout::HomeScene,
        Layout::DynamicScene,
    ] {
        let run = || {
            let mut env =
                MmEnv::new(EnvConfig::default(), scene(layout), 20).expect("valid config");
            let first = env.reset(42).expect("reset");
            let mut out = vec![bits(&first.map), bits(&first.state)];
            let scene_dbg = format!("{:?}", env.scene());
            for i in 0..150 {
                let s = env.step(&actions(i)).expect("step");
                out.push(bits(&s.obs.state));
                out.push(bits(&s.obs.map));
                out.push(vec![s.reward.to_bits()]);
                if s.done() {
                    break;
                }
            }
            (scene_dbg, out)
        };
        let (a, b) = (run(), run());
        assert_eq!(a.0, b.0, "{layout:?}: scenes differ");
        assert!(a.1 == b.1, "{layout:?}: steps differ");
    }
    // Different seeds give different scenes.
    let mut env =
        MmEnv::new(EnvConfig::default(), scene(Layout::CrossRoom), 20).expect("valid config");
    env.reset(1).expect("reset");
    let one = format!("{:?}", env.scene());
    env.reset(2).expect("reset");
    assert_ne!(one, format!("{:?}", env.scene()));
}

#[test]
fn vec_env_is_identical_with_one_and_two_threads() {
    let run = |threads| {
        let envs = (0..4)
            .map(|_| {
                MmEnv::new(EnvConfig::default(), scene(Layout::DynamicScene), 5)
                    .expect("valid config")
            })
            .collect();
        let mut vec = ParVecEnv::new(envs, 7, threads).expect("a vector of environments");
        let mut out = vec![bits(&vec.reset().expect("reset").states)];
        let mut finished = 0;
        for i in 0..250 {
            let a: Vec<f32> = (0..4).flat_map(|e| actions(i * 4 + e)).collect();
            let s = vec.step(&a).expect("step");
            out.push(bits(&s.obs.states));
            out.push(bits(&s.obs.maps));
            out.push(bits(&s.rewards));
            finished += s.finished.iter().filter(|f| f.is_some()).count();
        }
        (out, finished)
    };
    let (one, f1) = run(1);
    let (two, f2) = run(2);
    assert!(
        f1 > 0,
        "some episodes must end (threshold 5) to exercise auto-reset"
    );
    assert_eq!(f1, f2);
    assert!(one == two, "results depend on the thread count");
}

/// With frame skip: one step of repeat k is k control periods with the
/// reward discounted, the state vector carries k / 10, and a vector saved
/// mid-episode after the repeat changed restores onto the same bits.
#[test]
fn frame_skip_repeats_observes_and_resumes_identically() {
    use mm_core::{Resumable as _, State};
    let config = EnvConfig {
        frame_skip: mm_env::FrameSkip {
            max: 4,
            min: 1,
            anneal_steps: 100,
            observe: true,
        },
        ..EnvConfig::default()
    };
    assert_eq!(config.frame_skip.at(0), 4);
    assert_eq!(config.frame_skip.at(50), 3, "4 - floor(0.5 * 3)");
    assert_eq!(config.frame_skip.at(1_000), 1);
    let floored = mm_env::FrameSkip {
        min: 2,
        ..config.frame_skip
    };
    assert_eq!(floored.at(50), 3);
    assert_eq!(floored.at(1_000), 2, "held at the floor");
    // Where training ends: the floor, `max` without an anneal, 1 when off.
    assert_eq!((config.frame_skip.last(), floored.last()), (1, 2));
    let held = mm_env::FrameSkip {
        anneal_steps: 0,
        ..floored
    };
    assert_eq!(held.last(), 4);
    assert_eq!(mm_env::FrameSkip::default().last(), 1);
    let plain = MmEnv::new(EnvConfig::default(), scene(Layout::CrossRoom), 20).expect("env");
    let mut skipping = MmEnv::new(config.clone(), scene(Layout::CrossRoom), 20).expect("env");
    assert_eq!(
        skipping.spec().obs.state_dim,
        plain.spec().obs.state_dim + 1
    );
    let mut plain = plain;
    let first = skipping.reset(3).expect("reset");
    plain.reset(3).expect("reset");
    assert_eq!(first.state.last(), Some(&0.1), "repeat 1 observed as 0.1");
    skipping.set_action_repeat(3, 0.5).expect("repeat 3");
    let a = [0.3, -0.2];
    let s = skipping.step(&a).expect("step");
    let r: Vec<f32> = (0..3)
        .map(|_| plain.step(&a).expect("step").reward)
        .collect();
    assert_eq!(s.reward, r[0] + 0.5 * r[1] + 0.25 * r[2]);
    assert_eq!(s.obs.state.last(), Some(&0.3));
    assert_eq!(
        skipping.episode_metrics().steps,
        3,
        "metrics count control periods"
    );
    assert!(skipping.set_action_repeat(0, 0.5).is_err());
    assert!(skipping.set_action_repeat(2, 1.5).is_err());

    let mut v = training_pair(&config);
    v.reset().expect("reset");
    for t in 0..40 {
        v.set_action_repeat(if t < 20 { 4 } else { 2 }, 0.99)
            .expect("repeat");
        let a = actions(t);
        v.step(&[a[0], a[1], a[1], a[0]]).expect("step");
    }
    let mut state = State::new();
    v.save_state("envs", &mut state).expect("saved");
    let mut w = training_pair(&config);
    w.load_state("envs", &state).expect("restored");
    for t in 40..80 {
        let a = actions(t);
        let (x, y) = (
            v.step(&[a[0], a[1], a[1], a[0]]).expect("step"),
            w.step(&[a[0], a[1], a[1], a[0]]).expect("step"),
        );
        assert_eq!(x, y, "step {t}");
    }
}

#[test]
fn an_annealed_random_share_follows_the_loops_steps_and_resumes_at_each_episodes_start() {
    use mm_core::{Resumable as _, State};
    use mm_env::{GoalKind, TrainTask};
    let config = EnvConfig {
        train_task: TrainTask::Segments,
        train_random_share: 1.0,
        train_random_anneal_steps: 1_000,
        ..EnvConfig::default()
    };
    assert_eq!(config.random_share_at(0), 1.0);
    assert_eq!(config.random_share_at(250), 0.75);
    assert_eq!(config.random_share_at(1_000), 0.0);
    assert_eq!(config.random_share_at(5_000), 0.0);
    let constant = EnvConfig {
        train_random_anneal_steps: 0,
        ..config.clone()
    };
    assert_eq!(constant.random_share_at(5_000), 1.0);
    let nothing = EnvConfig {
        train_random_share: 0.0,
        ..config.clone()
    };
    let bad = nothing.validate().expect_err("nothing to anneal");
    assert!(
        bad.to_string().contains("env.train_random_anneal_steps"),
        "{bad}"
    );

    // Every episode starting at step 0 is a random goal, none from 1,000 on.
    let mut e = MmEnv::training(config.clone(), scene(Layout::CrossRoom)).expect("env");
    for seed in 0..8 {
        e.set_env_steps(0);
        e.reset(seed).expect("reset");
        assert_eq!(e.scene().goals[0].kind, GoalKind::Reach, "seed {seed}");
        e.set_env_steps(1_000);
        e.reset(seed).expect("reset");
        assert_ne!(e.scene().goals[0].kind, GoalKind::Reach, "seed {seed}");
    }

    // Episodes begun at step 0 (random goals) and saved at step 2,000 (where
    // a reset draws segments) replay as the random goals they are.
    let mut v = training_pair(&config);
    v.reset().expect("reset");
    for t in 0..10 {
        v.set_env_steps(2_000 + t as u64);
        let a = actions(t);
        let s = v.step(&[a[0], a[1], a[1], a[0]]).expect("step");
        assert!(s.final_obs.iter().all(Option::is_none), "no episode ends");
    }
    assert!(
        v.envs()
            .iter()
            .all(|e| e.scene().goals[0].kind == GoalKind::Reach)
    );
    let mut state = State::new();
    v.save_state("envs", &mut state).expect("saved");
    let mut w = training_pair(&config);
    w.set_env_steps(2_010);
    w.load_state("envs", &state)
        .expect("restored at the episodes' start");
    for t in 10..60 {
        v.set_env_steps(2_000 + t as u64);
        w.set_env_steps(2_000 + t as u64);
        let a = actions(t);
        let (x, y) = (
            v.step(&[a[0], a[1], a[1], a[0]]).expect("step"),
            w.step(&[a[0], a[1], a[1], a[0]]).expect("step"),
        );
        assert_eq!(x, y, "step {t}");
    }
}
