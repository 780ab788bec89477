//! The scripted reference controller ("oracle").
//!
//! It uses the simulator's privileged state (goals, plan, obstacles), which no
//! learned policy sees, to prove that every scene is solvable and to give a
//! reference row in the results. Each step it:
//! 1. looks `LOOKAHEAD` steps ahead along the EE plan (a copy of the motion
//!    generator, with the door moving as it will);
//! 2. chooses a base pose from which the arm reaches both the current and the
//!    look-ahead desired pose, collision-free against the world as it will be,
//!    preferring poses close to the current one (kept while still valid);
//! 3. drives there along an A* path on the inflated occupancy grid with a
//!    pure-pursuit controller, replacing any command that would collide by the
//!    nearest one that does not.

use std::f64::consts::PI;

use mm_kinematics::{BasePose, wrap_angle};
use nalgebra::Isometry3;

use crate::env::MmEnv;
use crate::scene::{base_candidates, base_grid, footprint_rect, reachable_from};
use crate::world::World;

/// Steps of EE plan the oracle looks ahead.
const LOOKAHEAD: usize = 40;

/// The oracle's memory within an episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OracleState {
    target: Option<BasePose>,
    path: Vec<[f64; 2]>,
    path_target: Option<BasePose>,
    since_plan: u32,
}

fn unicycle(b: &BasePose, v: f64, w: f64, dt: f64) -> BasePose {
    let yaw = b.yaw + w * dt;
    let (x, y) = if w.abs() > 1e-9 {
        (
            b.x + v / w * (yaw.sin() - b.yaw.sin()),
            b.y - v / w * (yaw.cos() - b.yaw.cos()),
        )
    } else {
        (b.x + v * dt * b.yaw.cos(), b.y + v * dt * b.yaw.sin())
    };
    BasePose::new(x, y, wrap_angle(yaw))
}

