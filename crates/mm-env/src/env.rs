//! [`MmEnv`]: one episode of end-effector-centric mobile manipulation.
//!
//! Each step: the movers move (bouncing off the base too: a contact counts as
//! a collision); the base moves by the commanded unicycle arc
//! unless that collides (then it stays and a collision is counted); the EE
//! motion generator advances; the arm solves IK for the desired EE pose from
//! its current joints (`ik_nearest`); when no exact solution exists the QP
//! fallback's best configuration within one control period's joint motion is
//! adopted (`env.arm_on_failure = "best-effort"`, N^2M^2's approximate IK; or
//! the joints are kept, `"hold"`), and the step is an IK failure when the
//! achieved pose is farther from the desired one than the tolerances; a goal
//! is reached when the achieved EE pose is within tolerance of it while the
//! plan holds there. Rotation gaps are measured as `env.rotation_gap` says
//! (N^2M^2's `1 - <q_a, q_b>^2` by default).
//!
//! # Observation
//! The local map (`map_side^2` cells, see [`World::local_map`]) and a state
//! vector of [`STATE_DIM`] values, all relative to the base frame (x forward,
//! y left, z up, metres), rotations as their first two columns (6 values):
//!
//! | index | content |
//! |---|---|
//! | 0-1 | previous action |
//! | 2-7 | joint angles scaled to [-1, 1] by their limits |
//! | 8-16 | achieved EE pose (position, rotation) |
//! | 17-25 | next desired EE pose |
//! | 26-28 | planned EE linear velocity, m/s |
//! | 29-37 | current goal pose |
//! | 38-40 | vector from the achieved EE position to the goal |
//! | 41- | with `env.plan_lookahead`: the plan's pose that many steps ahead, 9 values each |
//! | then | with `env.clearance_rays`: the footprint's clearance along each ray, over the map's half width |
//! | last | with an observed frame skip: the action repeat / 10 |
//!
//! # Reward
//! `-collision * [collided] - ik_failure * [IK failed] - ee_gap * min((d /
//! pos_scale)^2 + (rot / rot_scale)^2, gap_cap) - action_change * |a -
//! a_prev|^2` (N^2M^2's l2 reward: no IK-failure term and no cap by default;
//! see [`RewardConfig`](crate::RewardConfig)), with `(d, rot)` the gap
//! between the desired and the achieved EE pose after the step.
//!
//! # Training episodes
//! [`MmEnv::training`] makes an environment for training: truncated at
//! `env.train_failure_threshold`, and with `env.train_task = "segments"` each
//! episode is one goal of the scene's chain ([`TrainTask`](crate::TrainTask)),
//! drawn by `env.train_segment_weights`.

use mm_core::{ActionSpec, EnvSpec, EpisodeMetrics, ObsSpec, Observation, Step, StepInfo};
use mm_kinematics::{BasePose, FallbackSettings, JOINTS, MobileManipulator};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::config::{ArmOnFailure, BaseOnCollision, EnvConfig, SceneConfig, TrainTask};
use crate::motion::{GoalKind, MotionGenerator, MotionParams};
use crate::scene::{Scene, base_candidates, footprint_rect, generate, random_goal, reachable_from};
use crate::{Error, Result};

/// Draws of [`random_goal`] before a random training episode falls back to
/// the chain's first goal.
const RANDOM_GOAL_TRIES: usize = 50;

/// Whether the episode of `seed` is among a `share` of episodes, drawn from
/// the seed and a `tag` naming the choice (never when `share` is 0, which
/// then draws nothing).
fn drawn_with_share(seed: u64, tag: u64, share: f32) -> bool {
    use rand::{RngExt as _, SeedableRng as _};
    share > 0.0 && {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[tag]));
        rng.random::<f32>() < share
    }
}

/// Length of the state vector without `env.plan_lookahead`'s poses
/// ([`MmEnv::state_dim`]).
pub const STATE_DIM: usize = 41;

/// The state vector's parts (module docs): name and index range, in order.
pub const STATE_LAYOUT: [(&str, std::ops::Range<usize>); 7] = [
    ("previous action", 0..2),
    ("joint angles", 2..8),
    ("achieved EE pose", 8..17),
    ("next desired EE pose", 17..26),
    ("planned EE velocity", 26..29),
    ("goal pose", 29..38),
    ("EE to goal", 38..41),
];

