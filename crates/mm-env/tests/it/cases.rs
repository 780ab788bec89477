//! Constructed cases: collisions, IK failures, door/pick/place events, bad input.

use std::f64::consts::FRAC_PI_2;

use mm_core::Env;
use mm_env::{
    ArmOnFailure, Door, EnvConfig, Goal, GoalKind, Layout, MmEnv, Obstacle, ObstacleKind, Rect,
    RotationGap, Scene, SceneConfig, SegmentWeights, TrainTask, World, gripper_down,
};
use mm_kinematics::BasePose;
use nalgebra::Vector3;

fn env() -> MmEnv {
    MmEnv::new(EnvConfig::default(), SceneConfig::default(), 1000).expect("valid config")
}

fn room() -> World {
    World {
        bounds: (0.0, 0.0, 10.0, 6.0),
        statics: vec![],
        door: None,
        movers: vec![],
    }
}

fn scene(world: World, start: BasePose, goals: Vec<Goal>) -> Scene {
    Scene {
        layout: Layout::CrossRoom,
        world,
        start,
        goals,
        object: None,
    }
}

#[test]
fn a_colliding_command_leaves_the_base_in_place_and_counts() {
    let mut world = room();
    // A wall 0.1 m in front of the base's front edge (at x = 2 + 0.495).
    world.statics.push(Obstacle {
        rect: Rect::from_bounds(2.6, 0.0, 2.8, 6.0),
        height: 2.5,
        kind: ObstacleKind::Wall,
    });
    let start = BasePose::new(2.0, 3.0, 0.0);
    let goal = Goal {
        pose: gripper_down(2.3, 3.3, 0.8, 0.0),
        kind: GoalKind::Pick,
    };
    let mut e = env();
    e.reset_to_scene(scene(world, start, vec![goal, goal]));
    let mut collisions = 0;
    for i in 0..10 {
        let s = e.step(&[1.0, 0.0]).expect("step");
        if s.info.collision {
            collisions += 1;
            assert_eq!(
                e.base().x.to_bits(),
                e.trace().last().map_or(e.base().x, |t| t.base.x).to_bits()
            );
        }
        assert!(
            e.base().x + 0.495 <= 2.6 + 1e-9,
            "step {i}: base entered the wall"
        );
    }
    // Two steps of 0.05 m fit before the wall; every later one collides.
    assert_eq!(collisions, 8);
    assert_eq!(e.episode_metrics().base_collisions, 8);
}

/// A base that never moves with its goal 3 m behind: the EE walks out of
/// reach.
fn walk_out_of_reach(config: EnvConfig) -> MmEnv {
    let start = BasePose::new(5.0, 3.0, 0.0);
    let goal = Goal {
        pose: gripper_down(2.0, 3.0, 0.8, 0.0),
        kind: GoalKind::Pick,
    };
    let mut e = MmEnv::new(config, SceneConfig::default(), 1000).expect("valid config");
    e.reset_to_scene(scene(room(), start, vec![goal]));
    e
}

#[test]
fn unreachable_desired_poses_count_ik_failures_and_keep_the_joints_when_holding() {
    let mut e = walk_out_of_reach(EnvConfig {
        arm_on_failure: ArmOnFailure::Hold,
        ..EnvConfig::default()
    });
    let mut failures = 0;
    for _ in 0..150 {
        let q = e.joints();
        let s = e.step(&[0.0, 0.0]).expect("step");
        if s.info.ik_failure {
            failures += 1;
            assert_eq!(q, e.joints(), "joints keep their values on a failure");
        }
    }
    assert!(failures > 50, "{failures}");
    assert_eq!(e.episode_metrics().ik_failures, failures);
}

