//! The networks of a finished run evaluated again under other evaluation
//! settings, without training (`cargo xtask evaluate`).

use std::path::{Path, PathBuf};

use mm_core::{EpisodeMetrics, TcrCriterion};

use crate::runs::{RunSpec, RunStatus, config_hash, episodes_jsonl, read_record, write_atomic};
use crate::{ConfigError, Result, evaluate_checkpoint, is_scripted};

/// The planners' settings that act in evaluation: `ours`'s CEM (the search
/// itself and the evaluation horizon; `planner.train`, the training horizon
/// and the share of training steps that plan shape only what was trained)
/// and TD-MPC2's MPPI (whether it plans or its policy prior acts, and the
/// search's budget: with the networks fixed they change only how the
/// evaluation acts, though a training run also acts by them).
pub const EVAL_PLANNER_KEYS: [&str; 17] = [
    "planner.eval",
    "planner.candidates",
    "planner.elites",
    "planner.iterations",
    "planner.horizon_eval",
    "planner.min_std",
    "planner.max_std",
    "planner.imagination",
    "planner.init",
    "planner.actor_candidate",
    "planner.trust_margin",
    "planner.batch_envs",
    "tdmpc2.plan",
    "tdmpc2.iterations",
    "tdmpc2.samples",
    "tdmpc2.policy_samples",
    "tdmpc2.elites",
];

/// Whether `--set` override `o` (`KEY=VALUE`) changes only the evaluation.
pub(crate) fn evaluation_setting(o: &str) -> bool {
    let key = o.split('=').next().unwrap_or_default().trim();
    key.starts_with("eval.") || EVAL_PLANNER_KEYS.contains(&key)
}

/// One run evaluated again.
#[derive(Debug, Clone, PartialEq)]
pub struct Reevaluation {
    /// The run evaluated (its recorded spec, without the new settings).
    pub run: RunSpec,
    /// Its final-evaluation episodes under the new settings.
    pub episodes: Vec<EpisodeMetrics>,
    /// The criterion those settings give.
    pub criterion: TcrCriterion,
    /// Where the episodes were written:
    /// `<dir>/evaluations/<settings>/episodes.jsonl`.
    pub written: PathBuf,
}

/// The folder under run `dir` where an evaluation with `overrides` goes
/// (`as-trained` without overrides).
pub fn reevaluation_dir(dir: &Path, overrides: &[String]) -> PathBuf {
    reevaluation_dir_on(dir, None, overrides)
}

/// [`reevaluation_dir`] of an evaluation on another `scene` than the run
/// trained on: `<dir>/evaluations/on-<scene>/<settings>` (`None`: the
/// run's own scene, [`reevaluation_dir`]'s folder).
pub fn reevaluation_dir_on(dir: &Path, scene: Option<&str>, overrides: &[String]) -> PathBuf {
    let label = if overrides.is_empty() {
        "as-trained".to_owned()
    } else {
        overrides.join(",").replace(['/', ' '], "_")
    };
    let base = dir.join("evaluations");
    match scene {
        Some(scene) => base.join(format!("on-{scene}")).join(label),
        None => base.join(label),
    }
}

