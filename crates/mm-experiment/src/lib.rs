//! `mm-experiment` owns the experiments: the typed, layered configuration of a
//! run (scene, method, profile and command-line overrides), and, as the
//! components arrive, the training and evaluation loops and the results they
//! write. `xtask` only parses arguments and calls this crate.

pub mod clock;
mod config;
pub mod demos;
mod error;
mod eval;
mod execute;
pub mod imagination_check;
mod learn;
pub mod method;
mod pendulum;
mod plan_check;
pub mod plot;
mod record;
mod reevaluate;
mod results;
pub mod runs;
pub mod train;

pub use config::{
    AesConfig, CheckpointSelect, DemoConfig, DemoRepeat, DreamerConfig, EncoderConfig, EnvConfig,
    EvalConfig, ExperimentConfig, ImaginationMode, LastTest, Layout, MethodConfig, MethodKind,
    PlanInit, PlannerConfig, ResolvedConfig, RewardConfig, RssmConfig, RunConfig, SacConfig,
    SceneConfig, Selection, TdMpc2Config, TrainActs, TrainConfig, available, resolve,
};
pub use error::{ConfigError, Result};
pub use eval::{eval_episode_seed, evaluate_scripted, is_scripted, validation_episode_seed};
pub use execute::{Outcome, execute};
pub use learn::{
    BEST_DIR, LAST_DIR, RESUME_FILE, SeedDirs, SeedWall, TrainedSeed, checkpoint_files,
    evaluate_checkpoint, sac_agent_config, train_dreamer_seed, train_ours_seed, train_sac_seed,
    train_tdmpc2_seed,
};
pub use mm_method::{OursAgent, OursSettings, SacAgent, Timing};
pub use pendulum::{
    dreamer_pendulum, mean_return, pendulum_dreamer, pendulum_dreamer_agent, pendulum_sac,
    pendulum_tdmpc2, pendulum_tdmpc2_agent, sac_pendulum, tdmpc2_pendulum,
};
pub use plan_check::{PlanCheck, PlanCheckBudget, Probe, plan_check, spearman};
pub use reevaluate::{
    EVAL_PLANNER_KEYS, Reevaluation, reevaluate_run, reevaluate_run_on, reevaluation_dir,
    reevaluation_dir_on,
};
pub use results::{
    Group, ReportFiles, TitledTable, curve_metrics, group_runs, tables, time_markdown, timing_csv,
    write_group, write_plots, write_report,
};
pub use runs::{FinishedRun, Plan, PlannedRun, RunRecord, RunSpec, RunStatus, config_hash};
