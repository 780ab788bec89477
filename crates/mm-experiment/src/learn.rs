//! Learning methods in the simulator: SAC alone is N^2M^2.

use std::path::Path;
use std::time::{Duration, Instant};

use mm_core::{
    Agent, Env as _, EpisodeMetrics, Policy, Resumable, State, VecEnv as _, derive_seed,
};
use mm_env::{MmEnv, ParVecEnv};
use mm_method::{DreamerAgent, OursAgent, SacAgent, TdMpc2Agent, Timing};
use mm_sac::{SacAgentConfig, SacLearner};

use crate::eval::{eval_episode_seed, validation_episode_seed};
use crate::train::{
    CurvePoint, LoopState, Progress, TrainPlan, TrainingEpisode, evaluate_policy, train_resumable,
};
use crate::{CheckpointSelect, ConfigError, ExperimentConfig, LastTest, MethodKind, Result};

/// What one trained seed produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedSeed {
    /// The run seed.
    pub seed: u64,
    /// Evaluations during training (the TCR curve of Fig. 4).
    pub curve: Vec<CurvePoint>,
    /// The final evaluation (`eval.episodes` episodes).
    pub final_metrics: Vec<EpisodeMetrics>,
    /// Wall time by phase.
    pub wall: SeedWall,
    /// CPU time by phase (the process's, every thread); `None` where the
    /// platform has no CPU clock or the run resumed from a resume file
    /// written before CPU times were kept.
    pub cpu: Option<SeedWall>,
    /// Where the agent's time went (planning, world model); zeros for
    /// methods without them.
    pub timing: Timing,
    /// Every training episode, in the order they ended.
    pub training_episodes: Vec<TrainingEpisode>,
    /// The environment steps it resumed from, if it was resumed.
    pub resumed_from: Option<u64>,
    /// Wall time spent before the resume (training and curve evaluations
    /// of the interrupted invocations), zero if not resumed.
    pub wall_before_resume: Duration,
    /// CPU time spent before the resume, zero if not resumed, `None` when
    /// unknown (a resume file without it).
    pub cpu_before_resume: Option<Duration>,
    /// With `train.select = "best"`: the environment steps of the
    /// evaluation whose networks were selected and finally evaluated.
    pub selected: Option<u64>,
}

/// Wall (or CPU) time of one seed by phase.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SeedWall {
    /// Training, evaluations during training excluded.
    pub training: Duration,
    /// The evaluations of the learning curve.
    pub curve_evaluation: Duration,
    /// The final evaluation.
    pub final_evaluation: Duration,
}

fn invalid(key: &str, message: impl std::fmt::Display) -> ConfigError {
    ConfigError::Invalid {
        source_name: "training".into(),
        key: key.into(),
        message: message.to_string(),
    }
}

/// The SAC agent of a resolved config on the simulator's observation:
/// encoder from `[sac.encoder]` (conv widths, MLP width), two hidden layers
/// of that width in every head, the paper's learning-rate schedule over the
/// run's updates.
pub fn sac_agent_config(config: &ExperimentConfig) -> Result<SacAgentConfig> {
    let spec = make_env(config)?.spec();
    let demos = if config.demos.enabled {
        mm_sac::DemoMix {
            fraction: f64::from(config.demos.fraction),
            bc_alpha: config.demos.bc_alpha,
            bc_q_filter: config.demos.q_filter,
            fade_steps: config
                .demos
                .fade_until
                .map(|f| ((f64::from(f) * config.train.env_steps as f64).round() as u64).max(1)),
        }
    } else {
        mm_sac::DemoMix::default()
    };
    Ok(config
        .sac
        .agent_config(&spec, config.train.env_steps, demos))
}

/// The file in a run's folder that a learning run resumes from: the whole
/// state of the agent, the training environments and the loop at its latest
/// evaluation (written atomically after each one).
pub const RESUME_FILE: &str = "resume.safetensors";

/// What the seed loop needs of a learning agent beyond [`Agent`].
trait Learner: Agent + Resumable {
    /// Writes the networks into `dir` (atomically, file by file).
    fn checkpoint(&self, dir: &Path) -> mm_core::Result<()>;
    /// Loads the networks [`Learner::checkpoint`] wrote into `dir`.
    fn restore(&mut self, dir: &Path) -> mm_core::Result<()>;
    /// Environment steps observed.
    fn observed_steps(&self) -> u64;
    /// Switches to the evaluation stream and back (stateful agents).
    fn set_evaluating(&mut self, _on: bool) {}
    /// Whether evaluation episodes plan (`ours`'s CEM; the other learners
    /// have no such switch).
    fn set_plan_eval(&mut self, _on: bool) {}
    /// Where the time went.
    fn timing(&self) -> Timing {
        Timing::default()
    }
    /// The learner's name where it learns from its own experience only
    /// (`demos.enabled` is refused before any demonstration is recorded);
    /// `None` where it takes [`Learner::set_demonstrations`].
    fn own_experience_only(&self) -> Option<&'static str> {
        None
    }
    /// Demonstrations to learn from beside the agent's own experience
    /// (called only where [`Learner::own_experience_only`] is `None`; the
    /// default refuses them).
    fn set_demonstrations(&mut self, _demos: mm_replay::Store) -> mm_core::Result<()> {
        Err(mm_core::Error::Other(
            "this learner takes no demonstrations".into(),
        ))
    }
}

