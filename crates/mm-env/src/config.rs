//! Configuration of the simulator: the `[scene]` and `[env]` sections of a
//! run's TOML.

use mm_core::Checker;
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

    /// The layout named `name` (as in configs), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        [
            Layout::CrossRoom,
            Layout::Warehouse,
            Layout::HomeScene,
            Layout::DynamicScene,
        ]
        .into_iter()
        .find(|l| l.name() == name)
    }

    /// The names of the goals of this layout's task, in order (cross-room:
    /// pick, door handle, door open, place; the others pick and place).
    pub fn goal_names(self) -> &'static [&'static str] {
        match self {
            Layout::CrossRoom => &["pick", "handle", "door", "place"],
            _ => &["pick", "place"],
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

/// How the gap between two EE orientations is measured, everywhere one is
/// compared: the IK failure test, the goal test, the reward and the metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RotationGap {
    /// N^2M^2's `1 - <q_a, q_b>^2` = `sin^2(theta / 2)` of the relative
    /// rotation's angle theta (mobile-rl `scripts/modulation/envs/env_utils.py`,
    /// `calc_rot_dist`); its tolerance 0.05 is about 0.45 rad (26 deg).
    #[default]
    Quaternion,
    /// The relative rotation's angle theta in radians (the first sessions'
    /// reading of N^2M^2's 0.05, about 9 times stricter).
    Angle,
}

impl RotationGap {
    /// The gap of a relative rotation of angle `theta` (rad, in `[0, pi]`).
    pub fn of_angle(self, theta: f64) -> f64 {
        match self {
            RotationGap::Quaternion => (0.5 * theta).sin().powi(2),
            RotationGap::Angle => theta,
        }
    }

    /// The angle (rad) whose gap is `gap`: the inverse of
    /// [`RotationGap::of_angle`] (gaps beyond the largest give pi).
    pub fn to_angle(self, gap: f64) -> f64 {
        match self {
            RotationGap::Quaternion => 2.0 * gap.clamp(0.0, 1.0).sqrt().asin(),
            RotationGap::Angle => gap.min(std::f64::consts::PI),
        }
    }
}

/// What the arm does on a step where IK has no exact solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ArmOnFailure {
    /// Adopt the QP fallback's best configuration (joint motion bounded by
    /// one control period at the velocity limits), also for a pose beyond
    /// reach, and judge the failure on that pose: N^2M^2's IK returns its
    /// best approximate solution and the arm goes there (mobile-rl
    /// `src/robot_env.cpp`, `return_approximate_solution = true`).
    #[default]
    BestEffort,
    /// Keep the joints; the plan moves on without the arm (the first
    /// sessions' reading).
    Hold,
}

/// What the base does when its commanded motion would overlap an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BaseOnCollision {
    /// The base stays where it was (a rigid obstacle; this simulator's
    /// reading since the first session). The collision is counted.
    #[default]
    Block,
    /// The base moves as commanded and the overlap is counted as a
    /// collision: N^2M^2's analytical world, whose base always goes to the
    /// commanded pose (mobile-rl `src/robot_env.cpp`, `RobotEnv::step`,
    /// `setWorldJoint(desired_base_tf)` "irrespective of the world") and
    /// whose collision is the footprint's overlap with the local map after
    /// the move (`scripts/modulation/envs/combined_env.py`,
    /// `_local_map_in_collision`). Only the failure threshold stops it.
    Pass,
}

/// What a training episode is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TrainTask {
    /// The scene's whole chain of goals, as in evaluation.
    #[default]
    Chain,
    /// One goal of the scene's chain per episode (N^2M^2 trains on
    /// single-goal tasks and runs the chained ones in evaluation only,
    /// mobile-rl `scripts/modulation/envs/tasks.py`): the goal drawn
    /// uniformly from the reset seed, the robot starting where the
    /// previous goal was reached (a collision-free base pose from which
    /// the arm holds it, the arm there, the door and the object as the
    /// chain leaves them); the episode succeeds when that goal is reached.
    Segments,
}

