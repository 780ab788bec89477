//! The configuration structs, with their documented defaults.
//!
//! Sections owned by a component crate are that crate's types (`[scene]` and
//! `[env]` are `mm-env`'s); sections of components not yet in the workspace
//! are defined here and move to their crates as those arrive (the key names
//! stay).

use serde::{Deserialize, Serialize};

pub use mm_env::{EnvConfig, Layout, RewardConfig, SceneConfig};

/// The whole configuration of one (scene, method, seeds) run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// Seeds and bookkeeping.
    pub run: RunConfig,
    /// Which scene and how it is randomised.
    pub scene: SceneConfig,
    /// Robot, motion generator, thresholds and reward.
    pub env: EnvConfig,
    /// Which method acts and learns.
    pub method: MethodConfig,
    /// Training budget and schedule.
    pub train: TrainConfig,
    /// Evaluation protocol.
    pub eval: EvalConfig,
    /// Soft actor-critic.
    pub sac: SacConfig,
    /// Adaptive experience selection (paper, section 4.1).
    pub aes: AesConfig,
    /// Recurrent state-space world model.
    pub rssm: RssmConfig,
    /// CEM model-predictive forward planning (paper, section 4.2).
    pub planner: PlannerConfig,
    /// Learning from the oracle's demonstrations (beyond the paper).
    pub demos: DemoConfig,
    /// Dreamer V3's behaviour learning (the `dreamerv3` baseline). Not
    /// written at its defaults, so that other methods' run folders keep
    /// their hash.
    #[serde(skip_serializing_if = "DreamerConfig::is_default")]
    pub dreamer: DreamerConfig,
    /// TD-MPC2's sizes, pace and planning (the `tdmpc2` baseline). Not
    /// written at its defaults, so that other methods' run folders keep
    /// their hash.
    #[serde(skip_serializing_if = "TdMpc2Config::is_default")]
    pub tdmpc2: TdMpc2Config,
    /// Jump-start roll-ins by the scripted oracle (beyond the paper). Not
    /// written when off, so that other runs' folders keep their hash.
    #[serde(skip_serializing_if = "JumpStartConfig::is_off")]
    pub jump_start: JumpStartConfig,
}

/// Jump-start RL's roll-ins (Uchendu et al. 2023, its random-switching
/// variant), beyond the paper: the scripted oracle drives the first `h`
/// steps of each training episode and the learner the rest, `h` drawn
/// uniformly from `0..=h_max` per episode, `h_max` falling linearly from
/// `max_steps` at the first step to 0 at `anneal_steps`. The learner
/// learns from every transition, the oracle's included; evaluation is
/// never guided.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JumpStartConfig {
    /// Guide the training episodes' first steps.
    pub enabled: bool,
    /// The longest roll-in at the first step, in the learner's steps (each
    /// held for the frame skip's periods).
    pub max_steps: u32,
    /// Environment steps after which no episode is guided.
    pub anneal_steps: u64,
}

impl JumpStartConfig {
    /// Whether roll-ins are off (the default).
    pub fn is_off(&self) -> bool {
        !self.enabled
    }
}

impl Default for JumpStartConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            max_steps: 100,
            anneal_steps: 150_000,
        }
    }
}

/// Learning from the scripted oracle's demonstrations, beyond the paper:
/// oracle episodes of the scene are recorded once (cached under
/// `<out>/demos/`) and each SAC batch draws `fraction` of its transitions
/// from them (RLPD's symmetric sampling at 0.5; Ball et al. 2023).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemoConfig {
    /// Learn from demonstrations.
    pub enabled: bool,
    /// Oracle episodes recorded (their seeds are disjoint from training's
    /// and evaluation's).
    pub episodes: usize,
    /// Share of each SAC batch drawn from the demonstrations.
    pub fraction: f32,
    /// Behaviour cloning of the demonstrations' actions, TD3+BC's way:
    /// the actor's loss adds `mean|Q| / bc_alpha` times the mean squared
    /// gap between its mean action and the demonstrated one (TD3+BC: 2.5).
    /// Unset: none (RLPD).
    pub bc_alpha: Option<f32>,
    /// How long the oracle holds each demonstrated action. Not written
    /// when `period`, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "DemoRepeat::is_period")]
    pub repeat: DemoRepeat,
    /// Nair et al. (2018)'s Q-filter on the cloning term: a demonstrated
    /// action is cloned only where SAC's critic ranks it above the
    /// policy's own (`mm_sac::SacConfig::bc_q_filter`). Needs `bc_alpha`.
    /// Not written when off, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub q_filter: bool,
    /// Share of the run's environment steps over which the
    /// demonstrations' share of a batch fades linearly to none, and with
    /// it the cloning term (which acts on those rows): the demonstrations
    /// start learning and the agent's own experience finishes it, as
    /// DAPG's decaying cloning weight (Rajeswaran et al. 2018). Unset: the
    /// share stays for the whole run; not written then, so that older run
    /// folders keep their hash.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fade_until: Option<f32>,
}