impl Learner for SacAgent {
    fn set_demonstrations(&mut self, demos: mm_replay::Store) -> mm_core::Result<()> {
        SacAgent::set_demonstrations(self, demos).map_err(mm_core::Error::other)
    }
    fn checkpoint(&self, dir: &Path) -> mm_core::Result<()> {
        Ok(self.sac().save(&dir.join("sac.safetensors"))?)
    }
    fn restore(&mut self, dir: &Path) -> mm_core::Result<()> {
        Ok(self.sac_mut().load(&dir.join("sac.safetensors"))?)
    }
    fn observed_steps(&self) -> u64 {
        self.observed()
    }
}

impl Learner for OursAgent {
    fn set_demonstrations(&mut self, demos: mm_replay::Store) -> mm_core::Result<()> {
        OursAgent::set_demonstrations(self, demos)
    }
    fn checkpoint(&self, dir: &Path) -> mm_core::Result<()> {
        self.save(dir)
    }
    fn restore(&mut self, dir: &Path) -> mm_core::Result<()> {
        self.load(dir)
    }
    fn observed_steps(&self) -> u64 {
        self.experience().observed()
    }
    fn set_evaluating(&mut self, on: bool) {
        OursAgent::set_evaluating(self, on);
    }
    fn set_plan_eval(&mut self, on: bool) {
        OursAgent::set_plan_eval(self, on);
    }
    fn timing(&self) -> Timing {
        OursAgent::timing(self)
    }
}

impl Learner for DreamerAgent {
    fn own_experience_only(&self) -> Option<&'static str> {
        Some("dreamerv3")
    }
    fn checkpoint(&self, dir: &Path) -> mm_core::Result<()> {
        self.save(dir)
    }
    fn restore(&mut self, dir: &Path) -> mm_core::Result<()> {
        self.load(dir)
    }
    fn observed_steps(&self) -> u64 {
        self.experience().observed()
    }
    fn set_evaluating(&mut self, on: bool) {
        DreamerAgent::set_evaluating(self, on);
    }
    fn timing(&self) -> Timing {
        let t = DreamerAgent::timing(self);
        Timing {
            filtering: t.filtering,
            wm_steps: t.updates,
            wm_training: t.wm_training,
            behaviour_training: t.behaviour,
            ..Timing::default()
        }
    }
}

impl Learner for TdMpc2Agent {
    fn own_experience_only(&self) -> Option<&'static str> {
        Some("tdmpc2")
    }
    fn checkpoint(&self, dir: &Path) -> mm_core::Result<()> {
        self.save(dir)
    }
    fn restore(&mut self, dir: &Path) -> mm_core::Result<()> {
        self.load(dir)
    }
    fn observed_steps(&self) -> u64 {
        self.experience().observed()
    }
    fn set_evaluating(&mut self, on: bool) {
        TdMpc2Agent::set_evaluating(self, on);
    }
    fn timing(&self) -> Timing {
        let t = TdMpc2Agent::timing(self);
        Timing {
            wm_steps: t.updates,
            wm_training: t.training,
            planning_train: t.acting,
            plan_fallbacks: t.not_finite,
            ..Timing::default()
        }
    }
}

/// Environments of an evaluation, stepped in lockstep.
const EVAL_ENVS: usize = 16;

/// An evaluation environment: the scene's whole chain, truncated at
/// `eval.failure_threshold`, each action held `eval.action_repeat` periods.
pub(crate) fn make_env(config: &ExperimentConfig) -> Result<MmEnv> {
    let mut env = MmEnv::new(
        config.env.clone(),
        config.scene.clone(),
        config.eval.failure_threshold,
    )
    .map_err(|e| invalid("env", e))?;
    if config.eval.action_repeat != 1 {
        env.set_action_repeat(config.eval.action_repeat, config.sac.gamma)
            .map_err(|e| invalid("eval.action_repeat", e))?;
    }
    Ok(env)
}

/// A training environment: truncated at `env.train_failure_threshold`, its
/// episodes as `env.train_task` says.
fn make_training_env(config: &ExperimentConfig) -> Result<MmEnv> {
    MmEnv::training(config.env.clone(), config.scene.clone()).map_err(|e| invalid("env", e))
}

/// Trains SAC (N^2M^2) for one seed on the config's scene, evaluating
/// during training and at the end, and saves the networks to
/// `<dir>/sac.safetensors`. With `resume`, continues from
/// `<dir>/`[`RESUME_FILE`] when there is one.
pub fn train_sac_seed(
    config: &ExperimentConfig,
    seed: u64,
    dirs: SeedDirs<'_>,
    resume: bool,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let agent_config = sac_agent_config(config)?;
    let mut agent = SacAgent::new(agent_config, seed).map_err(|e| invalid("sac", e))?;
    run_seed(config, seed, dirs, resume, &mut agent, progress)
}

/// Where a training run writes and reads.
#[derive(Debug, Clone, Copy)]
pub struct SeedDirs<'a> {
    /// The run's folder (checkpoints, the resume file).
    pub run: &'a Path,
    /// The folder of the demonstration caches (`<out>/demos`), read and
    /// written only with `demos.enabled`.
    pub demos: &'a Path,
}

