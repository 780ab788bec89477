//! The world: static obstacles with heights, a hinged door, moving
//! obstacles; collision queries, the robot-centric local map and the global
//! height raster.

use std::f64::consts::FRAC_PI_2;

use mm_kinematics::BasePose;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::geom::{Rect, scan_convex};

/// What a static obstacle is (for rendering and for the scene generators).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObstacleKind {
    /// A wall.
    Wall,
    /// A desk or table the robot picks from or places on.
    Desk,
    /// A shelf.
    Shelf,
    /// A kitchen counter.
    Counter,
    /// Furniture (sofa, bed, wardrobe, chair).
    Furniture,
    /// A random box.
    Box,
}

/// A static obstacle: a footprint and a height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Footprint.
    pub rect: Rect,
    /// Height above the ground, m.
    pub height: f64,
    /// Kind.
    pub kind: ObstacleKind,
}

/// A hinged door. Its panel leaves the hinge along `closed_yaw` when closed
/// and turns by `open_sign * angle` as it opens, towards the side the robot
/// pulls from; the handle is on that side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Door {
    /// Hinge position.
    pub hinge: [f64; 2],
    /// Direction of the closed panel from the hinge, rad.
    pub closed_yaw: f64,
    /// +1 if the door opens counter-clockwise, -1 otherwise.
    pub open_sign: f64,
    /// Panel width (hinge to free edge), m.
    pub width: f64,
    /// Panel thickness, m.
    pub thickness: f64,
    /// Panel height, m.
    pub height: f64,
    /// Current opening angle, rad (0 = closed).
    pub angle: f64,
    /// Opening angle at Goal3, rad.
    pub open_angle: f64,
    /// Distance of the handle from the hinge along the panel, m.
    pub handle_radius: f64,
    /// Distance of the handle from the panel's centre plane, m.
    pub handle_offset: f64,
    /// Height of the handle, m.
    pub handle_height: f64,
}

fn dir(yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c, s]
}

impl Door {
    /// Heading of the panel at opening `angle`.
    pub fn panel_yaw(&self, angle: f64) -> f64 {
        self.closed_yaw + self.open_sign * angle
    }

    /// The panel's footprint at opening `angle`.
    pub fn panel_at(&self, angle: f64) -> Rect {
        let yaw = self.panel_yaw(angle);
        let d = dir(yaw);
        let half = 0.5 * self.width;
        Rect::new(
            self.hinge[0] + half * d[0],
            self.hinge[1] + half * d[1],
            self.width,
            self.thickness,
            yaw,
        )
    }

    /// The panel's footprint now.
    pub fn panel(&self) -> Rect {
        self.panel_at(self.angle)
    }

    /// The grasp pose of the handle at opening `angle`: the flange's z axis
    /// points horizontally at the panel from the pull side, its x axis up.
    pub fn handle_pose(&self, angle: f64) -> Isometry3<f64> {
        let yaw = self.panel_yaw(angle);
        let d = dir(yaw);
        let n = dir(yaw + self.open_sign * FRAC_PI_2); // pull side
        let x = self.hinge[0] + self.handle_radius * d[0] + self.handle_offset * n[0];
        let y = self.hinge[1] + self.handle_radius * d[1] + self.handle_offset * n[1];
        let z_axis = Vector3::new(-n[0], -n[1], 0.0);
        let x_axis = Vector3::z();
        let y_axis = z_axis.cross(&x_axis);
        let rot =
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, z_axis]));
        Isometry3::from_parts(
            Translation3::new(x, y, self.handle_height),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

/// A moving obstacle: constant velocity, bouncing off walls and obstacles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mover {
    /// Footprint.
    pub rect: Rect,
    /// Velocity, m/s.
    pub velocity: [f64; 2],
    /// Height, m.
    pub height: f64,
}