/// How long each of the oracle's demonstrated actions is held, so that
/// the demonstrations can show the action repeat the agent's own
/// experience shows (under `env.frame_skip` the state vector carries the
/// repeat, so demonstrations at another repeat sit in a part of the state
/// space the agent's own steps never visit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DemoRepeat {
    /// One control period, the evaluation's rate (the recording before
    /// 2026-12-22).
    #[default]
    Period,
    /// The repeat training ends at ([`mm_env::FrameSkip::last`]: its
    /// `min`; one period without frame skip), the rewards summed with the
    /// agent's discount as in its own repeated steps.
    TrainingEnd,
}

impl DemoRepeat {
    fn is_period(&self) -> bool {
        *self == DemoRepeat::Period
    }

    /// Control periods each demonstrated action is held under `frame_skip`.
    pub fn periods(self, frame_skip: &mm_env::FrameSkip) -> u32 {
        match self {
            DemoRepeat::Period => 1,
            DemoRepeat::TrainingEnd => frame_skip.last(),
        }
    }
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            episodes: 200,
            fraction: 0.5,
            bc_alpha: None,
            q_filter: false,
            fade_until: None,
            repeat: DemoRepeat::Period,
        }
    }
}

/// Seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Number of independent seeds (paper: 3).
    pub seeds: usize,
    /// The first seed; seed `i` of a run is `first_seed + i`.
    pub first_seed: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            seeds: 3,
            first_seed: 0,
        }
    }
}

/// The methods of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MethodKind {
    /// SAC + RSSM on AES windows + MPFP (the paper's method); its ablations are
    /// switches in `aes` and `planner`.
    #[default]
    Ours,
    /// SAC alone, end-effector-centric (the N^2M^2 baseline).
    N2m2,
    /// The scripted reference controller.
    Oracle,
    /// Uniform random actions.
    Random,
    /// Dreamer V3 (Hafner et al.): the RSSM on uniform windows, an actor
    /// and a critic learning in its imagination (`[dreamer]`).
    Dreamerv3,
    /// TD-MPC2 (Hansen et al.): a decoder-free latent model planning with
    /// MPPI (`[tdmpc2]`).
    Tdmpc2,
}

impl MethodKind {
    /// Whether the method learns (trains, writes checkpoints, transfers).
    pub fn is_learned(self) -> bool {
        matches!(
            self,
            Self::Ours | Self::N2m2 | Self::Dreamerv3 | Self::Tdmpc2
        )
    }

    /// The name a method file gives it (`method.kind`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::N2m2 => "n2m2",
            Self::Oracle => "oracle",
            Self::Random => "random",
            Self::Dreamerv3 => "dreamerv3",
            Self::Tdmpc2 => "tdmpc2",
        }
    }
}

/// Which method runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MethodConfig {
    /// The algorithm.
    pub kind: MethodKind,
    /// An evaluation variant: the method (a `configs/methods` name) whose
    /// networks this one evaluates, on the same scene, profile and seed,
    /// instead of training its own. Its configuration may differ from that
    /// method's only in evaluation settings (`eval.*`, `train.last_test` and the planner's
    /// evaluation keys), which is checked before it runs, so the variant
    /// and its method are compared on the same networks. `ours-no-mpfp-eval`
    /// evaluates `ours`'s networks without planning.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub evaluates: Option<String>,
}

/// Training budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Environment steps of training (paper: 5e6).
    pub env_steps: u64,
    /// Environments stepped together.
    pub num_envs: usize,
    /// Evaluate every this many environment steps (the TCR curve of Fig. 4).
    pub eval_every: u64,
    /// Episodes per intermediate evaluation.
    pub eval_episodes: usize,
    /// Which networks the final evaluation (and transfer) uses: the last
    /// ones, or the best of the evaluations during training, which then run
    /// on validation episodes disjoint from the final evaluation's.
    #[serde(skip_serializing_if = "CheckpointSelect::is_last")]
    pub select: CheckpointSelect,
    /// How the last networks are tested beside the selected ones
    /// (`select = "best"`, when the best evaluation is not the last): as the
    /// selected networks are, or by the actor alone (for a method that plans
    /// in evaluation, seconds instead of a planned test's minutes). Absent:
    /// as the selected.
    #[serde(skip_serializing_if = "LastTest::is_as_selected")]
    pub last_test: LastTest,
}

