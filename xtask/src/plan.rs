//! Run plans as the commands use them: `experiment`, `ablation` and
//! `transfer` each make a plan (`<out>/plans/<command>-<scene>.jsonl`), then
//! execute it in this process, as `--jobs N` child processes, or one run of
//! it (`--index I`); `run --plan` executes one run of a written plan (the
//! entry point of cluster array jobs); `emit` writes the cluster scripts.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

use anyhow::{Context as _, Result, bail};
use mm_core::TcrCriterion;
use mm_experiment::runs::{RunProgress, read_progress, scheduler_index, write_progress};
use mm_experiment::train::Progress;
use mm_experiment::{
    FinishedRun, Outcome, Plan, PlannedRun, curve_metrics, execute, group_runs, tables,
    write_group, write_report,
};

use crate::ui::{Bars, progress_bar, say, timing_line};

/// How to execute a plan: the flags every planning command shares.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ExecArgs {
    /// Runs at a time, each a child process (`xtask run --plan ...`) with
    /// its output in `<run folder>/run.log` and a bar here, the cores shared
    /// between them; 1 runs them in this process. Default: one per core.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Execute only run I of the plan (0-based), then stop.
    #[arg(long)]
    pub index: Option<usize>,
    /// Write the plan and stop (for `emit slurm|k8s` or a later `run`).
    #[arg(long)]
    pub plan_only: bool,
}

/// The git revision of this checkout, when git is there to say.
pub(crate) fn git_rev() -> Option<String> {
    let root = crate::default_configs_dir().parent()?.to_owned();
    let out = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .current_dir(root)
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

/// `<dir>/run.log`, opened for appending (the folder made if needed).
fn open_run_log(dir: &Path) -> Result<std::fs::File> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("run.log");
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))
}

/// Executes one planned run in this process, with a progress bar, its
/// `tracing` events appended to `<run folder>/run.log`.
pub(crate) fn execute_one(p: &PlannedRun, total: usize) -> Result<FinishedRun> {
    // The checks that must touch nothing come first: a changed config, a
    // folder of another configuration; a finished run is skipped without
    // writing to its log.
    p.resolve_checked().with_context(|| p.run.label())?;
    let dir = p.dir();
    let state =
        mm_experiment::runs::run_state(&dir, &p.config_hash).with_context(|| p.run.label())?;
    if matches!(state, mm_experiment::runs::RunState::Done(_)) {
        return execute_logged(p, total);
    }
    let log = open_run_log(&dir)?;
    let subscriber = tracing_subscriber::fmt()
        .with_writer(std::sync::Mutex::new(log))
        .with_ansi(false)
        .finish();
    tracing::subscriber::with_default(subscriber, || execute_logged(p, total))
}

