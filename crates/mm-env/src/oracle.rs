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
//! step's desired pose (facing it or with the arm to the side), and picks one
//! pose per layer by dynamic programming: consecutive poses must be drivable
//! in the time between them (a turn-drive-turn bound; steep penalty beyond),
//! poses far around a wall pay their detour. The schedule gives the long-range
//! intent; the command comes from a beam search over piecewise-constant
//! commands (`BEAM_LEVELS` x `PRIMITIVE` steps) against the simulated EE plan:
//! static obstacles and the door are hard constraints, every step whose
//! desired pose the arm cannot reach and every predicted contact with a mover
//! costs, and sequences are ranked by that cost plus the distance to the
//! schedule's pose at their end. A pure-pursuit command along an A* path to
//! the scheduled pose is one of the first moves it considers.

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
const PER_LAYER: usize = 600;
/// Steps each command is held for in the command search.
const PRIMITIVE: usize = 4;
/// Steps a searched command is kept before the next search.
const COMMAND_HOLD: u32 = 2;
/// Depth of the command search in primitives.
const BEAM_LEVELS: usize = 8;
/// Sequences kept per level of the command search.
const BEAM_WIDTH: usize = 24;
/// Cost of a step whose desired pose the arm cannot reach.
const UNREACHABLE: f64 = 10.0;
/// Cost of a contact with a mover (it counts as a base collision).
const CONTACT: f64 = 15.0;
/// Layers scheduled at least, holding the last desired pose.
const HOLD_LAYERS: usize = 6;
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
    /// The command chosen by the last search, the step it was chosen at and
    /// the goal index then.
    command: Option<(u32, usize, (f64, f64))>,
}

/// Time a unicycle needs to go from `a` to `b` by turning on the spot,
/// driving straight (forwards or backwards) and turning again: an upper bound
/// on the fastest manoeuvre, which is what makes a schedule drivable.
fn turn_drive_turn(a: &BasePose, b: &BasePose, vmax: f64, wmax: f64) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let dist = (dx * dx + dy * dy).sqrt();
    if dist < 0.02 {
        return wrap_angle(b.yaw - a.yaw).abs() / wmax;
    }
    let bearing = dy.atan2(dx);
    [bearing, bearing + PI]
        .iter()
        .map(|&h| (wrap_angle(h - a.yaw).abs() + wrap_angle(b.yaw - h).abs()) / wmax + dist / vmax)
        .fold(f64::INFINITY, f64::min)
}

