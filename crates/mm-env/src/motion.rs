//! The end-effector motion generator (N^2M^2's linear planner, extended with
//! A* detours and the door's arc).
//!
//! The desired EE pose advances from the previous *planned* pose (never from
//! the achieved one) toward the current goal at `ee_speed`, its orientation
//! slerped by progress with the angular rate capped at
//! `ee_max_angular_speed`. A straight segment that would pass through an
//! obstacle taller than the EE follows an A* path on the global raster instead.
//! From the handle grasp (`DoorGrasp`) the plan follows the handle's arc about
//! the hinge to `DoorOpen`, carrying the door with it. At a goal the plan holds
//! until the achieved pose is within tolerance; then the next goal starts,
//! after `pause_steps` steps in which the plan holds still (N^2M^2's sub-goal
//! head start: the base catches up after each gripper action).

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::astar::Grid;
use crate::world::World;

/// What happens at a goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalKind {
    /// Grasp the object (it is attached from here on).
    Pick,
    /// Grasp the door handle (the door phase starts).
    DoorGrasp,
    /// The door is open (the handle is released).
    DoorOpen,
    /// Place the object (it is released).
    Place,
    /// Reach the pose, no gripper action: N^2M^2's random single-goal
    /// training task (`env.train_random_share`), never part of a chain.
    Reach,
}

/// A 6D goal of the EE in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    /// The flange pose to reach.
    pub pose: Isometry3<f64>,
    /// Its role.
    pub kind: GoalKind,
}

/// Speeds and clearances of the motion generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionParams {
    /// Linear speed, m/s.
    pub speed: f64,
    /// Angular rate cap, rad/s.
    pub max_angular: f64,
    /// Step, s.
    pub dt: f64,
    /// Horizontal clearance from obstacles taller than the EE, m.
    pub clearance: f64,
    /// Resolution of the planning raster, m.
    pub resolution: f64,
    /// Steps the plan holds at the start of every goal after the first.
    pub pause_steps: u32,
}

/// A polyline with cumulative arc lengths.
#[derive(Debug, Clone, PartialEq)]
struct Segment {
    points: Vec<Vector3<f64>>,
    cumulative: Vec<f64>,
}

impl Segment {
    fn new(points: Vec<Vector3<f64>>) -> Self {
        let mut cumulative = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        cumulative.push(0.0);
        for w in points.windows(2) {
            acc += (w[1] - w[0]).norm();
            cumulative.push(acc);
        }
        Self { points, cumulative }
    }

    fn total(&self) -> f64 {
        *self.cumulative.last().unwrap_or(&0.0)
    }

    fn at(&self, s: f64) -> Vector3<f64> {
        let i = self
            .cumulative
            .partition_point(|&c| c <= s)
            .clamp(1, self.points.len().max(2) - 1);
        if self.points.len() < 2 {
            return self.points[0];
        }
        let (c0, c1) = (self.cumulative[i - 1], self.cumulative[i]);
        let t = if c1 > c0 {
            ((s - c0) / (c1 - c0)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        self.points[i - 1] + (self.points[i] - self.points[i - 1]) * t
    }
}

/// Rotates `from` toward `to` by the fraction `f` of their angle, exactly
/// onto `to` at `f >= 1`, well defined for antipodal rotations.
fn rotate_toward(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    f: f64,
) -> UnitQuaternion<f64> {
    if f >= 1.0 {
        return *to;
    }
    match from.try_slerp(to, f, 1e-9) {
        Some(q) => q,
        None => {
            let delta = to * from.inverse();
            let axis = delta.axis().unwrap_or(Unit::new_normalize(Vector3::z()));
            UnitQuaternion::from_axis_angle(&axis, f * delta.angle()) * from
        }
    }
}

/// The generator's state.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionGenerator {
    params: MotionParams,
    goal: usize,
    segment: Segment,
    s: f64,
    rotation: UnitQuaternion<f64>,
    position: Vector3<f64>,
    door_angle: f64,
    /// Steps left of the current goal's head start.
    hold: u32,
}

impl MotionGenerator {
    /// A generator starting at the EE pose `start`, heading for `goals[0]`.
    pub fn new(
        params: MotionParams,
        start: &Isometry3<f64>,
        goals: &[Goal],
        world: &World,
    ) -> Self {
        let position = start.translation.vector;
        let mut g = Self {
            params,
            goal: 0,
            segment: Segment::new(vec![position, position]),
            s: 0.0,
            rotation: start.rotation,
            position,
            door_angle: 0.0,
            hold: 0,
        };
        if let Some(first) = goals.first() {
            g.segment = plan_segment(&params, world, position, first.pose.translation.vector);
        }
        g
    }