/// A global raster of obstacle heights (max height per cell, 0 = free).
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    /// Cell size, m.
    pub resolution: f64,
    /// World x of the raster's left edge.
    pub x0: f64,
    /// World y of the raster's bottom edge.
    pub y0: f64,
    /// Columns.
    pub width: usize,
    /// Rows (row 0 at `y0`).
    pub height: usize,
    /// Heights, row-major.
    pub data: Vec<f32>,
}

impl Raster {
    /// The cell containing a world point, if inside.
    pub fn cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let c = ((x - self.x0) / self.resolution).floor();
        let r = ((y - self.y0) / self.resolution).floor();
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.width && (r as usize) < self.height)
            .then_some((r as usize, c as usize))
    }

    /// The world centre of cell `(r, c)`.
    pub fn centre(&self, r: usize, c: usize) -> [f64; 2] {
        [
            self.x0 + (c as f64 + 0.5) * self.resolution,
            self.y0 + (r as f64 + 0.5) * self.resolution,
        ]
    }

    /// Raises cells whose centres lie in `rect` to at least `h`.
    pub fn add(&mut self, rect: &Rect, h: f32) {
        let inv = 1.0 / self.resolution;
        let poly = rect
            .corners()
            .map(|p| [(p[0] - self.x0) * inv, (p[1] - self.y0) * inv]);
        let w = self.width;
        let data = &mut self.data;
        scan_convex(&poly, self.height, self.width, |r, c0, c1| {
            for v in &mut data[r * w + c0..=r * w + c1] {
                *v = v.max(h);
            }
        });
    }
}

/// The world of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Bounds `(x0, y0, x1, y1)`: outside is occupied.
    pub bounds: (f64, f64, f64, f64),
    /// Static obstacles.
    pub statics: Vec<Obstacle>,
    /// The door, if the scene has one.
    pub door: Option<Door>,
    /// Moving obstacles.
    pub movers: Vec<Mover>,
}

impl World {
    /// Whether a footprint leaves the bounds or overlaps any obstacle.
    pub fn collides(&self, footprint: &Rect) -> bool {
        self.collides_static(footprint)
            || self.door.is_some_and(|d| footprint.intersects(&d.panel()))
            || self.movers.iter().any(|m| footprint.intersects(&m.rect))
    }

    /// [`World::collides`] ignoring the door and the movers.
    pub fn collides_static(&self, footprint: &Rect) -> bool {
        let (x0, y0, x1, y1) = self.bounds;
        let (ax0, ay0, ax1, ay1) = footprint.aabb();
        if ax0 < x0 || ay0 < y0 || ax1 > x1 || ay1 > y1 {
            return true;
        }
        self.statics.iter().any(|o| footprint.intersects(&o.rect))
    }

    /// The distance from `origin` along the unit direction `dir` to the first
    /// occupied point (an obstacle, the door, a mover or the bounds), at
    /// most `max` (0 when `origin` is occupied): a noiseless planar range
    /// finder.
    pub fn ray_distance(&self, origin: [f64; 2], dir: [f64; 2], max: f64) -> f64 {
        let (x0, y0, x1, y1) = self.bounds;
        let mut best = max;
        for (o, d, lo, hi) in [(origin[0], dir[0], x0, x1), (origin[1], dir[1], y0, y1)] {
            if o < lo || o > hi {
                return 0.0;
            }
            if d > 1e-15 {
                best = best.min((hi - o) / d);
            } else if d < -1e-15 {
                best = best.min((lo - o) / d);
            }
        }
        let rects = self
            .statics
            .iter()
            .map(|o| o.rect)
            .chain(self.door.map(|d| d.panel()))
            .chain(self.movers.iter().map(|m| m.rect));
        for r in rects {
            if let Some(t) = r.ray_entry(origin, dir, best) {
                best = best.min(t);
            }
        }
        best
    }

    /// Moves the movers by one step of `dt`, reflecting a velocity component
    /// when the move would leave the bounds, hit a static obstacle or enter
    /// `robot` (the base footprint). Returns whether a mover bounced off the
    /// robot (a contact, counted as a collision by the environment).
    pub fn step_movers(&mut self, dt: f64, robot: Option<&Rect>) -> bool {
        let mut contact = false;
        for i in 0..self.movers.len() {
            let (rect, velocity, hit) = self.mover_step(&self.movers[i], dt, robot);
            self.movers[i].rect = rect;
            self.movers[i].velocity = velocity;
            contact |= hit;
        }
        contact
    }

