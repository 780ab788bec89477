//! Procedural scenes of the paper's Fig. 3, generated from a seed. Every
//! object position is randomised per episode; a layout is kept only if every
//! goal is reachable by the arm from some collision-free base pose and those
//! base poses are connected to the start through free space.

use std::f64::consts::{FRAC_PI_2, PI};

use mm_kinematics::{BasePose, MobileManipulator};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::astar::Grid;
use crate::config::{Layout, SceneConfig};
use crate::geom::Rect;
use crate::motion::{Goal, GoalKind, dilate};
use crate::world::{Door, Mover, Obstacle, ObstacleKind, World};
use crate::{Error, Result};

/// One episode's scene: the world, the robot's start and the EE goals.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The layout it was generated from.
    pub layout: Layout,
    /// The world.
    pub world: World,
    /// The base's start pose.
    pub start: BasePose,
    /// The EE goals, in order.
    pub goals: Vec<Goal>,
    /// Position of the object to pick (on its support), if any.
    pub object: Option<Vector3<f64>>,
}

impl Scene {
    /// A two-goal scene: pick the object at `pick`, place it at `place`.
    fn pick_and_place(
        layout: Layout,
        world: World,
        start: BasePose,
        pick: Isometry3<f64>,
        place: Isometry3<f64>,
        object: Vector3<f64>,
    ) -> Self {
        let goal = |pose, kind| Goal { pose, kind };
        Self {
            layout,
            world,
            start,
            goals: vec![goal(pick, GoalKind::Pick), goal(place, GoalKind::Place)],
            object: Some(object),
        }
    }
}

const WALL: f64 = 0.1;
const WALL_HEIGHT: f64 = 2.5;

/// A flange pose with the gripper pointing down, turned `yaw` about z.
pub fn gripper_down(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
        * UnitQuaternion::from_euler_angles(PI, 0.0, 0.0);
    Isometry3::from_parts(Translation3::new(x, y, z), rot)
}

/// A flange pose with the gripper horizontal, pointing along `yaw`, x axis up.
pub fn gripper_horizontal(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    let z_axis = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let x_axis = Vector3::z();
    let y_axis = z_axis.cross(&x_axis);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    world: World,
    keepout: Vec<Rect>,
}

impl<'a> Builder<'a> {
    fn new(rng: &'a mut ChaCha8Rng) -> Self {
        let world = World {
            bounds: (0.0, 0.0, 0.0, 0.0),
            statics: vec![],
            door: None,
            movers: vec![],
        };
        Self {
            rng,
            world,
            keepout: vec![],
        }
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        if hi <= lo {
            lo
        } else {
            self.rng.random_range(lo..hi)
        }
    }

    fn wall(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        self.world.statics.push(Obstacle {
            rect: Rect::from_bounds(x0, y0, x1, y1),
            height: WALL_HEIGHT,
            kind: ObstacleKind::Wall,
        });
    }

    /// Outer walls along the bounds.
    fn enclose(&mut self) {
        let (x0, y0, x1, y1) = self.world.bounds;
        self.wall(x0, y0, x1, y0 + WALL);
        self.wall(x0, y1 - WALL, x1, y1);
        self.wall(x0, y0, x0 + WALL, y1);
        self.wall(x1 - WALL, y0, x1, y1);
    }

    fn free(&self, rect: &Rect, clearance: f64) -> bool {
        let grown = rect.inflated(clearance);
        !self.world.collides(&grown) && !self.keepout.iter().any(|k| k.intersects(rect))
    }

    /// Places a `sx x sy` rectangle in `region` (turned by one of `yaws`),
    /// clear of obstacles by `clearance` and of the keep-out zones.
    fn place(
        &mut self,
        region: (f64, f64, f64, f64),
        sx: f64,
        sy: f64,
        yaws: &[f64],
        clearance: f64,
    ) -> Option<Rect> {
        for _ in 0..200 {
            let yaw = yaws[self.rng.random_range(0..yaws.len())];
            let (x0, y0, x1, y1) = region;
            let rect = Rect::new(self.uniform(x0, x1), self.uniform(y0, y1), sx, sy, yaw);
            if self.free(&rect, clearance) {
                return Some(rect);
            }
        }
        None
    }