    /// Index of the goal being pursued (`goals.len()` when all are done).
    pub fn goal_index(&self) -> usize {
        self.goal
    }

    /// The current desired EE pose.
    pub fn desired(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.position), self.rotation)
    }

    fn in_arc(&self, goals: &[Goal]) -> bool {
        goals
            .get(self.goal)
            .is_some_and(|g| g.kind == GoalKind::DoorOpen)
    }

    /// The state one step ahead: (s, position, rotation, door angle).
    fn next(&self, goals: &[Goal], world: &World) -> (f64, Vector3<f64>, UnitQuaternion<f64>, f64) {
        let Some(goal) = goals.get(self.goal) else {
            return (self.s, self.position, self.rotation, self.door_angle);
        };
        if self.hold > 0 {
            return (self.s, self.position, self.rotation, self.door_angle);
        }
        let p = &self.params;
        let step = p.speed * p.dt;
        if self.in_arc(goals)
            && let Some(door) = &world.door
        {
            let angle = (self.door_angle + step / door.handle_radius).min(door.open_angle);
            let pose = door.handle_pose(angle);
            return (self.s, pose.translation.vector, pose.rotation, angle);
        }
        let total = self.segment.total();
        let remaining = (total - self.s).max(0.0);
        let s = (self.s + step).min(total);
        let position = if s >= total {
            goal.pose.translation.vector
        } else {
            self.segment.at(s)
        };
        let angle = self.rotation.angle_to(&goal.pose.rotation);
        let rotation = if angle < 1e-12 {
            goal.pose.rotation
        } else {
            let linear = if remaining > 1e-12 {
                (step / remaining).min(1.0)
            } else {
                1.0
            };
            let f = linear.min(p.max_angular * p.dt / angle);
            rotate_toward(&self.rotation, &goal.pose.rotation, f)
        };
        (s, position, rotation, self.door_angle)
    }

    /// The desired pose one step ahead, without advancing.
    pub fn peek(&self, goals: &[Goal], world: &World) -> Isometry3<f64> {
        let (_, position, rotation, _) = self.next(goals, world);
        Isometry3::from_parts(Translation3::from(position), rotation)
    }

    /// The desired pose `steps` steps ahead within the current goal (the
    /// goal's pose once the plan would reach it), without advancing: the
    /// plan's poses ahead that N^2M^2's `concat_plan` puts in the state.
    pub fn ahead(&self, goals: &[Goal], world: &World, steps: u32) -> Isometry3<f64> {
        let mut g = self.clone();
        for _ in 0..steps {
            if g.hold > 0 {
                g.hold -= 1;
                continue;
            }
            let (s, position, rotation, door_angle) = g.next(goals, world);
            g.s = s;
            g.position = position;
            g.rotation = rotation;
            g.door_angle = door_angle;
        }
        g.desired()
    }

    /// Advances one step; in the door phase the door turns with the handle.
    pub fn advance(&mut self, goals: &[Goal], world: &mut World) {
        if self.hold > 0 {
            self.hold -= 1;
            return;
        }
        let (s, position, rotation, door_angle) = self.next(goals, world);
        self.s = s;
        self.position = position;
        self.rotation = rotation;
        self.door_angle = door_angle;
        if self.in_arc(goals)
            && let Some(door) = &mut world.door
        {
            door.angle = door_angle;
        }
    }

    /// Steps left of the current goal's head start (0 while moving).
    pub fn holding(&self) -> u32 {
        self.hold
    }

    /// Holds the plan still for the next `steps` steps (the head start of
    /// an episode that begins after a gripper action).
    pub fn hold_for(&mut self, steps: u32) {
        self.hold = steps;
    }

    /// Whether the plan has arrived at (and holds) the current goal.
    pub fn at_goal(&self, goals: &[Goal], world: &World) -> bool {
        let Some(goal) = goals.get(self.goal) else {
            return true;
        };
        if self.hold > 0 {
            return false;
        }
        if self.in_arc(goals) {
            return world.door.is_some_and(|d| self.door_angle >= d.open_angle);
        }
        self.s >= self.segment.total() && self.rotation == goal.pose.rotation
    }

    /// Moves on to the next goal; returns `false` when none is left.
    pub fn next_goal(&mut self, goals: &[Goal], world: &World) -> bool {
        if let Some(g) = goals.get(self.goal) {
            // Snap onto the goal so the next segment starts exactly there.
            self.position = g.pose.translation.vector;
            self.rotation = g.pose.rotation;
        }
        self.goal += 1;
        let Some(next) = goals.get(self.goal) else {
            return false;
        };
        self.s = 0.0;
        self.hold = self.params.pause_steps;
        self.segment = if next.kind == GoalKind::DoorOpen {
            Segment::new(vec![self.position, self.position])
        } else {
            plan_segment(
                &self.params,
                world,
                self.position,
                next.pose.translation.vector,
            )
        };
        true
    }
}

