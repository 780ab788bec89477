//! The training loop: an agent on a vector of environments for a budget of
//! environment steps, evaluated with its deterministic policy every so
//! often on fixed evaluation seeds.

use mm_core::{
    ActMode, Agent, Env, EpisodeMetrics, ObsBatch, ObsSpec, Observation, Policy, State, Transition,
    UpdateStats, VecEnv, derive_seed,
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
    /// Before each evaluation: the metrics of the training episodes that
    /// ended since the previous one, in order (what the acting policy,
    /// exploration included, achieved on the training tasks).
    TrainingEpisodes(Vec<EpisodeMetrics>),
    /// An evaluation finished.
    Evaluated(CurvePoint),
    /// The loop resumed from a saved state, before its first step: where
    /// it starts again and the latest evaluation before the interruption.
    Resumed {
        /// Environment steps already done.
        env_steps: u64,
        /// Training episodes already finished.
        episodes: u64,
        /// The latest evaluation of the saved curve, if any.
        latest: Option<CurvePoint>,
    },
}

/// One evaluation during training. Two points are equal when they
/// measured the same learning: the training clocks among the statistics
/// (`clock::TRAINING_WALL`, `clock::TRAINING_CPU`) are not compared, since
/// no two runs take the same time.
#[derive(Debug, Clone)]
pub struct CurvePoint {
    /// Environment steps at the evaluation.
    pub env_steps: u64,
    /// Training episodes finished by then.
    pub episodes: u64,
    /// The evaluation episodes' metrics.
    pub metrics: Vec<EpisodeMetrics>,
    /// The learner's update statistics since the previous evaluation
    /// (`alpha`, `entropy`, `q_mean`, the losses, ...), each the mean over
    /// those updates; empty when none ran. Runs of the experiment platform
    /// add the training time so far (`clock::TRAINING_WALL`, `TRAINING_CPU`).
    pub training: Vec<(String, f64)>,
}

impl PartialEq for CurvePoint {
    fn eq(&self, other: &Self) -> bool {
        self.env_steps == other.env_steps
            && self.episodes == other.episodes
            && self.metrics == other.metrics
            && self.learned().eq(other.learned())
    }
}

impl CurvePoint {
    /// The `training` statistics but the clocks: what the point measured of
    /// the learner.
    fn learned(&self) -> impl Iterator<Item = &(String, f64)> {
        self.training
            .iter()
            .filter(|(n, _)| !crate::clock::is_clock(n))
    }

    /// The `training` statistic `name`, if the point has it.
    pub fn stat(&self, name: &str) -> Option<f64> {
        self.training
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
    }
}

/// Means of update statistics over the updates since the last reset, each
/// report weighted by its `updates` entry (the updates it averages), or 1.
#[derive(Debug, Clone, Default)]
struct StatMeans {
    sums: Vec<(&'static str, f64, f64)>,
}

impl StatMeans {
    fn add(&mut self, stats: &UpdateStats) {
        let weight = stats
            .iter()
            .find(|(n, _)| *n == "updates")
            .map_or(1.0, |(_, v)| *v);
        if weight <= 0.0 {
            return;
        }
        for &(name, value) in stats {
            if name == "updates" {
                continue;
            }
            match self.sums.iter_mut().find(|(n, _, _)| *n == name) {
                Some(e) => {
                    e.1 += weight * value;
                    e.2 += weight;
                }
                None => self.sums.push((name, weight * value, weight)),
            }
        }
    }

    /// The means so far, then empty.
    fn take(&mut self) -> Vec<(String, f64)> {
        std::mem::take(&mut self.sums)
            .into_iter()
            .map(|(n, s, w)| (n.to_owned(), s / w))
            .collect()
    }
}

/// How long to train and how often to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrainPlan {
    /// Environment steps in total (over all environments).
    pub env_steps: u64,
    /// Evaluate every this many environment steps (and at the end).
    pub eval_every: u64,
    /// How many control periods each action is held, over training
    /// (frame skip; off by default). Steps count the policy's actions.
    pub action_repeat: ActionRepeat,
    /// Roll-ins by a [`Guide`] at the start of each training episode (off
    /// by default; [`train_resumable`] then needs a guide).
    pub jump_start: Option<JumpStart>,
}