    /// [`Builder::place`] and, if it found a spot, add the obstacle there.
    fn place_and_add(
        &mut self,
        region: (f64, f64, f64, f64),
        (sx, sy): (f64, f64),
        yaws: &[f64],
        clearance: f64,
        height: f64,
        kind: ObstacleKind,
    ) {
        if let Some(rect) = self.place(region, sx, sy, yaws, clearance) {
            self.add(rect, height, kind);
        }
    }

    fn add(&mut self, rect: Rect, height: f64, kind: ObstacleKind) {
        self.world.statics.push(Obstacle { rect, height, kind });
    }

    /// Random boxes in `region`.
    fn boxes(&mut self, n: usize, region: (f64, f64, f64, f64)) {
        for _ in 0..n {
            let (sx, sy) = (self.uniform(0.3, 0.6), self.uniform(0.3, 0.6));
            let yaw = self.uniform(0.0, PI);
            let h = self.uniform(0.3, 1.2);
            self.place_and_add(region, (sx, sy), &[yaw], 0.9, h, ObstacleKind::Box);
        }
    }

    /// A pose on a desk's top near its long side `side` (see [`desk_side`]).
    fn desk_goal(
        &mut self,
        desk: &Rect,
        desk_height: f64,
        inset: f64,
        side: f64,
    ) -> Isometry3<f64> {
        let along = self.uniform(-desk.hx + 0.15, desk.hx - 0.15);
        let (s, c) = desk.yaw.sin_cos();
        let across = side * (desk.hy - inset).max(0.0);
        let x = desk.cx + c * along - s * across;
        let y = desk.cy + s * along + c * across;
        let yaw = self.uniform(-PI, PI);
        gripper_down(x, y, desk_height + 0.12, yaw)
    }

    fn start_pose(
        &mut self,
        region: (f64, f64, f64, f64),
        footprint: (f64, f64),
    ) -> Option<BasePose> {
        self.start_pose_where(region, footprint, |_| true)
    }

    /// A random collision-free start pose in `region` that satisfies `accept`.
    fn start_pose_where(
        &mut self,
        region: (f64, f64, f64, f64),
        footprint: (f64, f64),
        accept: impl Fn(&BasePose) -> bool,
    ) -> Option<BasePose> {
        for _ in 0..200 {
            let (x0, y0, x1, y1) = region;
            let pose = BasePose::new(
                self.uniform(x0, x1),
                self.uniform(y0, y1),
                self.uniform(-PI, PI),
            );
            if accept(&pose)
                && !self
                    .world
                    .collides(&footprint_rect(&pose, footprint).inflated(0.15))
            {
                return Some(pose);
            }
        }
        None
    }
}

/// The long side of `desk` (+1 or -1 along its local y axis) that faces the
/// point `toward`. Goals on a desk lie near the side facing where the robot
/// comes from and goes next: from the other side the linear EE path would
/// cross the desk, and the base cannot follow it around the desk in reach.
fn desk_side(desk: &Rect, toward: [f64; 2]) -> f64 {
    let (s, c) = desk.yaw.sin_cos();
    // The desk's local y axis is (-s, c).
    let facing = -s * (toward[0] - desk.cx) + c * (toward[1] - desk.cy);
    if facing >= 0.0 { 1.0 } else { -1.0 }
}

/// The base footprint at `pose` (`footprint` = length, width; centred).
pub fn footprint_rect(pose: &BasePose, footprint: (f64, f64)) -> Rect {
    Rect::new(pose.x, pose.y, footprint.0, footprint.1, pose.yaw)
}