/// Radius of the disks around a segment's ends where obstacles do not count
/// (goals may sit next to a shelf), m.
const END_CLEARANCE: f64 = 0.15;

/// The straight segment from `a` to `b`, or an A* detour around obstacles
/// taller than the EE when the straight one would pass through them.
fn plan_segment(p: &MotionParams, world: &World, a: Vector3<f64>, b: Vector3<f64>) -> Segment {
    // An obstacle blocks when it is taller than the segment's higher end (the
    // EE rises or descends along it, as over a desk towards a pick).
    let z = a.z.max(b.z);
    let (a2, b2) = ([a.x, a.y], [b.x, b.y]);
    // Exact test first: the straight segment, less the free disks at its
    // ends, against the tall obstacles grown by the clearance. Only a blocked
    // segment pays for the raster and A*.
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len = (dx * dx + dy * dy).sqrt();
    if len <= 2.0 * END_CLEARANCE {
        return Segment::new(vec![a, b]);
    }
    let (ux, uy) = (dx / len * END_CLEARANCE, dy / len * END_CLEARANCE);
    let (s0, s1) = ([a.x + ux, a.y + uy], [b.x - ux, b.y - uy]);
    let tall = |h: f64| h > z - 0.05;
    let blocked = world
        .statics
        .iter()
        .filter(|o| tall(o.height))
        .map(|o| o.rect)
        .chain(world.door.filter(|d| tall(d.height)).map(|d| d.panel()))
        .any(|r| r.inflated(p.clearance).intersects_segment(s0, s1));
    if !blocked {
        return Segment::new(vec![a, b]);
    }
    let grid = ee_grid(p, world, z, a2, b2);
    if grid.line_of_sight(a2, b2) {
        return Segment::new(vec![a, b]);
    }
    let Some(path) = grid.path(a2, b2) else {
        return Segment::new(vec![a, b]);
    };
    // Heights interpolated by horizontal arc length.
    let mut lengths = vec![0.0];
    for w in path.windows(2) {
        lengths.push(lengths[lengths.len() - 1] + (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]));
    }
    let total = lengths[lengths.len() - 1].max(1e-12);
    let points = path
        .iter()
        .zip(&lengths)
        .map(|(q, l)| Vector3::new(q[0], q[1], a.z + (b.z - a.z) * l / total))
        .collect();
    Segment::new(points)
}

/// Cells blocked for an EE at height `z`: obstacles taller than `z - 0.05`, grown by the clearance; free disks of 0.15 m around the
/// segment's ends (goals may sit next to a shelf).
fn ee_grid(p: &MotionParams, world: &World, z: f64, a: [f64; 2], b: [f64; 2]) -> Grid {
    let raster = world.height_raster(p.resolution);
    let tall: Vec<bool> = raster
        .data
        .iter()
        .map(|&h| f64::from(h) > z - 0.05)
        .collect();
    let mut grid = Grid {
        resolution: raster.resolution,
        x0: raster.x0,
        y0: raster.y0,
        width: raster.width,
        height: raster.height,
        blocked: dilate(
            &tall,
            raster.width,
            raster.height,
            (p.clearance / p.resolution).ceil() as usize,
        ),
    };
    grid.clear_disk(a, END_CLEARANCE);
    grid.clear_disk(b, END_CLEARANCE);
    grid
}