/// The paper's method (or one of its ablations, as the config's `[aes]` and
/// `[planner]` switches say) for one seed, untrained.
pub(crate) fn ours_agent(config: &ExperimentConfig, seed: u64) -> Result<OursAgent> {
    let agent_config = sac_agent_config(config)?;
    let spec = make_env(config)?.spec();
    let sac = SacLearner::new(agent_config, seed).map_err(|e| invalid("sac", e))?;
    let store = mm_replay::Store::new(sac.store_config(Some(crate::method::window_config(config))))
        .map_err(|e| invalid("sac", e))?;
    let net = crate::method::rssm_net_config(config, spec.obs, spec.action.dim);
    let wm = mm_rssm::WorldModel::new(net, derive_seed(seed, &[0x4551]))
        .map_err(|e| invalid("rssm", e))?;
    let cem = mm_planner::Cem::new(
        crate::method::cem_config(config),
        spec.action.dim,
        derive_seed(seed, &[0xce3]),
    )
    .map_err(|e| invalid("planner", e))?;
    let slots = config.train.num_envs.max(1).max(EVAL_ENVS);
    Ok(OursAgent::new(
        sac,
        mm_replay::Experience::new(store),
        wm,
        cem,
        crate::method::ours_settings(config),
        slots,
        seed,
    ))
}

/// The Dreamer V3 baseline for one seed, untrained: the world model of
/// `[rssm]` on the store's windows (uniform: the method file turns AES
/// off), the actor-critic of `[dreamer]` on its features, learning
/// `dreamer.train_ratio` replayed steps per environment step.
pub(crate) fn dreamer_agent(config: &ExperimentConfig, seed: u64) -> Result<DreamerAgent> {
    use rand::SeedableRng as _;
    let spec = make_env(config)?.spec();
    let (map_side, state_dim) = (spec.obs.map_side, spec.obs.state_dim);
    let store = mm_replay::Store::new(mm_replay::StoreConfig {
        capacity: config.sac.replay_size,
        map_cells: map_side * map_side,
        state_dim,
        action_dim: spec.action.dim,
        windows: Some(crate::method::window_config(config)),
    })
    .map_err(|e| invalid("sac.replay_size", e))?;
    let net = crate::method::rssm_net_config(config, spec.obs, spec.action.dim);
    let wm = mm_rssm::WorldModel::new(net, derive_seed(seed, &[0x4551]))
        .map_err(|e| invalid("rssm", e))?;
    let d = &config.dreamer;
    let ac_config = d.actor_critic(wm.config().feature_dim(), spec.action.dim);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(derive_seed(seed, &[0xd3ea, 0xac]));
    let ac =
        mm_dreamer::ActorCritic::new(ac_config, &mut rng).map_err(|e| invalid("dreamer", e))?;
    let r = &config.rssm;
    let settings = mm_method::DreamerSettings {
        batch: r.batch,
        updates_per_step: d.updates_per_step(r.batch * r.seq_len),
        warmup_steps: d.warmup_steps,
        max_starts: d.max_starts,
    };
    let slots = config.train.num_envs.max(1).max(EVAL_ENVS);
    DreamerAgent::new(
        mm_replay::Experience::new(store),
        wm,
        ac,
        settings,
        slots,
        seed,
    )
    .map_err(|e| invalid("dreamer", e))
}

/// The TD-MPC2 baseline for one seed, untrained: the model of `[tdmpc2]`
/// on the simulator's observation (the map through `[sac.encoder]`'s
/// convolutions into the SimNorm latent), uniform windows of its horizon
/// from a store of `sac.replay_size` transitions, MPPI acting.
pub(crate) fn tdmpc2_agent(config: &ExperimentConfig, seed: u64) -> Result<TdMpc2Agent> {
    let spec = make_env(config)?.spec();
    let (map_side, state_dim) = (spec.obs.map_side, spec.obs.state_dim);
    let t = &config.tdmpc2;
    let store = mm_replay::Store::new(mm_replay::StoreConfig {
        capacity: config.sac.replay_size,
        map_cells: map_side * map_side,
        state_dim,
        action_dim: spec.action.dim,
        windows: Some(mm_replay::WindowConfig {
            length: t.horizon,
            aes: None,
        }),
    })
    .map_err(|e| invalid("sac.replay_size", e))?;
    let map = (map_side > 0).then(|| mm_nn::MapEncoderConfig {
        map_side,
        channels: config.sac.encoder.channels,
        state_dim,
        hidden: Vec::new(),
        output: t.enc_dim,
        layer_norm: false,
    });
    let model_config = t.model(state_dim, spec.action.dim, map, config.sac.gamma);
    let model = mm_tdmpc2::TdMpc2::new(model_config, derive_seed(seed, &[0x7d3e]))
        .map_err(|e| invalid("tdmpc2", e))?;
    let settings = mm_method::TdMpc2Settings {
        batch: t.batch,
        updates_per_step: t.updates_per_step,
        seed_steps: t.seed_steps,
        plan: t.plan,
        mppi: t.mppi(),
    };
    let slots = config.train.num_envs.max(1).max(EVAL_ENVS);
    TdMpc2Agent::new(
        mm_replay::Experience::new(store),
        model,
        settings,
        slots,
        seed,
    )
    .map_err(|e| invalid("tdmpc2", e))
}