#[test]
fn on_a_failure_the_arm_makes_a_bounded_best_effort_and_the_reward_is_its_gap() {
    let config = EnvConfig::default();
    assert_eq!(config.arm_on_failure, ArmOnFailure::BestEffort);
    let mut best = walk_out_of_reach(config.clone());
    let mut held = walk_out_of_reach(EnvConfig {
        arm_on_failure: ArmOnFailure::Hold,
        ..config.clone()
    });
    let limits = *best.robot().model.arm.limits();
    let mut failures = 0;
    let mut moved_on_failure = false;
    for i in 0..150 {
        let q = best.joints();
        let s = best.step(&[0.0, 0.0]).expect("step");
        let h = held.step(&[0.0, 0.0]).expect("step");
        assert_eq!(s.info.ik_failure, h.info.ik_failure, "step {i}");
        let gap =
            |e: &MmEnv| (e.desired().translation.vector - e.achieved().translation.vector).norm();
        if s.info.ik_failure {
            failures += 1;
            moved_on_failure |= q != best.joints();
            // Bounded by one control period of joint motion.
            let now = best.joints();
            for (j, (after, before)) in now.iter().zip(q.iter()).enumerate() {
                let dq = (after - before).abs();
                assert!(
                    dq <= limits.velocity[j] * f64::from(config.dt) + 1e-9,
                    "step {i}, joint {j} moved {dq}"
                );
            }
            assert!(
                gap(&best) <= gap(&held) + 1e-9,
                "step {i}: best effort is no worse"
            );
        }
        // N^2M^2's l2 reward on the achieved pose, nothing else (the base
        // stands still and the action never changes).
        let d = gap(&best);
        let q_gap = best.desired().rotation.inverse() * best.achieved().rotation;
        let rot = 1.0 - q_gap.quaternion().w.powi(2);
        let want = -0.5 * ((d / 0.1).powi(2) + (rot / 0.05).powi(2));
        assert!(
            (f64::from(s.reward) - want).abs() <= 1e-3 * want.abs().max(1.0),
            "step {i}: reward {} against {want}",
            s.reward
        );
    }
    assert!(failures > 50, "{failures}");
    assert!(moved_on_failure, "the arm reaches toward the plan");
}

#[test]
fn rotation_gaps_are_n2m2s_units_by_default() {
    let g = RotationGap::Quaternion;
    // N^2M^2's tolerance 0.05 is about 26 degrees.
    let angle = g.to_angle(0.05);
    assert!(
        (angle.to_degrees() - 25.84).abs() < 0.01,
        "{}",
        angle.to_degrees()
    );
    for theta in [0.0, 0.01, 0.3, 1.0, 2.5, std::f64::consts::PI] {
        assert!((g.to_angle(g.of_angle(theta)) - theta).abs() < 1e-9);
        assert_eq!(RotationGap::Angle.of_angle(theta), theta);
    }
    assert_eq!(EnvConfig::default().rotation_gap, g);
}

#[test]
fn a_chain_share_mixes_whole_chains_into_segment_training() {
    let with_share = |share: f32| EnvConfig {
        train_task: TrainTask::Segments,
        train_chain_share: share,
        ..EnvConfig::default()
    };
    let mut chain = MmEnv::new(EnvConfig::default(), SceneConfig::default(), 20).expect("valid");
    let mut all = MmEnv::training(with_share(1.0), SceneConfig::default()).expect("valid");
    let mut half = MmEnv::training(with_share(0.5), SceneConfig::default()).expect("valid");
    let mut chains = 0;
    for seed in 0..40 {
        chain.reset(seed).expect("reset");
        let whole = chain.scene().goals.clone();
        assert_eq!(
            all.reset(seed).expect("reset"),
            chain.reset(seed).expect("reset")
        );
        assert_eq!(all.scene().goals, whole, "seed {seed}");
        half.reset(seed).expect("reset");
        if half.scene().goals == whole {
            chains += 1;
        } else {
            assert_eq!(half.scene().goals.len(), 1, "seed {seed}");
        }
    }
    assert!(
        (8..=32).contains(&chains),
        "{chains} of 40 whole chains at share 0.5"
    );
    let bad = with_share(1.5).validate().expect_err("out of range");
    assert!(bad.to_string().contains("env.train_chain_share"), "{bad}");
}

