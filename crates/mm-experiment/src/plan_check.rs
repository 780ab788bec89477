//! How well the world model's imagined returns rank the planner's
//! candidates against the simulator (`cargo xtask plan-check`; issue 25):
//! a finished `ours` run's networks drive validation episodes as in its
//! evaluation (planning every step); at every `every`-th planned step the
//! last CEM iteration's candidates, the actor's own sequence and the final
//! mean are each rolled out in a copy of the real environment for the
//! plan's horizon and scored as equation 8 scores them in imagination
//! (discounted rewards, then the critic at the last real observation; a
//! terminal step stops the sum). Per probe: the Spearman rank correlation of
//! imagined and real returns over the candidates, and the real return of
//! the executed plan against the actor's sequence; over the probes, what a
//! trust margin on the imagined advantage would have kept.

use std::path::Path;

use mm_core::{ActMode, Env as _, ObsBatch, Observation};
use mm_env::MmEnv;
use serde::{Deserialize, Serialize};

use crate::learn::{make_env, ours_agent};
use crate::reevaluate::resolve_for_evaluation;
use crate::{ConfigError, MethodKind, Result, validation_episode_seed};

/// How many states to probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanCheckBudget {
    /// Validation episodes driven by the planner.
    pub episodes: u64,
    /// Probe every `every`-th planned step of an episode (from its first).
    pub every: u64,
    /// Check a run whose config files have changed since it was trained
    /// (its hash no longer matches): the networks still load only where
    /// their sizes match, and [`PlanCheck::config_drift`] says so.
    pub allow_config_drift: bool,
}

/// One probed state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Probe {
    /// Validation episode and step.
    pub episode: u64,
    /// Step within the episode.
    pub step: u64,
    /// Imagined returns of the last iteration's candidates.
    pub imagined: Vec<f32>,
    /// Their real returns.
    pub real: Vec<f32>,
    /// Spearman rank correlation of the two (`NaN` when either is constant).
    pub spearman: f64,
    /// Real return of the actor's own sequence.
    pub actor_real: f32,
    /// Real return of the final mean sequence (what the plan executes).
    pub plan_real: f32,
    /// The elites' mean imagined return minus the actor's sequence's (what
    /// `planner.trust_margin` compares with, `Cem::imagined_advantage`);
    /// `NaN` without the actor's sequence among the candidates.
    pub imagined_advantage: f32,
}

/// The probes of one run and their summary.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanCheck {
    /// Every probe, in order.
    pub probes: Vec<Probe>,
    /// Why the run's configuration no longer matches its hash, when
    /// [`PlanCheckBudget::allow_config_drift`] let it through.
    pub config_drift: Option<String>,
}