/// Trains the TD-MPC2 baseline for one seed ([`tdmpc2_agent`]) and saves
/// `<dir>/tdmpc2.safetensors`. With `resume`, continues from
/// `<dir>/`[`RESUME_FILE`] when there is one.
pub fn train_tdmpc2_seed(
    config: &ExperimentConfig,
    seed: u64,
    dirs: SeedDirs<'_>,
    resume: bool,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let mut agent = tdmpc2_agent(config, seed)?;
    run_seed(config, seed, dirs, resume, &mut agent, progress)
}

/// Trains the Dreamer V3 baseline for one seed ([`dreamer_agent`]) and
/// saves `<dir>/rssm.safetensors` and `<dir>/dreamer.safetensors`. With
/// `resume`, continues from `<dir>/`[`RESUME_FILE`] when there is one.
pub fn train_dreamer_seed(
    config: &ExperimentConfig,
    seed: u64,
    dirs: SeedDirs<'_>,
    resume: bool,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let mut agent = dreamer_agent(config, seed)?;
    run_seed(config, seed, dirs, resume, &mut agent, progress)
}

/// Trains the paper's method (or one of its ablations) for one seed: SAC
/// and the RSSM from one store, MPFP acting; saves `<dir>/sac.safetensors`
/// and `<dir>/rssm.safetensors`. With `resume`, continues from
/// `<dir>/`[`RESUME_FILE`] when there is one.
pub fn train_ours_seed(
    config: &ExperimentConfig,
    seed: u64,
    dirs: SeedDirs<'_>,
    resume: bool,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let mut agent = ours_agent(config, seed)?;
    run_seed(config, seed, dirs, resume, &mut agent, progress)
}

/// The deterministic policy a learning method saved in `dir`, ready to
/// evaluate (for `ours`, on its evaluation stream). A missing checkpoint,
/// or one of another kind or config, is an error naming the file.
pub(crate) fn load_policy(
    config: &ExperimentConfig,
    seed: u64,
    dir: &Path,
) -> Result<Box<dyn Policy + Send>> {
    if config.method.kind.is_learned() {
        check_checkpoint_method(config.method.kind, dir)?;
    }
    let load_error = |file: &str, e: &dyn std::fmt::Display| ConfigError::Run {
        dir: dir.join(file),
        message: format!("cannot load the checkpoint: {e}"),
    };
    match config.method.kind {
        MethodKind::N2m2 => {
            let mut agent =
                SacAgent::new(sac_agent_config(config)?, seed).map_err(|e| invalid("sac", e))?;
            agent
                .sac_mut()
                .load(&dir.join("sac.safetensors"))
                .map_err(|e| load_error("sac.safetensors", &e))?;
            Ok(Box::new(agent))
        }
        MethodKind::Ours => {
            let mut agent = ours_agent(config, seed)?;
            agent.load(dir).map_err(|e| load_error("", &e))?;
            agent.set_evaluating(true);
            Ok(Box::new(agent))
        }
        MethodKind::Dreamerv3 => {
            let mut agent = dreamer_agent(config, seed)?;
            agent.load(dir).map_err(|e| load_error("", &e))?;
            agent.set_evaluating(true);
            Ok(Box::new(agent))
        }
        MethodKind::Tdmpc2 => {
            let mut agent = tdmpc2_agent(config, seed)?;
            agent.load(dir).map_err(|e| load_error("", &e))?;
            agent.set_evaluating(true);
            Ok(Box::new(agent))
        }
        other => Err(invalid(
            "method.kind",
            format!("{other:?} has no checkpoints to evaluate"),
        )),
    }
}

/// The files a learning method's checkpoint folder holds.
pub fn checkpoint_files(kind: MethodKind) -> &'static [&'static str] {
    match kind {
        MethodKind::N2m2 => &["sac.safetensors"],
        MethodKind::Ours => &["sac.safetensors", "rssm.safetensors"],
        MethodKind::Dreamerv3 => &[mm_method::WORLD_MODEL_FILE, mm_method::ACTOR_CRITIC_FILE],
        MethodKind::Tdmpc2 => &[mm_method::TDMPC2_MODEL_FILE],
        MethodKind::Oracle | MethodKind::Random => &[],
    }
}

/// Refuses, before any file is read, a checkpoint folder that holds
/// another learning method's networks: one whose files are missing here,
/// or one of a method with more networks (an `ours` folder read as
/// `n2m2`) is an error naming the method the files belong to.
fn check_checkpoint_method(kind: MethodKind, dir: &Path) -> Result<()> {
    let files = checkpoint_files;
    let present = |k: MethodKind| files(k).iter().all(|f| dir.join(f).is_file());
    let other = [
        MethodKind::Ours,
        MethodKind::Dreamerv3,
        MethodKind::Tdmpc2,
        MethodKind::N2m2,
    ]
    .into_iter()
    .filter(|&k| k != kind && present(k))
    .max_by_key(|&k| files(k).len());
    let wrong = other.filter(|&o| !present(kind) || files(o).len() > files(kind).len());
    if present(kind) && wrong.is_none() {
        return Ok(());
    }
    let theirs = |o: MethodKind| files(o).join(", ");
    let message = match wrong {
        Some(o) => format!(
            "holds a checkpoint of `{}` ({}), not of `{}` ({}): evaluate it with its own method",
            o.name(),
            theirs(o),
            kind.name(),
            theirs(kind)
        ),
        None => format!(
            "no checkpoint of `{}` here (it needs {})",
            kind.name(),
            theirs(kind)
        ),
    };
    Err(ConfigError::Run {
        dir: dir.to_path_buf(),
        message,
    })
}