#[test]
fn the_plan_lookahead_shows_the_poses_the_plan_will_ask_for() {
    let config = EnvConfig {
        plan_lookahead: vec![1, 4],
        ..EnvConfig::default()
    };
    assert_eq!(config.state_dim(), mm_env::STATE_DIM + 18);
    let mut e = MmEnv::new(config, SceneConfig::default(), 20).expect("valid");
    assert_eq!(e.spec().obs.state_dim, mm_env::STATE_DIM + 18);
    let next = 17..26;
    let mut states = vec![e.reset(3).expect("reset").state];
    // The base stands still, so the base frame is fixed and the pose 4
    // steps ahead is the next desired pose 3 steps later.
    for _ in 0..40 {
        states.push(e.step(&[0.0, 0.0]).expect("step").obs.state);
    }
    assert_eq!(e.goal_index(), 0, "still on the first goal");
    let mut moved = false;
    for t in 0..states.len() {
        let s = &states[t];
        assert_eq!(s.len(), mm_env::STATE_DIM + 18);
        assert_eq!(&s[41..50], &s[next.clone()], "step {t}: one step ahead");
        if t + 3 < states.len() {
            let later = &states[t + 3][next.clone()];
            for (a, b) in s[50..59].iter().zip(later) {
                assert!((a - b).abs() < 1e-5, "step {t}: {a} != {b}");
            }
            moved |= (s[50] - s[17]).abs() > 1e-3;
        }
    }
    assert!(moved, "the plan moves within 40 steps");
    let bad = EnvConfig {
        plan_lookahead: vec![0],
        ..EnvConfig::default()
    };
    let err = bad.validate().expect_err("0 steps ahead");
    assert!(err.to_string().contains("env.plan_lookahead"), "{err}");
    let text = serde_json::to_string(&EnvConfig::default()).expect("serialises");
    assert!(!text.contains("plan_lookahead"), "{text}");
}