/// Jump-start RL's roll-ins (Uchendu et al. 2023, random switching): the
/// guide acts for the first `h` steps of each training episode, `h` drawn
/// uniformly from `0..=h_max` when the episode starts, `h_max` falling
/// linearly from `max_steps` at step 0 to 0 at `anneal_steps`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpStart {
    /// The longest roll-in at the first step (the agent's steps).
    pub max_steps: u32,
    /// Environment steps after which no episode is guided.
    pub anneal_steps: u64,
    /// The seed of the roll-in lengths.
    pub seed: u64,
}

/// Domain separator of the roll-in lengths' seeds.
const JUMP_START_DOMAIN: u64 = 0x6a75_6d70; // "jump"

impl JumpStart {
    /// The longest roll-in of an episode starting at `env_steps`.
    pub fn max_at(&self, env_steps: u64) -> u32 {
        if env_steps >= self.anneal_steps {
            return 0;
        }
        let left = (self.anneal_steps - env_steps) as f64 / self.anneal_steps as f64;
        (f64::from(self.max_steps) * left).round() as u32
    }

    /// The roll-in of the episode that environment `env` starts at
    /// `env_steps`: a function of the two (and the seed), so a resumed
    /// loop draws what the uninterrupted one would.
    pub fn draw(&self, env_steps: u64, env: usize) -> u32 {
        let max = self.max_at(env_steps);
        if max == 0 {
            return 0;
        }
        let r = derive_seed(self.seed, &[JUMP_START_DOMAIN, env_steps, env as u64]);
        (r % (u64::from(max) + 1)) as u32
    }
}

/// What drives the roll-ins of [`TrainPlan::jump_start`]: an action for
/// environment `index` of the vector in its current state (for example the
/// scripted oracle, which reads the simulator's state).
pub trait Guide<V: ?Sized> {
    /// Writes the guide's action for environment `index` into `out`.
    fn act(&mut self, env: &mut V, index: usize, out: &mut [f32]) -> mm_core::Result<()>;

    /// After a resume, before the loop's first step: environment `index`
    /// is in an episode whose first `guided` steps this guide drove and
    /// whose roll-in goes on, so a guide with a memory rebuilds it here
    /// (a memoryless guide, the default, has nothing to do).
    fn resume(&mut self, env: &mut V, index: usize, guided: u32) -> mm_core::Result<()> {
        let _ = (env, index, guided);
        Ok(())
    }
}

/// A frame-skip curriculum ([`mm_env::FrameSkip`]) and the discount of the
/// repeats' rewards (the agent's own, as N^2M^2's `TaskSettableEnvSkip`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionRepeat {
    /// The repeat at each training step.
    pub schedule: mm_env::FrameSkip,
    /// `sum_t discount^t r_t` over a step's repeats.
    pub discount: f32,
}

impl Default for ActionRepeat {
    fn default() -> Self {
        Self {
            schedule: mm_env::FrameSkip::default(),
            discount: 1.0,
        }
    }
}

/// One training episode that ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainingEpisode {
    /// Environment steps (over all environments) when it ended.
    pub env_steps: u64,
    /// The environment of the vector that ran it.
    pub env: usize,
    /// What it achieved.
    pub metrics: EpisodeMetrics,
}

/// Where the training loop is: with the agent's and the environments'
/// states, what a checkpoint needs to resume the loop exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopState {
    /// Environment steps so far.
    pub env_steps: u64,
    /// Training episodes finished so far.
    pub episodes: u64,
    /// The step count of the next evaluation.
    pub next_eval: u64,
    /// The evaluations so far.
    pub curve: Vec<CurvePoint>,
    /// Every training episode finished so far, in order.
    pub finished: Vec<TrainingEpisode>,
    /// The environments' current observations.
    pub obs: ObsBatch,
    /// Per environment, the guided steps left in its episode and those
    /// done in it (empty when the plan has no roll-ins).
    pub guide_left: Vec<u32>,
    /// See [`LoopState::guide_left`].
    pub guide_done: Vec<u32>,
}