/// The arm's configuration at the start of every episode: the flange 0.5 m
/// ahead of the arm base, 0.35 m above it, pointing down.
fn home_configuration(robot: &MobileManipulator) -> [f64; JOINTS] {
    let target = crate::scene::gripper_down(0.5, 0.0, 0.35, 0.0);
    let seed = [0.0, -1.2, 1.6, -1.9, -1.57, 0.0];
    robot
        .model
        .arm
        .ik_nearest(&target, &seed)
        .map(|s| s.q)
        .unwrap_or(seed)
}

/// What happened to the object and the door so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TaskState {
    /// The object is in the gripper.
    pub holding: bool,
    /// The object has been placed.
    pub placed: bool,
    /// The door handle is grasped.
    pub on_handle: bool,
}

/// One record per step, for rendering and analysis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceStep {
    /// Base pose after the step.
    pub base: BasePose,
    /// Desired EE position.
    pub desired: Vector3<f64>,
    /// Achieved EE position.
    pub achieved: Vector3<f64>,
    /// The arm's joints after the step.
    pub joints: [f64; JOINTS],
    /// Per-step flags.
    pub info: StepInfo,
}

/// The simulator for one environment.
#[derive(Debug, Clone)]
pub struct MmEnv {
    pub(crate) config: EnvConfig,
    pub(crate) scene_config: SceneConfig,
    pub(crate) robot: MobileManipulator,
    fallback: FallbackSettings,
    home: [f64; JOINTS],
    failure_threshold: u32,
    task_kind: TrainTask,
    pub(crate) scene: Scene,
    pub(crate) base: BasePose,
    pub(crate) q: [f64; JOINTS],
    pub(crate) plan: MotionGenerator,
    achieved: Isometry3<f64>,
    pub(crate) prev_action: [f32; 2],
    task: TaskState,
    metrics: EpisodeMetrics,
    pub(crate) steps: u32,
    step_limit: u32,
    done: bool,
    trace: Option<Vec<TraceStep>>,
    pub(crate) oracle: crate::oracle::OracleState,
    /// Control periods each action is held ([`mm_core::Env::set_action_repeat`]).
    repeat: u32,
    /// The discount of the repeats' rewards.
    repeat_discount: f32,
    /// The training loop's environment steps ([`mm_core::Env::set_env_steps`]).
    env_steps: u64,
}

impl MmEnv {
    /// An environment for `scene_config`'s layout; episodes are truncated when
    /// IK failures or base collisions exceed `failure_threshold`.
    pub fn new(
        config: EnvConfig,
        scene_config: SceneConfig,
        failure_threshold: u32,
    ) -> Result<Self> {
        config.validate()?;
        scene_config.validate()?;
        if failure_threshold == 0 {
            return Err(Error::Config {
                key: "failure_threshold".into(),
                message: "must be >= 1".into(),
            });
        }
        let robot = MobileManipulator::default();
        // The fallback may move the joints by at most one control period's
        // worth of their velocity limits, over 3 QP steps.
        let fallback = FallbackSettings {
            max_iterations: 3,
            dt: f64::from(config.dt) / 3.0,
            ..FallbackSettings::default()
        };
        let home = home_configuration(&robot);
        let scene = generate(&scene_config, 0, &robot)?;
        let start = robot.ee_in_world(&scene.start, &home);
        let plan = MotionGenerator::new(motion_params(&config), &start, &scene.goals, &scene.world);
        let mut env = Self {
            config,
            scene_config,
            fallback,
            home,
            failure_threshold,
            task_kind: TrainTask::Chain,
            base: scene.start,
            q: home,
            achieved: start,
            plan,
            scene,
            robot,
            prev_action: [0.0; 2],
            task: TaskState::default(),
            metrics: EpisodeMetrics::default(),
            steps: 0,
            step_limit: 1,
            done: true,
            trace: None,
            oracle: crate::oracle::OracleState::default(),
            repeat: 1,
            repeat_discount: 1.0,
            env_steps: 0,
        };
        env.reset_with(0)?;
        env.done = true;
        Ok(env)
    }