/// Evaluates the checkpoints a learning method saved in `dir` (trained on
/// any scene) on the config's scene: the final evaluation's protocol
/// (`eval.episodes` episodes of run seed `seed`, deterministic policy), no
/// training. A missing checkpoint, or one of another kind or config, is an
/// error naming the file.
pub fn evaluate_checkpoint(
    config: &ExperimentConfig,
    seed: u64,
    dir: &Path,
) -> Result<Vec<EpisodeMetrics>> {
    let mut policy = load_policy(config, seed, dir)?;
    let mut eval_envs = (0..EVAL_ENVS)
        .map(|_| make_env(config))
        .collect::<Result<Vec<_>>>()?;
    let seeds: Vec<u64> = (0..config.eval.episodes as u64)
        .map(|e| eval_episode_seed(seed, e))
        .collect();
    evaluate_policy(&mut *policy, &mut eval_envs, &seeds).map_err(|e| invalid("evaluation", e))
}

/// Wall or CPU time spent so far: (training, evaluation).
type Spent = (Duration, Duration);

/// Writes the resume file: the agent, the environments, the loop and the
/// wall and (when known) CPU time so far.
fn save_resume<A: Learner>(
    path: &Path,
    seed: u64,
    agent: &A,
    envs: &ParVecEnv<MmEnv>,
    ls: &LoopState,
    wall: Spent,
    cpu: Option<Spent>,
) -> mm_core::Result<()> {
    let mut state = State::new();
    agent.save_state("agent", &mut state)?;
    envs.save_state("envs", &mut state)?;
    ls.save_state("loop", &mut state);
    let nanos = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
    state.put(
        "wall",
        mm_core::state::Array::U64(vec![nanos(wall.0), nanos(wall.1)]),
    );
    if let Some(cpu) = cpu {
        state.put(
            "cpu",
            mm_core::state::Array::U64(vec![nanos(cpu.0), nanos(cpu.1)]),
        );
    }
    let meta = std::collections::BTreeMap::from([
        ("kind".to_owned(), "mm-experiment-resume".to_owned()),
        ("seed".to_owned(), seed.to_string()),
        ("env_steps".to_owned(), ls.env_steps.to_string()),
    ]);
    mm_nn::state::write(path, &state, &meta)
}

/// Restores the agent and the environments from the resume file and
/// returns the loop's state and the wall and CPU time (training,
/// evaluation) spent before, the CPU time `None` in a file written before
/// it was kept. A file that is not a resume file of this seed, or whose
/// state does not fit the agent or the environments, is an error naming
/// it.
fn load_resume<A: Learner>(
    path: &Path,
    seed: u64,
    agent: &mut A,
    envs: &mut ParVecEnv<MmEnv>,
) -> Result<(LoopState, Spent, Option<Spent>)> {
    let bad = |message: String| ConfigError::Run {
        dir: path.to_path_buf(),
        message: format!(
            "cannot resume from it: {message}; delete it to start the run again from the beginning"
        ),
    };
    let (state, meta) = mm_nn::state::read(path).map_err(|e| bad(e.to_string()))?;
    if meta.get("kind").map(String::as_str) != Some("mm-experiment-resume") {
        return Err(bad("not a resume file".into()));
    }
    if meta.get("seed") != Some(&seed.to_string()) {
        return Err(bad(format!("written by another seed than {seed}")));
    }
    agent
        .load_state("agent", &state)
        .map_err(|e| bad(e.to_string()))?;
    envs.load_state("envs", &state)
        .map_err(|e| bad(e.to_string()))?;
    let ls =
        LoopState::load_state("loop", &state, envs.spec().obs).map_err(|e| bad(e.to_string()))?;
    let pair = |name: &str| -> Result<Spent> {
        match state.u64s(name).map_err(|e| bad(e.to_string()))? {
            [t, e] => Ok((Duration::from_nanos(*t), Duration::from_nanos(*e))),
            _ => Err(bad(format!("the {name} times are malformed"))),
        }
    };
    let wall = pair("wall")?;
    let cpu = if state.contains("cpu") {
        Some(pair("cpu")?)
    } else {
        None
    };
    Ok((ls, wall, cpu))
}

/// The scripted oracle as the roll-ins' guide ([`crate::train::JumpStart`]):
/// it reads the training environment's simulator state, as when it records
/// demonstrations.
struct OracleGuide;

impl crate::train::Guide<ParVecEnv<MmEnv>> for OracleGuide {
    fn act(
        &mut self,
        env: &mut ParVecEnv<MmEnv>,
        index: usize,
        out: &mut [f32],
    ) -> mm_core::Result<()> {
        let envs = env.envs_mut();
        let count = envs.len();
        let e = envs.get_mut(index).ok_or(mm_core::Error::OutOfRange {
            what: "guided environment index",
            value: format!("{index} of {count}"),
            allowed: "below the number of training environments",
        })?;
        let a = e.oracle_action();
        if out.len() != a.len() {
            return Err(mm_core::Error::Shape {
                what: "guided action",
                expected: a.len(),
                got: out.len(),
            });
        }
        out.copy_from_slice(&a);
        Ok(())
    }

