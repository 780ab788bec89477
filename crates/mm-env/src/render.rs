//! Top-down PNG renderings of a scene and an episode's trajectory.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::env::TraceStep;
use crate::geom::{Rect, scan_convex};
use crate::motion::GoalKind;
use crate::scene::{Scene, footprint_rect};
use crate::world::{ObstacleKind, World};
use crate::{Error, Result};

const PX_PER_M: f64 = 40.0;

struct Canvas {
    img: RgbImage,
    x0: f64,
    y1: f64,
}

impl Canvas {
    fn new(world: &World) -> Self {
        let (x0, y0, x1, y1) = world.bounds;
        let w = ((x1 - x0) * PX_PER_M).ceil() as u32 + 1;
        let h = ((y1 - y0) * PX_PER_M).ceil() as u32 + 1;
        Self {
            img: RgbImage::from_pixel(w, h, Rgb([255, 255, 255])),
            x0,
            y1,
        }
    }

    /// World point to continuous pixel coordinates (u right, v down).
    fn px(&self, p: [f64; 2]) -> [f64; 2] {
        [(p[0] - self.x0) * PX_PER_M, (self.y1 - p[1]) * PX_PER_M]
    }

    fn put(&mut self, u: i64, v: i64, c: Rgb<u8>) {
        if u >= 0 && v >= 0 && (u as u32) < self.img.width() && (v as u32) < self.img.height() {
            self.img.put_pixel(u as u32, v as u32, c);
        }
    }

    fn fill_rect(&mut self, r: &Rect, c: Rgb<u8>) {
        let poly = r.corners().map(|p| self.px(p));
        let (w, h) = (self.img.width() as usize, self.img.height() as usize);
        let img = &mut self.img;
        scan_convex(&poly, h, w, |row, c0, c1| {
            for col in c0..=c1 {
                img.put_pixel(col as u32, row as u32, c);
            }
        });
    }

    fn line(&mut self, a: [f64; 2], b: [f64; 2], c: Rgb<u8>) {
        let (pa, pb) = (self.px(a), self.px(b));
        let n = (pb[0] - pa[0])
            .abs()
            .max((pb[1] - pa[1]).abs())
            .ceil()
            .max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.put(
                (pa[0] + t * (pb[0] - pa[0])) as i64,
                (pa[1] + t * (pb[1] - pa[1])) as i64,
                c,
            );
        }
    }

    fn outline(&mut self, r: &Rect, c: Rgb<u8>) {
        let k = r.corners();
        for i in 0..4 {
            self.line(k[i], k[(i + 1) % 4], c);
        }
    }

    fn disk(&mut self, p: [f64; 2], radius_px: f64, c: Rgb<u8>) {
        let q = self.px(p);
        let r = radius_px.ceil() as i64;
        for dv in -r..=r {
            for du in -r..=r {
                if ((du * du + dv * dv) as f64) <= radius_px * radius_px {
                    self.put(q[0] as i64 + du, q[1] as i64 + dv, c);
                }
            }
        }
    }

    fn cross(&mut self, p: [f64; 2], c: Rgb<u8>) {
        let q = self.px(p);
        for d in -3..=3 {
            self.put(q[0] as i64 + d, q[1] as i64 + d, c);
            self.put(q[0] as i64 + d, q[1] as i64 - d, c);
        }
    }
}

fn kind_colour(k: ObstacleKind) -> Rgb<u8> {
    match k {
        ObstacleKind::Wall => Rgb([60, 60, 60]),
        ObstacleKind::Desk => Rgb([181, 136, 99]),
        ObstacleKind::Shelf => Rgb([110, 130, 160]),
        ObstacleKind::Counter => Rgb([150, 150, 120]),
        ObstacleKind::Furniture => Rgb([200, 180, 140]),
        ObstacleKind::Box => Rgb([170, 170, 170]),
    }
}

/// Renders `scene` (its world as it was at the start, the door as it is in
/// `world`) with the trajectory `trace` to a PNG at `path`: obstacles by kind,
/// the door, movers, goals (green pick, yellow handle, orange door open, blue
/// place), base footprints every 20 steps, the base path (blue), the desired
/// (light green) and achieved (dark green) EE paths, IK failures (red dots)
/// and collisions (red crosses).
pub fn render_episode(
    scene: &Scene,
    world: &World,
    footprint: (f64, f64),
    trace: &[TraceStep],
    path: &Path,
) -> Result<()> {
    draw(scene, world, footprint, trace)
        .img
        .save(path)
        .map_err(|e| Error::Image {
            path: path.display().to_string(),
            message: e.to_string(),
        })
}

/// The image [`render_episode`] writes, with the base's footprint after the
/// last step of `trace` (or at the start) filled, as `(width, height,
/// pixels)`: row-major RGB bytes, `3 * width * height` of them, north up.
pub fn render_episode_rgb(
    scene: &Scene,
    world: &World,
    footprint: (f64, f64),
    trace: &[TraceStep],
) -> (u32, u32, Vec<u8>) {
    let mut cv = draw(scene, world, footprint, trace);
    let now = trace.last().map_or(scene.start, |s| s.base);
    cv.fill_rect(&footprint_rect(&now, footprint), Rgb([60, 60, 60]));
    let (w, h) = cv.img.dimensions();
    (w, h, cv.img.into_raw())
}

fn draw(scene: &Scene, world: &World, footprint: (f64, f64), trace: &[TraceStep]) -> Canvas {
    let mut cv = Canvas::new(&scene.world);
    for o in &scene.world.statics {
        cv.fill_rect(&o.rect, kind_colour(o.kind));
    }
    if let Some(d) = &world.door {
        if let Some(d0) = &scene.world.door {
            cv.outline(&d0.panel(), Rgb([200, 120, 60]));
        }
        cv.fill_rect(&d.panel(), Rgb([140, 70, 20]));
    }
    for m in &world.movers {
        cv.fill_rect(&m.rect, Rgb([150, 90, 200]));
    }
    for (i, s) in trace.iter().enumerate() {
        if i % 20 == 0 {
            cv.outline(&footprint_rect(&s.base, footprint), Rgb([170, 200, 240]));
        }
    }
    for w in trace.windows(2) {
        cv.line(
            [w[0].base.x, w[0].base.y],
            [w[1].base.x, w[1].base.y],
            Rgb([30, 90, 220]),
        );
        cv.line(
            [w[0].desired.x, w[0].desired.y],
            [w[1].desired.x, w[1].desired.y],
            Rgb([140, 220, 140]),
        );
        cv.line(
            [w[0].achieved.x, w[0].achieved.y],
            [w[1].achieved.x, w[1].achieved.y],
            Rgb([0, 120, 0]),
        );
    }
    for s in trace {
        if s.info.ik_failure {
            cv.disk([s.achieved.x, s.achieved.y], 2.0, Rgb([230, 0, 0]));
        }
        if s.info.collision {
            cv.cross([s.base.x, s.base.y], Rgb([230, 0, 0]));
        }
    }
    for g in &scene.goals {
        let c = match g.kind {
            GoalKind::Pick => Rgb([0, 180, 0]),
            GoalKind::DoorGrasp => Rgb([230, 200, 0]),
            GoalKind::DoorOpen => Rgb([240, 130, 0]),
            GoalKind::Place => Rgb([0, 90, 255]),
            GoalKind::Reach => Rgb([200, 0, 200]),
        };
        let p = g.pose.translation.vector;
        cv.disk([p.x, p.y], 4.0, c);
    }
    cv.outline(&footprint_rect(&scene.start, footprint), Rgb([0, 0, 0]));
    cv
}