/// Generates the scene of `config.layout` for `seed`, retrying until the
/// layout is solvable for `robot`.
pub fn generate(config: &SceneConfig, seed: u64, robot: &MobileManipulator) -> Result<Scene> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let fp = robot.model.footprint;
    let footprint = (fp.length, fp.width);
    for _ in 0..config.max_attempts {
        let scene = match config.layout {
            Layout::CrossRoom => cross_room(&mut rng, config, footprint),
            Layout::Warehouse => warehouse(&mut rng, config, footprint),
            Layout::HomeScene => home_scene(&mut rng, config, footprint),
            Layout::DynamicScene => dynamic_scene(&mut rng, config, footprint),
        };
        if let Some(scene) = scene
            && solvable(&scene, robot)
        {
            return Ok(scene);
        }
    }
    Err(Error::Generation {
        layout: config.layout.name(),
        seed,
        attempts: config.max_attempts,
    })
}

fn cross_room(rng: &mut ChaCha8Rng, config: &SceneConfig, footprint: (f64, f64)) -> Option<Scene> {
    let mut b = Builder::new(rng);
    let (la, lb, w) = (
        b.uniform(4.5, 5.5),
        b.uniform(4.5, 5.5),
        b.uniform(5.5, 6.5),
    );
    b.world.bounds = (-la, 0.0, lb, w);
    b.enclose();
    // The dividing wall at x = 0 with a 1 m opening closed by a door that
    // opens into room A (x < 0), hinged at the opening's lower edge.
    let opening = 1.0;
    let yd = b.uniform(1.3, w - 1.3 - opening);
    b.wall(-0.5 * WALL, 0.0, 0.5 * WALL, yd);
    b.wall(-0.5 * WALL, yd + opening, 0.5 * WALL, w);
    let door = Door {
        hinge: [-0.5 * WALL - 0.03, yd],
        closed_yaw: FRAC_PI_2,
        open_sign: 1.0,
        width: opening,
        thickness: 0.04,
        height: 2.0,
        angle: 0.0,
        open_angle: b.uniform(75f64.to_radians(), 90f64.to_radians()),
        handle_radius: 0.85,
        handle_offset: 0.07,
        handle_height: 1.0,
    };
    b.world.door = Some(door);
    // Keep the door's swing and both sides of the doorway free.
    b.keepout
        .push(Rect::from_bounds(-2.2, yd - 1.6, 0.0, yd + opening + 1.0));
    b.keepout
        .push(Rect::from_bounds(0.0, yd - 0.6, 1.6, yd + opening + 0.6));
    // Desk A in room A and desk B in room B, clear by 1 m on every side for approach.
    let yaws = [0.0, FRAC_PI_2];
    let desk_a = b.place((-la + 0.8, 0.8, -1.0, w - 0.8), 1.2, 0.6, &yaws, 0.9)?;
    b.add(desk_a, 0.75, ObstacleKind::Desk);
    b.keepout.push(desk_a.inflated(1.0));
    let desk_b = b.place((1.0, 0.8, lb - 0.8, w - 0.8), 1.2, 0.6, &yaws, 0.9)?;
    b.add(desk_b, 0.75, ObstacleKind::Desk);
    b.keepout.push(desk_b.inflated(1.0));
    // The object lies at desk A's side facing the door, and the robot starts
    // on that side; desk B's goal faces the door the robot comes through.
    let handle = door.handle_pose(0.0).translation.vector;
    let side_a = desk_side(&desk_a, [handle.x, handle.y]);
    let side_b = desk_side(&desk_b, [0.0, yd + 0.5 * opening]);
    let start = b.start_pose_where((-la + 0.7, 0.7, -1.2, w - 0.7), footprint, |p| {
        desk_side(&desk_a, [p.x, p.y]) == side_a
    })?;
    b.keepout
        .push(footprint_rect(&start, footprint).inflated(0.6));
    let n = config.obstacles;
    b.boxes(n.div_ceil(2), (-la + 0.5, 0.5, -0.5, w - 0.5));
    b.boxes(n / 2, (0.5, 0.5, lb - 0.5, w - 0.5));
    let pick = b.desk_goal(&desk_a, 0.75, 0.12, side_a);
    let place = b.desk_goal(&desk_b, 0.75, 0.12, side_b);
    let object = pick.translation.vector - Vector3::new(0.0, 0.0, 0.12);
    let goals = vec![
        Goal {
            pose: pick,
            kind: GoalKind::Pick,
        },
        Goal {
            pose: door.handle_pose(0.0),
            kind: GoalKind::DoorGrasp,
        },
        Goal {
            pose: door.handle_pose(door.open_angle),
            kind: GoalKind::DoorOpen,
        },
        Goal {
            pose: place,
            kind: GoalKind::Place,
        },
    ];
    Some(Scene {
        layout: Layout::CrossRoom,
        world: b.world,
        start,
        goals,
        object: Some(object),
    })
}