/// Reward weights (N^2M^2's l2 reward, mobile-rl
/// `scripts/modulation/envs/combined_env.py`, `ik_reward` and
/// `calculate_reward`). Per step the reward is
///
/// ```text
/// -collision * [collided] - ik_failure * [IK failed]
///     - ee_gap * min((d / pos_scale)^2 + (gap_rot / rot_scale)^2, gap_cap)
///     - action_change * |a - a_prev|^2
/// ```
///
/// with `(d, gap_rot)` the gap between the desired and the achieved EE pose
/// after the step (the rotation gap in the units of `env.rotation_gap`).
/// N^2M^2's defaults: no IK-failure term and no cap. With
/// `env.arm_on_failure = "hold"` the gap grows with the plan whatever the
/// base does; the first sessions capped it (`gap_cap = 4`) and added an
/// IK-failure term (`ik_failure = 1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Penalty per base collision.
    pub collision: f32,
    /// Penalty per IK failure (N^2M^2's l2 reward: 0).
    pub ik_failure: f32,
    /// Weight of the EE tracking term.
    pub ee_gap: f32,
    /// Position scale of the tracking term, m.
    pub pos_scale: f32,
    /// Rotation scale of the tracking term, in `env.rotation_gap`'s units.
    pub rot_scale: f32,
    /// Cap of the scaled squared gap in the tracking term (none: N^2M^2).
    pub gap_cap: Option<f32>,
    /// Weight of the action-smoothness term.
    pub action_change: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            collision: 10.0,
            ik_failure: 0.0,
            ee_gap: 0.5,
            pos_scale: 0.1,
            rot_scale: 0.05,
            gap_cap: None,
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
    /// The EE plan holds this long at the start of every goal after the
    /// first (each follows a gripper action: grasping the object or the
    /// handle, releasing the handle), so the base can catch up, s
    /// (N^2M^2's `SUBGOAL_PAUSE` of 2 s, mobile-rl
    /// `scripts/modulation/envs/tasks_chained.py`).
    pub subgoal_pause: f32,
    /// How rotation gaps are measured (tolerances and `reward.rot_scale`
    /// are in its units).
    pub rotation_gap: RotationGap,
    /// What the arm does when IK has no exact solution.
    pub arm_on_failure: ArmOnFailure,
    /// What the base does when its command would collide. Not written when
    /// `block` (the default), so that older run folders keep their hash.
    #[serde(skip_serializing_if = "is_default")]
    pub base_on_collision: BaseOnCollision,
    /// A goal is reached within this position error, m.
    pub goal_tolerance_m: f32,
    /// A goal is reached within this rotation gap (`rotation_gap`'s units).
    pub goal_tolerance_rot: f32,
    /// IK fails when the achieved pose is farther than this from the
    /// desired one, m.
    pub ik_tolerance_m: f32,
    /// IK fails when the achieved rotation's gap to the desired one
    /// exceeds this (`rotation_gap`'s units).
    pub ik_tolerance_rot: f32,
    /// A training episode is truncated when IK failures or collisions
    /// exceed this (evaluation episodes: `eval.failure_threshold`).
    pub train_failure_threshold: u32,
    /// What a training episode is.
    pub train_task: TrainTask,
    /// With `train_task = "segments"`, the share of training episodes that
    /// are the whole chain instead of one segment (drawn per episode from
    /// the reset seed; 0: segments only). The chain's later goals then
    /// start where the policy's own earlier phases leave the robot, not
    /// from the segments' drawn poses. Not written when 0, so that runs
    /// from before this key keep their configuration's hash.
    #[serde(skip_serializing_if = "is_default")]
    pub train_chain_share: f32,
    /// With `train_task = "segments"`, the share of the training episodes
    /// that are not whole chains which are N^2M^2's random single-goal
    /// task instead of a segment of the chain (mobile-rl
    /// `scripts/modulation/envs/tasks.py`, `SimpleObstacleTask`: a 6D goal
    /// 0.5-8 m from the base, its roll, pitch and yaw uniform), in the
    /// episode's own scene: the robot at the scene's start, the door
    /// closed, nothing held. N^2M^2 trains on that task alone; the chain's
    /// segments teach the door and the object. Not written when 0, so that
    /// runs from before this key keep their configuration's hash.
    #[serde(skip_serializing_if = "is_default")]
    pub train_random_share: f32,
    /// A curriculum on [`train_random_share`](Self::train_random_share):
    /// the share falls linearly from its value at the first environment
    /// step to 0 at this one (the training loop's count, summed over its
    /// environments, [`mm_core::Env::set_env_steps`]); 0 keeps it constant.
    /// Each episode takes the share of the step it starts at. Not written
    /// when 0, so that runs from before this key keep their
    /// configuration's hash.
    #[serde(skip_serializing_if = "is_default")]
    pub train_random_anneal_steps: u64,
    /// The random goals' flange height range, m (N^2M^2: the robot's
    /// `z_min` to `z_max`, 0.2-1.5 m for its TIAGo). Not written at its
    /// default.
    #[serde(skip_serializing_if = "is_default_heights")]
    pub train_random_heights: [f32; 2],
    /// With `train_task = "segments"`, the relative weight with which each
    /// kind of goal is drawn as a segment (all 1: uniform over the chain's
    /// goals, as N^2M^2's task sampling). A curriculum on the chain's
    /// hardest goal: for example `place = 3` makes half of cross-room's
    /// segments the place. Not written when uniform, so that runs from
    /// before this key keep their configuration's hash.
    #[serde(skip_serializing_if = "SegmentWeights::is_uniform")]
    pub train_segment_weights: SegmentWeights,
    /// The EE plan's poses this many steps ahead, appended to the state
    /// vector (9 values each, as the achieved pose; N^2M^2's `concat_plan`,
    /// mobile-rl `scripts/modulation/envs/combined_env.py`, which appends
    /// the plan's waypoints 5, 10 and 20, 0.125, 0.25 and 0.5 m ahead at
    /// its 0.025 m plan resolution; `[6, 12, 25]` is that at `ee_speed`
    /// 0.2 m/s and `dt` 0.1 s). Empty (the default): the 41-value state.
    /// Not written when empty, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub plan_lookahead: Vec<u32>,
    /// Beyond the paper and N^2M^2: the base footprint's clearance along
    /// this many rays, appended to the state vector (0, the default: none).
    /// Ray `i` leaves the base's centre at `2 pi i / n` from its heading
    /// (counter-clockwise); its value is the free distance from the
    /// footprint's edge to the first obstacle, door or mover along it,
    /// divided by the local map's half width (`map_side * map_resolution /
    /// 2`) and clamped to [0, 1]: a planar range finder, the clearance the
    /// local map shows at a resolution the convolutions lose. Not written
    /// when 0, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "is_default")]
    pub clearance_rays: u32,
    /// Step limit as a multiple of the EE path's nominal duration.
    pub step_limit_factor: f32,
    /// Reward weights.
    pub reward: RewardConfig,
    /// Frame skip in training (off by default). Not written when off, so
    /// that older run folders keep their hash.
    #[serde(skip_serializing_if = "FrameSkip::is_off")]
    pub frame_skip: FrameSkip,
}