/// Dilates a boolean grid by a disk of `radius` cells (cell offsets
/// `dr^2 + dc^2 <= radius^2`).
///
/// The disk is a stack of horizontal segments. Rows are held as 64-bit
/// words: a source row with an obstacle is widened one cell at a time (a
/// shift-or per step) from the narrowest segment to the widest, and each
/// width is OR-ed into the rows `dr` above and below that need it. Empty rows
/// cost nothing.
pub(crate) fn dilate(cells: &[bool], width: usize, height: usize, radius: usize) -> Vec<bool> {
    if radius == 0 {
        return cells.to_vec();
    }
    // Half widths of the disk's rows: the largest h with dr^2 + h^2 <= r^2
    // (non-increasing in dr).
    let half: Vec<usize> = (0..=radius)
        .map(|dr| {
            let mut h = 0;
            while dr * dr + (h + 1) * (h + 1) <= radius * radius {
                h += 1;
            }
            h
        })
        .collect();
    let words = width.div_ceil(64);
    let mut out = vec![0u64; words * height];
    let mut row = vec![0u64; words];
    let mut carry_row = vec![0u64; words];
    for r in 0..height {
        let src = &cells[r * width..(r + 1) * width];
        if !src.contains(&true) {
            continue;
        }
        row.fill(0);
        for (c, _) in src.iter().enumerate().filter(|(_, v)| **v) {
            row[c / 64] |= 1 << (c % 64);
        }
        let mut h = 0;
        for dr in (0..=radius).rev() {
            // Widen to half[dr], one cell per side per step.
            while h < half[dr] {
                carry_row.copy_from_slice(&row);
                for k in 0..words {
                    let left = (carry_row[k] << 1) | if k > 0 { carry_row[k - 1] >> 63 } else { 0 };
                    let right = (carry_row[k] >> 1)
                        | if k + 1 < words {
                            carry_row[k + 1] << 63
                        } else {
                            0
                        };
                    row[k] = carry_row[k] | left | right;
                }
                h += 1;
            }
            let targets = [
                r.checked_sub(dr),
                (dr > 0 && r + dr < height).then_some(r + dr),
            ];
            for t in targets.into_iter().flatten() {
                for (o, &v) in out[t * words..(t + 1) * words].iter_mut().zip(&row) {
                    *o |= v;
                }
            }
        }
    }
    // Bits past the last column may be set by the shifts; they are never read.
    let mut cells_out = vec![false; height * width];
    for (dst, bits) in cells_out
        .chunks_exact_mut(width)
        .zip(out.chunks_exact(words))
    {
        for (c, d) in dst.iter_mut().enumerate() {
            *d = bits[c / 64] >> (c % 64) & 1 == 1;
        }
    }
    cells_out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Rect;
    use crate::world::{Obstacle, ObstacleKind};

    fn params() -> MotionParams {
        MotionParams {
            speed: 0.2,
            max_angular: 0.3,
            dt: 0.1,
            clearance: 0.1,
            resolution: 0.05,
            pause_steps: 0,
        }
    }

    fn empty_world() -> World {
        World {
            bounds: (0.0, 0.0, 6.0, 6.0),
            statics: vec![],
            door: None,
            movers: vec![],
        }
    }

    fn goal(x: f64, y: f64, z: f64, yaw: f64) -> Goal {
        Goal {
            pose: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ),
            kind: GoalKind::Pick,
        }
    }

    #[test]
    fn advances_at_fixed_speed_and_holds_at_the_goal() {
        let mut world = empty_world();
        let start = Isometry3::translation(1.0, 1.0, 0.8);
        let goals = [goal(2.0, 1.0, 0.8, 0.2)];
        let mut m = MotionGenerator::new(params(), &start, &goals, &world);
        let mut prev = m.desired();
        for i in 0..60 {
            m.advance(&goals, &mut world);
            let d = m.desired();
            let moved = (d.translation.vector - prev.translation.vector).norm();
            assert!(moved <= 0.02 + 1e-12, "step {i}: {moved}");
            assert!(d.rotation.angle_to(&prev.rotation) <= 0.03 + 1e-12);
            prev = d;
        }
        assert!(m.at_goal(&goals, &world));
        assert_eq!(m.desired(), goals[0].pose);
        m.advance(&goals, &mut world);
        assert_eq!(m.desired(), goals[0].pose, "holds");
        assert!(!m.next_goal(&goals, &world));
    }

    #[test]
    fn the_next_goal_starts_after_its_head_start() {
        let mut world = empty_world();
        let start = Isometry3::translation(1.0, 1.0, 0.8);
        let goals = [goal(1.2, 1.0, 0.8, 0.0), goal(2.2, 1.0, 0.8, 0.0)];
        let p = MotionParams {
            pause_steps: 20,
            ..params()
        };
        let mut m = MotionGenerator::new(p, &start, &goals, &world);
        assert_eq!(m.holding(), 0, "the first goal starts at once");
        while !m.at_goal(&goals, &world) {
            m.advance(&goals, &mut world);
        }
        assert!(m.next_goal(&goals, &world));
        let held = m.desired();
        for i in 0..20 {
            assert_eq!(m.peek(&goals, &world), held, "step {i} of the pause");
            assert!(!m.at_goal(&goals, &world));
            m.advance(&goals, &mut world);
            assert_eq!(m.desired(), held, "step {i} of the pause");
        }
        assert_eq!(m.holding(), 0);
        m.advance(&goals, &mut world);
        let moved = (m.desired().translation.vector - held.translation.vector).norm();
        assert!(
            (moved - 0.02).abs() < 1e-9,
            "moves on after the pause: {moved}"
        );
    }

    #[test]
    fn rotation_cap_delays_arrival() {
        let mut world = empty_world();
        let start = Isometry3::translation(1.0, 1.0, 0.8);
        // 0.04 m away but 3 rad to turn: at 0.3 rad/s that takes 100 steps.
        let goals = [goal(1.04, 1.0, 0.8, 3.0)];
        let mut m = MotionGenerator::new(params(), &start, &goals, &world);
        let mut steps = 0;
        while !m.at_goal(&goals, &world) {
            m.advance(&goals, &mut world);
            steps += 1;
            assert!(steps < 1000);
        }
        assert_eq!(steps, 100);
    }

    #[test]
    fn detours_around_tall_obstacles() {
        let mut world = empty_world();
        world.statics.push(Obstacle {
            rect: Rect::from_bounds(2.9, 0.0, 3.1, 4.0),
            height: 2.0,
            kind: ObstacleKind::Wall,
        });
        let start = Isometry3::translation(1.0, 1.0, 0.8);
        let goals = [goal(5.0, 1.0, 0.8, 0.0)];
        let mut m = MotionGenerator::new(params(), &start, &goals, &world);
        let mut max_y: f64 = 0.0;
        for _ in 0..2000 {
            m.advance(&goals, &mut world);
            let p = m.desired().translation.vector;
            max_y = max_y.max(p.y);
            assert!(
                !(2.8..=3.2).contains(&p.x) || p.y > 4.0,
                "through the wall at {p}"
            );
        }
        assert!(m.at_goal(&goals, &world));
        assert!(max_y > 4.0);
        // A low obstacle does not cause a detour.
        world.statics[0].height = 0.5;
        let m = MotionGenerator::new(params(), &start, &goals, &world);
        assert_eq!(m.segment.points.len(), 2);
    }

    #[test]
    fn dilate_matches_the_disk_definition() {
        let (w, h) = (37, 23);
        let cells: Vec<bool> = (0..w * h).map(|i| (i * 7919 + i / 5) % 31 == 0).collect();
        for radius in 0..6 {
            let fast = dilate(&cells, w, h, radius);
            let r = radius as isize;
            for row in 0..h as isize {
                for col in 0..w as isize {
                    let naive = (-r..=r).any(|dr| {
                        (-r..=r).any(|dc| {
                            let (nr, nc) = (row + dr, col + dc);
                            dr * dr + dc * dc <= r * r
                                && (0..h as isize).contains(&nr)
                                && (0..w as isize).contains(&nc)
                                && cells[(nr * w as isize + nc) as usize]
                        })
                    });
                    assert_eq!(
                        fast[(row * w as isize + col) as usize],
                        naive,
                        "r {radius} at {row},{col}"
                    );
                }
            }
        }
    }
}
