//! The training loop: an agent on a vector of environments for a budget of
//! environment steps, evaluated with its deterministic policy every so
//! often on fixed evaluation seeds.

use mm_core::{
    ActMode, Agent, Env, EpisodeMetrics, ObsBatch, Policy, Transition, UpdateStats, VecEnv,
    derive_seed,
};

/// The seed of evaluation episode `index` of run seed `seed`: a path of
/// [`derive_seed`] no training episode uses (training episodes derive from
/// the vector's seed with `[env, episode]`).
pub fn eval_seed(seed: u64, index: usize) -> u64 {
    derive_seed(seed, &[0xe7a1_0000, index as u64])
}

/// Runs one episode per seed with `policy` acting deterministically,
/// stepping up to `envs.len()` environments in lockstep so that the policy
/// sees a batch per step (through [`Policy::act_slots`], each row tagged
/// with its environment; [`Policy::begin_episodes`] at every reset).
/// Metrics in the order of `seeds`.
pub fn evaluate_policy<E: Env, P: Policy + ?Sized>(
    policy: &mut P,
    envs: &mut [E],
    seeds: &[u64],
) -> mm_core::Result<Vec<EpisodeMetrics>> {
    let Some(first) = envs.first() else {
        return Ok(Vec::new());
    };
    let spec = first.spec();
    let mut out: Vec<Option<EpisodeMetrics>> = vec![None; seeds.len()];
    let mut next = 0usize;
    // Which seed each environment runs (None: idle).
    let mut running: Vec<Option<usize>> = vec![None; envs.len()];
    let mut current = vec![None; envs.len()];
    for (i, env) in envs.iter_mut().enumerate() {
        if next < seeds.len() {
            current[i] = Some(env.reset(seeds[next])?);
            running[i] = Some(next);
            next += 1;
        }
    }
    let started: Vec<usize> = (0..envs.len()).filter(|&i| running[i].is_some()).collect();
    policy.begin_episodes(&started)?;
    let mut actions = Vec::new();
    while running.iter().any(Option::is_some) {
        let active: Vec<usize> = (0..envs.len()).filter(|&i| running[i].is_some()).collect();
        let mut batch = ObsBatch::with_capacity(spec.obs, active.len());
        for &i in &active {
            if let Some(o) = &current[i] {
                batch.push(o)?;
            }
        }
        actions.resize(active.len() * spec.action.dim, 0.0);
        policy.act_slots(&batch, &active, ActMode::Deterministic, &mut actions)?;
        for (k, &i) in active.iter().enumerate() {
            let a = &actions[k * spec.action.dim..(k + 1) * spec.action.dim];
            let step = envs[i].step(a)?;
            if step.done() {
                if let Some(s) = running[i] {
                    out[s] = Some(envs[i].episode_metrics());
                }
                if next < seeds.len() {
                    current[i] = Some(envs[i].reset(seeds[next])?);
                    running[i] = Some(next);
                    next += 1;
                    policy.begin_episodes(&[i])?;
                } else {
                    running[i] = None;
                    current[i] = None;
                }
            } else {
                current[i] = Some(step.obs);
            }
        }
    }
    Ok(out.into_iter().flatten().collect())
}

/// What the loop reports as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// Environment steps done, episodes finished, and the latest update
    /// statistics (possibly empty).
    Steps {
        /// Environment steps so far.
        env_steps: u64,
        /// Training episodes finished so far.
        episodes: u64,
        /// Statistics of the latest updates.
        stats: UpdateStats,
    },
    /// An evaluation finished.
    Evaluated(CurvePoint),
}

/// One evaluation during training.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    /// Environment steps at the evaluation.
    pub env_steps: u64,
    /// Training episodes finished by then.
    pub episodes: u64,
    /// The evaluation episodes' metrics.
    pub metrics: Vec<EpisodeMetrics>,
}

/// How long to train and how often to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainPlan {
    /// Environment steps in total (over all environments).
    pub env_steps: u64,
    /// Evaluate every this many environment steps (and at the end).
    pub eval_every: u64,
}

/// Trains `agent` on `env` for `plan.env_steps` steps, calling `evaluate`
/// every `plan.eval_every` steps and at the end, and `progress` after every
/// vector step and evaluation. Returns the learning curve.
pub fn train<A, V>(
    agent: &mut A,
    env: &mut V,
    plan: TrainPlan,
    mut evaluate: impl FnMut(&mut A) -> mm_core::Result<Vec<EpisodeMetrics>>,
    mut progress: impl FnMut(&Progress),
) -> mm_core::Result<Vec<CurvePoint>>
where
    A: Agent + ?Sized,
    V: VecEnv + ?Sized,
{
    let spec = env.spec();
    let n = env.num_envs();
    let mut obs = env.reset()?;
    agent.begin_episodes(&(0..n).collect::<Vec<_>>())?;
    let mut actions = vec![0.0; n * spec.action.dim];
    let (mut steps, mut episodes) = (0u64, 0u64);
    let mut next_eval = plan.eval_every.max(1);
    let mut curve = Vec::new();
    let mut transitions = Vec::with_capacity(n);
    while steps < plan.env_steps {
        agent.act(&obs, ActMode::Stochastic, &mut actions)?;
        let vs = env.step(&actions)?;
        transitions.clear();
        for i in 0..n {
            let next_obs = match &vs.final_obs[i] {
                Some(last) => last.clone(),
                None => vs.obs.get(i),
            };
            transitions.push(Transition {
                env_index: i,
                obs: obs.get(i),
                action: actions[i * spec.action.dim..(i + 1) * spec.action.dim].to_vec(),
                reward: vs.rewards[i],
                next_obs,
                terminated: vs.terminated[i],
                truncated: vs.truncated[i],
                info: vs.infos[i],
            });
        }
        episodes += vs.finished.iter().filter(|f| f.is_some()).count() as u64;
        steps += n as u64;
        agent.observe(&transitions)?;
        let finished: Vec<usize> = (0..n).filter(|&i| vs.finished[i].is_some()).collect();
        if !finished.is_empty() {
            agent.begin_episodes(&finished)?;
        }
        let stats = agent.update(steps)?;
        obs = vs.obs;
        progress(&Progress::Steps {
            env_steps: steps,
            episodes,
            stats,
        });
        if steps >= next_eval || steps >= plan.env_steps {
            let point = CurvePoint {
                env_steps: steps,
                episodes,
                metrics: evaluate(agent)?,
            };
            progress(&Progress::Evaluated(point.clone()));
            curve.push(point);
            while next_eval <= steps {
                next_eval += plan.eval_every.max(1);
            }
        }
    }
    Ok(curve)
}
