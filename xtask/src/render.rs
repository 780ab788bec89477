//! `cargo xtask render <scene> --seed N`: a top-down PNG of one episode,
//! driven by a scripted controller or by a trained SAC checkpoint.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, Result, bail};
use mm_core::{ActMode, Env as _, ObsBatch, Policy as _};
use mm_env::{MmEnv, render_episode};
use mm_experiment::runs::read_record;
use mm_experiment::{MethodKind, Selection, eval_episode_seed, resolve, sac_agent_config};
use mm_method::SacAgent;

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// Scene: a file stem of configs/scenes/.
    scene: String,
    /// Evaluation episode to render (its scene and start come from this index).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Controller: oracle, random, or a learning method's name with
    /// --checkpoint.
    #[arg(long, default_value = "oracle")]
    method: String,
    /// A SAC checkpoint (`runs/<scene>/<method>/seed-<n>/sac.safetensors`)
    /// to drive the base deterministically, as in evaluation. When its
    /// folder holds the run's `run.json`, the run's method, profile,
    /// overrides and seed are used instead of --method, --profile and
    /// --run-seed.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Profile the checkpoint was trained with (its network sizes).
    #[arg(long, default_value = "default")]
    profile: String,
    /// Seed of the run (its evaluation episodes are derived from it).
    #[arg(long, default_value_t = 0)]
    run_seed: u64,
    /// Output PNG [default: runs/render/<scene>-<seed>.png].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
}

/// The configuration layers and run seed to render with: those of the run
/// the checkpoint belongs to when its folder has a `run.json` (method,
/// profile, `--set` overrides and seed, so that a checkpoint trained with
/// overrides loads), else `--method`, `--profile` and `--run-seed`.
fn selection(args: &Args) -> Result<(Selection, u64)> {
    let record = match args.checkpoint.as_deref().and_then(Path::parent) {
        Some(dir) => read_record(dir)?,
        None => None,
    };
    Ok(match record {
        Some(rec) => {
            let r = rec.run;
            println!(
                "configuration of run {} (method {}, profile {}, overrides [{}])",
                r.label(),
                r.method,
                r.profile,
                r.overrides.join(", ")
            );
            let seed = r.seed;
            (
                Selection {
                    scene: args.scene.clone(),
                    method: r.method,
                    profile: r.profile,
                    overrides: r.overrides,
                },
                seed,
            )
        }
        None => (
            Selection {
                scene: args.scene.clone(),
                method: args.method.clone(),
                profile: args.profile.clone(),
                overrides: vec![],
            },
            args.run_seed,
        ),
    })
}

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let (selection, run_seed) = selection(args)?;
    let r = resolve(&args.configs, &selection)?;
    let c = &r.config;
    let scripted = matches!(c.method.kind, MethodKind::Oracle | MethodKind::Random);
    let mut agent = match (&args.checkpoint, scripted) {
        (None, true) => None,
        (Some(path), false) => {
            let mut agent = SacAgent::new(sac_agent_config(c)?, run_seed)?;
            agent
                .sac_mut()
                .load(path)
                .with_context(|| format!("loading {}", path.display()))?;
            Some(agent)
        }
        (None, false) => bail!(
            "--method {} is learned: give its --checkpoint (runs/<scene>/<method>/seed-<n>/sac.safetensors)",
            selection.method
        ),
        (Some(_), true) => bail!(
            "--checkpoint needs a learning method, not {}",
            selection.method
        ),
    };
    let mut env = MmEnv::new(c.env.clone(), c.scene.clone(), c.eval.failure_threshold)?;
    env.record_trace(true);
    let first_seed = if scripted { c.run.first_seed } else { run_seed };
    let episode_seed = eval_episode_seed(first_seed, args.seed);
    let mut obs = env.reset(episode_seed)?;
    let spec = env.spec();
    let mut i = 0u64;
    let metrics = loop {
        i += 1;
        let t = i as f32 * 0.37;
        let a = if let Some(agent) = &mut agent {
            let batch = ObsBatch::from_observations(spec.obs, [&obs])?;
            let mut a = [0.0; 2];
            agent.act(&batch, ActMode::Deterministic, &mut a)?;
            a
        } else if c.method.kind == MethodKind::Oracle {
            env.oracle_action()
        } else {
            [t.sin(), (1.7 * t).cos()]
        };
        let s = env.step(&a)?;
        let done = s.done();
        obs = s.obs;
        if done {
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