    /// The oracle keeps a memory within an episode (its schedule, its A*
    /// path, when it last planned), which a resumed environment has lost:
    /// replaying the episode with the oracle queried before each step it
    /// drove rebuilds it, so a resumed run acts as the uninterrupted one.
    fn resume(
        &mut self,
        env: &mut ParVecEnv<MmEnv>,
        index: usize,
        guided: u32,
    ) -> mm_core::Result<()> {
        env.replay_episode(index, |e, t| {
            if t < guided as usize {
                e.oracle_action();
            }
        })
    }
}

/// The seed loop every learning method shares: train on a vector of
/// environments with evaluations, a checkpoint of the networks and a
/// resume file every `train.eval_every` steps, then the final evaluation.
/// With `resume` and a resume file in `dir`, training continues from it
/// exactly as it would have without the interruption.
fn run_seed<A: Learner>(
    config: &ExperimentConfig,
    seed: u64,
    dirs: SeedDirs<'_>,
    resume: bool,
    agent: &mut A,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let dir = dirs.run;
    let started = Instant::now();
    let started_cpu = crate::clock::process_cpu();
    // Demonstrations are not part of the resume state: they are the
    // cache's, the same before and after an interruption.
    if config.demos.enabled {
        if let Some(name) = agent.own_experience_only() {
            return Err(invalid(
                "demos.enabled",
                format!("{name} learns from its own experience only"),
            ));
        }
        let demos = crate::demos::load_or_record(config, dirs.demos)?;
        agent
            .set_demonstrations(demos)
            .map_err(|e| invalid("demos", e))?;
    }
    let n = config.train.num_envs.max(1);
    let envs = (0..n)
        .map(|_| make_training_env(config))
        .collect::<Result<Vec<_>>>()?;
    let mut vec_env = ParVecEnv::new(envs, derive_seed(seed, &[0x7124]), 0)
        .map_err(|e| invalid("train.num_envs", e))?;
    let mut eval_envs = (0..EVAL_ENVS)
        .map(|_| make_env(config))
        .collect::<Result<Vec<_>>>()?;
    // Evaluation during training: the first `train.eval_episodes` of the
    // final evaluation's seeds (disjoint from the training episodes'), or,
    // when it selects the result, as many validation episodes (disjoint
    // from both).
    let select = config.train.select;
    let curve_seed = match select {
        CheckpointSelect::Last => eval_episode_seed,
        CheckpointSelect::Best => validation_episode_seed,
    };
    let curve_seeds: Vec<u64> = (0..config.train.eval_episodes as u64)
        .map(|e| curve_seed(seed, e))
        .collect();
    let criterion = mm_core::TcrCriterion {
        failure_threshold: config.eval.failure_threshold,
    };
    let best_dir = dir.join(BEST_DIR);
    let resume_path = dir.join(RESUME_FILE);
    let (from, before, cpu_before) = if resume && resume_path.exists() {
        let (ls, before, cpu_before) = load_resume(&resume_path, seed, agent, &mut vec_env)?;
        tracing::info!(
            seed,
            env_steps = ls.env_steps,
            episodes = ls.episodes,
            "resumed from {}",
            resume_path.display()
        );
        if cpu_before.is_none() {
            tracing::warn!(
                seed,
                "the resume file keeps no CPU time (written before it was kept): this run reports none"
            );
        }
        (Some(ls), before, cpu_before)
    } else {
        let zero = (Duration::ZERO, Duration::ZERO);
        (None, zero, Some(zero))
    };
    let resumed_from = from.as_ref().map(|ls| ls.env_steps);
    // The best evaluation so far (its networks are in `best_dir`): the
    // resumed curve's, recomputed rather than stored.
    let mut best: Option<Score> = from
        .as_ref()
        .and_then(|ls| best_point(&ls.curve, criterion))
        .map(|(_, s)| s);
    // A checkpoint after every evaluation: when training stops (a
    // non-finite loss, a killed process), the last evaluated networks stay
    // on disk (written atomically).
    let mut saved_at: Option<u64> = resumed_from;
    let eval_time = std::cell::Cell::new(before.1);
    let wall_before = before.0 + before.1;
    let eval_cpu = std::cell::Cell::new(cpu_before.map_or(Duration::ZERO, |c| c.1));
    let cpu_before_total = cpu_before.map(|c| c.0 + c.1);
    // Training and evaluation wall time so far, across resumes.
    let wall_so_far = || {
        let wall = wall_before + started.elapsed();
        (wall.saturating_sub(eval_time.get()), eval_time.get())
    };
    // Training and evaluation CPU so far, `None` without a whole clock.
    let cpu_so_far = || {
        let used = cpu_before_total? + crate::clock::cpu_since(started_cpu)?;
        Some((used.saturating_sub(eval_cpu.get()), eval_cpu.get()))
    };
    let js = &config.jump_start;
    let jump_start = js.enabled.then(|| crate::train::JumpStart {
        max_steps: js.max_steps,
        anneal_steps: js.anneal_steps,
        seed: derive_seed(seed, &[0x6a73]),
    });
    let mut oracle = OracleGuide;
    // The validation episodes plan where `planner.validate` says; the final
    // evaluations below where `planner.eval` does.
    let planner = &config.planner;
    agent.set_plan_eval(planner.eval && planner.validate);
    let done = train_resumable(
        agent,
        &mut vec_env,
        TrainPlan {
            env_steps: config.train.env_steps,
            eval_every: config.train.eval_every,
            action_repeat: crate::train::ActionRepeat {
                schedule: config.env.frame_skip,
                discount: config.sac.gamma,
            },
            jump_start,
        },
        from,
        jump_start.map(|_| &mut oracle as &mut dyn crate::train::Guide<ParVecEnv<MmEnv>>),
        |agent, training| {
            // The training time so far, before this evaluation adds its own.
            let (wall, _) = wall_so_far();
            training.push((crate::clock::TRAINING_WALL.into(), wall.as_secs_f64()));
            if let Some((cpu, _)) = cpu_so_far() {
                training.push((crate::clock::TRAINING_CPU.into(), cpu.as_secs_f64()));
            }
            let (metrics, spent, cpu) = evaluate_learner(agent, &mut eval_envs, &curve_seeds);
            eval_time.set(eval_time.get() + spent);
            eval_cpu.set(eval_cpu.get() + cpu.unwrap_or_default());
            let metrics = metrics?;
            agent.checkpoint(dir)?;
            saved_at = Some(agent.observed_steps());
            if select == CheckpointSelect::Best {
                let score = Score::of(&metrics, criterion);
                if best.is_none_or(|b| score.beats(b)) {
                    std::fs::create_dir_all(&best_dir).map_err(mm_core::Error::other)?;
                    agent.checkpoint(&best_dir)?;
                    best = Some(score);
                }
            }
            let m = crate::curve_metrics(&metrics, criterion);
            let ends =
                mm_core::EndTable::new(&metrics, criterion, config.scene.layout.goal_names());
            tracing::info!(
                seed,
                env_steps = agent.observed_steps(),
                tcr = m[0].1,
                psr = m[1].1,
                aikf = m[2].1,
                abc = m[3].1,
                mean_return = m[4].1,
                goals = m[5].1,
                ends = %ends.summary(),
                "evaluation during training; checkpoint written"
            );
            Ok(metrics)
        },
        |agent, envs, ls| {
            let t = Instant::now();
            save_resume(
                &resume_path,
                seed,
                agent,
                envs,
                ls,
                wall_so_far(),
                cpu_so_far(),
            )?;
            tracing::info!(
                seed,
                env_steps = ls.env_steps,
                bytes = std::fs::metadata(&resume_path).map_or(0, |m| m.len()),
                write_ms = t.elapsed().as_secs_f64() * 1e3,
                "resume file written"
            );
            Ok(())
        },
        progress,
    )
    .map_err(|e| {
        let kept = match saved_at {
            Some(u) => format!(
                "the last good checkpoint (after {u} environment steps) is kept in {}",
                dir.display()
            ),
            None => "no checkpoint was written yet".to_owned(),
        };
        invalid("training", format!("{e}; {kept}"))
    })?;
    agent.set_plan_eval(planner.eval);
    let final_seeds: Vec<u64> = (0..config.eval.episodes as u64)
        .map(|e| eval_episode_seed(seed, e))
        .collect();
    // The result's networks: the last, or the best evaluation's. Selecting,
    // the last networks are kept in `last/` with their own final evaluation
    // (`last/episodes.jsonl`), so each run measures the switch side by side.
    // When the best evaluation is the last one, the two are the same
    // networks, and their one final evaluation serves both (for `ours` a
    // final evaluation plans at every step: minutes, not seconds).
    let mut reused: Option<(Vec<EpisodeMetrics>, Duration, Option<Duration>)> = None;
    let selected = match select {
        CheckpointSelect::Last => None,
        CheckpointSelect::Best => {
            let (at, score) = best_point(&done.curve, criterion).ok_or_else(|| {
                invalid("train.select", "no evaluation during training to select")
            })?;
            let last_dir = dir.join(LAST_DIR);
            let failed = |what: &str, e: &dyn std::fmt::Display| {
                invalid("train.select", format!("{what}: {e}"))
            };
            std::fs::create_dir_all(&last_dir)
                .map_err(|e| failed(&format!("cannot create {}", last_dir.display()), &e))?;
            agent
                .checkpoint(&last_dir)
                .map_err(|e| failed("cannot keep the last networks", &e))?;
            let best_is_last = done.curve.last().map(|p| p.env_steps) == Some(at);
            // `train.last_test = "actor"`: the last networks, when they are
            // not the result, are tested by the actor alone.
            let last_by_actor = !best_is_last && config.train.last_test == LastTest::Actor;
            if last_by_actor {
                agent.set_plan_eval(false);
            }
            let (last, spent, cpu) = evaluate_learner(agent, &mut eval_envs, &final_seeds);
            if last_by_actor {
                agent.set_plan_eval(planner.eval);
            }
            let last = last.map_err(|e| invalid("evaluation", e))?;
            crate::runs::write_atomic(
                &last_dir.join("episodes.jsonl"),
                crate::runs::episodes_jsonl(seed, &last).as_bytes(),
            )?;
            let last_tcr = crate::curve_metrics(&last, criterion)[0].1;
            if best_is_last {
                tracing::info!(
                    seed,
                    env_steps = at,
                    "the best evaluation is the last: its networks' final evaluation is the last networks'"
                );
                reused = Some((last, spent, cpu));
            } else {
                eval_time.set(eval_time.get() + spent);
                eval_cpu.set(eval_cpu.get() + cpu.unwrap_or_default());
                agent
                    .restore(&best_dir)
                    .map_err(|e| failed(&format!("cannot load {}", best_dir.display()), &e))?;
            }
            tracing::info!(
                seed,
                env_steps = at,
                validation_tcr = score.tcr,
                validation_goals = score.goals,
                last_tcr,
                last_by_actor,
                "selected the best evaluation's networks; the last networks' final evaluation is in {}",
                last_dir.display()
            );
            Some(at)
        }
    };
    // A reused evaluation is the final one: its time is not training's.
    let reused_time = reused
        .as_ref()
        .map_or(Duration::ZERO, |(_, spent, _)| *spent);
    let reused_cpu = reused
        .as_ref()
        .map_or(Some(Duration::ZERO), |(_, _, cpu)| *cpu);
    let trained = (wall_before + started.elapsed()).saturating_sub(reused_time);
    let trained_cpu = cpu_so_far().and_then(|(t, e)| Some((t.saturating_sub(reused_cpu?), e)));
    let eval_time = eval_time.get();
    let (final_metrics, final_eval, final_cpu) = match reused {
        Some(done) => done,
        None => {
            let (metrics, spent, cpu) = evaluate_learner(agent, &mut eval_envs, &final_seeds);
            (metrics.map_err(|e| invalid("evaluation", e))?, spent, cpu)
        }
    };
    tracing::info!(
        seed,
        episodes = final_metrics.len(),
        training_s = trained.saturating_sub(eval_time).as_secs_f64(),
        final_evaluation_s = final_eval.as_secs_f64(),
        "final evaluation"
    );
    agent
        .checkpoint(dir)
        .map_err(|e| invalid("checkpoint", e))?;
    let timing = agent.timing();
    if timing.plan_fallbacks > 0 {
        tracing::warn!(
            fallbacks = timing.plan_fallbacks,
            plans = timing.plans,
            "planning calls with non-finite imagined returns, where the actor acted instead"
        );
    }
    Ok(TrainedSeed {
        seed,
        curve: done.curve,
        final_metrics,
        wall: SeedWall {
            training: trained.saturating_sub(eval_time),
            curve_evaluation: eval_time,
            final_evaluation: final_eval,
        },
        cpu: trained_cpu
            .zip(final_cpu)
            .map(|((training, curve), fin)| SeedWall {
                training,
                curve_evaluation: curve,
                final_evaluation: fin,
            }),
        timing,
        training_episodes: done.finished,
        resumed_from,
        wall_before_resume: wall_before,
        cpu_before_resume: cpu_before_total,
        selected,
    })
}

