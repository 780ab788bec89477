//! `cargo xtask plan-check <RUN>`: how well a finished `ours` run's world
//! model ranks the planner's candidates against the simulator
//! (`mm_experiment::plan_check`); prints the summary and writes every
//! probe to `<RUN>/plan-check/<SETTINGS>/probes.jsonl` and the summary
//! beside it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, Result};
use mm_experiment::{PlanCheckBudget, plan_check, reevaluation_dir};

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// A finished `ours` run folder (`runs/<scene>/ours/seed-<n>/`).
    run: PathBuf,
    /// Validation episodes driven by the planner.
    #[arg(long, default_value_t = 5)]
    episodes: u64,
    /// Probe every N-th planned step of an episode.
    #[arg(long, default_value_t = 10)]
    every: u64,
    /// Evaluation settings to check under (`planner.KEY=VALUE`,
    /// `eval.KEY=VALUE`), as for `xtask evaluate`.
    #[arg(long = "set", value_name = "planner.KEY=VALUE")]
    overrides: Vec<String>,
    /// Check a run even if its config files changed since it was trained
    /// (a warning, not a refusal; networks of other sizes still fail to
    /// load).
    #[arg(long)]
    allow_config_drift: bool,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let started = std::time::Instant::now();
    let budget = PlanCheckBudget {
        episodes: args.episodes,
        every: args.every,
        allow_config_drift: args.allow_config_drift,
    };
    let check = plan_check(&args.configs, &args.run, &args.overrides, budget, |e, n| {
        eprintln!(
            "plan-check: {e}/{} episodes, {n} probes ({:.0} s)",
            args.episodes,
            started.elapsed().as_secs_f64()
        );
    })?;
    if let Some(d) = &check.config_drift {
        eprintln!("warning: {d}");
    }
    let md = check.markdown();
    println!("{md}");
    let label = reevaluation_dir(&args.run, &args.overrides);
    let out = args
        .run
        .join("plan-check")
        .join(label.file_name().unwrap_or_default());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("probes.jsonl"), check.probes_jsonl())
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("summary.md"), &md)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("probes: {}", out.join("probes.jsonl").display());
    Ok(ExitCode::SUCCESS)
}