/// Frame skip in training, as N^2M^2's Tiago configuration (mobile-rl
/// `scripts/model_checkpoints/tiago/config.yaml`: `frame_skip: 8`,
/// `frame_skip_curriculum: 1000000`, `frame_skip_observe: true`;
/// `frame_skip_curriculum_fn` and `TaskSettableEnvSkip` in
/// `scripts/modulation/utils.py`): each of the policy's actions is held for
/// `max - floor(min(t / anneal_steps, 1) (max - 1))` control periods at
/// training step `t` (8 down to 1), rewards summed with the agent's
/// discount; evaluation always repeats once. With `min` above 1 the
/// repeat stops there (N^2M^2's range form `frame_skip: [min, max]`
/// anneals to its lower end, drawing each step's repeat from the range;
/// here the repeat is the range's top, without the draw).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameSkip {
    /// Control periods per action at the start of training (1: off).
    pub max: u32,
    /// The repeat the anneal stops at (1: N^2M^2's scalar form). Not
    /// written when 1, so that older run folders keep their hash.
    #[serde(skip_serializing_if = "is_one")]
    pub min: u32,
    /// Training steps over which the repeat anneals to 1 (0: held at `max`).
    pub anneal_steps: u64,
    /// Whether the repeat, divided by 10, is appended to the state vector
    /// (in evaluation too, where it is 1) when frame skip is on.
    pub observe: bool,
}

impl Default for FrameSkip {
    fn default() -> Self {
        Self {
            max: 1,
            min: 1,
            anneal_steps: 0,
            observe: true,
        }
    }
}

impl FrameSkip {
    /// Whether training repeats no action (`max` 1).
    pub fn is_off(&self) -> bool {
        self.max <= 1
    }

    /// Whether the state vector carries the repeat.
    pub fn observed(&self) -> bool {
        !self.is_off() && self.observe
    }

    /// The repeat training ends at (`min` once annealed, `max` held
    /// without an anneal, 1 when off).
    pub fn last(&self) -> u32 {
        self.at(u64::MAX)
    }