/// `agent`'s deterministic evaluation on `seeds`, on its evaluation
/// stream (switched back to training after, whatever the outcome), and
/// the wall and CPU time it took.
fn evaluate_learner<A: Learner>(
    agent: &mut A,
    envs: &mut [MmEnv],
    seeds: &[u64],
) -> (
    mm_core::Result<Vec<EpisodeMetrics>>,
    Duration,
    Option<Duration>,
) {
    let (t, cpu) = (Instant::now(), crate::clock::process_cpu());
    agent.set_evaluating(true);
    let metrics = evaluate_policy(agent, envs, seeds);
    agent.set_evaluating(false);
    (metrics, t.elapsed(), crate::clock::cpu_since(cpu))
}

/// The folder in a run's folder that holds the best evaluation's networks
/// (`train.select = "best"`).
pub const BEST_DIR: &str = "best";
/// The folder that keeps the last networks when the best were selected.
pub const LAST_DIR: &str = "last";

/// What `train.select = "best"` ranks evaluations by: TCR, then the share
/// of goals reached.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Score {
    tcr: f64,
    goals: f64,
}

impl Score {
    fn of(metrics: &[EpisodeMetrics], criterion: mm_core::TcrCriterion) -> Self {
        let m = crate::curve_metrics(metrics, criterion);
        Self {
            tcr: m[0].1,
            goals: m[5].1,
        }
    }