    /// An environment for training: episodes truncated at
    /// `config.train_failure_threshold`, each one goal of the chain when
    /// `config.train_task` is [`TrainTask::Segments`].
    pub fn training(config: EnvConfig, scene_config: SceneConfig) -> Result<Self> {
        let threshold = config.train_failure_threshold;
        let task = config.train_task;
        let mut env = Self::new(config, scene_config, threshold)?;
        env.task_kind = task;
        Ok(env)
    }

    /// What an episode of this environment is: the whole chain, or one
    /// goal of it ([`MmEnv::training`]).
    pub fn task_kind(&self) -> TrainTask {
        self.task_kind
    }

    /// Records a [`TraceStep`] per step from the next reset on.
    pub fn record_trace(&mut self, on: bool) {
        self.trace = on.then(Vec::new);
    }

    /// The steps recorded since the last reset (if recording).
    pub fn trace(&self) -> &[TraceStep] {
        self.trace.as_deref().unwrap_or(&[])
    }

    /// The current scene (world, start, goals).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The base pose.
    pub fn base(&self) -> BasePose {
        self.base
    }

    /// The arm's joints.
    pub fn joints(&self) -> [f64; JOINTS] {
        self.q
    }

    /// The desired EE pose now.
    pub fn desired(&self) -> Isometry3<f64> {
        self.plan.desired()
    }

    /// The achieved EE pose now.
    pub fn achieved(&self) -> Isometry3<f64> {
        self.achieved
    }

    /// Object and door state.
    pub fn task(&self) -> TaskState {
        self.task
    }

    /// Index of the goal being pursued.
    pub fn goal_index(&self) -> usize {
        self.plan.goal_index()
    }

    /// The step limit of the current episode.
    pub fn step_limit(&self) -> u32 {
        self.step_limit
    }

    /// The robot model.
    pub fn robot(&self) -> &MobileManipulator {
        &self.robot
    }

    /// The environment configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The state vector's length: [`STATE_DIM`] plus 9 values per pose of
    /// `env.plan_lookahead`.
    pub fn state_dim(&self) -> usize {
        self.config.state_dim()
    }

    /// The base footprint's length and width, m (from the URDF).
    pub fn footprint(&self) -> (f64, f64) {
        let fp = self.robot.model.footprint;
        (fp.length, fp.width)
    }

    fn reset_with(&mut self, seed: u64) -> Result<()> {
        let scene = generate(&self.scene_config, seed, &self.robot)?;
        match self.task_kind {
            TrainTask::Chain => self.start_scene(scene),
            TrainTask::Segments if self.chain_episode(seed) => self.start_scene(scene),
            TrainTask::Segments if self.random_episode(seed) => self.start_random(scene, seed),
            TrainTask::Segments => self.start_segment(scene, seed),
        }
        Ok(())
    }

    /// Whether the segment-training episode of `seed` is the whole chain
    /// (`config.train_chain_share` of them).
    fn chain_episode(&self, seed: u64) -> bool {
        drawn_with_share(seed, 0xc4a1, self.config.train_chain_share)
    }

    /// Whether the segment-training episode of `seed` is N^2M^2's random
    /// single-goal task (`config.train_random_share` of the episodes that
    /// are not whole chains).
    fn random_episode(&self, seed: u64) -> bool {
        let share = self.config.random_share_at(self.env_steps);
        drawn_with_share(seed, 0x7a4d, share)
    }

    /// N^2M^2's random single-goal task in `scene`'s world (mobile-rl
    /// `scripts/modulation/envs/tasks.py`, `SimpleObstacleTask`): the robot
    /// at the scene's start, the arm at home, the door closed, nothing
    /// held, one [`GoalKind::Reach`] goal drawn by [`random_goal`] from
    /// `seed`. When no draw is feasible, the scene's chain's first goal
    /// alone (as a segment episode that starts the chain).
    fn start_random(&mut self, mut scene: Scene, seed: u64) {
        if let Some(door) = scene.world.door.as_mut() {
            door.angle = 0.0;
        }
        let [lo, hi] = self.config.train_random_heights;
        let goal = random_goal(
            &scene,
            &self.robot,
            (f64::from(lo), f64::from(hi)),
            mm_core::derive_seed(seed, &[0x7a4e]),
            RANDOM_GOAL_TRIES,
        );
        match goal {
            Some(pose) => {
                scene.goals = vec![crate::motion::Goal {
                    pose,
                    kind: GoalKind::Reach,
                }];
                scene.object = None;
            }
            None => scene.goals.truncate(1),
        }
        self.start_scene(scene);
    }