    /// The repeat at training step `step` (N^2M^2's
    /// `frame_skip_curriculum_fn`).
    pub fn at(&self, step: u64) -> u32 {
        if self.is_off() {
            return 1;
        }
        if self.anneal_steps == 0 {
            return self.max;
        }
        let done = (step as f64 / self.anneal_steps as f64).min(1.0);
        (self.max - (done * f64::from(self.max - 1)) as u32).max(self.min)
    }
}

fn is_one(v: &u32) -> bool {
    *v == 1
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
            subgoal_pause: 2.0,
            rotation_gap: RotationGap::Quaternion,
            arm_on_failure: ArmOnFailure::BestEffort,
            base_on_collision: BaseOnCollision::Block,
            goal_tolerance_m: 0.025,
            goal_tolerance_rot: 0.05,
            ik_tolerance_m: 0.1,
            ik_tolerance_rot: 0.05,
            train_failure_threshold: 20,
            train_task: TrainTask::Chain,
            train_chain_share: 0.0,
            train_random_share: 0.0,
            train_random_anneal_steps: 0,
            train_random_heights: DEFAULT_RANDOM_HEIGHTS,
            train_segment_weights: SegmentWeights::default(),
            plan_lookahead: Vec::new(),
            clearance_rays: 0,
            step_limit_factor: 3.0,
            reward: RewardConfig::default(),
            frame_skip: FrameSkip::default(),
        }
    }
}

/// Relative weights of the kinds of goal as training segments
/// ([`EnvConfig::train_segment_weights`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentWeights {
    /// Picking the object.
    pub pick: f32,
    /// Grasping the door handle.
    pub door_grasp: f32,
    /// Opening the door.
    pub door_open: f32,
    /// Placing the object.
    pub place: f32,
}

impl Default for SegmentWeights {
    fn default() -> Self {
        Self {
            pick: 1.0,
            door_grasp: 1.0,
            door_open: 1.0,
            place: 1.0,
        }
    }
}

impl SegmentWeights {
    /// All kinds weighted alike.
    pub fn is_uniform(&self) -> bool {
        *self == Self::default()
    }

    /// The weight of goals of `kind`.
    pub fn of(&self, kind: crate::motion::GoalKind) -> f32 {
        use crate::motion::GoalKind;
        match kind {
            GoalKind::Pick => self.pick,
            GoalKind::DoorGrasp => self.door_grasp,
            GoalKind::DoorOpen => self.door_open,
            GoalKind::Place => self.place,
            // Never a goal of a chain: random episodes are drawn by
            // `env.train_random_share` instead.
            GoalKind::Reach => 0.0,
        }
    }
}

impl EnvConfig {
    /// The state vector's length: [`STATE_DIM`](crate::STATE_DIM) plus 9
    /// values per pose of [`plan_lookahead`](Self::plan_lookahead), plus
    /// one per ray of [`clearance_rays`](Self::clearance_rays), plus the
    /// action repeat when [`frame_skip`](Self::frame_skip) observes it.
    pub fn state_dim(&self) -> usize {
        crate::STATE_DIM
            + 9 * self.plan_lookahead.len()
            + self.clearance_rays as usize
            + usize::from(self.frame_skip.observed())
    }

    /// The share of random single-goal episodes among the training
    /// episodes that start at the training loop's environment step
    /// `env_steps`: [`train_random_share`](Self::train_random_share),
    /// falling linearly to 0 at
    /// [`train_random_anneal_steps`](Self::train_random_anneal_steps)
    /// when that is set.
    pub fn random_share_at(&self, env_steps: u64) -> f32 {
        let until = self.train_random_anneal_steps;
        if until == 0 {
            return self.train_random_share;
        }
        let left = until.saturating_sub(env_steps) as f64 / until as f64;
        (f64::from(self.train_random_share) * left) as f32
    }
}

/// [`EnvConfig::train_random_heights`]'s default, m: N^2M^2's lower bound
/// (its TIAGo's `z_min`) and the height up to which a collision-free
/// Husky base reaches a pose of uniform orientation with the UR5 as often
/// as lower down (cross-room, 200 single draws per 0.2 m band: 80-82%
/// feasible from 0.1 to 1.3 m, 17% at 1.3-1.5 m, none above 1.5 m).
pub const DEFAULT_RANDOM_HEIGHTS: [f32; 2] = [0.2, 1.3];

fn is_default_heights(v: &[f32; 2]) -> bool {
    *v == DEFAULT_RANDOM_HEIGHTS
}

/// Whether `v` is its type's default (a key not written at its default).
fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// A checker's first violation as this crate's error.
fn config_error(checked: std::result::Result<(), mm_core::Violation>) -> Result<()> {
    checked.map_err(|v| Error::Config {
        key: v.key,
        message: v.message,
    })
}

