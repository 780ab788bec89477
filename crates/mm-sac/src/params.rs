//! SAC's settings as an experiment file states them (the `[sac]` section):
//! one type with its defaults and range checks, turned into a
//! [`SacAgentConfig`] for an environment's observation and a run's length.

use mm_core::{Checker, EnvSpec, Violation};
use mm_nn::{LrSchedule, MapEncoderConfig};
use serde::{Deserialize, Serialize};

use crate::{Backend, CriticLoss, SacAgentConfig, SacConfig, StateInput};

/// The map encoder shared by actor, critic and world model (paper, section
/// 5.1: a 3-layer CNN with max pooling; the state vector is concatenated with
/// the map embedding and passed through an MLP).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderParams {
    /// Output channels of the three 3x3 convolutions.
    pub channels: [usize; 3],
    /// Width of the MLP after concatenation.
    pub hidden: usize,
}

impl Default for EncoderParams {
    fn default() -> Self {
        Self {
            channels: [16, 32, 32],
            hidden: 256,
        }
    }
}

/// The `[sac]` section of an experiment: SAC's hyperparameters and how it
/// learns from experience, in the units a user sets them; [`SacParams::agent_config`]
/// turns them into the agent for an environment's observation and a run's
/// length. One place for each default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacParams {
    /// Minibatch size.
    pub batch_size: usize,
    /// Replay capacity, transitions.
    pub replay_size: usize,
    /// Discount factor.
    pub gamma: f32,
    /// Polyak factor of the target critics (N^2M^2: 0.001).
    pub tau: f32,
    /// Initial learning rate (paper: 1e-4), decayed linearly to `lr_end`.
    pub lr_start: f64,
    /// Final learning rate (paper: 1e-6).
    pub lr_end: f64,
    /// Gradient updates per environment step.
    pub updates_per_step: f32,
    /// Uniform-random environment steps before learning starts.
    pub warmup_steps: u64,
    /// Initial entropy temperature (tuned automatically from there towards
    /// the target entropy `-|A|`). 1.0 as Stable-Baselines3; the
    /// sample-efficient pixel SACs (SAC-AE, DrQ) start from 0.1.
    pub init_alpha: f32,
    /// Map and state encoder.
    pub encoder: EncoderParams,
    /// The critic's loss: `huber` (RLlib's SAC, as N^2M^2 trains) or `mse`.
    pub critic_loss: CriticLoss,
    /// Rewards summed per sampled transition before bootstrapping
    /// (N^2M^2: 1).
    pub n_step: usize,
    /// Under frame skip, discount and bootstrap over each step's control
    /// periods (`gamma^k` past a step that held its action `k` periods, as
    /// N^2M^2's `custom_sac.py`); `false` bootstraps with `gamma` per step
    /// whatever `k` (this project's runs before 2026-12-18).
    pub discount_periods: bool,
    /// LayerNorm on the hidden layers of the Q heads (RLPD; N^2M^2: none).
    pub critic_layer_norm: bool,
    /// How the state vector enters the networks: `raw` (N^2M^2) or
    /// `symlog` (Dreamer V3's squashing of vector inputs).
    pub state_input: StateInput,
    /// Factor on every reward SAC learns from (1: N^2M^2's rewards).
    pub reward_scale: f32,
    /// Gradient clipping norm of each optimiser (N^2M^2: 10), or none.
    pub grad_clip: Option<f32>,
    /// Which norm `grad_clip` bounds: `global` (PyTorch's
    /// `clip_grad_norm_`, as RLlib clips) or `per-tensor`.
    pub clip_norm: mm_nn::ClipNorm,
    /// Network implementation: `cpu` (mm-nn's dedicated CPU path) or
    /// `burn` (burn's autodiff; the route to a GPU).
    pub backend: Backend,
}

impl Default for SacParams {
    fn default() -> Self {
        Self {
            batch_size: 256,
            replay_size: 1_000_000,
            gamma: 0.99,
            tau: 0.001,
            lr_start: 1e-4,
            lr_end: 1e-6,
            updates_per_step: 0.1,
            warmup_steps: 10_000,
            init_alpha: 1.0,
            encoder: EncoderParams::default(),
            critic_loss: CriticLoss::Huber,
            n_step: 1,
            discount_periods: true,
            critic_layer_norm: false,
            state_input: StateInput::Raw,
            reward_scale: 1.0,
            grad_clip: Some(10.0),
            clip_norm: mm_nn::ClipNorm::Global,
            backend: Backend::default(),
        }
    }
}