fn warehouse(rng: &mut ChaCha8Rng, config: &SceneConfig, footprint: (f64, f64)) -> Option<Scene> {
    let mut b = Builder::new(rng);
    let (lx, ly) = (b.uniform(9.0, 11.0), b.uniform(8.0, 9.5));
    b.world.bounds = (0.0, 0.0, lx, ly);
    b.enclose();
    // Rows of shelves along x, separated by aisles; each row has a gap.
    let rows = 3;
    let depth = 0.5;
    let aisle = b.uniform(1.7, 2.1);
    let y_first = b.uniform(1.6, 2.0);
    let mut shelves = Vec::new();
    for r in 0..rows {
        let y = y_first + r as f64 * (depth + aisle);
        if y + depth > ly - 1.4 {
            break;
        }
        let gap_at = b.uniform(1.5, lx - 3.0);
        let mut x = 1.2;
        while x + 1.8 < lx - 1.2 {
            if (x..x + 1.9).contains(&gap_at) {
                x += 1.9; // a cross aisle
                continue;
            }
            let rect = Rect::from_bounds(x, y, x + 1.8, y + depth);
            b.add(rect, 1.6, ObstacleKind::Shelf);
            shelves.push(rect);
            x += 1.9;
        }
    }
    if shelves.len() < 2 {
        return None;
    }
    // Pick and place on two different shelves, on a face that opens to an aisle.
    let i = b.rng.random_range(0..shelves.len());
    let mut j = b.rng.random_range(0..shelves.len());
    if j == i {
        j = (i + 1) % shelves.len();
    }
    let shelf_goal = |b: &mut Builder<'_>, s: &Rect| {
        let side = if b.rng.random_range(0..2) == 0 {
            1.0
        } else {
            -1.0
        };
        let x = s.cx + b.uniform(-0.6, 0.6);
        let y = s.cy + side * (s.hy + 0.03);
        let z = b.uniform(0.7, 1.1);
        gripper_horizontal(x, y, z, if side > 0.0 { -FRAC_PI_2 } else { FRAC_PI_2 })
    };
    let pick = shelf_goal(&mut b, &shelves[i]);
    let place = shelf_goal(&mut b, &shelves[j]);
    for g in [&pick, &place] {
        let p = g.translation.vector;
        b.keepout.push(Rect::new(p.x, p.y, 1.6, 1.6, 0.0));
    }
    let start = b.start_pose((0.8, 0.8, lx - 0.8, ly - 0.8), footprint)?;
    b.keepout
        .push(footprint_rect(&start, footprint).inflated(0.6));
    b.boxes(config.obstacles, (0.5, 0.5, lx - 0.5, ly - 0.5));
    let object = pick.translation.vector;
    Some(Scene::pick_and_place(
        Layout::Warehouse,
        b.world,
        start,
        pick,
        place,
        object,
    ))
}

