//! Results files of a run: `results.md`, `results.csv`, `metrics.jsonl` and
//! the resolved `config.toml`, under `<out>/<scene>/<method>/`.

use std::path::{Path, PathBuf};

use mm_core::{EpisodeMetrics, ResultsTable, SeedMetrics, TcrCriterion, aggregate};

use crate::{ConfigError, ResolvedConfig, Result};

/// Writes the results of one (scene, method) run and returns its folder.
pub fn write_run(
    out: &Path,
    resolved: &ResolvedConfig,
    per_seed: &[Vec<EpisodeMetrics>],
) -> Result<PathBuf> {
    let dir = out.join(&resolved.scene).join(&resolved.method);
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| ConfigError::Read { path, source }
    };
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let criterion = TcrCriterion {
        failure_threshold: resolved.config.eval.failure_threshold,
    };
    let mut table = ResultsTable::new([resolved.scene.as_str()]);
    table.insert(
        &resolved.method,
        &resolved.scene,
        aggregate(per_seed, criterion),
    );
    let write = |name: &str, text: String| {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(io(&path))
    };
    write("results.md", table.to_markdown())?;
    write("results.csv", table.to_csv())?;
    write("config.toml", resolved.to_toml())?;
    let mut jsonl = String::new();
    for (s, episodes) in per_seed.iter().enumerate() {
        let seed = resolved.config.run.first_seed + s as u64;
        for (e, m) in episodes.iter().enumerate() {
            let line = serde_json::json!({
                "seed": seed, "episode": e, "ik_failures": m.ik_failures, "base_collisions": m.base_collisions,
                "completed": m.completed, "perfect": m.perfect(), "steps": m.steps, "return": m.episode_return,
                "joint_speed_violations": m.joint_speed_violations, "goals_reached": m.goals_reached,
                "goals": m.goals,
            });
            jsonl.push_str(&line.to_string());
            jsonl.push('\n');
        }
    }
    write("metrics.jsonl", jsonl)?;
    Ok(dir)
}

/// Writes the learning curves of a trained method as `curves.csv` in its
/// folder (long format: `step,episode,metric,value,seed,scene,method`, one
/// row per evaluation point, metric and seed; the metrics are TCR, PSR
/// (percent), AIKF, ABC (per episode), the mean return and the share of the
/// task's goals reached, percent).
pub fn write_curves(
    out: &Path,
    resolved: &ResolvedConfig,
    seeds: &[crate::TrainedSeed],
) -> Result<PathBuf> {
    let criterion = TcrCriterion {
        failure_threshold: resolved.config.eval.failure_threshold,
    };
    let mut csv = String::from("step,episode,metric,value,seed,scene,method\n");
    for s in seeds {
        for p in &s.curve {
            for (metric, value) in curve_metrics(&p.metrics, criterion) {
                csv.push_str(&format!(
                    "{},{},{metric},{value},{},{},{}\n",
                    p.env_steps, p.episodes, s.seed, resolved.scene, resolved.method
                ));
            }
        }
    }
    let dir = out.join(&resolved.scene).join(&resolved.method);
    std::fs::create_dir_all(&dir).map_err(|source| ConfigError::Read {
        path: dir.clone(),
        source,
    })?;
    let path = dir.join("curves.csv");
    std::fs::write(&path, csv).map_err(|source| ConfigError::Read {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Writes where each seed's time went as `timing.csv` in the method's
/// folder (`seed,phase,seconds`, plus `plans` and `wm_steps` counts): the
/// training, curve-evaluation and final-evaluation wall times, and within
/// them the time in planning (training and evaluation), filtering and
/// world-model training.
pub fn write_timing(
    out: &Path,
    resolved: &ResolvedConfig,
    seeds: &[crate::TrainedSeed],
) -> Result<PathBuf> {
    let mut csv = String::from("seed,quantity,value\n");
    for s in seeds {
        let (w, t) = (&s.wall, &s.timing);
        for (name, value) in [
            ("training_s", w.training.as_secs_f64()),
            ("curve_evaluation_s", w.curve_evaluation.as_secs_f64()),
            ("final_evaluation_s", w.final_evaluation.as_secs_f64()),
            ("planning_train_s", t.planning_train.as_secs_f64()),
            ("planning_eval_s", t.planning_eval.as_secs_f64()),
            ("filtering_s", t.filtering.as_secs_f64()),
            ("wm_training_s", t.wm_training.as_secs_f64()),
            ("plans", t.plans as f64),
            ("wm_steps", t.wm_steps as f64),
        ] {
            csv.push_str(&format!("{},{name},{value}\n", s.seed));
        }
    }
    let dir = out.join(&resolved.scene).join(&resolved.method);
    std::fs::create_dir_all(&dir).map_err(|source| ConfigError::Read {
        path: dir.clone(),
        source,
    })?;
    let path = dir.join("timing.csv");
    std::fs::write(&path, csv).map_err(|source| ConfigError::Read {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// TCR, PSR (percent), AIKF, ABC, the mean return and the share of the
/// task's goals reached (percent) of some episodes.
pub fn curve_metrics(
    metrics: &[EpisodeMetrics],
    criterion: TcrCriterion,
) -> [(&'static str, f64); 6] {
    let s = SeedMetrics::from_episodes(metrics, criterion);
    [
        ("TCR", s.tcr),
        ("PSR", s.psr),
        ("AIKF", s.aikf),
        ("ABC", s.abc),
        ("return", s.mean_return),
        ("goals", s.goal_rate),
    ]
}