#[test]
fn a_colliding_base_stays_when_blocked_and_moves_on_when_it_passes() {
    use mm_env::BaseOnCollision;
    // Full speed ahead from the start until the first collision.
    let drive = |mode: BaseOnCollision| {
        let config = EnvConfig {
            base_on_collision: mode,
            ..EnvConfig::default()
        };
        let mut e = MmEnv::new(config, SceneConfig::default(), 1000).expect("valid");
        e.reset(0).expect("reset");
        for t in 0..400 {
            let before = e.base();
            let step = e.step(&[1.0, 0.0]).expect("step");
            if step.info.collision {
                return (t, before, e.base(), e);
            }
            assert!(
                !step.done(),
                "{mode:?}: the episode ended before a collision"
            );
        }
        panic!("{mode:?}: no collision in 400 steps at full speed");
    };
    let (t_block, before_block, after_block, _) = drive(BaseOnCollision::Block);
    let (t_pass, before_pass, after_pass, mut passing) = drive(BaseOnCollision::Pass);
    // The same motion up to the first collision...
    assert_eq!((t_block, before_block), (t_pass, before_pass));
    // ...where the blocked base stays and the passing one overlaps the obstacle.
    assert_eq!(after_block, before_block);
    assert_ne!(after_pass, before_pass);
    let fp = mm_env::footprint_rect(&after_pass, passing.footprint());
    assert!(passing.scene().world.collides(&fp));
    // Driving on, the passing base keeps moving and every overlap is counted.
    let mut collisions = 1;
    for _ in 0..5 {
        let before = passing.base();
        let step = passing.step(&[1.0, 0.0]).expect("step");
        assert_ne!(passing.base(), before);
        collisions += u32::from(step.info.collision);
    }
    assert!(collisions >= 2, "{collisions}");
    let text = serde_json::to_string(&EnvConfig::default()).expect("serialises");
    assert!(!text.contains("base_on_collision"), "{text}");
    let pass: EnvConfig = serde_json::from_str(r#"{"base_on_collision": "pass"}"#).expect("parses");
    assert_eq!(pass.base_on_collision, BaseOnCollision::Pass);
}

#[test]
fn clearance_rays_measure_the_free_distance_around_the_footprint() {
    let config = EnvConfig {
        clearance_rays: 8,
        ..EnvConfig::default()
    };
    assert_eq!(config.state_dim(), mm_env::STATE_DIM + 8);
    let mut e = MmEnv::new(config.clone(), SceneConfig::default(), 20).expect("valid");
    assert_eq!(e.spec().obs.state_dim, mm_env::STATE_DIM + 8);
    let range = 0.5 * config.map_side as f64 * f64::from(config.map_resolution);
    for seed in 0..5 {
        let obs = e.reset(seed).expect("reset");
        let rays = &obs.state[mm_env::STATE_DIM..];
        assert!(rays.iter().all(|v| (0.0..=1.0).contains(v)), "{rays:?}");
        // Each ray against the world's own range finder, from the footprint's edge.
        let base = e.base();
        let (l, w) = e.footprint();
        for (i, &v) in rays.iter().enumerate() {
            let a = std::f64::consts::TAU * i as f64 / 8.0;
            let support = (0.5 * l / a.cos().abs()).min(0.5 * w / a.sin().abs());
            let (s, c) = (base.yaw + a).sin_cos();
            let hit = e
                .scene()
                .world
                .ray_distance([base.x, base.y], [c, s], support + range);
            let want = ((hit - support) / range).clamp(0.0, 1.0) as f32;
            assert!(
                (v - want).abs() < 1e-6,
                "seed {seed} ray {i}: {v} != {want}"
            );
        }
        // The scene is a room: some ray sees a wall or an obstacle.
        assert!(rays.iter().any(|&v| v < 1.0), "seed {seed}: {rays:?}");
    }
    let bad = EnvConfig {
        clearance_rays: 361,
        ..EnvConfig::default()
    };
    let err = bad.validate().expect_err("too many rays");
    assert!(err.to_string().contains("env.clearance_rays"), "{err}");
    let text = serde_json::to_string(&EnvConfig::default()).expect("serialises");
    assert!(!text.contains("clearance_rays"), "{text}");
}

#[test]
fn segment_weights_draw_the_kinds_of_goal_in_proportion() {
    let with = |w: SegmentWeights| EnvConfig {
        train_task: TrainTask::Segments,
        train_segment_weights: w,
        ..EnvConfig::default()
    };
    let places_only = SegmentWeights {
        pick: 0.0,
        door_grasp: 0.0,
        door_open: 0.0,
        place: 1.0,
    };
    let mut only = MmEnv::training(with(places_only), SceneConfig::default()).expect("valid");
    let heavy = SegmentWeights {
        place: 5.0,
        ..SegmentWeights::default()
    };
    let mut weighted = MmEnv::training(with(heavy), SceneConfig::default()).expect("valid");
    let mut uniform =
        MmEnv::training(with(SegmentWeights::default()), SceneConfig::default()).expect("valid");
    let (mut places, mut uniform_places) = (0, 0);
    for seed in 0..80 {
        only.reset(seed).expect("reset");
        // A place segment starts holding the object (the chain's earlier
        // goals were reached) unless no base holds the door's open pose,
        // in which case the episode is the chain's first goal alone.
        let kind = only.scene().goals[0].kind;
        assert!(
            kind == GoalKind::Place || kind == GoalKind::Pick,
            "seed {seed}: {kind:?}"
        );
        weighted.reset(seed).expect("reset");
        places += usize::from(weighted.scene().goals[0].kind == GoalKind::Place);
        uniform.reset(seed).expect("reset");
        uniform_places += usize::from(uniform.scene().goals[0].kind == GoalKind::Place);
    }
    // Weight 5 of 8: about 50 of 80; uniform: about 20 of 80.
    assert!((38..=62).contains(&places), "{places} of 80 place segments");
    assert!(
        (8..=32).contains(&uniform_places),
        "{uniform_places} of 80 uniform"
    );
    // Uniform weights are the default: not written, so older configs keep
    // their hash.
    let text = serde_json::to_string(&EnvConfig::default()).expect("serialises");
    assert!(!text.contains("train_segment_weights"), "{text}");
    let zero = SegmentWeights {
        pick: 0.0,
        door_grasp: 0.0,
        door_open: 0.0,
        place: 0.0,
    };
    let bad = with(zero).validate().expect_err("no positive weight");
    assert!(
        bad.to_string().contains("env.train_segment_weights"),
        "{bad}"
    );
    let negative = SegmentWeights {
        pick: -1.0,
        ..SegmentWeights::default()
    };
    let bad = with(negative).validate().expect_err("negative");
    assert!(
        bad.to_string().contains("env.train_segment_weights.pick"),
        "{bad}"
    );
}

#[test]
fn segment_training_episodes_are_one_goal_of_the_chain() {
    let config = EnvConfig {
        train_task: TrainTask::Segments,
        ..EnvConfig::default()
    };
    let mut e = MmEnv::training(config, SceneConfig::default()).expect("valid config");
    assert_eq!(e.task_kind(), TrainTask::Segments);
    let mut chain = MmEnv::new(EnvConfig::default(), SceneConfig::default(), 20).expect("valid");
    let mut kinds = std::collections::BTreeSet::new();
    for seed in 0..40 {
        e.reset(seed).expect("reset");
        chain.reset(seed).expect("reset");
        let goal = e.scene().goals.as_slice();
        assert_eq!(goal.len(), 1, "seed {seed}");
        let k = chain
            .scene()
            .goals
            .iter()
            .position(|g| g == &goal[0])
            .expect("a goal of the chain");
        kinds.insert(k);
        assert_eq!(e.episode_metrics().goals, 1);
        if k > 0 {
            // The arm holds the previous goal from a collision-free base.
            let previous = chain.scene().goals[k - 1].pose;
            let gap = (e.achieved().translation.vector - previous.translation.vector).norm();
            assert!(
                gap < 1e-6,
                "seed {seed}: starts {gap} m from the previous goal"
            );
            assert_eq!(
                e.task().holding,
                chain.scene().goals[..k]
                    .iter()
                    .any(|g| g.kind == GoalKind::Pick)
            );
        }
    }
    assert!(
        kinds.len() >= 3,
        "every goal of the chain is trained: {kinds:?}"
    );
}

#[test]
fn the_failures_carried_into_the_last_phase_are_counted() {
    // The oracle with random bursts makes IK failures in every phase; the
    // count carried into the last pursued goal must be what the trace
    // shows up to the step that reached the goal before it.
    let mut e = env();
    e.record_trace(true);
    let mut carried_some = false;
    for seed in 0..12 {
        mm_env::record_oracle_with_bursts(&mut e, seed, 100 + seed).expect("episode");
        let m = e.episode_metrics();
        let trace = e.trace();
        let last_change = (0..trace.len()).rev().find(|&i| {
            let before = if i == 0 { 0 } else { trace[i - 1].info.subgoal };
            trace[i].info.subgoal != before
        });
        let expected = last_change.map_or(0, |i| {
            trace[..=i].iter().filter(|t| t.info.ik_failure).count() as u32
        });
        assert_eq!(m.ik_failures_before_goal, expected, "seed {seed}");
        assert!(m.ik_failures_before_goal <= m.ik_failures);
        carried_some |= expected > 0;
        if carried_some && seed >= 2 {
            break;
        }
    }
    assert!(
        carried_some,
        "some episode carried failures into a later goal"
    );
}

#[test]
fn pick_and_place_change_state_exactly_at_their_goals() {
    // Both goals within reach of a base that does not move.
    let start = BasePose::new(5.0, 3.0, 0.0);
    let pick = Goal {
        pose: gripper_down(5.85, 3.1, 0.7, 0.3),
        kind: GoalKind::Pick,
    };
    let place = Goal {
        pose: gripper_down(5.8, 2.8, 0.75, -0.2),
        kind: GoalKind::Place,
    };
    let mut e = env();
    e.reset_to_scene(scene(room(), start, vec![pick, place]));
    let mut goal_before = e.goal_index();
    let mut done = false;
    for _ in 0..400 {
        let s = e.step(&[0.0, 0.0]).expect("step");
        let g = e.goal_index();
        let task = e.task();
        assert_eq!(
            task.holding,
            g == 1,
            "holding exactly between pick and place"
        );
        assert_eq!(task.placed, g == 2);
        if g != goal_before {
            let reached = if g == 1 { pick } else { place };
            let gap = (e.achieved().translation.vector - reached.pose.translation.vector).norm();
            assert!(gap <= 0.025, "goal changed with a {gap} m gap");
            goal_before = g;
        }
        if s.done() {
            assert!(s.terminated && s.info.success);
            done = true;
            break;
        }
    }
    assert!(done, "the task completes");
    assert!(e.episode_metrics().completed);
    assert_eq!(e.episode_metrics().ik_failures, 0);
}

#[test]
fn the_door_turns_only_between_grasp_and_open() {
    let mut world = room();
    world.statics.push(Obstacle {
        rect: Rect::from_bounds(6.95, 0.0, 7.05, 2.5),
        height: 2.5,
        kind: ObstacleKind::Wall,
    });
    world.statics.push(Obstacle {
        rect: Rect::from_bounds(6.95, 3.5, 7.05, 6.0),
        height: 2.5,
        kind: ObstacleKind::Wall,
    });
    let door = Door {
        hinge: [6.92, 2.5],
        closed_yaw: FRAC_PI_2,
        open_sign: 1.0,
        width: 1.0,
        thickness: 0.04,
        height: 2.0,
        angle: 0.0,
        open_angle: 0.5,
        handle_radius: 0.85,
        handle_offset: 0.07,
        handle_height: 1.0,
    };
    world.door = Some(door);
    let start = BasePose::new(5.95, 3.35, 0.0);
    let goals = vec![
        Goal {
            pose: door.handle_pose(0.0),
            kind: GoalKind::DoorGrasp,
        },
        Goal {
            pose: door.handle_pose(door.open_angle),
            kind: GoalKind::DoorOpen,
        },
    ];
    let mut e = env();
    e.reset_to_scene(scene(world, start, goals));
    let mut grasped_at = None;
    for i in 0..600 {
        let s = e.step(&[0.0, 0.0]).expect("step");
        let angle = e.scene().world.door.expect("door").angle;
        match e.goal_index() {
            0 => assert_eq!(angle, 0.0, "step {i}: the door moved before the grasp"),
            1 => {
                grasped_at.get_or_insert(i);
                assert!(e.task().on_handle);
                // The door follows the handle on its arc.
                let d = (e.desired().translation.vector
                    - door.handle_pose(angle).translation.vector)
                    .norm();
                assert!(d < 1e-9);
            }
            _ => {
                assert!(!e.task().on_handle);
                assert_eq!(angle, door.open_angle);
            }
        }
        if s.done() {
            break;
        }
    }
    assert!(grasped_at.is_some(), "the handle is grasped");
    let _ = Vector3::<f64>::zeros();
}

#[test]
fn non_finite_actions_are_rejected_without_touching_the_state() {
    let mut e = env();
    e.reset(3).expect("reset");
    e.step(&[0.2, 0.1]).expect("step");
    let (base, q, m) = (e.base(), e.joints(), e.episode_metrics());
    for bad in [[f32::NAN, 0.0], [0.0, f32::INFINITY], [1.5, 0.0]] {
        let err = e.step(&bad).expect_err("rejected");
        assert!(err.to_string().contains("invalid action"), "{err}");
    }
    assert!(e.step(&[0.0]).is_err());
    assert_eq!((base, q, m), (e.base(), e.joints(), e.episode_metrics()));
    e.step(&[0.0, 0.0]).expect("still usable");
}

#[test]
fn the_state_layout_tiles_the_state_and_names_its_parts() {
    let mut next = 0;
    for (name, r) in mm_env::STATE_LAYOUT {
        assert_eq!(r.start, next, "{name} does not follow its predecessor");
        next = r.end;
    }
    assert_eq!(next, mm_env::STATE_DIM);
    let part = |name: &str| {
        mm_env::STATE_LAYOUT
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, r)| r.clone())
            .expect("a part of that name")
    };
    let mut e = env();
    e.reset(3).expect("reset");
    let obs = e.step(&[0.25, -0.5]).expect("step").obs;
    assert_eq!(obs.state[part("previous action")], [0.25, -0.5]);
    assert!(
        obs.state[part("joint angles")]
            .iter()
            .all(|v| (-1.0..=1.0).contains(v))
    );
}