fn home_scene(rng: &mut ChaCha8Rng, config: &SceneConfig, footprint: (f64, f64)) -> Option<Scene> {
    let mut b = Builder::new(rng);
    let (lx, ly) = (b.uniform(8.5, 10.0), b.uniform(6.5, 7.5));
    b.world.bounds = (0.0, 0.0, lx, ly);
    b.enclose();
    // A living room on the left, a kitchen and a bedroom on the right, joined
    // by narrow passages (0.95 - 1.1 m).
    let xa = b.uniform(4.2, 5.0);
    let yb = b.uniform(3.0, ly - 3.0);
    let p1 = b.uniform(0.95, 1.1);
    let y1 = b.uniform(0.8, yb - p1 - 0.3);
    b.wall(xa - 0.5 * WALL, 0.0, xa + 0.5 * WALL, y1);
    b.wall(xa - 0.5 * WALL, y1 + p1, xa + 0.5 * WALL, ly);
    let p2 = b.uniform(0.95, 1.1);
    let x2 = b.uniform(xa + 0.8, lx - p2 - 0.8);
    b.wall(xa, yb - 0.5 * WALL, x2, yb + 0.5 * WALL);
    b.wall(x2 + p2, yb - 0.5 * WALL, lx, yb + 0.5 * WALL);
    b.keepout.push(Rect::from_bounds(
        xa - 1.2,
        y1 - 0.3,
        xa + 1.2,
        y1 + p1 + 0.3,
    ));
    b.keepout.push(Rect::from_bounds(
        x2 - 0.3,
        yb - 1.2,
        x2 + p2 + 0.3,
        yb + 1.2,
    ));
    // Living room (left): the table to pick from, a sofa, chairs.
    let yaws = [0.0, FRAC_PI_2];
    let table = b.place((0.9, 0.9, xa - 0.9, ly - 0.9), 1.4, 0.8, &yaws, 0.9)?;
    b.add(table, 0.75, ObstacleKind::Desk);
    b.keepout.push(table.inflated(0.95));
    // Kitchen (right, lower part): the counter against the outer wall at y = 0.
    let cx = b.uniform(xa + 1.4, lx - 1.4);
    let counter = Rect::new(cx, WALL + 0.32, 2.0, 0.6, 0.0);
    if !b.free(&counter, 0.0) {
        return None;
    }
    b.add(counter, 0.9, ObstacleKind::Counter);
    b.keepout
        .push(Rect::new(cx, WALL + 0.3 + 1.0, 2.6, 1.4, 0.0));
    // The object faces the passage to the kitchen; the robot starts on that side.
    let side = desk_side(&table, [xa, y1 + 0.5 * p1]);
    let start = b.start_pose_where((0.7, 0.7, xa - 0.7, ly - 0.7), footprint, |p| {
        desk_side(&table, [p.x, p.y]) == side
    })?;
    b.keepout
        .push(footprint_rect(&start, footprint).inflated(0.6));
    let (living, bedroom) = (
        (0.4, 0.4, xa - 0.4, ly - 0.4),
        (xa + 0.4, yb + 0.4, lx - 0.4, ly - 0.4),
    );
    let furniture = ObstacleKind::Furniture;
    b.place_and_add(living, (2.0, 0.9), &yaws, 0.75, 0.8, furniture); // sofa
    for _ in 0..2 {
        b.place_and_add(living, (0.5, 0.5), &[0.0, 0.5, 1.0], 0.75, 0.9, furniture); // chairs
    }
    // Bedroom (right, upper part): a bed and a wardrobe.
    b.place_and_add(bedroom, (2.0, 1.6), &yaws, 0.75, 0.6, furniture);
    b.place_and_add(bedroom, (1.2, 0.6), &yaws, 0.75, 2.0, furniture);
    b.boxes(config.obstacles, (0.5, 0.5, lx - 0.5, ly - 0.5));
    let pick = b.desk_goal(&table, 0.75, 0.15, side);
    let along = b.uniform(-0.7, 0.7);
    let place = gripper_down(
        cx + along,
        WALL + 0.32 + 0.15,
        0.9 + 0.12,
        b.uniform(-PI, PI),
    );
    let object = pick.translation.vector - Vector3::new(0.0, 0.0, 0.12);
    Some(Scene::pick_and_place(
        Layout::HomeScene,
        b.world,
        start,
        pick,
        place,
        object,
    ))
}