    /// Strictly better: ties keep the earlier evaluation.
    fn beats(self, other: Self) -> bool {
        (self.tcr, self.goals) > (other.tcr, other.goals)
    }
}

/// The environment steps and score of the best point of `curve` (the
/// earliest of equals), `None` for an empty curve.
fn best_point(curve: &[CurvePoint], criterion: mm_core::TcrCriterion) -> Option<(u64, Score)> {
    let mut best: Option<(u64, Score)> = None;
    for p in curve {
        let s = Score::of(&p.metrics, criterion);
        if best.is_none_or(|(_, b)| s.beats(b)) {
            best = Some((p.env_steps, s));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cross-room config with N^2M^2's observed frame skip.
    fn config(eval_repeat: u32) -> ExperimentConfig {
        let mut c = ExperimentConfig::default();
        c.env.frame_skip = mm_env::FrameSkip {
            max: 8,
            min: 3,
            anneal_steps: 200_000,
            observe: true,
        };
        c.eval.action_repeat = eval_repeat;
        c
    }

    #[test]
    fn evaluation_envs_hold_each_action_for_the_configured_periods() {
        for repeat in [1, 3] {
            let mut env = make_env(&config(repeat)).expect("env");
            let obs = env.reset(7).expect("reset");
            // The observed repeat is the state's last entry.
            let shown = *obs.state.last().expect("state");
            assert!((shown - repeat as f32 / 10.0).abs() < 1e-6, "{shown}");
            let step = env.step(&[0.0, 0.0]).expect("step");
            assert!(!step.done());
            assert_eq!(step.info.periods, repeat);
            assert_eq!(env.episode_metrics().steps, repeat);
        }
    }
}
