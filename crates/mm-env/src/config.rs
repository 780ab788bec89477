//! Configuration of the simulator: the `[scene]` and `[env]` sections of a
//! run's TOML.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The scene generators of the paper's Fig. 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// Two rooms joined by a door: pick, open the door, place.
    #[default]
    CrossRoom,
    /// Shelf rows and aisles: pick from one shelf, place on another.
    Warehouse,
    /// Furnished rooms with narrow passages: pick from a table, place on a counter.
    HomeScene,
    /// Pick and place among moving obstacles.
    DynamicScene,
}

impl Layout {
    /// The layout's name as in configs.
    pub fn name(self) -> &'static str {
        match self {
            Layout::CrossRoom => "cross-room",
            Layout::Warehouse => "warehouse",
            Layout::HomeScene => "home-scene",
            Layout::DynamicScene => "dynamic-scene",
        }
    }
}

/// Scene generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// Generator.
    pub layout: Layout,
    /// Number of random static obstacles (boxes) per episode.
    pub obstacles: usize,
    /// Number of moving obstacles per episode.
    pub dynamic_obstacles: usize,
    /// Largest speed of a moving obstacle, m/s.
    pub dynamic_speed: f32,
    /// Attempts at a solvable layout before giving up.
    pub max_attempts: usize,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            layout: Layout::CrossRoom,
            obstacles: 4,
            dynamic_obstacles: 0,
            dynamic_speed: 0.3,
            max_attempts: 200,
        }
    }
}

/// Reward weights (N^2M^2's terms). Per step the reward is
///
/// ```text
/// -collision * [collided] - ik_failure * [IK failed]
///     - ee_gap * min((d / pos_scale)^2 + (theta / rot_scale)^2, gap_cap)
///     - action_change * |a - a_prev|^2
/// ```
///
/// with `(d, theta)` the gap between the desired and the achieved EE pose.
/// The tracking term is capped: after an IK failure the arm stays while the
/// plan moves on, and the uncapped quadratic of a gap of decimetres (scaled
/// by 0.1 m and 0.05 rad) reaches hundreds per step, so that Q values are
/// dominated by a few failures (docs/PAPER-READINGS.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Penalty per base collision.
    pub collision: f32,
    /// Penalty per IK failure.
    pub ik_failure: f32,
    /// Weight of the EE tracking term.
    pub ee_gap: f32,
    /// Position scale of the tracking term, m.
    pub pos_scale: f32,
    /// Rotation scale of the tracking term, rad.
    pub rot_scale: f32,
    /// Cap of the scaled squared gap in the tracking term.
    pub gap_cap: f32,
    /// Weight of the action-smoothness term.
    pub action_change: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            collision: 10.0,
            ik_failure: 1.0,
            ee_gap: 0.5,
            pos_scale: 0.1,
            rot_scale: 0.05,
            gap_cap: 4.0,
            action_change: 0.05,
        }
    }
}

/// Robot, EE motion generator, thresholds and reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Cells per side of the local occupancy map.
    pub map_side: usize,
    /// Cell size of the local map, m.
    pub map_resolution: f32,
    /// Cell size of the global raster (EE path planning, oracle, rendering), m.
    pub global_resolution: f32,
    /// Control period, s.
    pub dt: f32,
    /// Forward velocity at action 1, m/s.
    pub max_linear_speed: f32,
    /// Yaw rate at action 1, rad/s.
    pub max_angular_speed: f32,
    /// Linear speed of the EE motion generator, m/s.
    pub ee_speed: f32,
    /// Angular rate cap of the EE motion generator, rad/s.
    pub ee_max_angular_speed: f32,
    /// Clearance the EE path keeps from obstacles taller than the EE, m.
    pub ee_clearance: f32,
    /// A goal is reached within this position error, m.
    pub goal_tolerance_m: f32,
    /// A goal is reached within this rotation error, rad.
    pub goal_tolerance_rad: f32,
    /// IK fails when the best solution's position residual exceeds this, m.
    pub ik_tolerance_m: f32,
    /// IK fails when the best solution's rotation residual exceeds this, rad.
    pub ik_tolerance_rad: f32,
    /// A training episode is truncated when IK failures or collisions exceed this.
    pub train_failure_threshold: u32,
    /// Step limit as a multiple of the EE path's nominal duration.
    pub step_limit_factor: f32,
    /// Reward weights.
    pub reward: RewardConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            map_side: 30,
            map_resolution: 0.1,
            global_resolution: 0.05,
            dt: 0.1,
            max_linear_speed: 0.5,
            max_angular_speed: 1.0,
            ee_speed: 0.2,
            ee_max_angular_speed: 0.3,
            ee_clearance: 0.1,
            goal_tolerance_m: 0.025,
            goal_tolerance_rad: 0.05,
            ik_tolerance_m: 0.1,
            ik_tolerance_rad: 0.05,
            train_failure_threshold: 20,
            step_limit_factor: 3.0,
            reward: RewardConfig::default(),
        }
    }
}