fn dynamic_scene(
    rng: &mut ChaCha8Rng,
    config: &SceneConfig,
    footprint: (f64, f64),
) -> Option<Scene> {
    let mut b = Builder::new(rng);
    let (lx, ly) = (b.uniform(8.5, 10.0), b.uniform(6.5, 7.5));
    b.world.bounds = (0.0, 0.0, lx, ly);
    b.enclose();
    let yaws = [0.0, FRAC_PI_2];
    let t1 = b.place((0.9, 0.9, 0.45 * lx, ly - 0.9), 1.2, 0.6, &yaws, 0.9)?;
    b.add(t1, 0.75, ObstacleKind::Desk);
    b.keepout.push(t1.inflated(1.0));
    let t2 = b.place((0.55 * lx, 0.9, lx - 0.9, ly - 0.9), 1.2, 0.6, &yaws, 0.9)?;
    b.add(t2, 0.75, ObstacleKind::Desk);
    b.keepout.push(t2.inflated(1.0));
    // The object faces the place desk, the place faces the pick desk, and
    // the robot starts on the object's side.
    let side_1 = desk_side(&t1, [t2.cx, t2.cy]);
    let side_2 = desk_side(&t2, [t1.cx, t1.cy]);
    let start = b.start_pose_where((0.7, 0.7, lx - 0.7, ly - 0.7), footprint, |p| {
        desk_side(&t1, [p.x, p.y]) == side_1
    })?;
    b.keepout
        .push(footprint_rect(&start, footprint).inflated(0.6));
    b.boxes(config.obstacles, (0.5, 0.5, lx - 0.5, ly - 0.5));
    // Movers: 0.4 m boxes, 1 m tall, at constant speed, starting clear of
    // everything (keep-outs included) so no episode starts in a collision.
    let vmax = f64::from(config.dynamic_speed);
    for _ in 0..config.dynamic_obstacles {
        if let Some(rect) = b.place((0.5, 0.5, lx - 0.5, ly - 0.5), 0.4, 0.4, &[0.0], 0.3) {
            let speed = b.uniform(0.5 * vmax, vmax);
            let heading = b.uniform(-PI, PI);
            b.world.movers.push(Mover {
                rect,
                velocity: [speed * heading.cos(), speed * heading.sin()],
                height: 1.0,
            });
        }
    }
    let pick = b.desk_goal(&t1, 0.75, 0.12, side_1);
    let place = b.desk_goal(&t2, 0.75, 0.12, side_2);
    let object = pick.translation.vector - Vector3::new(0.0, 0.0, 0.12);
    Some(Scene::pick_and_place(
        Layout::DynamicScene,
        b.world,
        start,
        pick,
        place,
        object,
    ))
}

/// Candidate base poses from which the flange could reach `target`: rings
/// around its horizontal position, facing it (or along a horizontal
/// gripper's direction) or turned up to a right angle from it (the arm
/// reaching sideways while the base drives past), most natural first.
pub fn base_candidates(target: &Isometry3<f64>) -> impl Iterator<Item = BasePose> + '_ {
    let p = target.translation.vector;
    let z = target.rotation * Vector3::z();
    let horizontal = z.x.hypot(z.y) > 0.5;
    let prefer = if horizontal { z.y.atan2(z.x) } else { 0.0 };
    let approaches = 24;
    [0.8, 0.7, 0.9, 0.6, 1.0].into_iter().flat_map(move |d| {
        (0..approaches).flat_map(move |k| {
            // Alternate around the preferred approach direction.
            let step = 2.0 * PI / approaches as f64;
            let offset = if k % 2 == 0 {
                (k / 2) as f64 * step
            } else {
                -((k / 2 + 1) as f64) * step
            };
            let approach = prefer + offset;
            // Facing the target, or driving past it with the arm to the side.
            [0.0, 0.35, -0.35, 0.8, -0.8, FRAC_PI_2, -FRAC_PI_2]
                .into_iter()
                .map(move |turn| {
                    let (s, c) = approach.sin_cos();
                    BasePose::new(p.x - d * c, p.y - d * s, approach + turn)
                })
        })
    })
}