    /// One goal of `scene`'s chain, drawn from `seed`: the robot where the
    /// previous goal was reached (a collision-free base pose drawn among
    /// those from which the arm holds it exactly, the arm on it), the door
    /// open once the chain has opened it, the object held once picked, and
    /// the plan's head start as after that goal's gripper action.
    fn start_segment(&mut self, mut scene: Scene, seed: u64) {
        use rand::{RngExt as _, SeedableRng as _};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[0x5e9]));
        let n = scene.goals.len();
        let weights = self.config.train_segment_weights;
        let k = if n == 0 {
            0
        } else if weights.is_uniform() {
            rng.random_range(0..n)
        } else {
            weighted_index(&mut rng, scene.goals.iter().map(|g| weights.of(g.kind)))
                .unwrap_or_else(|| rng.random_range(0..n))
        };
        let start = (k > 0).then(|| {
            let opened = scene.goals[..k]
                .iter()
                .any(|g| g.kind == GoalKind::DoorOpen);
            if let Some(door) = scene.world.door.as_mut() {
                door.angle = if opened { door.open_angle } else { 0.0 };
            }
            let held = scene.goals[k - 1].pose;
            let fp = self.footprint();
            let mut world = scene.world.clone();
            world.movers.clear();
            let candidates: Vec<BasePose> = base_candidates(&held)
                .filter(|b| {
                    !world.collides(&footprint_rect(b, fp).inflated(0.03))
                        && reachable_from(&self.robot, b, &held)
                })
                .collect();
            let base = *candidates.get(rng.random_range(0..candidates.len().max(1)))?;
            let q = self
                .robot
                .model
                .arm
                .ik_nearest(&self.robot.world_to_arm(&base, &held), &self.home)
                .ok()
                .filter(|s| s.exact)?
                .q;
            Some((base, q, opened))
        });
        let task = TaskState {
            holding: scene.goals[..k].iter().any(|g| g.kind == GoalKind::Pick)
                && !scene.goals[..k].iter().any(|g| g.kind == GoalKind::Place),
            placed: false,
            on_handle: scene
                .goals
                .get(k)
                .is_some_and(|g| g.kind == GoalKind::DoorOpen),
        };
        match start.flatten() {
            Some((base, q, _)) => {
                scene.start = base;
                scene.goals = vec![scene.goals[k]];
                self.start_scene(scene);
                self.q = q;
                self.achieved = self.robot.ee_in_world(&self.base, &self.q);
                self.plan = MotionGenerator::new(
                    motion_params(&self.config),
                    &self.achieved,
                    &self.scene.goals,
                    &self.scene.world,
                );
                self.plan.hold_for(motion_params(&self.config).pause_steps);
                self.task = task;
                self.step_limit = self.nominal_limit();
            }
            None => {
                // The first goal, or no base holds the previous goal (the
                // generator only guarantees one was reachable at
                // generation): the chain's first goal alone.
                if let Some(door) = scene.world.door.as_mut() {
                    door.angle = 0.0;
                }
                scene.goals.truncate(1);
                self.start_scene(scene);
            }
        }
    }

    /// Starts an episode on a given scene (for tests and hand-made tasks).
    pub fn reset_to_scene(&mut self, scene: Scene) -> Observation {
        self.start_scene(scene);
        self.observation()
    }

    fn start_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.base = self.scene.start;
        self.q = self.home;
        self.achieved = self.robot.ee_in_world(&self.base, &self.q);
        self.plan = MotionGenerator::new(
            motion_params(&self.config),
            &self.achieved,
            &self.scene.goals,
            &self.scene.world,
        );
        self.prev_action = [0.0; 2];
        self.task = TaskState::default();
        self.metrics = EpisodeMetrics {
            goals: u32::try_from(self.scene.goals.len()).unwrap_or(u32::MAX),
            ..EpisodeMetrics::default()
        };
        self.steps = 0;
        self.step_limit = self.nominal_limit();
        self.done = false;
        if let Some(t) = &mut self.trace {
            t.clear();
        }
        self.oracle = crate::oracle::OracleState::default();
    }

    /// `step_limit_factor` times the EE path's nominal duration (straight
    /// segments at `ee_speed`, or the rotation at its cap if slower, plus the
    /// door's arc and the head starts), plus 100 steps for the base to get
    /// going.
    fn nominal_limit(&self) -> u32 {
        let c = &self.config;
        let (v, w) = (f64::from(c.ee_speed), f64::from(c.ee_max_angular_speed));
        let mut pose = self.achieved;
        let mut seconds = 0.0;
        for g in &self.scene.goals {
            let d = (g.pose.translation.vector - pose.translation.vector).norm();
            let a = pose.rotation.angle_to(&g.pose.rotation);
            seconds += if g.kind == GoalKind::DoorOpen {
                self.scene
                    .world
                    .door
                    .map_or(d, |door| door.handle_radius * door.open_angle)
                    / v
            } else {
                (d / v).max(a / w)
            };
            pose = g.pose;
        }
        seconds += f64::from(self.plan.holding()) * f64::from(c.dt)
            + self.scene.goals.len().saturating_sub(1) as f64 * f64::from(c.subgoal_pause);
        (f64::from(c.step_limit_factor) * seconds / f64::from(c.dt)).ceil() as u32 + 100
    }

    fn observation(&self) -> Observation {
        let c = &self.config;
        let side = c.map_side;
        let mut map = vec![0.0; side * side];
        self.scene
            .world
            .local_map(&self.base, side, f64::from(c.map_resolution), &mut map);
        let mut state = Vec::with_capacity(self.state_dim());
        state.extend_from_slice(&self.prev_action);
        let lim = self.robot.model.arm.limits();
        for i in 0..JOINTS {
            let span = lim.upper[i] - lim.lower[i];
            state.push((2.0 * (self.q[i] - lim.lower[i]) / span - 1.0) as f32);
        }
        let inv = self.base.isometry().inverse();
        let push_pose = |state: &mut Vec<f32>, pose: &Isometry3<f64>| {
            let rel = inv * pose;
            let t = rel.translation.vector;
            let m = rel.rotation.to_rotation_matrix();
            let m = m.matrix();
            state.extend(
                [
                    t.x,
                    t.y,
                    t.z,
                    m[(0, 0)],
                    m[(1, 0)],
                    m[(2, 0)],
                    m[(0, 1)],
                    m[(1, 1)],
                    m[(2, 1)],
                ]
                .map(|v| v as f32),
            );
        };
        push_pose(&mut state, &self.achieved);
        let desired = self.plan.desired();
        let next = self.plan.peek(&self.scene.goals, &self.scene.world);
        push_pose(&mut state, &next);
        let vel =
            inv.rotation * (next.translation.vector - desired.translation.vector) / f64::from(c.dt);
        state.extend([vel.x, vel.y, vel.z].map(|v| v as f32));
        let goal = self
            .scene
            .goals
            .get(self.plan.goal_index())
            .or(self.scene.goals.last())
            .map_or(desired, |g| g.pose);
        push_pose(&mut state, &goal);
        let to_goal = inv.rotation * (goal.translation.vector - self.achieved.translation.vector);
        state.extend([to_goal.x, to_goal.y, to_goal.z].map(|v| v as f32));
        for &k in &c.plan_lookahead {
            let pose = self.plan.ahead(&self.scene.goals, &self.scene.world, k);
            push_pose(&mut state, &pose);
        }
        if c.clearance_rays > 0 {
            self.push_clearance(&mut state);
        }
        if c.frame_skip.observed() {
            state.push(self.repeat as f32 / 10.0);
        }
        debug_assert_eq!(state.len(), self.state_dim());
        Observation { map, state }
    }
}

