//! Results files of a run: `results.md`, `results.csv`, `metrics.jsonl` and
//! the resolved `config.toml`, under `<out>/<scene>/<method>/`.

use std::path::{Path, PathBuf};

use mm_core::{EpisodeMetrics, ResultsTable, TcrCriterion, aggregate};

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
                "joint_speed_violations": m.joint_speed_violations,
            });
            jsonl.push_str(&line.to_string());
            jsonl.push('\n');
        }
    }
    write("metrics.jsonl", jsonl)?;
    Ok(dir)
}