/// Cost of driving from `a` to `b` in `layers` layers of `LAYER` steps:
/// distance, turning and sideways motion, and a steep penalty for every
/// second the turn-drive-turn manoeuvre needs beyond the time available.
/// `a_sin_cos` is `a.yaw.sin_cos()`, computed once per predecessor by the
/// caller (the dynamic programme's hot loop).
fn transition_cost(
    a: &BasePose,
    a_sin_cos: (f64, f64),
    b: &BasePose,
    layers: f64,
    vmax: f64,
    wmax: f64,
    dt: f64,
) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let dist = (dx * dx + dy * dy).sqrt();
    let turn = wrap_angle(b.yaw - a.yaw).abs();
    let (sin, cos) = a_sin_cos;
    let lateral = (-dx * sin + dy * cos).abs();
    let budget = layers * LAYER as f64 * dt;
    let over = (turn_drive_turn(a, b, vmax, wmax) - budget).max(0.0);
    dist + 0.3 * turn + 0.5 * lateral + 50.0 * over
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
        // The plan holds at the last goal until the arm reaches it: keep a
        // few layers of it, so that the schedule still leads somewhere.
        if let Some(&last) = out.last() {
            out.resize(out.len().max(HOLD_LAYERS * LAYER), last);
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
            // Branch and bound: predecessors by accumulated cost; a transition
            // costs at least its distance, so stop once the accumulated cost
            // alone reaches the best found.
            let mut order: Vec<usize> = (0..prev.len()).collect();
            order.sort_by(|&a, &b| prev[a].1.total_cmp(&prev[b].1));
            let headings: Vec<(f64, f64)> = prev
                .iter()
                .map(|(p, _, _)| (p.yaw.sin(), p.yaw.cos()))
                .collect();
            let layer: Vec<(BasePose, f64, usize)> = poses
                .iter()
                .map(|c| {
                    let (mut best, mut cost) = (usize::MAX, f64::INFINITY);
                    for &i in &order {
                        let (p, acc, _) = &prev[i];
                        if *acc >= cost {
                            break;
                        }
                        let lower = acc + ((c.x - p.x).powi(2) + (c.y - p.y).powi(2)).sqrt();
                        if lower >= cost {
                            continue;
                        }
                        let total = acc + transition_cost(p, headings[i], c, span, vmax, wmax, dt);
                        if total < cost {
                            (best, cost) = (i, total);
                        }
                    }
                    if best == usize::MAX {
                        cost = 0.0;
                    }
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

        let (v, w) = match self.oracle.command {
            Some((at, goal, cmd))
                if self.steps < at + COMMAND_HOLD && goal == self.plan.goal_index() =>
            {
                cmd
            }
            _ => {
                let cmd = self.search_command(target, (v, w));
                self.oracle.command = Some((self.steps, self.plan.goal_index(), cmd));
                cmd
            }
        };
        [
            (v / vmax).clamp(-1.0, 1.0) as f32,
            (w / wmax).clamp(-1.0, 1.0) as f32,
        ]
    }

    /// Beam search over piecewise-constant commands (each held for `PRIMITIVE`
    /// steps, `BEAM_LEVELS` deep) against the simulated EE plan ahead: a
    /// sequence that collides (statics, the door as it will be, movers
    /// predicted at constant velocity) is dropped, each step whose desired
    /// pose the arm cannot reach costs `UNREACHABLE`, and nodes are ranked by
    /// that cost plus the distance to the schedule's pose at the node's time.
    /// Returns the first command of the best sequence (the tracking command
    /// `track` if nothing survives the first step).
    fn search_command(&self, target: BasePose, track: (f64, f64)) -> (f64, f64) {
        let footprint = self.footprint();
        let dt = f64::from(self.config.dt);
        let (vmax, wmax) = (
            f64::from(self.config.max_linear_speed),
            f64::from(self.config.max_angular_speed),
        );
        let steps = PRIMITIVE * BEAM_LEVELS;
        let mut plan = self.plan.clone();
        // The plan only needs the door: no copy of the obstacles per step.
        let now_world = &self.scene.world;
        let mut future = World {
            bounds: now_world.bounds,
            statics: Vec::new(),
            door: now_world.door,
            movers: Vec::new(),
        };
        let mut ahead = Vec::with_capacity(steps);
        for _ in 0..steps {
            plan.advance(&self.scene.goals, &mut future);
            ahead.push((plan.desired(), future.door));
        }
        let world = &self.scene.world;
        // Statics and the door (as it will be) are hard constraints.
        let blocked = |rect: &Rect, k: usize| {
            let door = ahead[k].1;
            world.collides_static(rect)
                || door.is_some_and(|d| rect.inflated(0.03).intersects(&d.panel()))
        };
        // Movers, predicted at constant velocity: the movers `rect` meets at
        // step `k`, as a bit mask. A mover bounces off the base, so each costs
        // one contact per sequence (`CONTACT`), like the environment counts it.
        let movers_hit = |rect: &Rect, k: usize| {
            world.movers.iter().enumerate().fold(0u64, |mask, (i, m)| {
                let mut r = m.rect.inflated(if k == 0 { 0.0 } else { 0.05 });
                r.cx += m.velocity[0] * dt * (k as f64 + 1.0);
                r.cy += m.velocity[1] * dt * (k as f64 + 1.0);
                if i < 64 && rect.intersects(&r) {
                    mask | (1 << i)
                } else {
                    mask
                }
            })
        };
        // The schedule's pose at a future step (the last one past its end).
        let scheduled = |k: usize| {
            let at = self.steps + k as u32 + 1;
            self.oracle
                .schedule
                .iter()
                .find(|(s, _)| *s >= at)
                .or(self.oracle.schedule.last())
                .map_or(target, |(_, p)| *p)
        };
        let guide: Vec<BasePose> = (1..=BEAM_LEVELS)
            .map(|l| scheduled(l * PRIMITIVE - 1))
            .collect();
        let heuristic = |b: &BasePose, level: usize| {
            let g = &guide[level];
            (g.x - b.x).hypot(g.y - b.y) + 0.3 * wrap_angle(g.yaw - b.yaw).abs()
        };

        #[derive(Clone, Copy)]
        struct Node {
            pose: BasePose,
            cost: f64,
            first: (f64, f64),
            last: (f64, f64),
            /// Movers already met (they bounced off).
            met: u64,
        }
        let levels = [-1.0, -0.5, 0.0, 0.5, 1.0];
        let commands: Vec<(f64, f64)> = std::iter::once(track)
            .chain(
                levels
                    .iter()
                    .flat_map(|&a| levels.iter().map(move |&b| (a * vmax, b * wmax))),
            )
            .collect();
        let mut beam = vec![Node {
            pose: self.base,
            cost: 0.0,
            first: track,
            last: (
                f64::from(self.prev_action[0]) * vmax,
                f64::from(self.prev_action[1]) * wmax,
            ),
            met: 0,
        }];
        let mut next: Vec<(f64, Node)> = Vec::with_capacity(BEAM_WIDTH * commands.len());
        let mut seen = std::collections::HashMap::with_capacity(BEAM_WIDTH * commands.len());
        for level in 0..BEAM_LEVELS {
            next.clear();
            seen.clear();
            for node in &beam {
                'command: for (ci, &(cv, cw)) in commands.iter().enumerate() {
                    // The tracking command only as a first move.
                    if ci == 0 && level > 0 {
                        continue;
                    }
                    let mut b = node.pose;
                    let mut cost = node.cost
                        + 0.05
                            * (((cv - node.last.0) / vmax).powi(2)
                                + ((cw - node.last.1) / wmax).powi(2));
                    let mut met = node.met;
                    for j in 0..PRIMITIVE {
                        let k = level * PRIMITIVE + j;
                        b = unicycle(&b, cv, cw, dt);
                        let rect = footprint_rect(&b, footprint);
                        if blocked(&rect, k) {
                            continue 'command;
                        }
                        let hit = movers_hit(&rect, k);
                        // A mover in the way of the next step stops the base
                        // (and counts): never drive into one.
                        if k == 0 && hit != 0 {
                            continue 'command;
                        }
                        let new = hit & !met;
                        cost += CONTACT * f64::from(new.count_ones());
                        met |= new;
                        if !reachable_from(&self.robot, &b, &ahead[k].0) {
                            cost += UNREACHABLE;
                        }
                    }
                    let first = if level == 0 { (cv, cw) } else { node.first };
                    let child = Node {
                        pose: b,
                        cost,
                        first,
                        last: (cv, cw),
                        met,
                    };
                    let rank = cost + heuristic(&b, level);
                    // One node per (x, y, yaw) cell: the best.
                    let key = (
                        (b.x / 0.05).round() as i64,
                        (b.y / 0.05).round() as i64,
                        (b.yaw / 0.2).round() as i64,
                    );
                    match seen.entry(key) {
                        std::collections::hash_map::Entry::Occupied(e) => {
                            let i: usize = *e.get();
                            if rank < next[i].0 {
                                next[i] = (rank, child);
                            }
                        }
                        std::collections::hash_map::Entry::Vacant(e) => {
                            e.insert(next.len());
                            next.push((rank, child));
                        }
                    }
                }
            }
            if next.is_empty() {
                break;
            }
            next.sort_by(|a, b| a.0.total_cmp(&b.0));
            next.truncate(BEAM_WIDTH);
            beam.clear();
            beam.extend(next.iter().map(|(_, n)| *n));
        }
        if beam.len() == 1 && beam[0].cost == 0.0 && beam[0].pose == self.base {
            // Nothing survived the first primitive: stop unless that collides.
            return (0.0, 0.0);
        }
        beam[0].first
    }
}