impl LoopState {
    /// Writes the loop's state under `prefix`.
    pub fn save_state(&self, prefix: &str, state: &mut State) {
        use mm_core::state::{Array, key};
        state.put_u64(key(prefix, "env_steps"), self.env_steps);
        state.put_u64(key(prefix, "episodes"), self.episodes);
        state.put_u64(key(prefix, "next_eval"), self.next_eval);
        state.put(
            key(prefix, "curve.at"),
            Array::U64(
                self.curve
                    .iter()
                    .flat_map(|c| [c.env_steps, c.episodes])
                    .collect(),
            ),
        );
        for (j, c) in self.curve.iter().enumerate() {
            state.put_metrics(&key(prefix, &format!("curve.{j}")), &c.metrics);
            let names: Vec<&str> = c.training.iter().map(|(n, _)| n.as_str()).collect();
            state.put(
                key(prefix, &format!("curve.{j}.training.names")),
                Array::U8(names.join("\n").into_bytes()),
            );
            state.put(
                key(prefix, &format!("curve.{j}.training.values")),
                Array::F64(c.training.iter().map(|(_, v)| *v).collect()),
            );
        }
        state.put(
            key(prefix, "finished.at"),
            Array::U64(
                self.finished
                    .iter()
                    .flat_map(|e| [e.env_steps, e.env as u64])
                    .collect(),
            ),
        );
        let metrics: Vec<EpisodeMetrics> = self.finished.iter().map(|e| e.metrics).collect();
        state.put_metrics(&key(prefix, "finished"), &metrics);
        let obs: Vec<Observation> = (0..self.obs.len()).map(|i| self.obs.get(i)).collect();
        state.put_observations(&key(prefix, "obs"), &obs);
        for (name, values) in [
            ("guide_left", &self.guide_left),
            ("guide_done", &self.guide_done),
        ] {
            if !values.is_empty() {
                state.put(
                    key(prefix, name),
                    Array::U64(values.iter().map(|&g| u64::from(g)).collect()),
                );
            }
        }
    }

    /// The loop's state [`LoopState::save_state`] wrote under `prefix`, for
    /// environments of `spec`.
    pub fn load_state(prefix: &str, state: &State, spec: ObsSpec) -> mm_core::Result<Self> {
        use mm_core::state::{check_len, key};
        let at_key = key(prefix, "curve.at");
        let at = state.u64s(&at_key)?;
        if at.len() % 2 != 0 {
            return Err(mm_core::Error::State {
                key: at_key,
                why: "curve positions come in pairs".into(),
            });
        }
        let curve = at
            .chunks_exact(2)
            .enumerate()
            .map(|(j, c)| {
                Ok(CurvePoint {
                    env_steps: c[0],
                    episodes: c[1],
                    metrics: state.metrics(&key(prefix, &format!("curve.{j}")))?,
                    training: training_stats(state, &key(prefix, &format!("curve.{j}.training")))?,
                })
            })
            .collect::<mm_core::Result<Vec<_>>>()?;
        let fin_key = key(prefix, "finished.at");
        let fin = state.u64s(&fin_key)?;
        let metrics = state.metrics(&key(prefix, "finished"))?;
        check_len(&fin_key, fin.len(), 2 * metrics.len())?;
        let finished = fin
            .chunks_exact(2)
            .zip(metrics)
            .map(|(c, metrics)| TrainingEpisode {
                env_steps: c[0],
                env: c[1] as usize,
                metrics,
            })
            .collect();
        let observations = state.observations(&key(prefix, "obs"))?;
        let mut obs = ObsBatch::with_capacity(spec, observations.len());
        for o in &observations {
            obs.push(o)?;
        }
        let guide = |name: &str| -> mm_core::Result<Vec<u32>> {
            let guide_key = key(prefix, name);
            if !state.contains(&guide_key) {
                return Ok(Vec::new());
            }
            let g = state.u64s(&guide_key)?;
            check_len(&guide_key, g.len(), obs.len())?;
            g.iter()
                .map(|&g| {
                    u32::try_from(g).map_err(|_| mm_core::Error::State {
                        key: guide_key.clone(),
                        why: format!("{g} guided steps do not fit in 32 bits"),
                    })
                })
                .collect()
        };
        let (guide_left, guide_done) = (guide("guide_left")?, guide("guide_done")?);
        Ok(Self {
            env_steps: state.u64(&key(prefix, "env_steps"))?,
            episodes: state.u64(&key(prefix, "episodes"))?,
            next_eval: state.u64(&key(prefix, "next_eval"))?,
            curve,
            finished,
            obs,
            guide_left,
            guide_done,
        })
    }
}