impl SceneConfig {
    /// Checks every value against its range; the error names the key.
    pub fn validate(&self) -> Result<()> {
        let mut c = Checker::new();
        c.range("scene.obstacles", self.obstacles, 0, 40);
        c.range("scene.dynamic_obstacles", self.dynamic_obstacles, 0, 20);
        c.range("scene.dynamic_speed", self.dynamic_speed, 0.0, 2.0);
        c.range("scene.max_attempts", self.max_attempts, 1, 100_000);
        config_error(c.finish())
    }
}

impl EnvConfig {
    /// Checks every value against its range; the error names the key.
    pub fn validate(&self) -> Result<()> {
        let mut c = Checker::new();
        c.range("env.map_side", self.map_side, 4, 256);
        c.range("env.map_resolution", self.map_resolution, 0.01, 1.0);
        c.range("env.global_resolution", self.global_resolution, 0.01, 0.5);
        c.range("env.dt", self.dt, 0.001, 1.0);
        c.positive("env.max_linear_speed", self.max_linear_speed);
        c.positive("env.max_angular_speed", self.max_angular_speed);
        c.positive("env.ee_speed", self.ee_speed);
        c.positive("env.ee_max_angular_speed", self.ee_max_angular_speed);
        c.range("env.ee_clearance", self.ee_clearance, 0.0, 1.0);
        c.range("env.subgoal_pause", self.subgoal_pause, 0.0, 60.0);
        c.positive("env.goal_tolerance_m", self.goal_tolerance_m);
        c.positive("env.goal_tolerance_rot", self.goal_tolerance_rot);
        c.positive("env.ik_tolerance_m", self.ik_tolerance_m);
        c.positive("env.ik_tolerance_rot", self.ik_tolerance_rot);
        if self.rotation_gap == RotationGap::Quaternion {
            c.range("env.goal_tolerance_rot", self.goal_tolerance_rot, 0.0, 1.0);
            c.range("env.ik_tolerance_rot", self.ik_tolerance_rot, 0.0, 1.0);
        }
        c.range(
            "env.train_failure_threshold",
            self.train_failure_threshold,
            1,
            100_000,
        );
        c.range("env.train_chain_share", self.train_chain_share, 0.0, 1.0);
        c.range("env.train_random_share", self.train_random_share, 0.0, 1.0);
        if self.train_random_anneal_steps > 0 && self.train_random_share == 0.0 {
            c.fail(
                "env.train_random_anneal_steps",
                "anneals env.train_random_share, which is 0: set the share to anneal from".into(),
            );
        }
        let [lo, hi] = self.train_random_heights;
        c.range("env.train_random_heights", lo, 0.0, 3.0);
        c.range("env.train_random_heights", hi, lo, 3.0);
        for &k in &self.plan_lookahead {
            c.range("env.plan_lookahead", k, 1, 1000);
        }
        c.range("env.clearance_rays", self.clearance_rays, 0, 360);
        let w = &self.train_segment_weights;
        for (key, v) in [
            ("env.train_segment_weights.pick", w.pick),
            ("env.train_segment_weights.door_grasp", w.door_grasp),
            ("env.train_segment_weights.door_open", w.door_open),
            ("env.train_segment_weights.place", w.place),
        ] {
            c.range(key, v, 0.0, f32::MAX);
        }
        if w.pick + w.door_grasp + w.door_open + w.place <= 0.0 {
            c.fail(
                "env.train_segment_weights",
                "at least one kind of goal must have a positive weight".into(),
            );
        }
        c.range("env.step_limit_factor", self.step_limit_factor, 1.0, 100.0);
        c.range("env.frame_skip.max", self.frame_skip.max, 1, 100);
        c.range(
            "env.frame_skip.min",
            self.frame_skip.min,
            1,
            self.frame_skip.max.max(1),
        );
        let r = &self.reward;
        c.range("env.reward.collision", r.collision, 0.0, 1e6);
        c.range("env.reward.ik_failure", r.ik_failure, 0.0, 1e6);
        c.range("env.reward.ee_gap", r.ee_gap, 0.0, 1e6);
        if let Some(cap) = r.gap_cap {
            c.positive("env.reward.gap_cap", cap);
        }
        c.positive("env.reward.pos_scale", r.pos_scale);
        c.positive("env.reward.rot_scale", r.rot_scale);
        c.range("env.reward.action_change", r.action_change, 0.0, 1e6);
        config_error(c.finish())
    }
}
