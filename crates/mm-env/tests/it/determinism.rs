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