/// How a run mixes in demonstrations (beyond the paper; all off by default).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DemoMix {
    /// Share of each batch drawn from the demonstrations.
    pub fraction: f64,
    /// TD3+BC's cloning weight on the demonstration rows, if any.
    pub bc_alpha: Option<f32>,
    /// Nair et al.'s Q-filter on the cloning term
    /// ([`crate::SacConfig::bc_q_filter`]).
    pub bc_q_filter: bool,
    /// Environment steps over which the share fades to none
    /// ([`crate::SacAgentConfig::demo_fade_steps`]).
    pub fade_steps: Option<u64>,
}

impl SacParams {
    /// Checks every value against its allowed range (NaN fails), naming
    /// the first bad key as the experiment file spells it.
    pub fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        c.range("sac.batch_size", self.batch_size, 1, 65_536);
        c.range(
            "sac.replay_size",
            self.replay_size,
            self.batch_size.max(1),
            100_000_000,
        );
        c.range("sac.gamma", self.gamma, 0.0, 1.0);
        c.range("sac.tau", self.tau, 0.0, 1.0);
        c.range("sac.lr_start", self.lr_start, 1e-9, 1.0);
        c.range("sac.lr_end", self.lr_end, 0.0, self.lr_start);
        c.range("sac.updates_per_step", self.updates_per_step, 0.0, 1000.0);
        c.range("sac.init_alpha", self.init_alpha, 1e-6, 1e3);
        c.range("sac.n_step", self.n_step, 1, 1000);
        c.range("sac.reward_scale", self.reward_scale, 1e-6, 1e6);
        if let Some(clip) = self.grad_clip {
            c.positive("sac.grad_clip", f64::from(clip));
        }
        for (i, ch) in self.encoder.channels.iter().enumerate() {
            c.range(&format!("sac.encoder.channels[{i}]"), *ch, 1, 1024);
        }
        c.range("sac.encoder.hidden", self.encoder.hidden, 1, 8192);
        c.finish()
    }

    /// Updates a run of `env_steps` environment steps makes (after the
    /// warm-up, at `updates_per_step`): the learning rate decays over them.
    pub fn updates(&self, env_steps: u64) -> u64 {
        (env_steps.saturating_sub(self.warmup_steps) as f64 * f64::from(self.updates_per_step))
            .ceil() as u64
    }

    /// The agent for `spec`'s observation and action over a run of
    /// `env_steps` environment steps: encoder from `[sac.encoder]` (conv
    /// widths, MLP width), two hidden layers of that width in every head,
    /// the learning rate decayed linearly from `lr_start` to `lr_end` over
    /// the run's updates, and `demos`' mix of demonstrations.
    pub fn agent_config(&self, spec: &EnvSpec, env_steps: u64, demos: DemoMix) -> SacAgentConfig {
        SacAgentConfig {
            sac: SacConfig {
                encoder: MapEncoderConfig {
                    map_side: spec.obs.map_side,
                    channels: self.encoder.channels,
                    state_dim: spec.obs.state_dim,
                    hidden: Vec::new(),
                    output: self.encoder.hidden,
                    layer_norm: false,
                },
                hidden: vec![self.encoder.hidden, self.encoder.hidden],
                action_dim: spec.action.dim,
                gamma: self.gamma,
                tau: self.tau,
                lr: LrSchedule {
                    start: self.lr_start,
                    end: self.lr_end,
                    steps: self.updates(env_steps),
                },
                init_alpha: self.init_alpha,
                target_entropy: None,
                grad_clip: self.grad_clip,
                clip_norm: self.clip_norm,
                critic_loss: self.critic_loss,
                critic_layer_norm: self.critic_layer_norm,
                state_input: self.state_input,
                bc_alpha: demos.bc_alpha,
                bc_q_filter: demos.bc_q_filter,
            },
            batch_size: self.batch_size,
            replay_size: self.replay_size,
            updates_per_step: f64::from(self.updates_per_step),
            warmup_steps: self.warmup_steps,
            backend: self.backend,
            n_step: self.n_step,
            discount_periods: self.discount_periods,
            reward_scale: self.reward_scale,
            demo_fraction: demos.fraction,
            demo_fade_steps: demos.fade_steps,
        }
    }
}
