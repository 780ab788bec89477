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
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            episodes: 200,
            fraction: 0.5,
            bc_alpha: None,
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
}

/// Which method runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MethodConfig {
    /// The algorithm.
    pub kind: MethodKind,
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
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            env_steps: 5_000_000,
            num_envs: 8,
            eval_every: 100_000,
            eval_episodes: 20,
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
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 100,
            failure_threshold: 20,
            record_episodes: 1,
        }
    }
}

/// The `[sac.encoder]` section: `mm-sac`'s type.
pub use mm_sac::EncoderParams as EncoderConfig;

/// The `[sac]` section: `mm-sac`'s type, with its defaults and checks.
pub use mm_sac::SacParams as SacConfig;

/// Adaptive experience selection (paper, equations 3-6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AesConfig {
    /// AES on; off means uniform windows ("w/o all AES").
    pub enabled: bool,
    /// Use the informative-experience signal p_ies (LOF).
    pub use_ies: bool,
    /// Use the task-criticality signal p_tc (IK failures).
    pub use_tc: bool,
    /// Use the prediction-error signal p_per.
    pub use_per: bool,
    /// Weight w1 of `max(0, LOF - 1)` (paper: 1.0).
    pub w1: f32,
    /// Weight w2 of task criticality (paper: 1.0).
    pub w2: f32,
    /// Weight w3 of prediction error (paper: 1.0).
    pub w3: f32,
    /// Priority P_tc of a transition with an IK failure.
    pub p_tc: f32,
    /// Weight lambda of the state-vector cosine term in equation 3.
    pub lambda: f32,
    /// Neighbours k of the local outlier factor.
    pub lof_k: usize,
    /// Share of an episode's candidate windows kept.
    pub keep_fraction: f32,
    /// Priority exponent alpha of proportional sampling.
    pub alpha: f32,
    /// Importance-weight exponent beta.
    pub beta: f32,
}

impl Default for AesConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            use_ies: true,
            use_tc: true,
            use_per: true,
            w1: 1.0,
            w2: 1.0,
            w3: 1.0,
            p_tc: 5.0,
            lambda: 200.0,
            lof_k: 20,
            keep_fraction: 0.25,
            alpha: 0.6,
            beta: 0.4,
        }
    }
}

/// Recurrent state-space model (Dreamer V3 structure and losses).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RssmConfig {
    /// Size of the deterministic state h.
    pub deter: usize,
    /// Number of categorical latents in z.
    pub stoch: usize,
    /// Classes per categorical latent.
    pub classes: usize,
    /// Width of hidden layers.
    pub hidden: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Window length, transitions (the windows AES keeps and scores, and
    /// uniform sampling draws).
    pub seq_len: usize,
    /// Learning rate.
    pub lr: f64,
    /// World-model updates per environment step.
    pub updates_per_step: f32,
    /// Weight of the dynamics loss KL[sg(post) || prior].
    pub dyn_scale: f32,
    /// Weight of the representation loss KL[post || sg(prior)].
    pub rep_scale: f32,
    /// Weight of the state vector's prediction term (Dreamer V3: 1; 50 by
    /// default, the imagination check's weight; see
    /// `mm_rssm::LossScales::state` and docs/PAPER-READINGS.md).
    pub state_scale: f32,
    /// The map decoder: `mlp` (one logit per cell from an MLP) or `conv`
    /// (transposed convolutions, the default; see
    /// `mm_rssm::MapDecoderKind`).
    pub map_decoder: mm_rssm::MapDecoderKind,
    /// Output channels of the world model's three map-encoder
    /// convolutions (its own widths: the policy's `[sac.encoder]` ones
    /// are too narrow for predicting maps; docs/PAPER-READINGS.md).
    pub encoder_channels: [usize; 3],
    /// Free bits of both KL terms, nats.
    pub free_bits: f32,
    /// Uniform mixture of the categorical latents.
    pub unimix: f32,
    /// Gradient clipping by global norm.
    pub grad_clip: f32,
}

impl Default for RssmConfig {
    fn default() -> Self {
        Self {
            deter: 256,
            stoch: 16,
            classes: 16,
            hidden: 256,
            batch: 16,
            seq_len: 32,
            lr: 1e-4,
            updates_per_step: 0.02,
            dyn_scale: 0.5,
            rep_scale: 0.1,
            state_scale: 50.0,
            map_decoder: mm_rssm::MapDecoderKind::Conv,
            encoder_channels: [16, 32, 32],
            free_bits: 1.0,
            unimix: 0.01,
            grad_clip: 1000.0,
        }
    }
}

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
    /// Imagination mode.
    pub imagination: ImaginationMode,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            train: true,
            eval: true,
            candidates: 50,
            elites: 10,
            iterations: 6,
            horizon_start: 1,
            horizon_end: 8,
            horizon_eval: 8,
            min_std: 0.05,
            max_std: 1.0,
            train_plan_fraction: 1.0,
            imagination: ImaginationMode::DecodeReencode,
        }
    }
}
