//! `mm-experiment` owns the experiments: the typed, layered configuration of a
//! run (scene, method, profile and command-line overrides), and, as the
//! components arrive, the training and evaluation loops and the results they
//! write. `xtask` only parses arguments and calls this crate.

mod config;
mod error;
mod eval;
mod results;

pub use config::{
    AesConfig, EncoderConfig, EnvConfig, EvalConfig, ExperimentConfig, ImaginationMode, Layout,
    MethodConfig, MethodKind, PlannerConfig, ResolvedConfig, RewardConfig, RssmConfig, RunConfig,
    SacConfig, SceneConfig, Selection, TrainConfig, available, resolve,
};
pub use error::{ConfigError, Result};
pub use eval::{eval_episode_seed, evaluate_scripted, is_scripted};
pub use results::write_run;
