//! `cargo xtask render <scene> --seed N`: a top-down PNG of one episode.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, Result, bail};
use mm_core::Env as _;
use mm_env::{MmEnv, render_episode};
use mm_experiment::{MethodKind, Selection, eval_episode_seed, resolve};

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// Scene: a file stem of configs/scenes/.
    scene: String,
    /// Evaluation episode to render (its scene and start come from this index).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Controller: oracle or random.
    #[arg(long, default_value = "oracle")]
    method: String,
    /// Output PNG [default: runs/render/<scene>-<seed>.png].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let selection = Selection {
        scene: args.scene.clone(),
        method: args.method.clone(),
        profile: "quick".into(),
        overrides: vec![],
    };
    let r = resolve(&args.configs, &selection)?;
    let c = &r.config;
    if !matches!(c.method.kind, MethodKind::Oracle | MethodKind::Random) {
        bail!("render drives a scripted controller: use --method oracle or --method random");
    }
    let mut env = MmEnv::new(c.env.clone(), c.scene.clone(), c.eval.failure_threshold)?;
    env.record_trace(true);
    let episode_seed = eval_episode_seed(c.run.first_seed, args.seed);
    env.reset(episode_seed)?;
    let mut i = 0u64;
    let metrics = loop {
        i += 1;
        let t = i as f32 * 0.37;
        let a = if c.method.kind == MethodKind::Oracle {
            env.oracle_action()
        } else {
            [t.sin(), (1.7 * t).cos()]
        };
        let s = env.step(&a)?;
        if s.done() {
            break env.episode_metrics();
        }
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/render/{}-{}.png", args.scene, args.seed)));
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    render_episode(
        env.scene(),
        &env.scene().world,
        env.footprint(),
        env.trace(),
        &out,
    )?;
    println!(
        "{}: {} steps, completed {}, {} IK failures, {} collisions -> {}",
        args.scene,
        metrics.steps,
        metrics.completed,
        metrics.ik_failures,
        metrics.base_collisions,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