/// How a selecting run tests its last networks (`train.last_test`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LastTest {
    /// The selected networks' protocol (for `ours`, planned).
    #[default]
    AsSelected,
    /// The actor alone, whatever `planner.eval` says: the selection's gain
    /// then reads against the selected networks' actor alone
    /// (`xtask evaluate <run> --set planner.eval=false`, seconds).
    Actor,
}

impl LastTest {
    fn is_as_selected(&self) -> bool {
        *self == Self::AsSelected
    }
}

/// Which of a run's checkpoints becomes its result (`train.select`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CheckpointSelect {
    /// The networks at the end of training.
    #[default]
    Last,
    /// The networks of the evaluation during training with the highest TCR
    /// (ties: the larger share of goals reached, then the earlier one),
    /// evaluated on validation episodes (`eval::validation_episode_seed`),
    /// never on the final evaluation's: selecting on those would select on
    /// the test set.
    Best,
}

impl CheckpointSelect {
    fn is_last(&self) -> bool {
        *self == Self::Last
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            env_steps: 5_000_000,
            num_envs: 8,
            eval_every: 100_000,
            eval_episodes: 20,
            select: CheckpointSelect::Last,
            last_test: LastTest::AsSelected,
        }
    }
}

/// Final evaluation protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Episodes per seed (paper: 100).
    pub episodes: usize,
    /// Failure threshold for truncation and for TCR (paper: 20).
    pub failure_threshold: u32,
    /// The first this many final-evaluation episodes of each run are
    /// recorded as MCAP logs, `<run>/episodes/episode-<e>.mcap` (replayed
    /// with the saved networks; 0 records none).
    pub record_episodes: usize,
    /// Control periods each action of a learned policy is held for in
    /// evaluation (1: a decision every period, N^2M^2's evaluation, which
    /// wraps its environment with a frame skip of 1). Under `env.frame_skip`
    /// a repeat above 1 evaluates at the rate the policy trained at last.
    /// Failures, collisions and the step limit are counted per period
    /// either way. The scripted `oracle` and `random` decide every period.
    /// Not written when 1, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "is_one")]
    pub action_repeat: u32,
}

fn is_one(v: &u32) -> bool {
    *v == 1
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 100,
            failure_threshold: 20,
            record_episodes: 1,
            action_repeat: 1,
        }
    }
}

/// The `[sac.encoder]` section: `mm-sac`'s type.
pub use mm_sac::EncoderParams as EncoderConfig;

/// The `[sac]` section: `mm-sac`'s type, with its defaults and checks.
pub use mm_sac::SacParams as SacConfig;

/// The `[aes]` section: `mm-replay`'s type, with its defaults and checks.
pub use mm_replay::AesParams as AesConfig;

/// The `[dreamer]` section: `mm-dreamer`'s type, with its defaults and
/// checks.
pub use mm_dreamer::DreamerParams as DreamerConfig;

/// The `[tdmpc2]` section: `mm-tdmpc2`'s type, with its defaults and
/// checks.
pub use mm_tdmpc2::TdMpc2Params as TdMpc2Config;

/// The `[rssm]` section: `mm-rssm`'s type, with its defaults and checks.
pub use mm_rssm::RssmParams as RssmConfig;

/// How imagined steps are taken (paper, equation 7): the world model's own
/// switch.
pub use mm_rssm::ImaginationMode;