/// Ranks (1-based, ties averaged).
fn ranks(v: &[f32]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation (`NaN` when either side is constant).
pub fn spearman(a: &[f32], b: &[f32]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa == 0.0 || sbb == 0.0 {
        return f64::NAN;
    }
    sab / (saa * sbb).sqrt()
}

/// Equation 8 on the simulator: `seq` (`[horizon, action_dim]`) executed in
/// a copy of `env`, discounted rewards, then `Q(o_H, pi(o_H))` unless a
/// step terminated the episode.
fn real_return(
    env: &MmEnv,
    seq: &[f32],
    ad: usize,
    gamma: f32,
    sac: &mut mm_sac::Sac,
) -> Result<f32> {
    let fail = |e: &dyn std::fmt::Display| ConfigError::Invalid {
        source_name: "plan-check".into(),
        key: "real rollout".into(),
        message: e.to_string(),
    };
    let mut env = env.clone();
    let (mut g, mut w) = (0.0f32, 1.0f32);
    let mut last: Option<Observation> = None;
    for a in seq.chunks_exact(ad) {
        let a: Vec<f32> = a.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
        let step = env.step(&a).map_err(|e| fail(&e))?;
        g += w * step.reward;
        w *= gamma;
        if step.terminated {
            return Ok(g);
        }
        let truncated = step.truncated;
        last = Some(step.obs);
        if truncated {
            break;
        }
    }
    let Some(obs) = last else { return Ok(g) };
    let batch = ObsBatch::from_observations(env.spec().obs, [&obs]).map_err(|e| fail(&e))?;
    let mut act = vec![0.0; ad];
    mm_core::Policy::act(sac, &batch, ActMode::Deterministic, &mut act).map_err(|e| fail(&e))?;
    let mut q = [0.0];
    mm_core::QFunction::q_values(sac, &batch, &act, &mut q).map_err(|e| fail(&e))?;
    Ok(g + w * q[0])
}

/// Probes the finished `ours` run in `dir` (its configuration as recorded,
/// `overrides` limited to evaluation settings as for `xtask evaluate`),
/// `progress` called after each episode with the probes so far.
pub fn plan_check(
    configs: &Path,
    dir: &Path,
    overrides: &[String],
    budget: PlanCheckBudget,
    mut progress: impl FnMut(u64, usize),
) -> Result<PlanCheck> {
    let mut drift = None;
    let (spec, config) = resolve_for_evaluation(
        configs,
        dir,
        None,
        overrides,
        budget.allow_config_drift.then_some(&mut drift),
    )?;
    let invalid = |key: &str, e: &dyn std::fmt::Display| ConfigError::Invalid {
        source_name: "plan-check".into(),
        key: key.into(),
        message: e.to_string(),
    };
    if config.method.kind != MethodKind::Ours || !config.planner.eval {
        return Err(ConfigError::Run {
            dir: dir.to_owned(),
            message: format!(
                "method {} does not plan in evaluation: nothing to check",
                spec.method
            ),
        });
    }
    if budget.every == 0 {
        return Err(invalid("--every", &"must be at least 1"));
    }
    let mut agent = ours_agent(&config, spec.seed)?;
    agent.load(dir).map_err(|e| ConfigError::Run {
        dir: dir.to_owned(),
        message: format!("cannot load the checkpoint: {e}"),
    })?;
    agent.set_evaluating(true);
    let mut env = make_env(&config)?;
    let spec_obs = env.spec().obs;
    let ad = env.spec().action.dim;
    let gamma = config.sac.gamma;
    let mut probes = Vec::new();
    let mut action = vec![0.0; ad];
    for e in 0..budget.episodes {
        let mut obs = env
            .reset(validation_episode_seed(spec.seed, e))
            .map_err(|err| invalid("env", &err))?;
        mm_core::Policy::begin_episodes(&mut agent, &[0]).map_err(|err| invalid("agent", &err))?;
        let mut planned_steps = 0u64;
        for step in 0.. {
            let batch = ObsBatch::from_observations(spec_obs, [&obs])
                .map_err(|err| invalid("obs", &err))?;
            let plans_before = agent.timing().plans;
            mm_core::Policy::act_slots(
                &mut agent,
                &batch,
                &[0],
                ActMode::Deterministic,
                &mut action,
            )
            .map_err(|err| invalid("agent", &err))?;
            if agent.timing().plans > plans_before {
                if planned_steps.is_multiple_of(budget.every) {
                    let plan = agent.last_plan();
                    let width = plan.final_mean.len();
                    let candidates = plan.candidates.to_vec();
                    let imagined = plan.scores.to_vec();
                    let actor = plan.actor_sequence.to_vec();
                    let mean = plan.final_mean.to_vec();
                    let imagined_advantage = plan.imagined_advantage.unwrap_or(f32::NAN);
                    let sac = agent.sac_mut().sac_mut();
                    let mut real = Vec::with_capacity(imagined.len());
                    for c in candidates.chunks_exact(width) {
                        real.push(real_return(&env, c, ad, gamma, sac)?);
                    }
                    let actor_real = real_return(&env, &actor, ad, gamma, sac)?;
                    let plan_real = real_return(&env, &mean, ad, gamma, sac)?;
                    probes.push(Probe {
                        episode: e,
                        step,
                        spearman: spearman(&imagined, &real),
                        imagined,
                        real,
                        actor_real,
                        plan_real,
                        imagined_advantage,
                    });
                }
                planned_steps += 1;
            }
            let s = env.step(&action).map_err(|err| invalid("env", &err))?;
            if s.done() {
                break;
            }
            obs = s.obs;
        }
        progress(e + 1, probes.len());
    }
    Ok(PlanCheck {
        probes,
        config_drift: drift,
    })
}

/// Mean of the finite values (`NaN` when none).
fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.filter(|x| x.is_finite()) {
        s += x;
        n += 1;
    }
    if n == 0 { f64::NAN } else { s / n as f64 }
}

