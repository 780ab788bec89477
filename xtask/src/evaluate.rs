//! `cargo xtask evaluate <RUN>... --set eval.<key>=<value> [--on <scene>]`:
//! the networks of finished runs evaluated again under other evaluation
//! settings (the `eval` section and the planner's evaluation settings),
//! on their own scene or transferred to another
//! (`mm_experiment::reevaluate_run_on`), no training; prints a line per
//! run and the table.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use mm_core::{ResultsTable, SeedMetrics, aggregate};
use mm_experiment::reevaluate_run_on;

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// Run folders (`runs/<scene>/<method>/seed-<n>/`) of one method,
    /// finished; their seeds become the table's.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// `eval.<key>=<value>` and `planner.<key>=<value>` overrides (only
    /// evaluation settings: the networks stay the run's; the planner's
    /// search and evaluation horizon, not its training schedule).
    #[arg(long = "set", value_name = "eval.KEY=VALUE")]
    overrides: Vec<String>,
    /// Evaluate on this scene instead of the one the runs trained on: the
    /// networks transferred without retraining, as `cargo xtask transfer`
    /// evaluates them, with the `--set` settings on top (episodes in
    /// `<RUN>/evaluations/on-<SCENE>/<SETTINGS>/`).
    #[arg(long, value_name = "SCENE")]
    on: Option<String>,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let mut per_seed = Vec::new();
    let mut first: Option<(String, String, mm_core::TcrCriterion)> = None;
    for dir in &args.runs {
        let started = std::time::Instant::now();
        let r = reevaluate_run_on(&args.configs, dir, args.on.as_deref(), &args.overrides)?;
        match &first {
            Some((m, _, _)) if *m != r.run.method => bail!(
                "{}: method {}, the runs before it {m}: one method per table",
                dir.display(),
                r.run.method
            ),
            Some(_) => {}
            None => first = Some((r.run.method.clone(), r.run.scene.clone(), r.criterion)),
        }
        let s = SeedMetrics::from_episodes(&r.episodes, r.criterion);
        println!(
            "{} (seed {}): TCR {:.0} PSR {:.0} AIKF {:.1} ABC {:.1} goals {:.0}% ({} episodes, {:.0} s): {}",
            dir.display(),
            r.run.seed,
            s.tcr,
            s.psr,
            s.aikf,
            s.abc,
            s.goal_rate,
            s.episodes,
            started.elapsed().as_secs_f64(),
            r.written.display()
        );
        per_seed.push(r.episodes);
    }
    let Some((method, scene, criterion)) = first else {
        bail!("no run given");
    };
    let scene = args.on.clone().unwrap_or(scene);
    let mut table = ResultsTable::default();
    table.insert(&method, &scene, aggregate(&per_seed, criterion));
    println!("\n{}", table.to_markdown());
    Ok(ExitCode::SUCCESS)
}