impl MmEnv {
    /// `env.clearance_rays` values: the free distance from the footprint's
    /// edge to the first obstacle along each ray from the base's centre,
    /// over the local map's half width, clamped to [0, 1].
    fn push_clearance(&self, state: &mut Vec<f32>) {
        let c = &self.config;
        let range = 0.5 * c.map_side as f64 * f64::from(c.map_resolution);
        let fp = footprint_rect(&self.base, self.footprint());
        let n = c.clearance_rays;
        for i in 0..n {
            let local = std::f64::consts::TAU * f64::from(i) / f64::from(n);
            let (ls, lc) = local.sin_cos();
            let support = fp.support_along(lc, ls);
            let (s, co) = (self.base.yaw + local).sin_cos();
            let hit =
                self.scene
                    .world
                    .ray_distance([self.base.x, self.base.y], [co, s], support + range);
            state.push(((hit - support) / range).clamp(0.0, 1.0) as f32);
        }
    }
}

/// An index drawn with probability proportional to `weights` (`None` when
/// none is positive).
fn weighted_index(
    rng: &mut rand_chacha::ChaCha8Rng,
    weights: impl Iterator<Item = f32> + Clone,
) -> Option<usize> {
    use rand::RngExt as _;
    let total: f32 = weights.clone().map(|w| w.max(0.0)).sum();
    if total <= 0.0 {
        return None;
    }
    let mut u = rng.random::<f32>() * total;
    let mut last = None;
    for (i, w) in weights.enumerate() {
        if w > 0.0 {
            last = Some(i);
            if u < w {
                return Some(i);
            }
            u -= w;
        }
    }
    last
}

