//! `cargo xtask verify sac-pendulum`, `cargo xtask verify dreamer-pendulum`
//! and `cargo xtask verify tdmpc2-pendulum`: the learners on Pendulum-v1,
//! one protocol.

use std::time::Instant;

use mm_experiment::train::{CurvePoint, Progress};
use mm_experiment::{dreamer_pendulum, mean_return, sac_pendulum, tdmpc2_pendulum};

/// Steps per seed, evaluation cadence and size, the goal.
const STEPS: u64 = 20_000;
const EVAL_EVERY: u64 = 2_000;
const EVAL_EPISODES: usize = 10;
const GOAL: f64 = -250.0;
const SEEDS: u64 = 3;

/// What one seed's training returned: its curve and a line about it.
type SeedRun = mm_core::Result<(Vec<CurvePoint>, String)>;

pub(crate) fn sac_pendulum_check() -> Result<(), String> {
    pendulum_check("sac-pendulum", "SAC", false, |seed, progress| {
        let curve = sac_pendulum(seed, STEPS, EVAL_EVERY, EVAL_EPISODES, progress)?;
        Ok((curve, String::new()))
    })
}

pub(crate) fn dreamer_pendulum_check() -> Result<(), String> {
    pendulum_check("dreamer-pendulum", "Dreamer V3", true, |seed, progress| {
        let (curve, t) = dreamer_pendulum(seed, STEPS, EVAL_EVERY, EVAL_EPISODES, progress)?;
        Ok((
            curve,
            format!(
                "; {} updates: world model {:.0} s, imagination and actor-critic {:.0} s, filtering {:.0} s",
                t.updates,
                t.wm_training.as_secs_f64(),
                t.behaviour.as_secs_f64(),
                t.filtering.as_secs_f64()
            ),
        ))
    })
}

pub(crate) fn tdmpc2_pendulum_check() -> Result<(), String> {
    pendulum_check("tdmpc2-pendulum", "TD-MPC2", true, |seed, progress| {
        let (curve, t) = tdmpc2_pendulum(seed, STEPS, EVAL_EVERY, EVAL_EPISODES, true, progress)?;
        Ok((
            curve,
            format!(
                "; {} updates {:.0} s, planning {:.0} s, {} plans not finite",
                t.updates,
                t.training.as_secs_f64(),
                t.acting.as_secs_f64(),
                t.not_finite
            ),
        ))
    })
}

/// `SEEDS` trainings of `STEPS` steps each by `run`, the mean of their
/// final evaluations against `GOAL`; with `show_training`, each curve
/// point's update statistics are printed as they come.
fn pendulum_check(
    name: &str,
    learner: &str,
    show_training: bool,
    run: impl Fn(u64, &mut dyn FnMut(&Progress)) -> SeedRun,
) -> Result<(), String> {
    let bar = crate::ui::progress_bar(STEPS * SEEDS, name, "steps");
    let start = Instant::now();
    let mut finals = Vec::new();
    for seed in 0..SEEDS {
        let (curve, about) = run(seed, &mut |p| match p {
            Progress::Steps { .. } => bar.inc(1),
            Progress::Resumed { .. } | Progress::TrainingEpisodes(_) => {}
            Progress::Evaluated(point) => {
                let msg = format!(
                    "seed {seed}: return {:.0} at {} steps",
                    mean_return(&point.metrics),
                    point.env_steps
                );
                if show_training {
                    let stats: Vec<String> = point
                        .training
                        .iter()
                        .map(|(k, v)| format!("{k} {v:.3}"))
                        .collect();
                    crate::ui::say(&bar, format!("{msg}; {}", stats.join(", ")));
                }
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
            format!("seed {seed} (steps:return) {}{about}", line.join(" ")),
        );
        finals.push(curve.last().map_or(f64::NAN, |p| mean_return(&p.metrics)));
    }
    bar.finish_and_clear();
    let mean = finals.iter().sum::<f64>() / finals.len() as f64;
    println!(
        "{learner} on Pendulum-v1, {STEPS} steps x {SEEDS} seeds, {EVAL_EPISODES} deterministic episodes: final mean return {mean:.1} (per seed {}), goal >= {GOAL}, {:.0} s",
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
