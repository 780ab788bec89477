//! `cargo xtask experiment <scene>`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use mm_experiment::{Plan, RunSpec, Selection, resolve};

use crate::plan::{ExecArgs, report_runs, run_plan};

/// The methods `experiment` runs when `--method` is not given.
pub(crate) const DEFAULT_METHODS: &[&str] = &["ours", "n2m2", "oracle"];

/// The five ablations of the paper's Table 4, beside the full method.
pub(crate) const ABLATION_METHODS: &[&str] = &[
    "ours",
    "ours-no-aes",
    "ours-no-ptc",
    "ours-no-pies",
    "ours-no-mpfp-train",
    "ours-no-mpfp-eval",
];

/// The methods `transfer` evaluates when `--method` is not given.
pub(crate) const TRANSFER_METHODS: &[&str] = &["ours", "n2m2"];

/// Flags every planning command shares.
#[derive(Debug, clap::Args)]
pub(crate) struct Common {
    /// Budget profile: a file stem of configs/profiles/ (default, quick, smoke, paper).
    #[arg(long, default_value = "default")]
    profile: String,
    /// Number of seeds (overrides the profile's run.seeds).
    #[arg(long)]
    seeds: Option<usize>,
    /// Output folder of the runs.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Override one key, e.g. --set sac.batch_size=128 (repeatable; applied
    /// after the files, in order).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
    #[command(flatten)]
    exec: ExecArgs,
}

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// Scene: a file stem of configs/scenes/ (cross-room, warehouse,
    /// home-scene, dynamic-scene).
    scene: String,
    /// Methods, comma-separated file stems of configs/methods/
    /// [default: ours,n2m2,oracle]. `ours` and its ablations (`ours-no-aes`,
    /// `ours-no-ptc`, ...) train SAC + RSSM and plan, `n2m2` trains SAC,
    /// `dreamerv3` trains the RSSM and an actor-critic in its imagination,
    /// `tdmpc2` trains TD-MPC2's latent model and plans with MPPI,
    /// `oracle` and `random` are evaluated.
    #[arg(long, value_delimiter = ',')]
    method: Vec<String>,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, clap::Args)]
pub(crate) struct AblationArgs {
    /// Scene (the paper's Table 4 is on cross-room).
    scene: String,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, clap::Args)]
pub(crate) struct TransferArgs {
    /// The scene the checkpoints are trained on.
    #[arg(long)]
    from: String,
    /// The scenes they are evaluated on, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    to: Vec<String>,
    /// Learning methods, comma-separated [default: ours,n2m2].
    #[arg(long, value_delimiter = ',')]
    method: Vec<String>,
    #[command(flatten)]
    common: Common,
}

fn methods_or(given: &[String], default: &[&str]) -> Result<Vec<String>> {
    let methods: Vec<String> = if given.is_empty() {
        default.iter().map(|m| (*m).to_owned()).collect()
    } else {
        given.to_vec()
    };
    if let Some(dup) = methods
        .iter()
        .enumerate()
        .find_map(|(i, m)| methods[..i].contains(m).then_some(m))
    {
        bail!("method `{dup}` is listed twice");
    }
    Ok(methods)
}

/// Resolves `method` on `scene` with the flags (so a bad name or key fails
/// before any work), prints the configuration, and returns one run per seed.
fn seed_runs(c: &Common, scene: &str, method: &str, from: Option<&str>) -> Result<Vec<RunSpec>> {
    let mut overrides = c.overrides.clone();
    if let Some(n) = c.seeds {
        overrides.push(format!("run.seeds={n}"));
    }
    let selection = Selection {
        scene: scene.to_owned(),
        method: method.to_owned(),
        profile: c.profile.clone(),
        overrides: overrides.clone(),
    };
    let r = resolve(&c.configs, &selection)?;
    println!(
        "# ---- resolved configuration: {} / {} ----",
        r.scene, r.method
    );
    print!("{}", r.to_toml());
    println!();
    let run = &r.config.run;
    Ok((0..run.seeds as u64)
        .map(|s| RunSpec {
            scene: scene.to_owned(),
            method: method.to_owned(),
            profile: c.profile.clone(),
            overrides: overrides.clone(),
            seed: run.first_seed + s,
            from: from.map(str::to_owned),
            evaluates: r.config.method.evaluates.clone(),
        })
        .collect())
}

/// `runs` with the runs whose checkpoints they read added where missing
/// (an evaluation variant's method; transfer adds its training runs
/// itself): the runs that train, then the sources not among them, then
/// the runs that read checkpoints, each once, otherwise in order.
fn with_sources(runs: Vec<RunSpec>) -> Vec<RunSpec> {
    let (readers, trainers): (Vec<RunSpec>, Vec<RunSpec>) =
        runs.into_iter().partition(|r| r.source().is_some());
    let sources: Vec<RunSpec> = readers.iter().filter_map(RunSpec::source).collect();
    let mut out: Vec<RunSpec> = Vec::with_capacity(trainers.len() + readers.len());
    for r in trainers.into_iter().chain(sources).chain(readers) {
        if !out.contains(&r) {
            out.push(r);
        }
    }
    out
}

fn plan_and_run(c: &Common, name: &str, runs: Vec<RunSpec>) -> Result<ExitCode> {
    let plan = Plan::new(&c.configs, &c.out, with_sources(runs))?;
    let path = c.out.join("plans").join(format!("{name}.jsonl"));
    if let Some(done) = run_plan(&plan, &path, &c.exec)? {
        report_runs(&c.out, name, done)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `xtask experiment <scene>`.
pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let methods = methods_or(&args.method, DEFAULT_METHODS)?;
    let mut runs = Vec::new();
    for m in &methods {
        runs.extend(seed_runs(&args.common, &args.scene, m, None)?);
    }
    plan_and_run(&args.common, &format!("experiment-{}", args.scene), runs)
}

/// `xtask ablation <scene>`.
pub(crate) fn ablation(args: &AblationArgs) -> Result<ExitCode> {
    let mut runs = Vec::new();
    for m in ABLATION_METHODS {
        runs.extend(seed_runs(&args.common, &args.scene, m, None)?);
    }
    plan_and_run(&args.common, &format!("ablation-{}", args.scene), runs)
}

/// `xtask transfer --from <scene> --to <scenes>`: the training runs on the
/// source scene (skipped when done), then every checkpoint evaluated on
/// every target scene.
pub(crate) fn transfer(args: &TransferArgs) -> Result<ExitCode> {
    let methods = methods_or(&args.method, TRANSFER_METHODS)?;
    if let Some(t) = args.to.iter().find(|t| **t == args.from) {
        bail!("--to {t}: the scene trained on is not a transfer target");
    }
    let mut runs = Vec::new();
    for m in &methods {
        runs.extend(seed_runs(&args.common, &args.from, m, None)?);
    }
    for to in &args.to {
        for m in &methods {
            runs.extend(seed_runs(&args.common, to, m, Some(&args.from))?);
        }
    }
    plan_and_run(&args.common, &format!("transfer-{}", args.from), runs)
}