/// The base pose after driving at forward speed `v` and yaw rate `w` for `dt`
/// (an exact unicycle arc).
pub(crate) fn unicycle(b: &BasePose, v: f64, w: f64, dt: f64) -> BasePose {
    let yaw = b.yaw + w * dt;
    let (x, y) = if w.abs() > 1e-9 {
        (
            b.x + v / w * (yaw.sin() - b.yaw.sin()),
            b.y - v / w * (yaw.cos() - b.yaw.cos()),
        )
    } else {
        (b.x + v * dt * b.yaw.cos(), b.y + v * dt * b.yaw.sin())
    };
    BasePose::new(x, y, mm_kinematics::wrap_angle(yaw))
}

fn motion_params(c: &EnvConfig) -> MotionParams {
    MotionParams {
        speed: f64::from(c.ee_speed),
        max_angular: f64::from(c.ee_max_angular_speed),
        dt: f64::from(c.dt),
        clearance: f64::from(c.ee_clearance),
        resolution: f64::from(c.global_resolution),
        pause_steps: (c.subgoal_pause / c.dt).round() as u32,
    }
}

/// Position and rotation gap between two poses (the rotation as the
/// relative rotation's angle, exact near 0).
pub(crate) fn pose_gap(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = (a.translation.vector - b.translation.vector).norm();
    let q: UnitQuaternion<f64> = a.rotation.inverse() * b.rotation;
    let q = q.quaternion();
    (d, 2.0 * q.imag().norm().atan2(q.w.abs()))
}

impl mm_core::Env for MmEnv {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs: ObsSpec {
                map_side: self.config.map_side,
                map_resolution: self.config.map_resolution,
                state_dim: self.state_dim(),
            },
            action: ActionSpec { dim: 2 },
        }
    }

    fn reset(&mut self, seed: u64) -> mm_core::Result<Observation> {
        self.reset_with(seed)?;
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> mm_core::Result<Step> {
        if self.done {
            return Err(mm_core::Error::EpisodeOver);
        }
        self.spec().action.check(action)?;
        let (repeat, discount) = (self.repeat, self.repeat_discount);
        mm_core::repeat_step(repeat, discount, || self.control_period(action))
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        self.metrics
    }

    /// Repeats are any number from 1 to 100, `discount` in `(0, 1]`.
    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> mm_core::Result<()> {
        if !(1..=100).contains(&repeat) {
            return Err(mm_core::Error::OutOfRange {
                what: "action repeat",
                value: repeat.to_string(),
                allowed: "1 to 100",
            });
        }
        if !(discount > 0.0 && discount <= 1.0) {
            return Err(mm_core::Error::OutOfRange {
                what: "action repeat's discount",
                value: discount.to_string(),
                allowed: "(0, 1]",
            });
        }
        self.repeat = repeat;
        self.repeat_discount = discount;
        Ok(())
    }

    /// Read by `env.train_random_anneal_steps` when an episode starts.
    fn set_env_steps(&mut self, env_steps: u64) {
        self.env_steps = env_steps;
    }
}

