//! `cargo xtask experiment <scene>`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use mm_experiment::{Selection, resolve};

/// The methods `experiment` runs when `--method` is not given.
pub(crate) const DEFAULT_METHODS: &[&str] = &["ours", "n2m2", "oracle"];

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// Scene: a file stem of configs/scenes/ (cross-room, warehouse,
    /// home-scene, dynamic-scene).
    scene: String,
    /// Budget profile: a file stem of configs/profiles/ (smoke, quick, paper).
    #[arg(long, default_value = "quick")]
    profile: String,
    /// Methods, comma-separated file stems of configs/methods/
    /// [default: ours,n2m2,oracle].
    #[arg(long, value_delimiter = ',')]
    method: Vec<String>,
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
}

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    let methods: Vec<String> = if args.method.is_empty() {
        DEFAULT_METHODS.iter().map(|m| (*m).to_owned()).collect()
    } else {
        args.method.clone()
    };
    if let Some(dup) = methods
        .iter()
        .enumerate()
        .find_map(|(i, m)| methods[..i].contains(m).then_some(m))
    {
        bail!("method `{dup}` is listed twice");
    }
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.seeds {
        overrides.push(format!("run.seeds={n}"));
    }
    // Resolve every method first, so a bad name or key fails before any work.
    let mut resolved = Vec::with_capacity(methods.len());
    for method in &methods {
        let selection = Selection {
            scene: args.scene.clone(),
            method: method.clone(),
            profile: args.profile.clone(),
            overrides: overrides.clone(),
        };
        resolved.push(resolve(&args.configs, &selection)?);
    }
    for r in &resolved {
        println!(
            "# ---- resolved configuration: {} / {} ----",
            r.scene, r.method
        );
        println!(
            "# output folder: {}",
            args.out.join(&r.scene).join(&r.method).display()
        );
        print!("{}", r.to_toml());
        println!();
    }
    println!(
        "resolved {} method(s) on `{}` with profile `{}`; training and evaluation are not built yet",
        resolved.len(),
        args.scene,
        args.profile
    );
    Ok(ExitCode::SUCCESS)
}
