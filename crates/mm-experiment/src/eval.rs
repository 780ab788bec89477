//! Evaluation with the paper's protocol: `eval.episodes` episodes for each of
//! `run.seeds` seeds, failure threshold `eval.failure_threshold`, episode seeds
//! disjoint from every training seed.

use mm_core::{Env, EpisodeMetrics, derive_seed};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::{ConfigError, ExperimentConfig, MethodKind, Result};

/// Domain separator of evaluation seeds (training episodes use
/// `mm_core::episode_seed(seed, env, episode)`, which never mixes this in).
const EVAL_DOMAIN: u64 = 0x6576_616c_7561_7465; // "evaluate"

/// The reset seed of evaluation episode `episode` of run seed `seed`.
pub fn eval_episode_seed(seed: u64, episode: u64) -> u64 {
    derive_seed(seed ^ EVAL_DOMAIN, &[episode])
}

/// Domain separator of validation seeds, disjoint from the evaluation's and
/// the training episodes'.
const VALIDATION_DOMAIN: u64 = 0x7661_6c69_6461_7465; // "validate"

/// The reset seed of validation episode `episode` of run seed `seed`: the
/// episodes the evaluations during training run on when a checkpoint is
/// selected by them (`train.select = "best"`), so the final evaluation
/// stays a held-out test.
pub fn validation_episode_seed(seed: u64, episode: u64) -> u64 {
    derive_seed(seed ^ VALIDATION_DOMAIN, &[episode])
}

/// Whether `kind` can be evaluated without training.
pub fn is_scripted(kind: MethodKind) -> bool {
    matches!(kind, MethodKind::Oracle | MethodKind::Random)
}

/// Evaluates a scripted method (`oracle` or `random`) and returns the episode
/// metrics of each seed, in order. Episodes run in parallel; results do not
/// depend on the number of threads. `progress` is called once per finished
/// episode.
pub fn evaluate_scripted(
    config: &ExperimentConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Vec<EpisodeMetrics>>> {
    let kind = config.method.kind;
    if !is_scripted(kind) {
        return Err(ConfigError::Invalid {
            source_name: "method".into(),
            key: "method.kind".into(),
            message: format!(
                "{kind:?} needs training; only oracle and random are evaluated without it"
            ),
        });
    }
    // Fail early on a bad configuration, before any thread starts.
    crate::learn::make_env(config)?;
    let mut out = Vec::with_capacity(config.run.seeds);
    for s in 0..config.run.seeds as u64 {
        let seed = config.run.first_seed + s;
        let episodes: Vec<std::result::Result<EpisodeMetrics, String>> = (0..config.eval.episodes
            as u64)
            .into_par_iter()
            // Each action held `eval.action_repeat` periods, as the learners'.
            .map_init(
                || crate::learn::make_env(config),
                |env, e| {
                    let env = env.as_mut().map_err(|e| e.to_string())?;
                    let episode_seed = eval_episode_seed(seed, e);
                    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(episode_seed, &[1]));
                    env.reset(episode_seed).map_err(|e| e.to_string())?;
                    let metrics = loop {
                        let action = match kind {
                            MethodKind::Oracle => env.oracle_action(),
                            _ => [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)],
                        };
                        let step = env.step(&action).map_err(|e| e.to_string())?;
                        if step.done() {
                            break env.episode_metrics();
                        }
                    };
                    progress();
                    Ok(metrics)
                },
            )
            .collect();
        let episodes: std::result::Result<Vec<_>, String> = episodes.into_iter().collect();
        out.push(episodes.map_err(|message| ConfigError::Invalid {
            source_name: "evaluation".into(),
            key: "env".into(),
            message,
        })?);
    }
    Ok(out)
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    /// The scripted controllers hold each action `eval.action_repeat`
    /// periods, as the learners do (the setting was ignored for them).
    #[test]
    fn scripted_evaluation_holds_actions_for_the_evaluation_repeat() {
        let mut config = ExperimentConfig::default();
        config.method.kind = MethodKind::Random;
        config.run.seeds = 1;
        config.eval.episodes = 2;
        let once = evaluate_scripted(&config, &|| ()).unwrap();
        config.eval.action_repeat = 4;
        let held = evaluate_scripted(&config, &|| ()).unwrap();
        let steps = |m: &[Vec<EpisodeMetrics>]| m[0].iter().map(|e| e.steps).collect::<Vec<_>>();
        assert_ne!(steps(&once), steps(&held));
    }
}
