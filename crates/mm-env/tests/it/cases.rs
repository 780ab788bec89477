//! Constructed cases: collisions, IK failures, door/pick/place events, bad input.

use std::f64::consts::FRAC_PI_2;

use mm_core::Env;
use mm_env::{
    Door, EnvConfig, Goal, GoalKind, Layout, MmEnv, Obstacle, ObstacleKind, Rect, Scene,
    SceneConfig, World, gripper_down,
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

#[test]
fn unreachable_desired_poses_count_ik_failures_and_keep_the_joints() {
    // The goal is 3 m behind a base that never moves: the EE walks out of reach.
    let start = BasePose::new(5.0, 3.0, 0.0);
    let goal = Goal {
        pose: gripper_down(2.0, 3.0, 0.8, 0.0),
        kind: GoalKind::Pick,
    };
    let mut e = env();
    e.reset_to_scene(scene(room(), start, vec![goal]));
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