impl PlanCheck {
    /// Every probe as one JSON line.
    pub fn probes_jsonl(&self) -> String {
        crate::runs::to_jsonl(&self.probes)
    }

    /// The summary as Markdown: how well the imagined returns rank, what
    /// the executed plan gains over the actor's sequence in the simulator,
    /// and what trust margins on the imagined advantage would keep.
    pub fn markdown(&self) -> String {
        use std::fmt::Write as _;
        let p = &self.probes;
        let mut md = String::new();
        let mut rhos: Vec<f64> = p
            .iter()
            .map(|x| x.spearman)
            .filter(|x| x.is_finite())
            .collect();
        rhos.sort_by(f64::total_cmp);
        let median = rhos.get(rhos.len() / 2).copied().unwrap_or(f64::NAN);
        let gain = |x: &Probe| f64::from(x.plan_real - x.actor_real);
        let _ = writeln!(
            md,
            "| probes | Spearman (mean) | Spearman (median) | plan - actor, real (mean) | plan beats actor, real (%) | imagined - real, actor's sequence (mean) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|");
        let beats = 100.0 * p.iter().filter(|x| x.plan_real > x.actor_real).count() as f64
            / p.len().max(1) as f64;
        let bias = mean(
            p.iter()
                .filter(|x| !x.imagined.is_empty())
                .map(|x| f64::from(x.imagined[0] - x.actor_real)),
        );
        let _ = writeln!(
            md,
            "| {} | {:.3} | {:.3} | {:.2} | {:.1} | {:.2} |",
            p.len(),
            mean(p.iter().map(|x| x.spearman)),
            median,
            mean(p.iter().map(gain)),
            beats,
            bias
        );
        let mut adv: Vec<f32> = p
            .iter()
            .map(|x| x.imagined_advantage)
            .filter(|x| x.is_finite())
            .collect();
        if adv.is_empty() {
            return md;
        }
        adv.sort_by(f32::total_cmp);
        let _ = writeln!(md);
        let _ = writeln!(
            md,
            "| trust margin (imagined advantage >=) | plans kept (%) | real gain of kept plans (mean) | real gain of declined plans (mean) |"
        );
        let _ = writeln!(md, "|---|---|---|---|");
        let q = |f: f64| adv[((adv.len() - 1) as f64 * f).round() as usize];
        for (label, m) in [
            ("none".to_owned(), f32::NEG_INFINITY),
            ("0".to_owned(), 0.0),
            (format!("{:.2} (median)", q(0.5)), q(0.5)),
            (format!("{:.2} (75th percentile)", q(0.75)), q(0.75)),
            (format!("{:.2} (90th percentile)", q(0.9)), q(0.9)),
        ] {
            let kept: Vec<&Probe> = p.iter().filter(|x| x.imagined_advantage >= m).collect();
            let declined: Vec<&Probe> = p.iter().filter(|x| x.imagined_advantage < m).collect();
            let _ = writeln!(
                md,
                "| {label} | {:.1} | {:.2} | {:.2} |",
                100.0 * kept.len() as f64 / p.len().max(1) as f64,
                mean(kept.iter().map(|x| gain(x))),
                mean(declined.iter().map(|x| gain(x)))
            );
        }
        md
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_monotone_and_reversed_orders() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((spearman(&a, &[10.0, 20.0, 30.0, 40.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(spearman(&a, &[1.0, 1.0, 1.0, 1.0]).is_nan());
        // Ties share their average rank.
        assert_eq!(ranks(&[5.0, 1.0, 5.0]), vec![2.5, 1.0, 2.5]);
    }
}