/// Collects the first out-of-range key of a section.
struct Checker(Result<()>);

impl Checker {
    fn fail(&mut self, key: &str, message: String) {
        if self.0.is_ok() {
            self.0 = Err(Error::Config {
                key: key.to_owned(),
                message,
            });
        }
    }

    fn range<T: PartialOrd + std::fmt::Display + Copy>(
        &mut self,
        key: &str,
        value: T,
        lo: T,
        hi: T,
    ) {
        if !(lo <= value && value <= hi) {
            self.fail(
                key,
                format!("{value} is out of range: allowed [{lo}, {hi}]"),
            );
        }
    }

    fn positive(&mut self, key: &str, value: f32) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(
                key,
                format!("{value} is out of range: must be finite and > 0"),
            );
        }
    }
}

impl SceneConfig {
    /// Checks every value against its range; the error names the key.
    pub fn validate(&self) -> Result<()> {
        let mut c = Checker(Ok(()));
        c.range("scene.obstacles", self.obstacles, 0, 40);
        c.range("scene.dynamic_obstacles", self.dynamic_obstacles, 0, 20);
        c.range("scene.dynamic_speed", self.dynamic_speed, 0.0, 2.0);
        c.range("scene.max_attempts", self.max_attempts, 1, 100_000);
        c.0
    }
}

impl EnvConfig {
    /// Checks every value against its range; the error names the key.
    pub fn validate(&self) -> Result<()> {
        let mut c = Checker(Ok(()));
        c.range("env.map_side", self.map_side, 4, 256);
        c.range("env.map_resolution", self.map_resolution, 0.01, 1.0);
        c.range("env.global_resolution", self.global_resolution, 0.01, 0.5);
        c.range("env.dt", self.dt, 0.001, 1.0);
        c.positive("env.max_linear_speed", self.max_linear_speed);
        c.positive("env.max_angular_speed", self.max_angular_speed);
        c.positive("env.ee_speed", self.ee_speed);
        c.positive("env.ee_max_angular_speed", self.ee_max_angular_speed);
        c.range("env.ee_clearance", self.ee_clearance, 0.0, 1.0);
        c.positive("env.goal_tolerance_m", self.goal_tolerance_m);
        c.positive("env.goal_tolerance_rad", self.goal_tolerance_rad);
        c.positive("env.ik_tolerance_m", self.ik_tolerance_m);
        c.positive("env.ik_tolerance_rad", self.ik_tolerance_rad);
        c.range(
            "env.train_failure_threshold",
            self.train_failure_threshold,
            1,
            100_000,
        );
        c.range("env.step_limit_factor", self.step_limit_factor, 1.0, 100.0);
        let r = &self.reward;
        c.range("env.reward.collision", r.collision, 0.0, 1e6);
        c.range("env.reward.ik_failure", r.ik_failure, 0.0, 1e6);
        c.range("env.reward.ee_gap", r.ee_gap, 0.0, 1e6);
        c.positive("env.reward.gap_cap", r.gap_cap);
        c.positive("env.reward.pos_scale", r.pos_scale);
        c.positive("env.reward.rot_scale", r.rot_scale);
        c.range("env.reward.action_change", r.action_change, 0.0, 1e6);
        c.0
    }
}
