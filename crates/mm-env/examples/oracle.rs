//! Runs the oracle on a few episodes of a layout and renders each:
//! `cargo run --release -p mm-env --example oracle -- cross-room 10 /tmp/renders`.
#![expect(clippy::print_stdout, reason = "an example reports on standard output")]

use std::path::PathBuf;

use mm_core::{Env as _, TcrCriterion, aggregate};
use mm_env::{EnvConfig, Layout, MmEnv, SceneConfig, render_episode};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let layout = match args.get(1).map(String::as_str).unwrap_or("cross-room") {
        "warehouse" => Layout::Warehouse,
        "home-scene" => Layout::HomeScene,
        "dynamic-scene" => Layout::DynamicScene,
        _ => Layout::CrossRoom,
    };
    let n: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let out = args.get(3).map(PathBuf::from);
    let dynamic = if layout == Layout::DynamicScene { 4 } else { 0 };
    let scene = SceneConfig {
        layout,
        dynamic_obstacles: dynamic,
        ..SceneConfig::default()
    };
    let mut env = MmEnv::new(EnvConfig::default(), scene, 20)?;
    env.record_trace(out.is_some());
    let mut episodes = Vec::new();
    for seed in 0..n {
        env.reset(seed)?;
        let m = loop {
            let a = env.oracle_action();
            if env.step(&a)?.done() {
                break env.episode_metrics();
            }
        };
        println!(
            "seed {seed}: completed {} ik {} collisions {} steps {}/{} goal {}",
            m.completed,
            m.ik_failures,
            m.base_collisions,
            m.steps,
            env.step_limit(),
            env.goal_index()
        );
        if let Some(dir) = &out {
            std::fs::create_dir_all(dir)?;
            let path = dir.join(format!("{}-{seed}.png", layout.name()));
            render_episode(
                env.scene(),
                &env.scene().world,
                env.footprint(),
                env.trace(),
                &path,
            )?;
        }
        episodes.push(m);
    }
    let a = aggregate(&[episodes], TcrCriterion::default());
    println!(
        "TCR {:.1} PSR {:.1} AIKF {:.2} ABC {:.2}",
        a.tcr.mean, a.psr.mean, a.aikf.mean, a.abc.mean
    );
    Ok(())
}
