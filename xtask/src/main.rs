//! `cargo xtask`: the command line of the toolkit. It parses arguments and
//! calls the library crates; the logic it drives lives (and is tested) there.
#![expect(
    clippy::print_stdout,
    reason = "a command-line program reports on standard output"
)]

mod experiment;
mod render;
mod verify;
mod verify_env;
mod verify_kinematics;
mod verify_planner;
mod verify_rssm;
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
    Experiment(experiment::Args),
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