/// The finished learning run in `dir` and its configuration as recorded,
/// resolved under `configs` with evaluation-only `overrides` on top, on
/// `scene` when given (the run's transfer configuration there) and on the
/// run's own scene otherwise; refused as [`reevaluate_run`] says. With `drift` given, a configuration
/// that no longer resolves to the run's hash is not refused: the message
/// goes into `drift` (for diagnostics, whose networks still load only if
/// their sizes match).
pub(crate) fn resolve_for_evaluation(
    configs: &Path,
    dir: &Path,
    scene: Option<&str>,
    overrides: &[String],
    drift: Option<&mut Option<String>>,
) -> Result<(RunSpec, crate::ExperimentConfig)> {
    let refuse = |message: String| ConfigError::Run {
        dir: dir.to_owned(),
        message,
    };
    if let Some(o) = overrides.iter().find(|o| !evaluation_setting(o)) {
        return Err(refuse(format!(
            "--set {o}: only evaluation settings can change without retraining: eval.* and the planners' {}",
            EVAL_PLANNER_KEYS.join(", ")
        )));
    }
    let record = read_record(dir)?.ok_or_else(|| refuse("no run.json: not a run folder".into()))?;
    if record.status != RunStatus::Done {
        return Err(refuse("the run has not finished".into()));
    }
    let spec = record.run;
    if spec.source().is_some() {
        return Err(refuse(
            "a run that evaluates another run's networks (a transfer run or an evaluation variant): evaluate the run they were trained in".into(),
        ));
    }
    let resolved = spec.resolve(configs)?;
    if is_scripted(resolved.config.method.kind) {
        return Err(refuse(format!(
            "method {} is scripted: it has no networks",
            spec.method
        )));
    }
    let now = config_hash(&resolved);
    if now != record.config_hash {
        let message = format!(
            "its configuration ({} / {} / {} with [{}]) resolves to hash {now} today, not the run's {}: the config files changed since it was trained",
            spec.scene,
            spec.method,
            spec.profile,
            spec.overrides.join(", "),
            record.config_hash
        );
        match drift {
            Some(d) => *d = Some(message),
            None => return Err(refuse(message)),
        }
    }
    let mut with = spec.clone();
    if let Some(scene) = scene {
        scene.clone_into(&mut with.scene);
    }
    with.overrides.extend(overrides.iter().cloned());
    let config = with.resolve(configs)?.config;
    Ok((spec, config))
}

/// Evaluates the networks of the finished run in `dir` on its seed's
/// final-evaluation episodes, its configuration as recorded in `run.json`
/// resolved under `configs` with `overrides` on top, and writes the
/// episodes to [`reevaluation_dir`]. Refused, naming what is wrong: an
/// override outside the `eval` section and the planner's evaluation
/// settings ([`EVAL_PLANNER_KEYS`]; the networks are the run's), a
/// folder without a finished run, a transfer or scripted run, and a run
/// whose configuration no longer resolves to its recorded hash (the
/// config files changed since it was trained).
pub fn reevaluate_run(configs: &Path, dir: &Path, overrides: &[String]) -> Result<Reevaluation> {
    reevaluate_run_on(configs, dir, None, overrides)
}

/// [`reevaluate_run`] on `scene` instead of the scene the run trained on
/// (`None` or the run's own scene: the same as [`reevaluate_run`]): the
/// networks transferred without retraining, as a `cargo xtask transfer`
/// run evaluates them (the same configuration: the target scene's file
/// under the run's method, profile and overrides, the same episodes), with
/// evaluation-only `overrides` on top, which a transfer run cannot take
/// without training its source again. The episodes go to
/// [`reevaluation_dir_on`]. Refused as [`reevaluate_run`] is, and for a
/// scene without a file under `configs/scenes/`.
pub fn reevaluate_run_on(
    configs: &Path,
    dir: &Path,
    scene: Option<&str>,
    overrides: &[String],
) -> Result<Reevaluation> {
    let (spec, config) = resolve_for_evaluation(configs, dir, scene, overrides, None)?;
    let refuse = |message: String| ConfigError::Run {
        dir: dir.to_owned(),
        message,
    };
    let scene = scene.filter(|s| *s != spec.scene);
    let episodes = evaluate_checkpoint(&config, spec.seed, dir)?;
    let out = reevaluation_dir_on(dir, scene, overrides);
    std::fs::create_dir_all(&out)
        .map_err(|e| refuse(format!("creating {}: {e}", out.display())))?;
    let written = out.join("episodes.jsonl");
    write_atomic(&written, episodes_jsonl(spec.seed, &episodes).as_bytes())?;
    Ok(Reevaluation {
        run: spec,
        episodes,
        criterion: TcrCriterion {
            failure_threshold: config.eval.failure_threshold,
        },
        written,
    })
}

#[cfg(test)]
mod tests {
    use super::evaluation_setting;

    #[test]
    fn only_settings_that_act_in_evaluation_are_evaluation_settings() {
        for ok in [
            "eval.action_repeat=3",
            "planner.init=rollout",
            "tdmpc2.plan=false",
            " tdmpc2.samples = 64",
        ] {
            assert!(evaluation_setting(ok), "{ok}");
        }
        for trained in [
            "sac.tau=0.1",
            "planner.train=false",
            "tdmpc2.updates_per_step=1",
            "tdmpc2.latent_dim=32",
            "evaluation.x=1",
        ] {
            assert!(!evaluation_setting(trained), "{trained}");
        }
    }
}
