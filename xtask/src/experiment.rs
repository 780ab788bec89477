//! `cargo xtask experiment <scene>`.

use std::path::PathBuf;
use std::process::ExitCode;

use std::io::IsTerminal as _;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use mm_core::EpisodeMetrics;
use mm_core::{ResultsTable, TcrCriterion, aggregate};
use mm_experiment::train::Progress;
use mm_experiment::{
    MethodKind, ResolvedConfig, Selection, TrainedSeed, curve_metrics, evaluate_scripted,
    is_scripted, resolve, train_ours_seed, train_sac_seed, write_curves, write_run, write_timing,
};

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
    /// [default: ours,n2m2,oracle]. `ours` and its ablations (`ours-no-aes`,
    /// `ours-no-ptc`, ...) train SAC + RSSM and plan, `n2m2` trains SAC,
    /// `oracle` and `random` are evaluated.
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
    let mut table = ResultsTable::new([args.scene.as_str()]);
    for r in &resolved {
        println!(
            "# ---- resolved configuration: {} / {} ----",
            r.scene, r.method
        );
        print!("{}", r.to_toml());
        println!();
        let c = &r.config;
        if matches!(c.method.kind, MethodKind::N2m2 | MethodKind::Ours) {
            let per_seed = train_seeds(args, r)?;
            let dir = write_run(&args.out, r, &per_seed)?;
            let criterion = TcrCriterion {
                failure_threshold: c.eval.failure_threshold,
            };
            table.insert(&r.method, &r.scene, aggregate(&per_seed, criterion));
            eprintln!(
                "{}: trained and evaluated, results in {}",
                r.method,
                dir.display()
            );
            continue;
        }
        if !is_scripted(c.method.kind) {
            println!("skipped `{}`: its training loop is not built yet", r.method);
            continue;
        }
        let total = (c.run.seeds * c.eval.episodes) as u64;
        let bar = progress_bar(total, &format!("{} / {}", r.scene, r.method), "episodes");
        let per_seed = evaluate_scripted(c, &|| bar.inc(1))?;
        bar.finish_and_clear();
        let dir = write_run(&args.out, r, &per_seed)?;
        let criterion = TcrCriterion {
            failure_threshold: c.eval.failure_threshold,
        };
        table.insert(&r.method, &r.scene, aggregate(&per_seed, criterion));
        eprintln!(
            "{}: {} episodes x {} seeds evaluated, results in {}",
            r.method,
            c.eval.episodes,
            c.run.seeds,
            dir.display()
        );
    }
    println!("{}", table.to_markdown());
    Ok(ExitCode::SUCCESS)
}

/// A progress bar on a terminal; plain log lines (every 10%) otherwise.
/// A progress bar on a terminal (position, rate, ETA, message); elsewhere
/// plain log lines at every tenth of the total.
pub(crate) fn progress_bar(total: u64, label: &str, unit: &str) -> ProgressBar {
    if std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}} {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(label.to_owned());
        bar
    } else {
        let bar = ProgressBar::hidden();
        bar.set_length(total);
        let label = label.to_owned();
        let unit = unit.to_owned();
        let step = (total / 10).max(1);
        let bar2 = bar.clone();
        std::thread::spawn(move || {
            let mut last = 0;
            while !bar2.is_finished() {
                let pos = bar2.position();
                if pos / step > last / step || (pos == total && last != total) {
                    eprintln!(
                        "{label}: {pos}/{total} {unit} ({:.0}/s) {}",
                        bar2.per_sec(),
                        bar2.message()
                    );
                    last = pos;
                }
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
        });
        bar
    }
}

/// Trains and evaluates a learning method (SAC alone for `n2m2`, the
/// paper's method or an ablation for `ours*`) for every seed of `r`,
/// writing each seed's checkpoints under `<out>/<scene>/<method>/seed-<n>/`
/// and the curves and timings beside the results. Returns the final
/// evaluation per seed.
fn train_seeds(args: &Args, r: &ResolvedConfig) -> Result<Vec<Vec<EpisodeMetrics>>> {
    let c = &r.config;
    let criterion = TcrCriterion {
        failure_threshold: c.eval.failure_threshold,
    };
    let total = c.train.env_steps * c.run.seeds as u64;
    let bar = progress_bar(total, &format!("{} / {}", r.scene, r.method), "steps");
    let mut seeds = Vec::new();
    for s in 0..c.run.seeds as u64 {
        let seed = c.run.first_seed + s;
        let dir = args
            .out
            .join(&r.scene)
            .join(&r.method)
            .join(format!("seed-{seed}"));
        let mut last = 0u64;
        let mut latest_tcr: Option<f64> = None;
        let trainer = match c.method.kind {
            MethodKind::Ours => train_ours_seed,
            _ => train_sac_seed,
        };
        let trained = trainer(c, seed, &dir, &mut |p: &Progress| match p {
            Progress::Steps {
                env_steps,
                episodes,
                ..
            } => {
                bar.inc(env_steps - last);
                last = *env_steps;
                let tcr = latest_tcr.map_or_else(|| "-".to_owned(), |t| format!("{t:.0}%"));
                bar.set_message(format!(
                    "seed {seed}, {episodes} episodes, latest TCR {tcr}"
                ));
            }
            Progress::Evaluated(point) => {
                let m = curve_metrics(&point.metrics, criterion);
                latest_tcr = Some(m[0].1);
                crate::experiment::say(
                    &bar,
                    format!(
                        "{} seed {seed} at {} steps ({} episodes): TCR {:.0} PSR {:.0} AIKF {:.1} ABC {:.1} return {:.1} goals {:.0}%",
                        r.method,
                        point.env_steps,
                        point.episodes,
                        m[0].1,
                        m[1].1,
                        m[2].1,
                        m[3].1,
                        m[4].1,
                        m[5].1
                    ),
                );
            }
        })?;
        say(&bar, timing_line(&r.method, &trained));
        seeds.push(trained);
    }
    bar.finish_and_clear();
    write_curves(&args.out, r, &seeds)?;
    write_timing(&args.out, r, &seeds)?;
    Ok(seeds.into_iter().map(|s| s.final_metrics).collect())
}

/// A line above the progress bar, or on stderr when the bar is hidden (not
/// a terminal).
pub(crate) fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// Where one seed's time went, as a log line.
fn timing_line(method: &str, t: &TrainedSeed) -> String {
    let w = &t.wall;
    let train = w.training.as_secs_f64();
    let mut line = format!(
        "{method} seed {}: training {:.0} s, curve evaluations {:.0} s, final evaluation {:.0} s",
        t.seed,
        train,
        w.curve_evaluation.as_secs_f64(),
        w.final_evaluation.as_secs_f64()
    );
    let tm = &t.timing;
    if tm.plans > 0 || tm.wm_steps > 0 {
        let share = |d: std::time::Duration| 100.0 * d.as_secs_f64() / train.max(1e-9);
        line.push_str(&format!(
            "; in training: planning {:.0}% ({:.0} s), world model {:.0}% ({} steps, {:.0} s), filtering {:.0} s; planning in evaluation {:.0} s ({} plans in all)",
            share(tm.planning_train),
            tm.planning_train.as_secs_f64(),
            share(tm.wm_training),
            tm.wm_steps,
            tm.wm_training.as_secs_f64(),
            tm.filtering.as_secs_f64(),
            tm.planning_eval.as_secs_f64(),
            tm.plans
        ));
    }
    line
}
