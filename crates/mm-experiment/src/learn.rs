//! Learning methods in the simulator: SAC alone is N^2M^2.

use std::path::Path;

use mm_core::{Env as _, EpisodeMetrics, derive_seed};
use mm_env::{MmEnv, ParVecEnv};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_sac::{SacAgent, SacAgentConfig, SacConfig as SacNetConfig};

use crate::eval::eval_episode_seed;
use crate::train::{CurvePoint, Progress, TrainPlan, evaluate_policy, train};
use crate::{ConfigError, ExperimentConfig, Result};

/// What one trained seed produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedSeed {
    /// The run seed.
    pub seed: u64,
    /// Evaluations during training (the TCR curve of Fig. 4).
    pub curve: Vec<CurvePoint>,
    /// The final evaluation (`eval.episodes` episodes).
    pub final_metrics: Vec<EpisodeMetrics>,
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
    let env = MmEnv::new(
        config.env.clone(),
        config.scene.clone(),
        config.eval.failure_threshold,
    )
    .map_err(|e| invalid("env", e))?;
    let spec = env.spec();
    let s = &config.sac;
    let updates = ((config.train.env_steps.saturating_sub(s.warmup_steps)) as f64
        * f64::from(s.updates_per_step))
    .ceil() as u64;
    Ok(SacAgentConfig {
        sac: SacNetConfig {
            encoder: MapEncoderConfig {
                map_side: spec.obs.map_side,
                channels: s.encoder.channels,
                state_dim: spec.obs.state_dim,
                hidden: Vec::new(),
                output: s.encoder.hidden,
                layer_norm: false,
            },
            hidden: vec![s.encoder.hidden, s.encoder.hidden],
            action_dim: spec.action.dim,
            gamma: s.gamma,
            tau: s.tau,
            lr: LrSchedule {
                start: s.lr_start,
                end: s.lr_end,
                steps: updates,
            },
            init_alpha: s.init_alpha,
            target_entropy: None,
            grad_clip: None,
        },
        batch_size: s.batch_size,
        replay_size: s.replay_size,
        updates_per_step: f64::from(s.updates_per_step),
        warmup_steps: s.warmup_steps,
        backend: s.backend,
    })
}

/// Trains SAC (N^2M^2) for one seed on the config's scene, evaluating
/// during training and at the end, and saves the networks to
/// `<dir>/sac.safetensors`.
pub fn train_sac_seed(
    config: &ExperimentConfig,
    seed: u64,
    dir: &Path,
    progress: impl FnMut(&Progress),
) -> Result<TrainedSeed> {
    let agent_config = sac_agent_config(config)?;
    let mut agent = SacAgent::new(agent_config, seed).map_err(|e| invalid("sac", e))?;
    let make = || {
        MmEnv::new(
            config.env.clone(),
            config.scene.clone(),
            config.eval.failure_threshold,
        )
        .map_err(|e| invalid("env", e))
    };
    let n = config.train.num_envs.max(1);
    let envs = (0..n).map(|_| make()).collect::<Result<Vec<_>>>()?;
    let mut vec_env = ParVecEnv::new(envs, derive_seed(seed, &[0x7124]), 0);
    let mut eval_envs = (0..16).map(|_| make()).collect::<Result<Vec<_>>>()?;
    // Evaluation during training: the first `train.eval_episodes` of the
    // final evaluation's seeds (disjoint from the training episodes').
    let curve_seeds: Vec<u64> = (0..config.train.eval_episodes as u64)
        .map(|e| eval_episode_seed(seed, e))
        .collect();
    // A checkpoint after every evaluation: when training stops (a
    // non-finite loss, a killed process), the last evaluated networks stay
    // on disk (written atomically).
    let checkpoint = dir.join("sac.safetensors");
    let mut saved_at: Option<u64> = None;
    let curve = train(
        &mut agent,
        &mut vec_env,
        TrainPlan {
            env_steps: config.train.env_steps,
            eval_every: config.train.eval_every,
        },
        |agent| {
            let metrics = evaluate_policy(agent, &mut eval_envs, &curve_seeds)?;
            agent.sac().save(&checkpoint)?;
            saved_at = Some(agent.sac().updates());
            Ok(metrics)
        },
        progress,
    )
    .map_err(|e| {
        let kept = match saved_at {
            Some(u) => format!(
                "the last good checkpoint ({u} updates) is kept at {}",
                checkpoint.display()
            ),
            None => "no checkpoint was written yet".to_owned(),
        };
        invalid("training", format!("{e}; {kept}"))
    })?;
    let final_seeds: Vec<u64> = (0..config.eval.episodes as u64)
        .map(|e| eval_episode_seed(seed, e))
        .collect();
    let final_metrics = evaluate_policy(&mut agent, &mut eval_envs, &final_seeds)
        .map_err(|e| invalid("evaluation", e))?;
    agent
        .sac()
        .save(&checkpoint)
        .map_err(|e| invalid("checkpoint", e))?;
    Ok(TrainedSeed {
        seed,
        curve,
        final_metrics,
    })
}