#[test]
fn malformed_configs_name_the_key() {
    let bad = EnvConfig {
        dt: -0.1,
        ..EnvConfig::default()
    };
    let err = MmEnv::new(bad, SceneConfig::default(), 20).expect_err("rejected");
    assert!(err.to_string().starts_with("`env.dt`:"), "{err}");
    let bad = SceneConfig {
        dynamic_speed: f32::NAN,
        ..SceneConfig::default()
    };
    let err = MmEnv::new(EnvConfig::default(), bad, 20).expect_err("rejected");
    assert!(
        err.to_string().starts_with("`scene.dynamic_speed`:"),
        "{err}"
    );
}

#[test]
fn each_layouts_goal_names_match_its_scenes() {
    for layout in [
        Layout::CrossRoom,
        Layout::Warehouse,
        Layout::HomeScene,
        Layout::DynamicScene,
    ] {
        assert_eq!(Layout::from_name(layout.name()), Some(layout));
        let scene_config = SceneConfig {
            layout,
            ..SceneConfig::default()
        };
        let mut e = MmEnv::new(EnvConfig::default(), scene_config, 20).expect("valid");
        e.reset(3).expect("reset");
        assert_eq!(
            e.scene().goals.len(),
            layout.goal_names().len(),
            "{layout:?}"
        );
    }
    assert_eq!(Layout::from_name("kitchen"), None);
}