impl MmEnv {
    /// One control period of `action` (checked by the caller).
    fn control_period(&mut self, action: &[f32]) -> mm_core::Result<Step> {
        let c = self.config.clone();
        let dt = f64::from(c.dt);
        let fp = self.footprint();
        let world = &mut self.scene.world;
        let mover_contact = world.step_movers(dt, Some(&footprint_rect(&self.base, fp)));

        // Base: a unicycle arc; a colliding command leaves the base in place
        // (`block`) or moves it into the overlap (`pass`, N^2M^2's).
        let v = f64::from(action[0]) * f64::from(c.max_linear_speed);
        let w = f64::from(action[1]) * f64::from(c.max_angular_speed);
        let moved = unicycle(&self.base, v, w, dt);
        let overlaps = world.collides(&footprint_rect(&moved, fp));
        let collision = mover_contact || overlaps;
        if !overlaps || c.base_on_collision == BaseOnCollision::Pass {
            self.base = moved;
        }

        // EE plan and IK.
        self.plan.advance(&self.scene.goals, &mut self.scene.world);
        let desired = self.plan.desired();
        // The wrist centre (p - d6 z) of any configuration lies within
        // sqrt((|a2| + |a3| + d5)^2 + d4^2) of the shoulder; a target whose
        // wrist centre is farther than that plus the position tolerance (and
        // the few millimetres the rotation tolerance allows) cannot be
        // approximated within the tolerance. Holding the joints, such a step
        // skips the QP fallback; a best effort still moves toward it.
        let gap_metric = c.rotation_gap;
        let arm_target = self.robot.world_to_arm(&self.base, &desired);
        let dh = self.robot.model.arm.dh();
        let reach = ((dh.a[1].abs() + dh.a[2].abs() + dh.d[4]).powi(2) + dh.d[3].powi(2)).sqrt()
            + dh.d[5] * gap_metric.to_angle(f64::from(c.ik_tolerance_rot));
        let wrist = arm_target.translation.vector - dh.d[5] * (arm_target.rotation * Vector3::z());
        let from_shoulder = (wrist - Vector3::new(0.0, 0.0, dh.d[0])).norm();
        let best_effort = c.arm_on_failure == ArmOnFailure::BestEffort;
        let sol = if !best_effort && from_shoulder > reach + f64::from(c.ik_tolerance_m) {
            None
        } else {
            Some(
                self.robot
                    .model
                    .arm
                    .ik_nearest_with(&arm_target, &self.q, &self.fallback)
                    .map_err(Error::from)?,
            )
        };
        let within = |sol: &mm_kinematics::IkSolution| {
            sol.position_residual <= f64::from(c.ik_tolerance_m)
                && gap_metric.of_angle(sol.rotation_residual) <= f64::from(c.ik_tolerance_rot)
        };
        let ik_ok = sol.is_some_and(|sol| sol.exact || within(&sol));
        let adopt = sol.filter(|_| ik_ok || best_effort);
        let mut speed_violation = false;
        if let Some(sol) = adopt {
            let lim = self.robot.model.arm.limits();
            speed_violation =
                (0..JOINTS).any(|i| (sol.q[i] - self.q[i]).abs() > lim.velocity[i] * dt + 1e-9);
            self.q = sol.q;
        }
        self.achieved = self.robot.ee_in_world(&self.base, &self.q);

        // Goals.
        let mut success = false;
        let mut reached = false;
        let goal_index = self.plan.goal_index();
        if let Some(goal) = self.scene.goals.get(goal_index).copied() {
            let (d, a) = pose_gap(&self.achieved, &goal.pose);
            if self.plan.at_goal(&self.scene.goals, &self.scene.world)
                && d <= f64::from(c.goal_tolerance_m)
                && gap_metric.of_angle(a) <= f64::from(c.goal_tolerance_rot)
            {
                self.metrics.goals_reached += 1;
                reached = true;
                match goal.kind {
                    GoalKind::Pick => self.task.holding = true,
                    GoalKind::DoorGrasp => self.task.on_handle = true,
                    GoalKind::DoorOpen => self.task.on_handle = false,
                    GoalKind::Place => {
                        self.task.holding = false;
                        self.task.placed = true;
                    }
                    GoalKind::Reach => {}
                }
                success = !self.plan.next_goal(&self.scene.goals, &self.scene.world);
            }
        }

        // Reward.
        let r = &c.reward;
        let (d, theta) = pose_gap(&desired, &self.achieved);
        let da = [
            action[0] - self.prev_action[0],
            action[1] - self.prev_action[1],
        ];
        let rot = gap_metric.of_angle(theta) as f32;
        let gap = (d as f32 / r.pos_scale).powi(2) + (rot / r.rot_scale).powi(2);
        let reward = -r.collision * f32::from(u8::from(collision))
            - r.ik_failure * f32::from(u8::from(!ik_ok))
            - r.ee_gap * r.gap_cap.map_or(gap, |cap| gap.min(cap))
            - r.action_change * (da[0] * da[0] + da[1] * da[1]);
        self.prev_action = [action[0], action[1]];

        // Metrics and termination.
        self.steps += 1;
        let m = &mut self.metrics;
        m.steps = self.steps;
        m.ik_failures += u32::from(!ik_ok);
        if reached {
            m.ik_failures_before_goal = m.ik_failures;
        }
        m.base_collisions += u32::from(collision);
        m.joint_speed_violations += u32::from(speed_violation);
        m.episode_return += f64::from(reward);
        m.completed |= success;
        let terminated = success;
        let truncated = !terminated
            && (m.ik_failures > self.failure_threshold
                || m.base_collisions > self.failure_threshold
                || self.steps >= self.step_limit);
        self.done = terminated || truncated;
        let info = StepInfo {
            ik_failure: !ik_ok,
            collision,
            subgoal: self.plan.goal_index(),
            success,
            joint_speed_violation: speed_violation,
            periods: 1,
        };
        if let Some(t) = &mut self.trace {
            t.push(TraceStep {
                base: self.base,
                desired: desired.translation.vector,
                achieved: self.achieved.translation.vector,
                joints: self.q,
                info,
            });
        }
        Ok(Step {
            obs: self.observation(),
            reward,
            terminated,
            truncated,
            info,
        })
    }
}

