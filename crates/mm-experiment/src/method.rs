//! The methods' settings from a resolved configuration: the world model,
//! the store's windows, the planner and the schedule of `ours`, for the
//! agents of `mm-method`.

use mm_method::OursSettings;
use mm_planner::{CemConfig, HorizonSchedule};
use mm_replay::WindowConfig;
use mm_rssm::RssmConfig as NetConfig;

use crate::ExperimentConfig;

/// The world model of a resolved config: `[rssm]` sizes and losses, the
/// policy's map-encoder design (paper section 5.1) at the world model's
/// own widths (`rssm.encoder_channels`) with an `rssm.hidden`-wide
/// embedding.
pub fn rssm_net_config(
    config: &ExperimentConfig,
    spec: mm_core::ObsSpec,
    action_dim: usize,
) -> NetConfig {
    config
        .rssm
        .net_config(spec.map_side, spec.state_dim, action_dim)
}

/// The store's windows: `rssm.seq_len` transitions, chosen by AES with the
/// `[aes]` weights and switches, or uniformly when `aes.enabled` is off.
pub fn window_config(config: &ExperimentConfig) -> WindowConfig {
    config.aes.window_config(config.rssm.seq_len)
}

/// CEM of `[planner]`, discounting with SAC's gamma.
pub fn cem_config(config: &ExperimentConfig) -> CemConfig {
    let p = &config.planner;
    CemConfig {
        candidates: p.candidates,
        elites: p.elites,
        iterations: p.iterations,
        min_std: p.min_std,
        max_std: p.max_std,
        gamma: config.sac.gamma,
        init: p.init,
        actor_candidate: p.actor_candidate,
        trust_margin: p.trust_margin,
        batch_envs: p.batch_envs,
    }
}

/// When `ours` plans and how its world model keeps pace, from the
/// config's `[planner]`, `[rssm]` and `[sac]` sections.
pub fn ours_settings(config: &ExperimentConfig) -> OursSettings {
    let p = &config.planner;
    OursSettings {
        plan_train: p.train,
        plan_eval: p.eval,
        train_plan_fraction: p.train_plan_fraction,
        planned_steps: match p.train_acts {
            crate::config::TrainActs::Plan => mm_method::PlannedSteps::Plan,
            crate::config::TrainActs::ActorMean => mm_method::PlannedSteps::ActorMean,
        },
        schedule: HorizonSchedule {
            start: p.horizon_start,
            end: p.horizon_end,
            steps: config.train.env_steps,
        },
        horizon_eval: p.horizon_eval,
        rssm_batch: config.rssm.batch,
        rssm_updates_per_step: f64::from(config.rssm.updates_per_step),
        warmup_steps: config.sac.warmup_steps,
        imagination: p.imagination,
        own_eval_noise: p.own_eval_noise,
    }
}
