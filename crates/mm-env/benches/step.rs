//! Simulator throughput: `cargo bench -p mm-env`.
//!
//! `step/<layout>` is one `MmEnv::step` (base motion and collision, movers,
//! EE plan, IK, local map, state vector, reward) under a smooth pseudo-random
//! policy, resetting when an episode ends (a reset is counted in the step that
//! ends the episode, so its cost is amortised); `step_only/<layout>` times the
//! steps alone and `reset/<layout>` the resets (scene generation with its
//! solvability check). `vec_step_8_envs/<threads>` steps 8 environments together.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_core::{Env, VecEnv};
use mm_env::{EnvConfig, Layout, MmEnv, ParVecEnv, SceneConfig};

fn action(i: u64) -> [f32; 2] {
    let t = i as f32 * 0.05;
    [0.8 * t.sin(), 0.6 * (0.7 * t).cos()]
}

fn scene(layout: Layout) -> SceneConfig {
    SceneConfig {
        layout,
        dynamic_obstacles: if layout == Layout::DynamicScene { 4 } else { 0 },
        ..SceneConfig::default()
    }
}

fn benches(c: &mut Criterion) {
    for layout in [Layout::CrossRoom, Layout::DynamicScene] {
        let mut env = MmEnv::new(EnvConfig::default(), scene(layout), 20).expect("valid config");
        env.reset(1).expect("reset");
        let (mut i, mut episode) = (0u64, 1u64);
        c.bench_function(&format!("step/{}", layout.name()), |b| {
            b.iter(|| {
                i += 1;
                let s = env.step(&action(i)).expect("step");
                if s.done() {
                    episode += 1;
                    env.reset(episode).expect("reset");
                }
                black_box(s.reward)
            })
        });
        // The step alone: resets happen outside the timed region.
        c.bench_function(&format!("step_only/{}", layout.name()), |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    i += 1;
                    let start = std::time::Instant::now();
                    let s = env.step(&action(i)).expect("step");
                    total += start.elapsed();
                    if black_box(s.done()) {
                        episode += 1;
                        env.reset(episode).expect("reset");
                    }
                }
                total
            })
        });
        c.bench_function(&format!("reset/{}", layout.name()), |b| {
            b.iter(|| {
                episode += 1;
                black_box(env.reset(episode).expect("reset").state[0])
            })
        });
        env.reset(episode + 1).expect("reset");
    }
    for threads in [1, 2] {
        let envs = (0..8)
            .map(|_| {
                MmEnv::new(EnvConfig::default(), scene(Layout::CrossRoom), 20)
                    .expect("valid config")
            })
            .collect();
        let mut vec = ParVecEnv::new(envs, 3, threads).expect("a vector of environments");
        vec.reset().expect("reset");
        let mut i = 0u64;
        c.bench_function(&format!("vec_step_8_envs/{threads}_threads"), |b| {
            b.iter(|| {
                i += 1;
                let a: Vec<f32> = (0..8).flat_map(|e| action(i + 97 * e)).collect();
                black_box(vec.step(&a).expect("step").rewards[0])
            })
        });
    }
}

criterion_group!(step, benches);
criterion_main!(step);
