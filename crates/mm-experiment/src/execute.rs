//! Executing one planned run in its folder.

use std::time::Instant;

use mm_core::EpisodeMetrics;

use crate::runs::{
    FinishedRun, PlannedRun, RunFiles, RunLock, RunRecord, RunState, RunStatus, config_hash,
    load_run, run_state, write_finished, write_record,
};
use crate::train::Progress;
use crate::{
    ConfigError, MethodKind, Result, TrainedSeed, evaluate_checkpoint, evaluate_scripted,
    is_scripted, timing_csv, train_dreamer_seed, train_ours_seed, train_sac_seed,
    train_tdmpc2_seed,
};

/// What executing a planned run did.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The folder was already marked done with the same configuration:
    /// nothing ran; the finished run as read back.
    Skipped(FinishedRun),
    /// The run ran to the end; the finished run as read back, and for
    /// trained methods what training produced (curve, wall times).
    Finished(FinishedRun, Option<Box<TrainedSeed>>),
}

impl Outcome {
    /// The finished run either way.
    pub fn run(&self) -> &FinishedRun {
        match self {
            Self::Skipped(r) | Self::Finished(r, _) => r,
        }
    }
}

/// Executes `planned` in its folder: skips it when the folder is marked
/// done with the planned configuration hash; refuses, touching nothing, when
/// the folder was made with another hash or the config files changed since
/// planning; otherwise runs it and marks it done. An interrupted run
/// resumes from its resume file when it has one (its latest evaluation),
/// and starts again from the beginning otherwise. Transfer runs need
/// their source run done with the hash its configuration has now.
/// `progress` gets the training loop's reports; `episode` is called once
/// per evaluated episode of a scripted method.
pub fn execute(
    planned: &PlannedRun,
    git_rev: Option<String>,
    progress: &mut dyn FnMut(&Progress),
    episode: &(dyn Fn() + Sync),
) -> Result<Outcome> {
    let resolved = planned.resolve_checked()?;
    let dir = planned.dir();
    let resume = match run_state(&dir, &planned.config_hash)? {
        RunState::Done(_) => {
            tracing::info!(run = %planned.run.label(), hash = %planned.config_hash, "already done, skipped");
            return Ok(Outcome::Skipped(load_run(&dir)?));
        }
        RunState::Fresh => false,
        RunState::Interrupted(_) => {
            if dir.join(crate::RESUME_FILE).exists() {
                tracing::warn!(run = %planned.run.label(), "interrupted before; resuming from its latest checkpoint");
            } else {
                tracing::warn!(run = %planned.run.label(), "interrupted before its first checkpoint; starting again from the beginning");
            }
            true
        }
    };
    let run = &planned.run;
    let c = &resolved.config;
    let started = Instant::now();
    let started_cpu = crate::clock::process_cpu();
    let mut record = RunRecord {
        run: run.clone(),
        config_hash: planned.config_hash.clone(),
        status: RunStatus::Running,
        failure_threshold: c.eval.failure_threshold,
        git_rev,
        wall_s: None,
        cpu_s: None,
        selected_env_steps: None,
    };
    // A run that evaluates another's checkpoints (a transfer run, an
    // evaluation variant) checks its source before it marks its own folder.
    let source_dir = match run.source() {
        Some(source) => {
            let r = source.resolve(&planned.configs)?;
            if let Some(variant) = run.variant_on_source_scene() {
                crate::runs::check_evaluation_variant(&variant.resolve(&planned.configs)?, &r)?;
            }
            let sdir = source.dir(&planned.out);
            match run_state(&sdir, &config_hash(&r))? {
                RunState::Done(_) => {}
                _ => {
                    return Err(ConfigError::Run {
                        dir: sdir,
                        message: format!(
                            "{} is not finished: train it first (`cargo xtask experiment {} --method {}`)",
                            source.label(),
                            source.scene,
                            source.method
                        ),
                    });
                }
            }
            if !c.method.kind.is_learned() {
                return Err(ConfigError::Run {
                    dir: sdir,
                    message: format!("`{}` has no checkpoints to evaluate", run.method),
                });
            }
            Some(sdir)
        }
        None => None,
    };
    // One process per run folder, until this function returns.
    let _lock = RunLock::acquire(&dir)?;
    tracing::info!(
        run = %planned.run.label(),
        hash = %planned.config_hash,
        dir = %dir.display(),
        "run started"
    );
    write_record(&dir, &record)?;
    let (episodes, trained): (Vec<EpisodeMetrics>, Option<TrainedSeed>) =
        if let Some(sdir) = &source_dir {
            (evaluate_checkpoint(c, run.seed, sdir)?, None)
        } else if is_scripted(c.method.kind) {
            let mut per_seed = evaluate_scripted(c, episode)?;
            (per_seed.pop().unwrap_or_default(), None)
        } else {
            let trainer = match c.method.kind {
                MethodKind::Ours => train_ours_seed,
                MethodKind::N2m2 => train_sac_seed,
                MethodKind::Dreamerv3 => train_dreamer_seed,
                MethodKind::Tdmpc2 => train_tdmpc2_seed,
                other => {
                    return Err(ConfigError::Invalid {
                        source_name: "method".into(),
                        key: "method.kind".into(),
                        message: format!("{other:?}: its training loop is not built yet"),
                    });
                }
            };
            let demos = planned.out.join("demos");
            let dirs = crate::SeedDirs {
                run: &dir,
                demos: &demos,
            };
            let t = trainer(c, run.seed, dirs, resume, &mut *progress)?;
            (t.final_metrics.clone(), Some(t))
        };
    // The recorded episodes, before the done marker.
    let checkpoints = source_dir.as_deref().unwrap_or(&dir);
    let learned = c.method.kind.is_learned();
    crate::record::record_episodes(
        c,
        run.seed,
        learned.then_some(checkpoints),
        &dir.join("episodes"),
        &mm_mcap::RunInfo {
            scene: run.scene.clone(),
            method: run.method.clone(),
            seed: run.seed,
            episode: 0,
            config_hash: planned.config_hash.clone(),
            git_rev: record.git_rev.clone(),
            config_toml: resolved.to_toml(),
        },
    )?;
    record.status = RunStatus::Done;
    // With the time of interrupted invocations before a resume.
    let before = trained
        .as_ref()
        .map_or(std::time::Duration::ZERO, |t| t.wall_before_resume);
    record.wall_s = Some((started.elapsed() + before).as_secs_f64());
    let cpu_before = match &trained {
        Some(t) => t.cpu_before_resume,
        None => Some(std::time::Duration::ZERO),
    };
    record.cpu_s = cpu_before
        .zip(crate::clock::cpu_since(started_cpu))
        .map(|(b, d)| (b + d).as_secs_f64());
    record.selected_env_steps = trained.as_ref().and_then(|t| t.selected);
    let curve = trained.as_ref().map(|t| t.curve.as_slice()).unwrap_or(&[]);
    let training_episodes = trained
        .as_ref()
        .map(|t| t.training_episodes.as_slice())
        .unwrap_or(&[]);
    write_finished(
        &dir,
        &RunFiles {
            resolved: &resolved,
            seed: run.seed,
            episodes: &episodes,
            curve,
            training_episodes,
            timing_csv: trained
                .as_ref()
                .map(|t| timing_csv(std::slice::from_ref(t))),
        },
        &record,
    )?;
    // Done: the resume file has served (the networks stay as checkpoints).
    let resume_file = dir.join(crate::RESUME_FILE);
    if resume_file.exists()
        && let Err(e) = std::fs::remove_file(&resume_file)
    {
        tracing::warn!(file = %resume_file.display(), error = %e, "cannot remove the resume file");
    }
    tracing::info!(
        run = %run.label(),
        wall_s = record.wall_s.unwrap_or(0.0),
        episodes = episodes.len(),
        "run done"
    );
    Ok(Outcome::Finished(load_run(&dir)?, trained.map(Box::new)))
}