impl MmEnv {
    /// The oracle's action for the current state (normalised, in `[-1, 1]^2`).
    pub fn oracle_action(&mut self) -> [f32; 2] {
        let fp = self.robot.model.footprint;
        let footprint = (fp.length, fp.width);
        let dt = f64::from(self.config.dt);
        let (vmax, wmax) = (
            f64::from(self.config.max_linear_speed),
            f64::from(self.config.max_angular_speed),
        );

        // 1. The plan ahead, with the door moving as it will.
        let mut plan = self.plan.clone();
        let mut future = World {
            statics: Vec::new(),
            ..self.scene.world.clone()
        };
        future.statics.clear();
        let mut ahead = Vec::with_capacity(LOOKAHEAD);
        let mut doors = Vec::with_capacity(LOOKAHEAD);
        for _ in 0..LOOKAHEAD {
            plan.advance(&self.scene.goals, &mut future);
            ahead.push(plan.desired());
            doors.push(future.door);
        }
        let now = self.plan.peek(&self.scene.goals, &self.scene.world);
        // The door after the next step (it moves after the base).
        let ahead_door = {
            let mut p = self.plan.clone();
            let mut w = World {
                statics: Vec::new(),
                ..self.scene.world.clone()
            };
            p.advance(&self.scene.goals, &mut w);
            w.door
        };
        let far = *ahead.last().unwrap_or(&now);
        let mut check_world = self.scene.world.clone();
        check_world.door = future.door;

        // 2. A base pose that serves both `now` and `far`, with a margin: the
        // arm must also reach them from 5 cm ahead of and behind that pose.
        let robust = |b: &BasePose, t: &Isometry3<f64>| {
            let (s, c) = b.yaw.sin_cos();
            [0.0, 0.05, -0.05].iter().all(|d| {
                reachable_from(
                    &self.robot,
                    &BasePose::new(b.x + d * c, b.y + d * s, b.yaw),
                    t,
                )
            })
        };
        let valid = |b: &BasePose, world: &World| {
            !world.collides(&footprint_rect(b, footprint).inflated(0.05))
                && robust(b, &now)
                && robust(b, &far)
        };
        let keep = self
            .oracle
            .target
            .filter(|t| valid(t, &check_world) && valid(t, &self.scene.world));
        let target = match keep {
            Some(t) => Some(t),
            None => {
                // The farthest look-ahead pose that some base pose reaches
                // together with the next one: the base gets ahead of the EE.
                let base = self.base;
                let mut found = None;
                for l in [LOOKAHEAD - 1, 29, 19, 11, 5, 0] {
                    let far_l = ahead.get(l).copied().unwrap_or(now);
                    let ok = |c: &BasePose| {
                        !check_world.collides(&footprint_rect(c, footprint).inflated(0.05))
                            && !self
                                .scene
                                .world
                                .collides(&footprint_rect(c, footprint).inflated(0.05))
                            && robust(c, &now)
                            && robust(c, &far_l)
                    };
                    let mut candidates: Vec<(f64, BasePose)> = base_candidates(&far_l)
                        .map(|c| {
                            (
                                (c.x - base.x).hypot(c.y - base.y)
                                    + 0.3 * wrap_angle(c.yaw - base.yaw).abs(),
                                c,
                            )
                        })
                        .collect();
                    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
                    if let Some((_, c)) = candidates.into_iter().take(120).find(|(_, c)| ok(c)) {
                        found = Some(c);
                        break;
                    }
                }
                found
            }
        };
        self.oracle.target = target;
        let Some(target) = target else {
            return [0.0, 0.0];
        };

        // 3. Drive to it.
        let base = self.base;
        let (dx, dy) = (target.x - base.x, target.y - base.y);
        let dist = dx.hypot(dy);
        let (v, w) = if dist < 0.02 && wrap_angle(target.yaw - base.yaw).abs() < 0.03 {
            (0.0, 0.0)
        } else if dist < 0.35 {
            // Final approach: steer onto the target pose, forwards or backwards.
            let along = dx * base.yaw.cos() + dy * base.yaw.sin();
            let lateral = -dx * base.yaw.sin() + dy * base.yaw.cos();
            let heading_err = wrap_angle(target.yaw - base.yaw);
            let v = (2.0 * along).clamp(-vmax, vmax);
            let w = (2.0 * heading_err + 3.0 * lateral * along.signum()).clamp(-wmax, wmax);
            (v, w)
        } else {
            let replan = self
                .oracle
                .path_target
                .is_none_or(|p| (p.x - target.x).hypot(p.y - target.y) > 0.15)
                || self.oracle.since_plan > 20;
            if replan {
                let grid = base_grid(&self.scene.world, 0.1, 0.5 * fp.width + 0.05);
                let mut grid = grid;
                grid.clear_disk([base.x, base.y], 0.3);
                grid.clear_disk([target.x, target.y], 0.3);
                self.oracle.path = grid
                    .path([base.x, base.y], [target.x, target.y])
                    .unwrap_or_else(|| vec![[base.x, base.y], [target.x, target.y]]);
                self.oracle.path_target = Some(target);
                self.oracle.since_plan = 0;
            }
            self.oracle.since_plan += 1;
            // Pure pursuit: the first path point at least 0.4 m away.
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

        // Local search over commands: never command a collision when another
        // command avoids it, and keep the next desired pose reachable when
        // some command does; among those, stay closest to the tracking command.
        let world = &self.scene.world;
        let mut next_world = World {
            statics: Vec::new(),
            ..world.clone()
        };
        next_world.door = ahead_door;
        // Each command is held for `HORIZON` steps against the plan ahead; the
        // rank is how many of those steps stay reachable and collision-free.
        const HORIZON: usize = 6;
        let mut best: Option<(usize, f64, f64, f64)> = None;
        let grid = [-1.0, -0.5, 0.0, 0.5, 1.0];
        let options = std::iter::once((v, w)).chain(
            grid.iter()
                .flat_map(|&a| grid.iter().map(move |&b| (a * vmax, b * wmax))),
        );
        for (cv, cw) in options {
            let next = unicycle(&base, cv, cw, dt);
            let fp_rect = footprint_rect(&next, footprint);
            if world.collides(&fp_rect)
                || next_world
                    .door
                    .is_some_and(|d| fp_rect.intersects(&d.panel()))
            {
                continue;
            }
            let mut b = base;
            let mut ok = 0;
            for (k, desired) in std::iter::once(&now)
                .chain(ahead.iter())
                .take(HORIZON)
                .enumerate()
            {
                b = unicycle(&b, cv, cw, dt);
                let rect = footprint_rect(&b, footprint);
                let door_hit = doors
                    .get(k)
                    .copied()
                    .flatten()
                    .is_some_and(|d| rect.inflated(0.03).intersects(&d.panel()));
                if door_hit
                    || world.collides_static(&rect)
                    || !reachable_from(&self.robot, &b, desired)
                {
                    break;
                }
                ok += 1;
            }
            let cost = ((cv - v) / vmax).powi(2) + ((cw - w) / wmax).powi(2);
            let rank = HORIZON - ok;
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