/// CEM model-predictive forward planning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Plan while training (off: "w/o MPFP in train").
    pub train: bool,
    /// Plan while evaluating (off: "w/o MPFP in eval").
    pub eval: bool,
    /// Plan in the validation episodes that trace the curve and choose the
    /// result's networks (`train.select = "best"`) too, where `eval` plans;
    /// off, the actor alone acts there and only the final evaluation plans
    /// (a validation point then costs an `n2m2` one; docs/RESULTS.md,
    /// "Validating without planning"). Absent: on, so that older runs keep
    /// their hash.
    #[serde(skip_serializing_if = "is_true")]
    pub validate: bool,
    /// Plan the evaluation episodes with noise of their own, restarted from
    /// the run's seed at every evaluation, instead of the training's stream:
    /// an evaluation (a curve point, with planning or without) then never
    /// changes what training does next, and `cargo xtask evaluate` on the
    /// saved networks replays the run's final evaluation. Absent: off (the
    /// shared stream every `ours` row so far was made with), so that older
    /// runs keep their hash.
    #[serde(skip_serializing_if = "is_false")]
    pub own_eval_noise: bool,
    /// Candidate sequences L (paper: 50).
    pub candidates: usize,
    /// Elites K (paper: 10).
    pub elites: usize,
    /// CEM iterations (not stated in the paper).
    pub iterations: usize,
    /// Horizon at the start of training (paper: 1).
    pub horizon_start: usize,
    /// Horizon at the end of training (paper: 8).
    pub horizon_end: usize,
    /// Horizon in evaluation (paper: 8).
    pub horizon_eval: usize,
    /// Lower bound of the sampling standard deviation.
    pub min_std: f32,
    /// Upper bound (and initial value) of the sampling standard deviation.
    pub max_std: f32,
    /// Share of training steps that plan (the rest act with the actor).
    pub train_plan_fraction: f32,
    /// What acts on those steps: `plan` (the planner, the paper's MPFP in
    /// training) or `actor-mean` (the actor's deterministic action, no
    /// search: the control that separates what the plan adds from the lower
    /// action noise a plan's executed mean has; docs/RESULTS.md). Absent:
    /// `plan`, so that older runs keep their hash.
    #[serde(skip_serializing_if = "is_plan")]
    pub train_acts: TrainActs,
    /// Imagination mode.
    pub imagination: ImaginationMode,
    /// Where the search starts: `actor` (the paper's reading: the actor's
    /// mean and spread on the real observation, then on its imagined
    /// rollout) or `rollout` (the actor's rollout from the belief as the
    /// mean, `max_std` as the spread; what runs before the reading did).
    /// The method files of `ours` and its variants set `actor`; absent
    /// from a run's config it is `rollout`, so older runs keep their hash.
    #[serde(skip_serializing_if = "is_rollout")]
    pub init: PlanInit,
    /// The actor's sequence among every iteration's candidates (set by the
    /// method files with `init`; absent: off).
    #[serde(skip_serializing_if = "is_false")]
    pub actor_candidate: bool,
    /// Execute a plan only when its elites' mean imagined return clears the
    /// actor's sequence's by this much (in return units), else the actor's
    /// action; absent: always the plan. Needs `actor_candidate`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trust_margin: Option<f32>,
    /// Plan the environments of a vector side by side, their candidates
    /// imagined and valued in one batch (`mm_planner::Cem::plan_envs`):
    /// the same search, its latent samples drawn in another order. Absent:
    /// one environment after another.
    #[serde(skip_serializing_if = "is_false")]
    pub batch_envs: bool,
}

/// Where the planner's search starts (`[planner] init`).
pub use mm_planner::Init as PlanInit;

/// What acts on the training steps drawn to plan (`[planner] train_acts`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainActs {
    /// The planner.
    #[default]
    Plan,
    /// The actor's deterministic action.
    ActorMean,
}

fn is_plan(v: &TrainActs) -> bool {
    *v == TrainActs::Plan
}

fn is_rollout(init: &PlanInit) -> bool {
    *init == PlanInit::Rollout
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_true(v: &bool) -> bool {
    *v
}

impl Default for PlannerConfig {
    /// The paper's planner (L = 50, K = 10, H from 1 to 8, 8 in
    /// evaluation) at [`mm_planner::CemConfig::default`]'s iterations and
    /// spreads, planning at every step of training and evaluation with
    /// equation 7's decode-and-re-encode imagination; the search starting
    /// from the actor's rollout (`rollout`: the paper's `actor` reading is
    /// set by the method files, so that configs without it keep their
    /// hash).
    fn default() -> Self {
        let cem = mm_planner::CemConfig::default();
        Self {
            train: true,
            eval: true,
            validate: true,
            own_eval_noise: false,
            candidates: cem.candidates,
            elites: cem.elites,
            iterations: cem.iterations,
            horizon_start: 1,
            horizon_end: 8,
            horizon_eval: 8,
            min_std: cem.min_std,
            max_std: cem.max_std,
            train_plan_fraction: 1.0,
            train_acts: TrainActs::Plan,
            imagination: ImaginationMode::DecodeReencode,
            init: PlanInit::Rollout,
            actor_candidate: false,
            trust_margin: None,
            batch_envs: false,
        }
    }
}