/// The training statistics [`LoopState::save_state`] wrote under `prefix`
/// (none in resume files from before they were kept).
fn training_stats(state: &State, prefix: &str) -> mm_core::Result<Vec<(String, f64)>> {
    use mm_core::state::{Array, check_len, key};
    let names_key = key(prefix, "names");
    if !state.contains(&names_key) {
        return Ok(Vec::new());
    }
    let bad = |key: &str, why: &str| mm_core::Error::State {
        key: key.to_owned(),
        why: why.into(),
    };
    let Array::U8(bytes) = state.get(&names_key)? else {
        return Err(bad(&names_key, "training statistic names must be bytes"));
    };
    let text = std::str::from_utf8(bytes).map_err(|_| bad(&names_key, "names are not UTF-8"))?;
    let names: Vec<&str> = if text.is_empty() {
        Vec::new()
    } else {
        text.split('\n').collect()
    };
    let values_key = key(prefix, "values");
    let Array::F64(values) = state.get(&values_key)? else {
        return Err(bad(
            &values_key,
            "training statistic values must be 64-bit floats",
        ));
    };
    check_len(&values_key, values.len(), names.len())?;
    Ok(names
        .into_iter()
        .map(str::to_owned)
        .zip(values.iter().copied())
        .collect())
}

/// Trains `agent` on `env` for `plan.env_steps` steps, calling `evaluate`
/// every `plan.eval_every` steps and at the end, and `progress` after every
/// vector step and evaluation. Returns the learning curve.
pub fn train<A, V>(
    agent: &mut A,
    env: &mut V,
    plan: TrainPlan,
    evaluate: impl FnMut(&mut A) -> mm_core::Result<Vec<EpisodeMetrics>>,
    progress: impl FnMut(&Progress),
) -> mm_core::Result<Vec<CurvePoint>>
where
    A: Agent + ?Sized,
    V: VecEnv + ?Sized,
{
    let mut evaluate = evaluate;
    let done = train_resumable(
        agent,
        env,
        plan,
        None,
        None,
        |agent, _| evaluate(agent),
        |_, _, _| Ok(()),
        progress,
    )?;
    Ok(done.curve)
}

