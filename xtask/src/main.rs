//! `cargo xtask`: the command line of the toolkit. It parses arguments and
//! calls the library crates; the logic it drives lives (and is tested) there.
#![expect(
    clippy::print_stdout,
    reason = "a command-line program reports on standard output"
)]

mod evaluate;
mod experiment;
mod plan;
mod plan_check;
mod render;
mod ui;
mod verify;
mod verify_env;
mod verify_kinematics;
mod verify_planner;
mod verify_sac;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// Experiments and slow checks of the mobile-manipulation toolkit.
#[derive(Debug, Parser)]
#[command(name = "cargo xtask", bin_name = "cargo xtask", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train and evaluate methods on one scene (paper, Tables 1 and 2).
    ///
    /// Resolves the configuration of every selected method from
    /// configs/scenes/<SCENE>.toml, configs/methods/<METHOD>.toml,
    /// configs/profiles/<PROFILE>.toml and the --set overrides, in that order,
    /// and prints it.
    ///
    /// Every (method, seed) is a run with its own folder,
    /// <OUT>/<SCENE>/<METHOD>/seed-<N>/; a run already done with the same
    /// configuration is skipped, one made with another configuration is an
    /// error. The plan is written to <OUT>/plans/experiment-<SCENE>.jsonl,
    /// the tables and plots to <OUT>/reports/experiment-<SCENE>/.
    Experiment(experiment::Args),
    /// The paper's Table 4: the full method and its five ablations (w/o AES,
    /// w/o p_tc, w/o p_ies, w/o MPFP in training, w/o MPFP in evaluation) on
    /// one scene; report in <OUT>/reports/ablation-<SCENE>/.
    Ablation(experiment::AblationArgs),
    /// The paper's Table 3: checkpoints trained on --from evaluated on each
    /// --to scene without retraining (the training runs are part of the
    /// plan and skipped when done); report in
    /// <OUT>/reports/transfer-<FROM>/.
    Transfer(experiment::TransferArgs),
    /// Tables and plots from the finished runs under a folder, without
    /// recomputing anything.
    Report(plan::ReportArgs),
    /// Execute one run of a written plan: --index I, or the index a cluster
    /// gives (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX).
    Run(plan::RunArgs),
    /// Write a cluster script for a plan: `slurm` (an sbatch job array) or
    /// `k8s` (a Kubernetes Indexed Job).
    Emit(plan::EmitArgs),
    /// Evaluate the networks of finished runs again under other evaluation
    /// settings (`--set eval.KEY=VALUE`), without training; episodes in
    /// <RUN>/evaluations/<SETTINGS>/episodes.jsonl, the table printed.
    Evaluate(evaluate::Args),
    /// How well a finished `ours` run's world model ranks the planner's
    /// candidates against real rollouts in the simulator, and what a trust
    /// margin would keep; probes in <RUN>/plan-check/<SETTINGS>/.
    PlanCheck(plan_check::Args),
    /// Run slow known-answer checks; each ends with `PASS <check>` or
    /// `FAIL <check>: <why>` and a failing check exits non-zero.
    Verify(verify::Args),
    /// Render a top-down PNG of a scene and one episode of a scripted
    /// controller (oracle or random) in it.
    Render(render::Args),
}

/// The `configs/` folder of this checkout.
fn default_configs_dir() -> PathBuf {
    let xtask = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    xtask.parent().unwrap_or(xtask).join("configs")
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Experiment(args) => experiment::run(&args),
        Command::Ablation(args) => experiment::ablation(&args),
        Command::Transfer(args) => experiment::transfer(&args),
        Command::Report(args) => plan::report(&args),
        Command::Run(args) => plan::run(&args),
        Command::Emit(args) => plan::emit(&args),
        Command::Evaluate(args) => evaluate::run(&args),
        Command::PlanCheck(args) => plan_check::run(&args),
        Command::Verify(args) => verify::run(&args),
        Command::Render(args) => render::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            // One line: the error and its causes joined.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
