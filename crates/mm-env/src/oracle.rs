//! The scripted reference controller ("oracle").
//!
//! It uses the simulator's privileged state (goals, plan, obstacles), which no
//! learned policy sees, to prove that the scenes are solvable and to give a
//! reference row in the results.
//!
//! Every `REPLAN` steps (and whenever the EE moves on to a new goal) it
//! simulates the EE plan `HORIZON` steps ahead (goals taken as reached on
//! arrival, the door moving with the handle), collects for every `LAYER`-th
//! future step the collision-free base poses from which the arm reaches that
//! step's desired pose, and picks one pose per layer by dynamic programming:
//! consecutive poses must be drivable in `LAYER` steps (soft limits on
//! distance, turn and sideways motion). It then drives towards the scheduled
//! pose a few steps ahead (A* on the inflated grid plus pure pursuit when far),
//! choosing each command by a short search that keeps the next desired poses
//! reachable and never collides when some command avoids it.

use std::f64::consts::PI;

use mm_kinematics::{BasePose, wrap_angle};
use nalgebra::Isometry3;

use crate::env::{MmEnv, unicycle};
use crate::geom::Rect;
use crate::scene::{base_candidates, base_grid, footprint_rect, reachable_from};
use crate::world::{Door, World};

/// Steps of EE plan simulated ahead.
const HORIZON: usize = 300;
/// Steps between scheduled base poses.
const LAYER: usize = 10;
/// Steps between schedules.
const REPLAN: u32 = 20;
/// Feasible base poses kept per layer.
const PER_LAYER: usize = 400;
/// Steps over which each candidate command is held in the command search.
const COMMAND_HORIZON: usize = 6;
/// How far ahead (steps) the tracked scheduled pose is.
const TARGET_AHEAD: u32 = 12;

/// The oracle's memory within an episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OracleState {
    /// Scheduled base poses by env step.
    schedule: Vec<(u32, BasePose)>,
    planned_at: Option<(u32, usize)>,
    path: Vec<[f64; 2]>,
    path_target: Option<BasePose>,
    since_path: u32,
    /// The base's planning grid and the door angle it was built with.
    grid: Option<(crate::astar::Grid, f64)>,
}

/// Cost of driving from `a` to `b` in `layers` layers of `LAYER` steps.
fn transition_cost(a: &BasePose, b: &BasePose, layers: f64, vmax: f64, wmax: f64, dt: f64) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let dist = dx.hypot(dy);
    let turn = wrap_angle(b.yaw - a.yaw).abs();
    let lateral = (-dx * a.yaw.sin() + dy * a.yaw.cos()).abs();
    let budget = layers * LAYER as f64 * dt;
    let over = (dist - 0.8 * vmax * budget).max(0.0) + (turn - 0.8 * wmax * budget).max(0.0);
    dist + 0.3 * turn + 0.5 * lateral + 20.0 * over
}

impl MmEnv {
    /// The base's planning grid for `world`: 0.1 m cells, obstacles grown by
    /// half the footprint's width plus 5 cm.
    fn planning_grid(&self, world: &World) -> crate::astar::Grid {
        base_grid(world, 0.1, 0.5 * self.footprint().1 + 0.05)
    }

    /// Whether the arm reaches `target` from `base` and from 5 cm ahead of and
    /// behind it (a margin against tracking error).
    fn reachable_with_margin(&self, base: &BasePose, target: &Isometry3<f64>) -> bool {
        let (s, c) = base.yaw.sin_cos();
        [0.0, 0.05, -0.05].iter().all(|d| {
            reachable_from(
                &self.robot,
                &BasePose::new(base.x + d * c, base.y + d * s, base.yaw),
                target,
            )
        })
    }

    /// The EE plan ahead: `(desired pose, door)` for each of the next `HORIZON` steps.
    fn simulate_plan(&self) -> Vec<(Isometry3<f64>, Option<Door>)> {
        let mut plan = self.plan.clone();
        let mut world = self.scene.world.clone();
        world.movers.clear();
        let goals = &self.scene.goals;
        let mut out = Vec::with_capacity(HORIZON);
        for _ in 0..HORIZON {
            plan.advance(goals, &mut world);
            out.push((plan.desired(), world.door));
            if plan.goal_index() >= goals.len() {
                break;
            }
            if plan.at_goal(goals, &world) && !plan.next_goal(goals, &world) {
                break;
            }
        }
        out
    }