#[test]
fn a_random_share_trains_on_n2m2s_random_goals_in_the_episodes_scene() {
    let with_share = |share: f32| EnvConfig {
        train_task: TrainTask::Segments,
        train_random_share: share,
        ..EnvConfig::default()
    };
    let robot = mm_kinematics::MobileManipulator::default();
    let mut chain = MmEnv::new(EnvConfig::default(), SceneConfig::default(), 20).expect("valid");
    let mut all = MmEnv::training(with_share(1.0), SceneConfig::default()).expect("valid");
    let mut again = MmEnv::training(with_share(1.0), SceneConfig::default()).expect("valid");
    let mut half = MmEnv::training(with_share(0.5), SceneConfig::default()).expect("valid");
    let mut segments = MmEnv::training(with_share(0.0), SceneConfig::default()).expect("valid");
    let [lo, hi] = mm_env::DEFAULT_RANDOM_HEIGHTS.map(f64::from);
    let (mut random, mut tilted) = (0, 0);
    for seed in 0..40 {
        chain.reset(seed).expect("reset");
        let first = all.reset(seed).expect("reset");
        assert_eq!(again.reset(seed).expect("reset"), first, "seed {seed}");
        let s = all.scene();
        assert_eq!(s.goals.len(), 1, "seed {seed}");
        let goal = s.goals[0];
        assert_eq!(goal.kind, GoalKind::Reach, "seed {seed}");
        assert_eq!(again.scene().goals, s.goals);
        // At the chain's start, the door closed, the goal feasible.
        assert_eq!(s.start, chain.scene().start);
        assert!(s.world.door.is_none_or(|d| d.angle == 0.0));
        let z = goal.pose.translation.vector.z;
        assert!((lo..=hi).contains(&z), "seed {seed}: height {z}");
        assert!(mm_env::feasible_base(&s.world, &robot, &goal.pose).is_some());
        // Orientations uniform: most gripper axes are neither down nor level.
        let axis = goal.pose.rotation * Vector3::z();
        tilted += usize::from(axis.z.abs() > 0.2 && axis.z.abs() < 0.98);
        // An episode runs on it.
        for _ in 0..5 {
            all.step(&[0.5, 0.0]).expect("step");
        }
        half.reset(seed).expect("reset");
        segments.reset(seed).expect("reset");
        if half.scene().goals[0].kind == GoalKind::Reach {
            random += 1;
        } else {
            assert_eq!(half.scene().goals, segments.scene().goals, "seed {seed}");
        }
    }
    assert!(
        (8..=32).contains(&random),
        "{random} of 40 random at share 0.5"
    );
    assert!(tilted >= 20, "{tilted} of 40 goals tilted");
    let bad = with_share(1.5).validate().expect_err("out of range");
    assert!(bad.to_string().contains("env.train_random_share"), "{bad}");
    let upside_down = EnvConfig {
        train_random_heights: [1.0, 0.5],
        ..with_share(0.5)
    };
    let bad = upside_down.validate().expect_err("inverted range");
    assert!(
        bad.to_string().contains("env.train_random_heights"),
        "{bad}"
    );
}