/// Whether the arm reaches `target` exactly (or within the env's fallback
/// tolerance) from `base`.
pub fn reachable_from(robot: &MobileManipulator, base: &BasePose, target: &Isometry3<f64>) -> bool {
    robot.model.arm.reachable(&robot.world_to_arm(base, target))
}

/// A collision-free base pose from which `target` is reachable.
pub fn feasible_base(
    world: &World,
    robot: &MobileManipulator,
    target: &Isometry3<f64>,
) -> Option<BasePose> {
    let fp = robot.model.footprint;
    base_candidates(target).find(|b| {
        !world.collides(&footprint_rect(b, (fp.length, fp.width)).inflated(0.03))
            && reachable_from(robot, b, target)
    })
}

/// The goal of N^2M^2's random single-goal task in `scene`'s world
/// (mobile-rl `scripts/modulation/envs/simulator_api.py`,
/// `sample_circle_goal` as `tasks.py`'s `SimpleObstacleTask` calls it): a
/// flange pose at a distance uniform in 0.5-8 m from the scene's start in a
/// uniform direction, clipped into the bounds less 0.5 m, its height
/// uniform in `heights`, its roll, pitch and yaw each uniform in `[0, 2
/// pi)`. Beyond N^2M^2, whose open maps make nearly every draw feasible, a
/// draw is kept only outside every obstacle taller than it and when a
/// collision-free base pose connected to the start reaches it with the
/// door closed (the scenes' own test, [`generate`]); `None` after `tries`
/// draws. The draws follow from `seed` alone.
pub fn random_goal(
    scene: &Scene,
    robot: &MobileManipulator,
    heights: (f64, f64),
    seed: u64,
    tries: usize,
) -> Option<Isometry3<f64>> {
    let rng = &mut ChaCha8Rng::seed_from_u64(seed);
    let (x0, y0, x1, y1) = scene.world.bounds;
    let mut candidate = scene.clone();
    if let Some(door) = candidate.world.door.as_mut() {
        door.angle = 0.0;
    }
    for _ in 0..tries {
        let dist = rng.random_range(0.5..8.0);
        let direction = rng.random_range(0.0..PI);
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let x = (scene.start.x + dist * direction.cos()).clamp(x0 + 0.5, x1 - 0.5);
        let y = (scene.start.y + side * dist * direction.sin()).clamp(y0 + 0.5, y1 - 0.5);
        let z = rng.random_range(heights.0..=heights.1);
        let [roll, pitch, yaw] = std::array::from_fn(|_| rng.random_range(0.0..2.0 * PI));
        let pose = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        );
        let world = &candidate.world;
        let inside = world
            .statics
            .iter()
            .any(|o| o.height + 0.05 > z && o.rect.inflated(0.05).contains(x, y))
            || world
                .door
                .is_some_and(|d| d.panel().inflated(0.05).contains(x, y));
        if inside {
            continue;
        }
        candidate.goals = vec![Goal {
            pose,
            kind: GoalKind::Reach,
        }];
        if solvable(&candidate, robot) {
            return Some(pose);
        }
    }
    None
}

/// The base's planning grid: obstacles (and the door as it is) grown by
/// `inflate` metres, at `resolution`.
pub fn base_grid(world: &World, resolution: f64, inflate: f64) -> Grid {
    let raster = world.height_raster(resolution);
    let occupied: Vec<bool> = raster.data.iter().map(|&h| h > 0.0).collect();
    let mut blocked = dilate(
        &occupied,
        raster.width,
        raster.height,
        (inflate / resolution).ceil() as usize,
    );
    // The bounds' margin.
    let margin = (inflate / resolution).ceil() as usize;
    for r in 0..raster.height {
        for c in 0..raster.width {
            if r < margin || c < margin || r + margin >= raster.height || c + margin >= raster.width
            {
                blocked[r * raster.width + c] = true;
            }
        }
    }
    Grid {
        resolution,
        x0: raster.x0,
        y0: raster.y0,
        width: raster.width,
        height: raster.height,
        blocked,
    }
}