/// Steps `env` with actions from `act` until the episode ends.
pub fn run_episode(
    env: &mut MmEnv,
    seed: u64,
    mut act: impl FnMut(&MmEnv, &Observation) -> [f32; 2],
) -> mm_core::Result<EpisodeMetrics> {
    use mm_core::Env as _;
    let mut obs = env.reset(seed)?;
    loop {
        let a = act(env, &obs);
        let step = env.step(&a)?;
        if step.done() {
            return Ok(env.episode_metrics());
        }
        obs = step.obs;
    }
}

/// Records one episode driven by the oracle with bursts of uniform random
/// commands (a burst of 10 starts on 1 step in 30, drawn from a generator
/// seeded with `burst_seed`) on episode `seed`, so that recorded data hold
/// IK failures, collisions and recoveries, not only the oracle's smooth
/// motion: the data of the AES and world-model checks.
pub fn record_oracle_with_bursts(
    env: &mut MmEnv,
    seed: u64,
    burst_seed: u64,
) -> mm_core::Result<mm_core::Episode> {
    use mm_core::Env as _;
    use rand::{RngExt as _, SeedableRng as _};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(burst_seed);
    let mut episode = mm_core::Episode::start(env.reset(seed)?);
    let mut burst = 0;
    loop {
        if burst == 0 && rng.random::<f32>() < 1.0 / 30.0 {
            burst = 10;
        }
        let action = if burst > 0 {
            burst -= 1;
            [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)]
        } else {
            env.oracle_action()
        };
        let step = env.step(&action)?;
        let done = step.done();
        episode.push(action.to_vec(), step.reward, step.obs, step.info);
        episode.terminated = step.terminated;
        if done {
            return Ok(episode);
        }
    }
}
