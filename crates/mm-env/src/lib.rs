//! `mm-env` owns the simulator of the toolkit: the end-effector-centric
//! mobile-manipulation setting of N^2M^2 as used by the paper (its Fig. 3 and
//! section 5.1).
//!
//! - [`MmEnv`]: one environment implementing `mm_core::Env`: a Husky base
//!   driven by a normalised `(v, omega)` command, a UR5 whose joints follow the
//!   EE motion generator through per-step IK, a robot-centric local occupancy
//!   map and a ~40-value state vector, N^2M^2's reward and the paper's metrics.
//! - [`ParVecEnv`]: `N` environments stepped together on a rayon pool, with
//!   auto-reset and results independent of the number of threads.
//! - [`generate`]: the four scene layouts (`cross-room`, `warehouse`,
//!   `home-scene`, `dynamic-scene`), procedurally generated from a seed.
//! - [`MmEnv::oracle_action`]: a scripted reference controller.
//! - [`render_episode`]: a top-down PNG of a scene and a trajectory.

mod astar;
mod config;
mod env;
mod error;
mod geom;
mod motion;
mod oracle;
mod render;
mod scene;
mod vec_env;
mod world;

pub use astar::Grid;
pub use config::{
    ArmOnFailure, BaseOnCollision, DEFAULT_RANDOM_HEIGHTS, EnvConfig, FrameSkip, Layout,
    RewardConfig, RotationGap, SceneConfig, SegmentWeights, TrainTask,
};
pub use env::{
    MmEnv, STATE_DIM, STATE_LAYOUT, TaskState, TraceStep, record_oracle_with_bursts, run_episode,
};
pub use error::{Error, Result};
pub use geom::Rect;
pub use motion::{Goal, GoalKind, MotionGenerator, MotionParams};
pub use oracle::OracleState;
pub use render::{render_episode, render_episode_rgb};
pub use scene::{
    Scene, base_candidates, base_grid, feasible_base, footprint_rect, generate, gripper_down,
    gripper_horizontal, random_goal, reachable_from,
};
pub use vec_env::ParVecEnv;
pub use world::{Door, Mover, Obstacle, ObstacleKind, Raster, World};