/// A flood fill of the base grid: the door angle it was made for, the grid
/// and the reached cells.
type Flood = (Option<f64>, (Grid, Vec<bool>));

/// Every goal (and the door's arc) reachable from a collision-free base pose,
/// and those poses connected to the start.
fn solvable(scene: &Scene, robot: &MobileManipulator) -> bool {
    let mut world = scene.world.clone();
    world.movers.clear();
    let fp = robot.model.footprint;
    if world.collides(&footprint_rect(&scene.start, (fp.length, fp.width))) {
        return false;
    }
    let half_width = 0.5 * fp.width + 0.02;
    let mut from = [scene.start.x, scene.start.y];
    // The flood fill from `from` with the door at a given angle, reused
    // while neither changes.
    let mut flood: Option<Flood> = None;
    for goal in &scene.goals {
        let mut check_world = world.clone();
        let targets: Vec<(Option<f64>, Isometry3<f64>)> = match (goal.kind, &world.door) {
            (GoalKind::DoorOpen, Some(door)) => (1..=4)
                .map(|k| {
                    let angle = door.open_angle * k as f64 / 4.0;
                    (Some(angle), door.handle_pose(angle))
                })
                .collect(),
            _ => vec![(None, goal.pose)],
        };
        let mut last = None;
        for (angle, t) in &targets {
            if let (Some(angle), Some(door)) = (angle, check_world.door.as_mut()) {
                door.angle = *angle; // the door stands where the handle is
            }
            match feasible_base(&check_world, robot, t) {
                Some(b) => last = Some(b),
                None => return false,
            }
        }
        let Some(base) = last else { return false };
        // Reaching the next goal's base region from the previous one, with
        // the door as it will be: closed before it opens, open afterwards.
        let mut path_world = world.clone();
        if let Some(d) = path_world.door.as_mut() {
            d.angle = if matches!(goal.kind, GoalKind::Place) {
                d.open_angle
            } else {
                0.0
            };
        }
        if goal.kind != GoalKind::DoorOpen {
            let door_angle = path_world.door.map(|d| d.angle);
            // A flood from any cell of the same component is the same set.
            let stale = flood.as_ref().is_none_or(|(a, (grid, reach))| {
                let (r, c) = grid.cell(from);
                *a != door_angle || !reach[r * grid.width + c]
            });
            if stale {
                let grid = base_grid(&path_world, 0.1, half_width);
                let reach = grid.flood(from);
                flood = Some((door_angle, (grid, reach)));
            }
            let Some((_, (grid, reach))) = &flood else {
                return false;
            };
            let (r, c) = grid.cell([base.x, base.y]);
            if !reach[r * grid.width + c] {
                return false;
            }
        }
        from = [base.x, base.y];
        if goal.kind == GoalKind::DoorOpen
            && let Some(d) = world.door.as_mut()
        {
            d.angle = d.open_angle;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_layout_generates_for_many_seeds() {
        let robot = MobileManipulator::default();
        for layout in [
            Layout::CrossRoom,
            Layout::Warehouse,
            Layout::HomeScene,
            Layout::DynamicScene,
        ] {
            let config = SceneConfig {
                layout,
                dynamic_obstacles: if layout == Layout::DynamicScene { 4 } else { 0 },
                ..SceneConfig::default()
            };
            for seed in 0..10 {
                let scene = generate(&config, seed, &robot).unwrap_or_else(|e| panic!("{e}"));
                assert!(!scene.goals.is_empty());
            }
        }
    }

    #[test]
    fn gripper_down_points_down() {
        let g = gripper_down(1.0, 2.0, 0.8, 0.4);
        assert!((g.rotation * Vector3::z() + Vector3::z()).norm() < 1e-12);
        let h = gripper_horizontal(0.0, 0.0, 1.0, FRAC_PI_2);
        assert!((h.rotation * Vector3::z() - Vector3::y()).norm() < 1e-12);
    }
}