    fn make_schedule(&mut self) {
        let footprint = self.footprint();
        let dt = f64::from(self.config.dt);
        let (vmax, wmax) = (
            f64::from(self.config.max_linear_speed),
            f64::from(self.config.max_angular_speed),
        );
        let future = self.simulate_plan();
        let mut statics = self.scene.world.clone();
        statics.movers.clear();
        // Layers of feasible poses.
        let mut layers: Vec<(u32, Vec<BasePose>)> = Vec::new();
        for k in (LAYER - 1..future.len()).step_by(LAYER) {
            let (desired, door) = &future[k];
            let mut world = statics.clone();
            world.door = *door;
            // Each pose must also serve the previous layer's desired pose, so
            // that the arm keeps reaching while the base moves between them.
            let previous = &future[k.saturating_sub(LAYER)].0;
            let poses: Vec<BasePose> = base_candidates(desired)
                .filter(|c| {
                    !world.collides(&footprint_rect(c, footprint).inflated(0.05))
                        && self.reachable_with_margin(c, desired)
                        && reachable_from(&self.robot, c, previous)
                })
                .take(PER_LAYER)
                .collect();
            if !poses.is_empty() {
                layers.push((self.steps + k as u32 + 1, poses));
            }
        }
        // Poses that are close as the crow flies but far around a wall cost
        // their detour.
        let mut grid = self.planning_grid(&statics);
        grid.clear_disk([self.base.x, self.base.y], 0.3);
        let field = grid.distance_field([self.base.x, self.base.y]);
        let detour = |c: &BasePose| {
            let (r, col) = grid.cell([c.x, c.y]);
            let geo = field[r * grid.width + col];
            let straight = (c.x - self.base.x).hypot(c.y - self.base.y);
            if geo.is_finite() {
                (geo - straight).max(0.0)
            } else {
                10.0
            }
        };
        // Dynamic programming from the current pose.
        let mut prev: Vec<(BasePose, f64, usize)> = vec![(self.base, 0.0, usize::MAX)];
        let mut prev_step = self.steps;
        let mut back: Vec<Vec<(BasePose, usize)>> = Vec::new();
        for (step, poses) in &layers {
            let span = f64::from(step - prev_step) / LAYER as f64;
            let layer: Vec<(BasePose, f64, usize)> = poses
                .iter()
                .map(|c| {
                    let (best, cost) = prev
                        .iter()
                        .enumerate()
                        .map(|(i, (p, acc, _))| {
                            (i, acc + transition_cost(p, c, span, vmax, wmax, dt))
                        })
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .unwrap_or((usize::MAX, 0.0));
                    (*c, cost + 2.0 * detour(c), best)
                })
                .collect();
            back.push(layer.iter().map(|(p, _, i)| (*p, *i)).collect());
            prev = layer;
            prev_step = *step;
        }
        let mut schedule = Vec::with_capacity(layers.len());
        if let Some((mut i, _)) = prev
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.1.total_cmp(&b.1.1))
        {
            for (l, layer) in back.iter().enumerate().rev() {
                let (pose, parent) = layer[i];
                schedule.push((layers[l].0, pose));
                i = parent;
            }
        }
        schedule.reverse();
        self.oracle.schedule = schedule;
        self.oracle.planned_at = Some((self.steps, self.plan.goal_index()));
    }

    /// The oracle's action for the current state (normalised, in `[-1, 1]^2`).
    pub fn oracle_action(&mut self) -> [f32; 2] {
        let footprint = self.footprint();
        let dt = f64::from(self.config.dt);
        let (vmax, wmax) = (
            f64::from(self.config.max_linear_speed),
            f64::from(self.config.max_angular_speed),
        );
        let stale = self
            .oracle
            .planned_at
            .is_none_or(|(at, goal)| self.steps >= at + REPLAN || goal != self.plan.goal_index());
        if stale {
            self.make_schedule();
        }
        let base = self.base;
        // The scheduled pose a few steps ahead.
        let Some(&(_, target)) = self
            .oracle
            .schedule
            .iter()
            .find(|(s, _)| *s >= self.steps + TARGET_AHEAD)
            .or(self.oracle.schedule.last())
        else {
            return [0.0, 0.0];
        };

        // Tracking command towards the target: straight at it when it is near
        // and in sight, else along an A* path on the inflated grid.
        let door_angle = self.scene.world.door.map_or(0.0, |d| d.angle);
        if self
            .oracle
            .grid
            .as_ref()
            .is_none_or(|(_, a)| (a - door_angle).abs() > 0.05)
        {
            self.oracle.grid = Some((self.planning_grid(&self.scene.world), door_angle));
        }
        let (dx, dy) = (target.x - base.x, target.y - base.y);
        let dist = dx.hypot(dy);
        let in_sight = self.oracle.grid.as_ref().is_some_and(|(g, _)| {
            let mut g = g.clone();
            g.clear_disk([base.x, base.y], 0.3);
            g.line_of_sight([base.x, base.y], [target.x, target.y])
        });
        let (v, w) = if dist < 0.35 && in_sight {
            let along = dx * base.yaw.cos() + dy * base.yaw.sin();
            let lateral = -dx * base.yaw.sin() + dy * base.yaw.cos();
            if lateral.abs() > 0.04 && lateral.abs() > along.abs() {
                // Mostly sideways: turn towards the target's position (or away
                // from it, to back in), whichever is the smaller turn, and go.
                let bearing = dy.atan2(dx);
                let fwd = wrap_angle(bearing - base.yaw);
                let back = wrap_angle(bearing + PI - base.yaw);
                let (err, sign) = if fwd.abs() <= back.abs() {
                    (fwd, 1.0)
                } else {
                    (back, -1.0)
                };
                let v = sign * (2.0 * dist).min(vmax) * err.cos().max(0.0).powi(4);
                (v, (3.0 * err).clamp(-wmax, wmax))
            } else {
                let heading_err = wrap_angle(target.yaw - base.yaw);
                (
                    (2.0 * along).clamp(-vmax, vmax),
                    (2.0 * heading_err + 3.0 * lateral * along.signum()).clamp(-wmax, wmax),
                )
            }
        } else {
            let replan = self
                .oracle
                .path_target
                .is_none_or(|p| (p.x - target.x).hypot(p.y - target.y) > 0.15)
                || self.oracle.since_path > 20;
            if replan {
                let mut grid = self
                    .oracle
                    .grid
                    .as_ref()
                    .map(|(g, _)| g.clone())
                    .unwrap_or_else(|| self.planning_grid(&self.scene.world));
                grid.clear_disk([base.x, base.y], 0.3);
                grid.clear_disk([target.x, target.y], 0.3);
                self.oracle.path = grid
                    .path([base.x, base.y], [target.x, target.y])
                    .unwrap_or_else(|| vec![[base.x, base.y], [target.x, target.y]]);
                self.oracle.path_target = Some(target);
                self.oracle.since_path = 0;
            }
            self.oracle.since_path += 1;
            let point = self
                .oracle
                .path
                .iter()
                .find(|p| (p[0] - base.x).hypot(p[1] - base.y) >= 0.4)
                .copied()
                .unwrap_or([target.x, target.y]);
            let heading = (point[1] - base.y).atan2(point[0] - base.x);
            let mut err = wrap_angle(heading - base.yaw);
            let backwards = err.abs() > 0.75 * PI && dist < 1.5;
            if backwards {
                err = wrap_angle(err + PI);
            }
            let w = (2.5 * err).clamp(-wmax, wmax);
            let speed = vmax * err.cos().max(0.0).powi(2) * (dist / 0.5).min(1.0);
            (if backwards { -speed } else { speed }, w)
        };

        // Command search: hold each command for a few steps against the plan
        // ahead; rank by how many of them stay reachable and collision-free
        // (the door included), then by closeness to the tracking command.
        let mut plan = self.plan.clone();
        // The plan only needs the door: no copy of the obstacles per step.
        let now_world = &self.scene.world;
        let mut future = World {
            bounds: now_world.bounds,
            statics: Vec::new(),
            door: now_world.door,
            movers: Vec::new(),
        };
        let mut ahead = Vec::with_capacity(COMMAND_HORIZON);
        for _ in 0..COMMAND_HORIZON {
            plan.advance(&self.scene.goals, &mut future);
            ahead.push((plan.desired(), future.door));
        }
        let world = &self.scene.world;
        let grid = [-1.0, -0.5, 0.0, 0.5, 1.0];
        let options = std::iter::once((v, w)).chain(
            grid.iter()
                .flat_map(|&a| grid.iter().map(move |&b| (a * vmax, b * wmax))),
        );
        let mut best: Option<(usize, f64, f64, f64)> = None;
        for (cv, cw) in options {
            // Movers move before the base: predict them at constant velocity.
            let mover_hit = |rect: &Rect, k: f64, margin: f64| {
                world.movers.iter().any(|m| {
                    let mut r = m.rect.inflated(margin);
                    r.cx += m.velocity[0] * dt * k;
                    r.cy += m.velocity[1] * dt * k;
                    rect.intersects(&r)
                })
            };
            let next = unicycle(&base, cv, cw, dt);
            let rect = footprint_rect(&next, footprint);
            if world.collides_static(&rect)
                || mover_hit(&rect, 1.0, 0.0)
                || ahead[0].1.is_some_and(|d| rect.intersects(&d.panel()))
            {
                continue;
            }
            let mut b = base;
            let mut ok = 0;
            for (k, (desired, door)) in ahead.iter().enumerate() {
                b = unicycle(&b, cv, cw, dt);
                let rect = footprint_rect(&b, footprint);
                let door_hit = door.is_some_and(|d| rect.inflated(0.03).intersects(&d.panel()));
                if door_hit
                    || world.collides_static(&rect)
                    || mover_hit(&rect, k as f64 + 1.0, 0.05)
                    || !reachable_from(&self.robot, &b, desired)
                {
                    break;
                }
                ok += 1;
            }
            let cost = ((cv - v) / vmax).powi(2) + ((cw - w) / wmax).powi(2);
            let rank = COMMAND_HORIZON - ok;
            if best.is_none_or(|(r, c, _, _)| (rank, cost) < (r, c)) {
                best = Some((rank, cost, cv, cw));
            }
        }
        let (v, w) = best.map_or((0.0, 0.0), |(_, _, v, w)| (v, w));
        [
            (v / vmax).clamp(-1.0, 1.0) as f32,
            (w / wmax).clamp(-1.0, 1.0) as f32,
        ]
    }
}