fn execute_logged(p: &PlannedRun, total: usize) -> Result<FinishedRun> {
    let label = format!("[{}/{}] {}", p.index + 1, total, p.run.label());
    let r = p.resolve_checked()?;
    let c = &r.config;
    let criterion = TcrCriterion {
        failure_threshold: c.eval.failure_threshold,
    };
    let (len, unit) = run_length(p, c);
    let bar = progress_bar(len, &label, unit);
    let mut last = 0u64;
    let mut latest_tcr: Option<f64> = None;
    let method = p.run.method.clone();
    let seed = p.run.seed;
    let goal_names = c.scene.layout.goal_names();
    // The progress file a watcher reads (`--jobs N` draws a bar from it).
    let dir = p.dir();
    let written = std::sync::Mutex::new(None::<std::time::Instant>);
    let publish = |bar: &indicatif::ProgressBar, force: bool| {
        {
            let mut last = written
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            if !force && last.is_some_and(|t| t.elapsed().as_millis() < 1_000) {
                return;
            }
            *last = Some(std::time::Instant::now());
        }
        let progress = RunProgress {
            position: bar.position(),
            total: len,
            unit: unit.to_owned(),
            message: bar.message(),
        };
        if let Err(e) = write_progress(&dir, &progress) {
            tracing::warn!(error = %e, "cannot write the progress file");
        }
    };
    let outcome = execute(
        p,
        git_rev(),
        &mut |prog: &Progress| match prog {
            Progress::Steps {
                env_steps,
                episodes,
                ..
            } => {
                bar.inc(env_steps - last);
                last = *env_steps;
                bar.set_message(status_line(*episodes, latest_tcr));
                publish(&bar, false);
            }
            Progress::Resumed {
                env_steps,
                episodes,
                latest,
            } => {
                // Start the bar at the checkpoint, its rate from now on.
                bar.set_position(*env_steps);
                bar.reset_eta();
                last = *env_steps;
                latest_tcr = latest
                    .as_ref()
                    .map(|p| curve_metrics(&p.metrics, criterion)[0].1);
                say(
                    &bar,
                    format!(
                        "{method} seed {seed}: resumed at {env_steps} steps ({episodes} episodes)"
                    ),
                );
            }
            Progress::TrainingEpisodes(episodes) => {
                say(
                    &bar,
                    training_episodes_line(episodes, c.env.train_failure_threshold),
                );
            }
            Progress::Evaluated(point) => {
                let m = curve_metrics(&point.metrics, criterion);
                latest_tcr = Some(m[0].1);
                let ends = mm_core::EndTable::new(&point.metrics, criterion, goal_names);
                say(
                    &bar,
                    format!(
                        "{method} seed {seed} at {} steps ({} episodes): TCR {:.0} PSR {:.0} AIKF {:.1} ABC {:.1} return {:.1} goals {:.0}%",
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
                say(&bar, format!("  episodes end: {}", ends.summary()));
                if let Some(wall) = point.stat(mm_experiment::clock::TRAINING_WALL) {
                    let cpu = point
                        .stat(mm_experiment::clock::TRAINING_CPU)
                        .map_or_else(String::new, |c| format!(" (CPU {c:.0} s)"));
                    say(&bar, format!("  trained for {wall:.0} s{cpu} so far"));
                }
                let stats: Vec<String> = point
                    .training
                    .iter()
                    .filter(|(n, _)| !mm_experiment::clock::is_clock(n))
                    .map(|(n, v)| format!("{n} {v:.4}"))
                    .collect();
                if !stats.is_empty() {
                    say(
                        &bar,
                        format!("  training since the last point: {}", stats.join(", ")),
                    );
                }
                bar.set_message(status_line(point.episodes, latest_tcr));
                publish(&bar, true);
            }
        },
        &|| {
            bar.inc(1);
            publish(&bar, false);
        },
    );
    bar.finish_and_clear();
    let outcome = outcome.with_context(|| p.run.label())?;
    match &outcome {
        Outcome::Skipped(r) => eprintln!("{label}: already done in {} (skipped)", r.dir.display()),
        Outcome::Finished(r, trained) => {
            if let Some(t) = trained {
                eprintln!("{}", timing_line(&method, t));
            }
            eprintln!(
                "{label}: done in {}, results in {}",
                run_time(&r.record),
                r.dir.display()
            );
            eprintln!(
                "where the final evaluation's episodes end:\n{}",
                mm_core::EndTable::new(&r.episodes, criterion, goal_names).to_markdown()
            );
        }
    }
    Ok(outcome.run().clone())
}

/// The training episodes since the last curve point, summarised: their
/// TCR at `train_threshold` (`env.train_failure_threshold`, beyond which a
/// training episode is truncated), the goals reached, the undiscounted
/// return and the length (on the training tasks, which with
/// `env.train_task = "segments"` are single goals, and with exploration).
fn training_episodes_line(episodes: &[mm_core::EpisodeMetrics], train_threshold: u32) -> String {
    if episodes.is_empty() {
        return "  training episodes since the last point: none ended".to_owned();
    }
    let s = mm_core::SeedMetrics::from_episodes(
        episodes,
        TcrCriterion {
            failure_threshold: train_threshold,
        },
    );
    let steps = episodes.iter().map(|e| f64::from(e.steps)).sum::<f64>() / s.episodes as f64;
    format!(
        "  training episodes since the last point: {}, TCR {:.0}%, goals {:.0}%, return {:.1}, steps {steps:.0}",
        s.episodes, s.tcr, s.goal_rate, s.mean_return,
    )
}

/// A training run's status beside its bar (and in its progress file).
fn status_line(episodes: u64, latest_tcr: Option<f64>) -> String {
    let tcr = latest_tcr.map_or_else(|| "-".to_owned(), |t| format!("{t:.0}%"));
    format!("{episodes} episodes, latest TCR {tcr}")
}

/// What a run's progress counts: environment steps for a run that
/// trains, evaluation episodes for one that only evaluates.
fn run_length(p: &PlannedRun, c: &mm_experiment::ExperimentConfig) -> (u64, &'static str) {
    let trained = c.method.kind.is_learned() && p.run.source().is_none();
    if trained {
        (c.train.env_steps, "steps")
    } else {
        (c.eval.episodes as u64, "episodes")
    }
}

/// Executes the runs `which` of a plan as child processes, `jobs` at a
/// time; each child's output goes to `<run folder>/run.log`. Fails, after
/// every child has ended, naming the runs that failed and their logs.
fn execute_children(plan_path: &Path, plan: &Plan, which: &[usize], jobs: usize) -> Result<()> {
    let exe = std::env::current_exe().context("finding this program to start its runs")?;
    // Share the cores between the children.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs).max(1).to_string();
    // The checks that must touch nothing, for every run before any child
    // starts: a changed config, a folder of another configuration; what
    // each run's bar counts comes from the same resolution.
    let mut lengths = std::collections::HashMap::with_capacity(which.len());
    for &i in which {
        let p = &plan.runs[i];
        let r = p.resolve_checked().with_context(|| p.run.label())?;
        mm_experiment::runs::run_state(&p.dir(), &p.config_hash).with_context(|| p.run.label())?;
        lengths.insert(i, run_length(p, &r.config));
    }
    let mut pending: std::collections::VecDeque<usize> = which.iter().copied().collect();
    // (plan index, child, its bar drawn from the child's progress file)
    let mut running: Vec<(usize, std::process::Child, indicatif::ProgressBar)> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let bars = Bars::new();
    let bar = bars.add(progress_bar(which.len() as u64, "runs", "runs"));
    while !pending.is_empty() || !running.is_empty() {
        while running.len() < jobs {
            let Some(i) = pending.pop_front() else { break };
            let p = &plan.runs[i];
            let dir = p.dir();
            // A finished run needs no child (and its log stays as it is).
            if p.is_done() {
                bar.inc(1);
                say(&bar, format!("{}: already done (skipped)", p.run.label()));
                continue;
            }
            let (len, unit) = lengths[&i];
            let log = open_run_log(&dir)?;
            let child = Command::new(&exe)
                .args(["run", "--plan"])
                .arg(plan_path)
                .args(["--index", &i.to_string()])
                .env("RAYON_NUM_THREADS", &threads)
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .with_context(|| format!("starting {}", p.run.label()))?;
            say(
                &bar,
                format!(
                    "started {} (log: {})",
                    p.run.label(),
                    dir.join("run.log").display()
                ),
            );
            let label = format!("[{}/{}] {}", i + 1, plan.runs.len(), p.run.label());
            running.push((i, child, bars.add(progress_bar(len, &label, unit))));
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            let i = running[k].0;
            let p = &plan.runs[i];
            if let Some(progress) = read_progress(&p.dir()) {
                let child_bar = &running[k].2;
                child_bar.set_position(progress.position);
                child_bar.set_message(progress.message);
            }
            if let Some(status) = running[k].1.try_wait()? {
                let (_, _, child_bar) = running.swap_remove(k);
                child_bar.finish_and_clear();
                bars.remove(&child_bar);
                bar.inc(1);
                if status.success() {
                    let wall = mm_experiment::runs::read_record(&p.dir())
                        .ok()
                        .flatten()
                        .map_or_else(String::new, |r| format!(" in {}", run_time(&r)));
                    say(
                        &bar,
                        format!(
                            "finished {}{wall} (its log: {})",
                            p.run.label(),
                            p.dir().join("run.log").display()
                        ),
                    );
                } else {
                    let log = p.dir().join("run.log");
                    say(
                        &bar,
                        format!(
                            "FAILED {} ({status}); log: {}",
                            p.run.label(),
                            log.display()
                        ),
                    );
                    failed.push(format!("{} (log: {})", p.run.label(), log.display()));
                }
            } else {
                k += 1;
            }
        }
    }
    bar.finish_and_clear();
    if !failed.is_empty() {
        bail!(
            "{} of {} runs failed: {}",
            failed.len(),
            which.len(),
            failed.join("; ")
        );
    }
    Ok(())
}

/// Makes, writes and executes a plan as the flags say; returns the
/// finished runs, or `None` when the flags asked for the plan only or for
/// one run.
pub(crate) fn run_plan(
    plan: &Plan,
    plan_path: &Path,
    exec: &ExecArgs,
) -> Result<Option<Vec<FinishedRun>>> {
    plan.write(plan_path)?;
    eprintln!("plan: {} runs in {}", plan.runs.len(), plan_path.display());
    if exec.plan_only {
        for p in &plan.runs {
            println!("{}\t{}\t{}", p.index, p.config_hash, p.run.label());
        }
        return Ok(None);
    }
    if let Some(i) = exec.index {
        let p = plan.get(i, plan_path)?;
        execute_one(p, plan.runs.len())?;
        return Ok(None);
    }
    let jobs = match exec.jobs {
        Some(0) => bail!("--jobs must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    // Never more children than runs left to execute.
    let todo = plan.runs.iter().filter(|p| !p.is_done()).count();
    let jobs = jobs.min(todo.max(1));
    if jobs == 1 {
        let mut done = Vec::with_capacity(plan.runs.len());
        for p in &plan.runs {
            done.push(execute_one(p, plan.runs.len())?);
        }
        return Ok(Some(done));
    }
    for wave in plan.waves() {
        execute_children(plan_path, plan, &wave, jobs)?;
    }
    let done = plan
        .runs
        .iter()
        .map(|p| mm_experiment::runs::load_run(&p.dir()))
        .collect::<mm_experiment::Result<Vec<_>>>()?;
    Ok(Some(done))
}

/// Writes each method folder's aggregate files and the command's report
/// (`<out>/reports/<name>/`), and prints the tables.
pub(crate) fn report_runs(out: &Path, name: &str, runs: Vec<FinishedRun>) -> Result<PathBuf> {
    let groups = group_runs(runs);
    for g in &groups {
        write_group(g)?;
    }
    let dir = out.join("reports").join(name);
    let files = write_report(&dir, &groups)?;
    for t in tables(&groups) {
        println!("{}", t.table.to_markdown());
    }
    println!("{}", mm_experiment::time_markdown(&groups));
    eprintln!(
        "report: {} and {} more files in {}",
        files.markdown.display(),
        files.files.len(),
        dir.display()
    );
    Ok(dir)
}

#[derive(Debug, clap::Args)]
pub(crate) struct RunArgs {
    /// The plan (`<out>/plans/<command>-<scene>.jsonl`).
    #[arg(long)]
    plan: PathBuf,
    /// The run to execute (0-based); without it, SLURM_ARRAY_TASK_ID or
    /// JOB_COMPLETION_INDEX.
    #[arg(long)]
    index: Option<usize>,
    /// Count the index within this wave of the plan (0: the training runs,
    /// 1: the runs that read their checkpoints) instead of over the whole
    /// plan: a scheduler runs each wave as its own array, the second after
    /// the first (`xtask emit`).
    #[arg(long)]
    wave: Option<usize>,
    /// Resolve against this config folder instead of the plan's (a cluster
    /// node where the checkout lives elsewhere).
    #[arg(long)]
    configs: Option<PathBuf>,
    /// Write under this output folder instead of the plan's.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `xtask run --plan P [--index I]`.
pub(crate) fn run(args: &RunArgs) -> Result<ExitCode> {
    let plan = Plan::read(&args.plan)?;
    let index = match (args.index, scheduler_index()?) {
        (Some(i), _) | (None, Some(i)) => i,
        (None, None) => bail!(
            "which run? give --index I (0 to {}) or run as an array job (SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX)",
            args.wave
                .and_then(|w| plan.waves().get(w).map(Vec::len))
                .unwrap_or(plan.runs.len())
                .saturating_sub(1)
        ),
    };
    let index = match args.wave {
        None => index,
        Some(w) => wave_index(&plan, w, index)
            .with_context(|| format!("in plan {}", args.plan.display()))?,
    };
    let mut p = plan.get(index, &args.plan)?.clone();
    if let Some(c) = &args.configs {
        p.configs = std::path::absolute(c)?;
    }
    if let Some(o) = &args.out {
        p.out = std::path::absolute(o)?;
    }
    execute_one(&p, plan.runs.len())?;
    Ok(ExitCode::SUCCESS)
}

/// The plan index of the `i`-th run of wave `wave`, or an error naming
/// the plan's waves and their sizes.
fn wave_index(plan: &Plan, wave: usize, i: usize) -> Result<usize> {
    let waves = plan.waves();
    let Some(runs) = waves.get(wave) else {
        bail!(
            "wave {wave} is outside the plan (it has {} waves, of {} runs)",
            waves.len(),
            waves
                .iter()
                .map(|w| w.len().to_string())
                .collect::<Vec<_>>()
                .join(" and ")
        );
    };
    runs.get(i).copied().with_context(|| {
        format!(
            "index {i} is outside wave {wave} (it has {} runs, indices 0 to {})",
            runs.len(),
            runs.len().saturating_sub(1)
        )
    })
}

#[derive(Debug, clap::Args)]
pub(crate) struct EmitArgs {
    /// `slurm` (an sbatch job-array script) or `k8s` (an Indexed Job).
    target: String,
    /// The plan to run.
    #[arg(long)]
    plan: PathBuf,
    /// Where to write the script [default: beside the plan, `<plan>.sbatch`
    /// or `<plan>.k8s.yaml`].
    #[arg(long)]
    output: Option<PathBuf>,
    /// Container image (k8s) holding the built `xtask` and the configs.
    #[arg(long, default_value = "sg-mm:latest")]
    image: String,
    /// Runs at a time (k8s `parallelism`, SLURM `%N` array throttle);
    /// 0: no limit.
    #[arg(long, default_value_t = 0)]
    parallel: usize,
    /// CPUs per run.
    #[arg(long, default_value_t = 2)]
    cpus: usize,
    /// Memory per run, GiB.
    #[arg(long, default_value_t = 8)]
    mem_gib: usize,
    /// Wall-time limit per run, hours.
    #[arg(long, default_value_t = 24)]
    hours: usize,
}

/// SLURM's array range of `n` tasks, with the `%N` throttle.
fn slurm_array(n: usize, parallel: usize) -> String {
    let throttle = if parallel > 0 {
        format!("%{parallel}")
    } else {
        String::new()
    };
    format!("0-{}{throttle}", n.saturating_sub(1))
}

/// The stem of the plan's file name, for job names.
fn plan_stem(plan_path: &Path) -> String {
    plan_path
        .file_stem()
        .map_or_else(|| "plan".into(), |s| s.to_string_lossy().into_owned())
}

/// The files running plan `plan_path` on SLURM: an sbatch script at
/// `script` that is a job array with one task per planned run, and for a
/// plan of more than one wave (training runs, then the runs that read
/// their checkpoints) a submission script beside it that submits each
/// wave as an array of the script after the wave before it succeeded.
pub(crate) fn slurm_files(
    plan: &Plan,
    plan_path: &Path,
    exe: &Path,
    a: &EmitArgs,
    script: &Path,
) -> Vec<(PathBuf, String)> {
    let n = plan.runs.len();
    let waves = plan.waves();
    let out = plan.runs.first().map(|p| p.out.clone()).unwrap_or_default();
    let stem = plan_stem(plan_path);
    let submit = script.with_extension("submit.sh");
    let (head, array, wave_arg) = if waves.len() <= 1 {
        (
            format!(
                "# planned run ({n} runs). Each task runs exactly its run; a run already done\n\
                 # is skipped, so resubmitting the script is safe. Submit with `sbatch {{this}}`."
            ),
            format!("#SBATCH --array={}\n", slurm_array(n, a.parallel)),
            String::new(),
        )
    } else {
        let sizes = waves
            .iter()
            .map(|w| w.len().to_string())
            .collect::<Vec<_>>()
            .join(" + ");
        (
            format!(
                "# planned run ({n} runs in {} waves of {sizes}: the training runs, then the\n\
                 # runs that read their checkpoints). The argument is the wave, the array\n\
                 # task the run within it; a run already done is skipped, so resubmitting\n\
                 # is safe. Submit with `bash {}`: each wave after the one\n\
                 # before it succeeded (a reader started early would find its source\n\
                 # unfinished).",
                waves.len(),
                submit.display()
            ),
            String::new(),
            " --wave \"${1:?the wave (0, 1, ...): submit with the .submit.sh beside this script}\""
                .to_owned(),
        )
    };
    let job = format!(
        r#"#!/bin/bash
# Written by `cargo xtask emit slurm --plan {plan}`: one array task per
{head}
#SBATCH --job-name=sg-mm-{stem}
{array}#SBATCH --cpus-per-task={cpus}
#SBATCH --mem={mem}G
#SBATCH --time={hours}:00:00
#SBATCH --output={out}/slurm/%A_%a.log
set -euo pipefail
export RAYON_NUM_THREADS="${{SLURM_CPUS_PER_TASK:-{cpus}}}"
exec "${{XTASK:-{exe}}}" run --plan "{plan}"{wave_arg}
"#,
        plan = plan_path.display(),
        cpus = a.cpus,
        mem = a.mem_gib,
        hours = a.hours,
        out = out.display(),
        exe = exe.display(),
    );
    let mut files = vec![(script.to_owned(), job)];
    if waves.len() > 1 {
        let mut text = format!(
            "#!/bin/bash\n\
             # Written by `cargo xtask emit slurm --plan {plan}`: submits the plan's\n\
             # {w} waves, each an array of {script} after the wave before it\n\
             # succeeded (afterok).\n\
             set -euo pipefail\n\
             script=\"${{SBATCH_SCRIPT:-{script}}}\"\n",
            plan = plan_path.display(),
            w = waves.len(),
            script = script.display(),
        );
        for (w, runs) in waves.iter().enumerate() {
            let after = if w == 0 {
                String::new()
            } else {
                format!(" --dependency=afterok:${{wave{}%%;*}}", w - 1)
            };
            text.push_str(&format!(
                "wave{w}=$(sbatch --parsable{after} --array={} \"$script\" {w})\n\
                 echo \"wave {w} ({} runs): job $wave{w}\"\n",
                slurm_array(runs.len(), a.parallel),
                runs.len()
            ));
        }
        files.push((submit, text));
    }
    files
}

/// A Kubernetes Indexed Job running plan `plan_path`, one completion per
/// planned run; the output folder is a persistent volume claim mounted at
/// the plan's output path. A plan of more than one wave (training runs,
/// then the runs that read their checkpoints) is one Job per wave,
/// labelled with its wave, to apply one after the other.
pub(crate) fn k8s_manifest(plan: &Plan, plan_path: &Path, a: &EmitArgs, manifest: &Path) -> String {
    let n = plan.runs.len();
    let waves = plan.waves();
    let out = plan.runs.first().map(|p| p.out.clone()).unwrap_or_default();
    let stem = plan_stem(plan_path)
        .to_lowercase()
        .replace(|c: char| !c.is_ascii_alphanumeric(), "-");
    let mut text = format!(
        "# Written by `cargo xtask emit k8s --plan {plan}`: an Indexed Job with one\n\
         # completion per planned run ({n} runs); each pod runs exactly the run of its\n\
         # JOB_COMPLETION_INDEX, and a run already done is skipped. The image must hold\n\
         # `xtask` on its PATH and the plan's config folder; the plan and the runs live\n\
         # on the volume claim `sg-mm-runs`, mounted at the plan's output folder.\n",
        plan = plan_path.display(),
    );
    if waves.len() > 1 {
        text.push_str(&format!(
            "# The plan has {} waves (the training runs, then the runs that read their\n\
             # checkpoints), one Job each: apply each after the one before it completed\n\
             # (a reader started early would find its source unfinished):\n",
            waves.len()
        ));
        for w in 0..waves.len() {
            if w > 0 {
                text.push_str(&format!(
                    "#   kubectl wait --for=condition=complete --timeout=-1s job -l sg-mm/wave={}\n",
                    w - 1
                ));
            }
            text.push_str(&format!(
                "#   kubectl apply -f {} -l sg-mm/wave={w}\n",
                manifest.display()
            ));
        }
    }
    for (w, runs) in waves.iter().enumerate() {
        let (name, wave_arg) = if waves.len() > 1 {
            (
                format!("sg-mm-{stem}-wave-{w}"),
                format!(", \"--wave\", \"{w}\""),
            )
        } else {
            (format!("sg-mm-{stem}"), String::new())
        };
        let m = runs.len();
        let parallelism = if a.parallel > 0 { a.parallel.min(m) } else { m };
        if w > 0 {
            text.push_str("---\n");
        }
        text.push_str(&format!(
            r#"apiVersion: batch/v1
kind: Job
metadata:
  name: {name}
  labels:
    sg-mm/wave: "{w}"
spec:
  completions: {m}
  parallelism: {parallelism}
  completionMode: Indexed
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: run
          image: {image}
          command: ["xtask", "run", "--plan", "{plan}"{wave_arg}]
          env:
            - name: RAYON_NUM_THREADS
              value: "{cpus}"
          resources:
            requests:
              cpu: "{cpus}"
              memory: {mem}Gi
            limits:
              memory: {mem}Gi
          volumeMounts:
            - name: runs
              mountPath: {out}
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: sg-mm-runs
"#,
            plan = plan_path.display(),
            image = a.image,
            cpus = a.cpus,
            mem = a.mem_gib,
            out = out.display(),
        ));
    }
    text
}

/// `xtask emit slurm|k8s --plan P`.
pub(crate) fn emit(args: &EmitArgs) -> Result<ExitCode> {
    let plan = Plan::read(&args.plan)?;
    let plan_path = std::path::absolute(&args.plan)?;
    let output = |ext: &str| {
        args.output
            .clone()
            .unwrap_or_else(|| plan_path.with_extension(ext))
    };
    let files = match args.target.as_str() {
        "slurm" => {
            let exe = std::env::current_exe().context("finding this program")?;
            slurm_files(&plan, &plan_path, &exe, args, &output("sbatch"))
        }
        "k8s" => {
            let output = output("k8s.yaml");
            let text = k8s_manifest(&plan, &plan_path, args, &output);
            vec![(output, text)]
        }
        other => bail!("unknown emit target `{other}` (available: slurm, k8s)"),
    };
    for (path, text) in files {
        mm_experiment::runs::write_atomic(&path, text.as_bytes())?;
        println!("{}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, clap::Args)]
pub(crate) struct ReportArgs {
    /// A runs folder (any depth: every finished run under it is read).
    runs: PathBuf,
    /// Where to write the report [default: <RUNS>/reports/all].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Only these methods' runs (comma-separated method names, e.g.
    /// `ours,dreamerv3,n2m2`) [default: every method found].
    #[arg(long, value_delimiter = ',')]
    method: Vec<String>,
}

/// `xtask report <runs>`: tables and plots from finished runs only.
pub(crate) fn report(args: &ReportArgs) -> Result<ExitCode> {
    let (mut runs, unfinished) = mm_experiment::runs::find_runs(&args.runs)?;
    if !args.method.is_empty() {
        runs.retain(|r| args.method.contains(&r.record.run.method));
    }
    if runs.is_empty() {
        let of = if args.method.is_empty() {
            String::new()
        } else {
            format!(" of {}", args.method.join(", "))
        };
        bail!(
            "no finished run{of} under {} ({unfinished} unfinished)",
            args.runs.display()
        );
    }
    let n = runs.len();
    let groups = group_runs(runs);
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| args.runs.join("reports").join("all"));
    let files = write_report(&dir, &groups)?;
    print!("{}", files.tables_markdown);
    eprintln!(
        "{n} finished runs ({unfinished} unfinished, left out) in {} groups; wrote {} and {} more files in {}",
        groups.len(),
        files.markdown.display(),
        files.files.len(),
        dir.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// A finished run's time: "1234 s (CPU 1100 s)", the CPU part where the
/// record has it.
fn run_time(r: &mm_experiment::RunRecord) -> String {
    let mut t = format!("{:.0} s", r.wall_s.unwrap_or(0.0));
    if let Some(cpu) = r.cpu_s {
        t.push_str(&format!(" (CPU {cpu:.0} s)"));
    }
    t
}