/// [`train`], resumable: after every evaluation `checkpoint` gets the
/// agent, the environments and the loop's state (to save them); with
/// `resume`, the loop continues from a saved state, the agent and the
/// environments having been restored to the same checkpoint by the caller.
/// With [`TrainPlan::jump_start`], `guide` drives each episode's roll-in
/// (an error without one); the share of guided steps is in each curve
/// point's `training` statistics (`guided_share`). `evaluate` gets the
/// point's `training` statistics before it runs and may add its own (the
/// run's clocks: `learn::run_seed` adds the training time so far, so a
/// curve can be drawn against time as well as steps).
/// Returns the loop's final state (the curve and every training episode).
#[allow(clippy::too_many_arguments)]
pub fn train_resumable<A, V>(
    agent: &mut A,
    env: &mut V,
    plan: TrainPlan,
    resume: Option<LoopState>,
    mut guide: Option<&mut dyn Guide<V>>,
    mut evaluate: impl FnMut(&mut A, &mut Vec<(String, f64)>) -> mm_core::Result<Vec<EpisodeMetrics>>,
    mut checkpoint: impl FnMut(&A, &V, &LoopState) -> mm_core::Result<()>,
    mut progress: impl FnMut(&Progress),
) -> mm_core::Result<LoopState>
where
    A: Agent + ?Sized,
    V: VecEnv + ?Sized,
{
    let spec = env.spec();
    let n = env.num_envs();
    if plan.jump_start.is_some() && guide.is_none() {
        return Err(mm_core::Error::Other(
            "the plan has jump-start roll-ins but the loop was given no guide".into(),
        ));
    }
    let mut ls = match resume {
        Some(ls) => {
            if ls.obs.len() != n {
                return Err(mm_core::Error::Shape {
                    what: "resumed observations (one per environment)",
                    expected: n,
                    got: ls.obs.len(),
                });
            }
            progress(&Progress::Resumed {
                env_steps: ls.env_steps,
                episodes: ls.episodes,
                latest: ls.curve.last().cloned(),
            });
            ls
        }
        None => {
            let obs = env.reset()?;
            agent.begin_episodes(&(0..n).collect::<Vec<_>>())?;
            LoopState {
                env_steps: 0,
                episodes: 0,
                next_eval: plan.eval_every.max(1),
                curve: Vec::new(),
                finished: Vec::new(),
                obs,
                guide_left: plan
                    .jump_start
                    .map_or_else(Vec::new, |js| (0..n).map(|i| js.draw(0, i)).collect()),
                guide_done: plan.jump_start.map_or_else(Vec::new, |_| vec![0; n]),
            }
        }
    };
    if plan.jump_start.is_some() {
        for got in [ls.guide_left.len(), ls.guide_done.len()] {
            if got != n {
                return Err(mm_core::Error::Shape {
                    what: "resumed roll-ins (one per environment)",
                    expected: n,
                    got,
                });
            }
        }
        // A resumed guide rebuilds its memory of the roll-ins in progress.
        if let Some(g) = guide.as_deref_mut() {
            for i in 0..n {
                if ls.guide_left[i] > 0 && ls.guide_done[i] > 0 {
                    g.resume(env, i, ls.guide_done[i])?;
                }
            }
        }
    }
    let (mut guided, mut stepped) = (0u64, 0u64);
    let mut actions = vec![0.0; n * spec.action.dim];
    let mut transitions = Vec::with_capacity(n);
    let mut repeat = None;
    // Checkpoints follow evaluations, so a resumed loop starts empty too.
    let mut since_eval = StatMeans::default();
    while ls.env_steps < plan.env_steps {
        let r = &plan.action_repeat;
        let now = r.schedule.at(ls.env_steps);
        if repeat != Some(now) && !r.schedule.is_off() {
            env.set_action_repeat(now, r.discount)?;
            repeat = Some(now);
        }
        agent.act(&ls.obs, ActMode::Stochastic, &mut actions)?;
        if let Some(g) = guide.as_deref_mut() {
            let d = spec.action.dim;
            for i in 0..n {
                if ls.guide_left[i] > 0 {
                    g.act(env, i, &mut actions[i * d..(i + 1) * d])?;
                    ls.guide_left[i] -= 1;
                    ls.guide_done[i] += 1;
                    guided += 1;
                }
            }
        }
        stepped += n as u64;
        // Episodes that reset on this step read it (a training-task
        // curriculum, `env.train_random_anneal_steps`).
        env.set_env_steps(ls.env_steps);
        let vs = env.step(&actions)?;
        transitions.clear();
        for i in 0..n {
            let next_obs = match &vs.final_obs[i] {
                Some(last) => last.clone(),
                None => vs.obs.get(i),
            };
            transitions.push(Transition {
                env_index: i,
                obs: ls.obs.get(i),
                action: actions[i * spec.action.dim..(i + 1) * spec.action.dim].to_vec(),
                reward: vs.rewards[i],
                next_obs,
                terminated: vs.terminated[i],
                truncated: vs.truncated[i],
                info: vs.infos[i],
            });
        }
        ls.env_steps += n as u64;
        for (i, m) in vs.finished.iter().enumerate() {
            if let Some(metrics) = m {
                ls.episodes += 1;
                ls.finished.push(TrainingEpisode {
                    env_steps: ls.env_steps,
                    env: i,
                    metrics: *metrics,
                });
            }
        }
        agent.observe(&transitions)?;
        let finished: Vec<usize> = (0..n).filter(|&i| vs.finished[i].is_some()).collect();
        if !finished.is_empty() {
            agent.begin_episodes(&finished)?;
            if let Some(js) = plan.jump_start {
                for &i in &finished {
                    ls.guide_left[i] = js.draw(ls.env_steps, i);
                    ls.guide_done[i] = 0;
                }
            }
        }
        let stats = agent.update(ls.env_steps)?;
        since_eval.add(&stats);
        ls.obs = vs.obs;
        progress(&Progress::Steps {
            env_steps: ls.env_steps,
            episodes: ls.episodes,
            stats,
        });
        if ls.env_steps >= ls.next_eval || ls.env_steps >= plan.env_steps {
            let since = ls.curve.last().map_or(0, |p| p.env_steps);
            let first = ls.finished.partition_point(|e| e.env_steps <= since);
            progress(&Progress::TrainingEpisodes(
                ls.finished[first..].iter().map(|e| e.metrics).collect(),
            ));
            let mut training = since_eval.take();
            if plan.jump_start.is_some() {
                training.push(("guided_share".into(), guided as f64 / stepped.max(1) as f64));
                (guided, stepped) = (0, 0);
            }
            let metrics = evaluate(agent, &mut training)?;
            let point = CurvePoint {
                env_steps: ls.env_steps,
                episodes: ls.episodes,
                metrics,
                training,
            };
            progress(&Progress::Evaluated(point.clone()));
            ls.curve.push(point);
            while ls.next_eval <= ls.env_steps {
                ls.next_eval += plan.eval_every.max(1);
            }
            checkpoint(agent, env, &ls)?;
        }
    }
    Ok(ls)
}
