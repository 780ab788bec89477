//! `cargo xtask verify dreamer-pendulum`: Dreamer V3 on Pendulum-v1.

use std::time::Instant;

use mm_experiment::train::Progress;
use mm_experiment::{dreamer_pendulum, mean_return};

/// Steps per seed, evaluation cadence and size, the goal.
const STEPS: u64 = 20_000;
const EVAL_EVERY: u64 = 2_000;
const EVAL_EPISODES: usize = 10;
const GOAL: f64 = -250.0;
const SEEDS: u64 = 3;

pub(crate) fn dreamer_pendulum_check() -> Result<(), String> {
    let bar = crate::ui::progress_bar(STEPS * SEEDS, "dreamer-pendulum", "steps");
    let start = Instant::now();
    let mut finals = Vec::new();
    for seed in 0..SEEDS {
        let (curve, timing) =
            dreamer_pendulum(seed, STEPS, EVAL_EVERY, EVAL_EPISODES, |p| match p {
                Progress::Steps { .. } => bar.inc(1),
                Progress::Resumed { .. } => {}
                Progress::Evaluated(point) => {
                    let msg = format!(
                        "seed {seed}: return {:.0} at {} steps",
                        mean_return(&point.metrics),
                        point.env_steps
                    );
                    let stats: Vec<String> = point
                        .training
                        .iter()
                        .map(|(k, v)| format!("{k} {v:.3}"))
                        .collect();
                    crate::ui::say(&bar, format!("{msg}; {}", stats.join(", ")));
                    bar.set_message(msg);
                }
            })
            .map_err(|e| e.to_string())?;
        let line: Vec<String> = curve
            .iter()
            .map(|p| format!("{}:{:.0}", p.env_steps, mean_return(&p.metrics)))
            .collect();
        crate::ui::say(
            &bar,
            format!(
                "seed {seed} (steps:return) {}; {} updates: world model {:.0} s, imagination and actor-critic {:.0} s, filtering {:.0} s",
                line.join(" "),
                timing.updates,
                timing.wm_training.as_secs_f64(),
                timing.behaviour.as_secs_f64(),
                timing.filtering.as_secs_f64()
            ),
        );
        finals.push(curve.last().map_or(f64::NAN, |p| mean_return(&p.metrics)));
    }
    bar.finish_and_clear();
    let mean = finals.iter().sum::<f64>() / finals.len() as f64;
    println!(
        "Dreamer V3 on Pendulum-v1, {STEPS} steps x {SEEDS} seeds, {EVAL_EPISODES} deterministic episodes: final mean return {mean:.1} (per seed {}), goal >= {GOAL}, {:.0} s",
        finals
            .iter()
            .map(|r| format!("{r:.1}"))
            .collect::<Vec<_>>()
            .join(", "),
        start.elapsed().as_secs_f64()
    );
    if mean >= GOAL {
        Ok(())
    } else {
        Err(format!("mean return {mean:.1} < {GOAL}"))
    }
}
