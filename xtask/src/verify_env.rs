//! `verify env-oracle`: the simulator's scenes are solvable (the oracle
//! completes them) and not trivial (a uniform random policy does not).

use std::path::Path;

use mm_core::{TcrCriterion, aggregate};
use mm_experiment::{Selection, evaluate_scripted, resolve};

/// Oracle TCR >= 80% and random TCR <= 5% over 100 episodes on every scene.
pub(crate) fn env_oracle(configs: &Path) -> Result<(), String> {
    let mut failures = Vec::new();
    println!("| scene | method | AIKF | ABC | TCR | PSR |");
    println!("|---|---|---|---|---|---|");
    for scene in ["cross-room", "warehouse", "home-scene", "dynamic-scene"] {
        for (method, ok) in [
            ("oracle", (|tcr: f64| tcr >= 80.0) as fn(f64) -> bool),
            ("random", |tcr: f64| tcr <= 5.0),
        ] {
            let selection = Selection {
                scene: scene.into(),
                method: method.into(),
                profile: "quick".into(),
                overrides: vec!["run.seeds=1".into(), "eval.episodes=100".into()],
            };
            let r = resolve(configs, &selection).map_err(|e| e.to_string())?;
            let per_seed = evaluate_scripted(&r.config, &|| ()).map_err(|e| e.to_string())?;
            let a = aggregate(
                &per_seed,
                TcrCriterion {
                    failure_threshold: r.config.eval.failure_threshold,
                },
            );
            println!(
                "| {scene} | {method} | {:.1} | {:.1} | {:.1} | {:.1} |",
                a.aikf.mean, a.abc.mean, a.tcr.mean, a.psr.mean
            );
            if !ok(a.tcr.mean) {
                failures.push(format!("{method} TCR {:.0}% on {scene}", a.tcr.mean));
            }
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(failures.join("; "))
    }
}
