//! SAC on Pendulum-v1: the known-answer check of the learner
//! (`cargo xtask verify sac-pendulum`).

use mm_core::{EpisodeMetrics, Pendulum, SequentialVecEnv};
use mm_method::SacAgent;
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_sac::{SacAgentConfig, SacConfig};

use crate::train::{CurvePoint, Progress, TrainPlan, eval_seed, evaluate_policy, train};

/// Stable-Baselines3's (rl-zoo) SAC settings for Pendulum-v1: two hidden
/// layers of 256, Adam at 1e-3, batch 256, one update per step after 1,000
/// random steps, automatic temperature from 1.
pub fn pendulum_sac() -> SacAgentConfig {
    SacAgentConfig {
        sac: SacConfig {
            encoder: MapEncoderConfig {
                map_side: 0,
                channels: [1, 1, 1],
                state_dim: 3,
                hidden: Vec::new(),
                output: 256,
                layer_norm: false,
            },
            hidden: vec![256],
            action_dim: 1,
            gamma: 0.99,
            tau: 0.005,
            lr: LrSchedule::constant(1e-3),
            init_alpha: 1.0,
            target_entropy: None,
            grad_clip: None,
            clip_norm: mm_nn::ClipNorm::PerTensor,
            critic_loss: mm_sac::CriticLoss::Mse,
            critic_layer_norm: false,
            state_input: mm_sac::StateInput::Raw,
            bc_alpha: None,
        },
        batch_size: 256,
        replay_size: 100_000,
        updates_per_step: 1.0,
        warmup_steps: 1_000,
        backend: mm_sac::Backend::default(),
        n_step: 1,
        discount_periods: true,
        demo_fraction: 0.0,
        reward_scale: 1.0,
    }
}

/// Trains SAC on Pendulum-v1 for `env_steps` steps with `seed`, evaluating
/// `eval_episodes` deterministic episodes every `eval_every` steps. Returns
/// the curve (the last point is the final evaluation).
pub fn sac_pendulum(
    seed: u64,
    env_steps: u64,
    eval_every: u64,
    eval_episodes: usize,
    progress: impl FnMut(&Progress),
) -> mm_core::Result<Vec<CurvePoint>> {
    let mut agent = SacAgent::new(pendulum_sac(), seed)?;
    let mut env = SequentialVecEnv::new(vec![Pendulum::new()], seed);
    let seeds: Vec<u64> = (0..eval_episodes).map(|i| eval_seed(seed, i)).collect();
    let mut eval_envs: Vec<Pendulum> = (0..eval_episodes.min(10))
        .map(|_| Pendulum::new())
        .collect();
    train(
        &mut agent,
        &mut env,
        TrainPlan {
            env_steps,
            eval_every,
            ..TrainPlan::default()
        },
        |agent| evaluate_policy(agent, &mut eval_envs, &seeds),
        progress,
    )
}

/// Mean return of evaluation episodes.
pub fn mean_return(metrics: &[EpisodeMetrics]) -> f64 {
    if metrics.is_empty() {
        return f64::NAN;
    }
    metrics.iter().map(|m| m.episode_return).sum::<f64>() / metrics.len() as f64
}