    /// One mover's next footprint and velocity, and whether it touched `robot`.
    fn mover_step(&self, m: &Mover, dt: f64, robot: Option<&Rect>) -> (Rect, [f64; 2], bool) {
        let blocked = |r: &Rect| self.collides_static(r) || robot.is_some_and(|b| b.intersects(r));
        let shifted = |v: [f64; 2], ax: bool, ay: bool| {
            let mut r = m.rect;
            if ax {
                r.cx += v[0] * dt;
            }
            if ay {
                r.cy += v[1] * dt;
            }
            r
        };
        let moved = shifted(m.velocity, true, true);
        if !blocked(&moved) {
            return (moved, m.velocity, false);
        }
        let contact = robot.is_some_and(|b| b.intersects(&moved));
        // Reflect each axis whose move alone is blocked; stay put if the
        // reflected move is still blocked.
        let mut v = m.velocity;
        if blocked(&shifted(v, true, false)) {
            v[0] = -v[0];
        }
        if blocked(&shifted(v, false, true)) {
            v[1] = -v[1];
        }
        let next = shifted(v, true, true);
        (if blocked(&next) { m.rect } else { next }, v, contact)
    }

    /// Writes the robot-centric local occupancy map for a base at `base`:
    /// `side x side` cells of `res` metres, row 0 the far edge ahead, column 0
    /// the robot's left; a cell is 1 when its centre lies in an obstacle, the
    /// door, a mover or outside the bounds, else 0.
    pub fn local_map(&self, base: &BasePose, side: usize, res: f64, out: &mut [f32]) {
        debug_assert_eq!(out.len(), side * side);
        out.fill(0.0);
        let (s, c) = base.yaw.sin_cos();
        let half = 0.5 * side as f64;
        let inv = 1.0 / res;
        let reach = half * res * std::f64::consts::SQRT_2;
        let to_grid = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - base.x, p[1] - base.y);
            let fwd = c * dx + s * dy;
            let left = -s * dx + c * dy;
            [half - left * inv, half - fwd * inv]
        };
        let mut fill_rect = |rect: &Rect| {
            let (dx, dy) = (rect.cx - base.x, rect.cy - base.y);
            let r = reach + rect.radius();
            if dx * dx + dy * dy > r * r {
                return;
            }
            let poly = rect.corners().map(to_grid);
            scan_convex(&poly, side, side, |row, c0, c1| {
                out[row * side + c0..=row * side + c1].fill(1.0)
            });
        };
        for o in &self.statics {
            fill_rect(&o.rect);
        }
        if let Some(d) = &self.door {
            fill_rect(&d.panel());
        }
        for m in &self.movers {
            fill_rect(&m.rect);
        }
        // Outside the bounds, only when the patch reaches beyond them.
        let (x0, y0, x1, y1) = self.bounds;
        if base.x - reach < x0 || base.y - reach < y0 || base.x + reach > x1 || base.y + reach > y1
        {
            for row in 0..side {
                let fwd = (half - row as f64 - 0.5) * res;
                for col in 0..side {
                    let left = (half - col as f64 - 0.5) * res;
                    let x = base.x + c * fwd - s * left;
                    let y = base.y + s * fwd + c * left;
                    if x < x0 || x > x1 || y < y0 || y > y1 {
                        out[row * side + col] = 1.0;
                    }
                }
            }
        }
    }

    /// A raster of the static obstacles' heights (plus the door at its
    /// current angle, as a 2 m tall panel) at `resolution`.
    pub fn height_raster(&self, resolution: f64) -> Raster {
        let (x0, y0, x1, y1) = self.bounds;
        let width = ((x1 - x0) / resolution).ceil() as usize;
        let height = ((y1 - y0) / resolution).ceil() as usize;
        let mut raster = Raster {
            resolution,
            x0,
            y0,
            width,
            height,
            data: vec![0.0; width * height],
        };
        for o in &self.statics {
            raster.add(&o.rect, o.height as f32);
        }
        if let Some(d) = &self.door {
            raster.add(&d.panel(), d.height as f32);
        }
        raster
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> World {
        World {
            bounds: (0.0, 0.0, 10.0, 8.0),
            statics: vec![Obstacle {
                rect: Rect::new(5.0, 4.0, 1.0, 2.0, 0.3),
                height: 0.8,
                kind: ObstacleKind::Box,
            }],
            door: None,
            movers: vec![Mover {
                rect: Rect::new(2.0, 2.0, 0.4, 0.4, 0.0),
                velocity: [1.0, 0.0],
                height: 1.0,
            }],
        }
    }

    #[test]
    fn ray_distance_to_bounds_obstacles_and_movers() {
        let w = world();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        // To the bounds, capped at max.
        assert!(close(w.ray_distance([8.0, 6.0], [1.0, 0.0], 10.0), 2.0));
        assert!(close(w.ray_distance([8.0, 6.0], [0.0, -1.0], 1.0), 1.0));
        // To the mover's near side (x = 1.8), and to the box.
        assert!(close(w.ray_distance([0.5, 2.0], [1.0, 0.0], 10.0), 1.3));
        let to_box = w.ray_distance([5.0, 0.5], [0.0, 1.0], 10.0);
        assert!(to_box > 1.5 && to_box < 3.0, "{to_box}");
        // Occupied or outside: 0.
        assert_eq!(w.ray_distance([5.0, 4.0], [1.0, 0.0], 10.0), 0.0);
        assert_eq!(w.ray_distance([-1.0, 4.0], [1.0, 0.0], 10.0), 0.0);
    }

    #[test]
    fn collision_with_bounds_obstacles_and_movers() {
        let w = world();
        let fp = |x, y, yaw| Rect::new(x, y, 0.99, 0.67, yaw);
        assert!(!w.collides(&fp(8.0, 6.0, 0.0)));
        assert!(w.collides(&fp(0.3, 6.0, 0.0)), "out of bounds");
        assert!(w.collides(&fp(5.0, 4.0, 1.0)), "box");
        assert!(w.collides(&fp(2.5, 2.0, 0.0)), "mover");
        assert!(!w.collides_static(&fp(2.5, 2.0, 0.0)));
    }

    #[test]
    fn movers_bounce_off_walls() {
        let mut w = world();
        w.movers[0].rect.cx = 9.75;
        w.step_movers(0.1, None);
        assert_eq!(w.movers[0].velocity, [-1.0, 0.0]);
        assert!(w.movers[0].rect.cx < 9.75 + 1e-12);
    }

    #[test]
    fn door_handle_swings_about_the_hinge() {
        let d = Door {
            hinge: [0.0, 0.0],
            closed_yaw: FRAC_PI_2,
            open_sign: 1.0,
            width: 1.0,
            thickness: 0.04,
            height: 2.0,
            angle: 0.0,
            open_angle: FRAC_PI_2,
            handle_radius: 0.85,
            handle_offset: 0.07,
            handle_height: 1.0,
        };
        let closed = d.handle_pose(0.0).translation.vector;
        assert!((closed - Vector3::new(-0.07, 0.85, 1.0)).norm() < 1e-12);
        let open = d.handle_pose(FRAC_PI_2).translation.vector;
        assert!((open - Vector3::new(-0.85, -0.07, 1.0)).norm() < 1e-12);
        // The gripper points at the panel: +x when closed (from the -x side).
        let z = d.handle_pose(0.0).rotation * Vector3::z();
        assert!((z - Vector3::x()).norm() < 1e-12);
        let p = d.panel_at(FRAC_PI_2);
        assert!((p.cx + 0.5).abs() < 1e-12 && p.cy.abs() < 1e-12);
    }
}
