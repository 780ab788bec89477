//! Planar geometry: oriented rectangles, their exact rasterisation onto grids,
//! and footprint collision through parry2d.

use parry2d::math::{Pose, Vector};
use parry2d::query::details::intersection_test_cuboid_cuboid;
use parry2d::shape::Cuboid;

/// An oriented rectangle: centre, half extents along its own axes, heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Centre x, m.
    pub cx: f64,
    /// Centre y, m.
    pub cy: f64,
    /// Half extent along the rectangle's x axis, m.
    pub hx: f64,
    /// Half extent along the rectangle's y axis, m.
    pub hy: f64,
    /// Heading of the rectangle's x axis, rad.
    pub yaw: f64,
}

impl Rect {
    /// An axis-aligned rectangle from its corners.
    pub fn from_bounds(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Self {
            cx: 0.5 * (x0 + x1),
            cy: 0.5 * (y0 + y1),
            hx: 0.5 * (x1 - x0).abs(),
            hy: 0.5 * (y1 - y0).abs(),
            yaw: 0.0,
        }
    }

    /// A rectangle of size `(sx, sy)` centred at `(cx, cy)` turned by `yaw`.
    pub fn new(cx: f64, cy: f64, sx: f64, sy: f64, yaw: f64) -> Self {
        Self {
            cx,
            cy,
            hx: 0.5 * sx,
            hy: 0.5 * sy,
            yaw,
        }
    }

    /// The four corners, counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw.sin_cos();
        let (ux, uy) = (c * self.hx, s * self.hx);
        let (vx, vy) = (-s * self.hy, c * self.hy);
        [
            [self.cx - ux - vx, self.cy - uy - vy],
            [self.cx + ux - vx, self.cy + uy - vy],
            [self.cx + ux + vx, self.cy + uy + vy],
            [self.cx - ux + vx, self.cy - uy + vy],
        ]
    }

    /// Whether the point lies in the closed rectangle.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        let lx = c * dx + s * dy;
        let ly = -s * dx + c * dy;
        lx.abs() <= self.hx && ly.abs() <= self.hy
    }

    /// Whether the closed segment `a`-`b` meets the closed rectangle (slab
    /// test in the rectangle's frame).
    pub fn intersects_segment(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.clip_segment(a, b).is_some()
    }

    /// The distance along the ray from `origin` in the unit direction `dir`
    /// at which it enters the closed rectangle, if it does within `max`
    /// (0 when `origin` lies inside).
    pub fn ray_entry(&self, origin: [f64; 2], dir: [f64; 2], max: f64) -> Option<f64> {
        let end = [origin[0] + max * dir[0], origin[1] + max * dir[1]];
        self.clip_segment(origin, end).map(|(t0, _)| t0 * max)
    }

    /// The parameters `0 <= t0 <= t1 <= 1` of the part of the segment
    /// `a`-`b` inside the closed rectangle (slab test in its frame).
    fn clip_segment(&self, a: [f64; 2], b: [f64; 2]) -> Option<(f64, f64)> {
        let (s, c) = self.yaw.sin_cos();
        let local = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - self.cx, p[1] - self.cy);
            (c * dx + s * dy, -s * dx + c * dy)
        };
        let (p0, p1) = (local(a), local(b));
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (start, end, half) in [(p0.0, p1.0, self.hx), (p0.1, p1.1, self.hy)] {
            let d = end - start;
            if d.abs() < 1e-15 {
                if start.abs() > half {
                    return None;
                }
                continue;
            }
            let (mut lo, mut hi) = ((-half - start) / d, (half - start) / d);
            if lo > hi {
                std::mem::swap(&mut lo, &mut hi);
            }
            t0 = t0.max(lo);
            t1 = t1.min(hi);
            if t0 > t1 {
                return None;
            }
        }
        Some((t0, t1))
    }

    /// The distance from the centre to the boundary along the unit
    /// direction `(cos, sin)` given in the rectangle's own frame.
    pub fn support_along(&self, cos: f64, sin: f64) -> f64 {
        let along = |half: f64, v: f64| {
            if v.abs() < 1e-12 {
                f64::INFINITY
            } else {
                half / v.abs()
            }
        };
        along(self.hx, cos).min(along(self.hy, sin))
    }

    /// Radius of the circumscribed circle.
    pub fn radius(&self) -> f64 {
        (self.hx * self.hx + self.hy * self.hy).sqrt()
    }

    /// Axis-aligned bounds `(x0, y0, x1, y1)`.
    pub fn aabb(&self) -> (f64, f64, f64, f64) {
        let (s, c) = self.yaw.sin_cos();
        let ex = (c * self.hx).abs() + (s * self.hy).abs();
        let ey = (s * self.hx).abs() + (c * self.hy).abs();
        (self.cx - ex, self.cy - ey, self.cx + ex, self.cy + ey)
    }

    /// The same rectangle grown by `margin` on every side.
    pub fn inflated(&self, margin: f64) -> Self {
        Self {
            hx: self.hx + margin,
            hy: self.hy + margin,
            ..*self
        }
    }

    fn pose(&self) -> Pose {
        Pose::new(Vector::new(self.cx as f32, self.cy as f32), self.yaw as f32)
    }

    fn cuboid(&self) -> Cuboid {
        Cuboid::new(Vector::new(self.hx as f32, self.hy as f32))
    }

    /// Whether two rectangles overlap: parry2d's separating-axis test, after
    /// two cheap rejections (the circumscribed circles, then the smaller
    /// rectangle's circle against the larger rectangle, which settles long
    /// walls without the full test).
    pub fn intersects(&self, other: &Rect) -> bool {
        let (dx, dy) = (other.cx - self.cx, other.cy - self.cy);
        let (ra, rb) = (self.radius(), other.radius());
        let r = ra + rb;
        if dx * dx + dy * dy > r * r {
            return false;
        }
        let (small, big, r_small) = if ra <= rb {
            (self, other, ra)
        } else {
            (other, self, rb)
        };
        let (s, c) = big.yaw.sin_cos();
        let (ex, ey) = (small.cx - big.cx, small.cy - big.cy);
        let gx = ((c * ex + s * ey).abs() - big.hx).max(0.0);
        let gy = ((-s * ex + c * ey).abs() - big.hy).max(0.0);
        if gx * gx + gy * gy > r_small * r_small {
            return false;
        }
        let pos12 = self.pose().inv_mul(&other.pose());
        intersection_test_cuboid_cuboid(&pos12, &self.cuboid(), &other.cuboid())
    }
}

/// Rasterises a convex polygon given in continuous grid coordinates
/// (`u` = column, `v` = row, cell `(r, c)` has its centre at `(c + 0.5, r + 0.5)`)
/// onto a `rows x cols` grid: calls `fill(r, c0, c1)` for every row with the
/// inclusive column span of cells whose centres lie in the closed polygon.
pub(crate) fn scan_convex(
    poly: &[[f64; 2]],
    rows: usize,
    cols: usize,
    mut fill: impl FnMut(usize, usize, usize),
) {
    let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in poly {
        vmin = vmin.min(p[1]);
        vmax = vmax.max(p[1]);
    }
    let r0 = (vmin - 0.5).ceil().max(0.0);
    let r1 = (vmax - 0.5).floor().min(rows as f64 - 1.0);
    if r0 > r1 {
        return;
    }
    let n = poly.len();
    for r in r0 as usize..=r1 as usize {
        let v = r as f64 + 0.5;
        let (mut umin, mut umax) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let (lo, hi) = if a[1] <= b[1] { (a, b) } else { (b, a) };
            if v < lo[1] || v > hi[1] {
                continue;
            }
            let u = if hi[1] - lo[1] > 1e-12 {
                lo[0] + (v - lo[1]) * (hi[0] - lo[0]) / (hi[1] - lo[1])
            } else {
                umin = umin.min(lo[0].min(hi[0]));
                umax = umax.max(lo[0].max(hi[0]));
                continue;
            };
            umin = umin.min(u);
            umax = umax.max(u);
        }
        if umin > umax {
            continue;
        }
        let c0 = (umin - 0.5).ceil().max(0.0);
        let c1 = (umax - 0.5).floor().min(cols as f64 - 1.0);
        if c0 <= c1 {
            fill(r, c0 as usize, c1 as usize);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;

    use super::*;

    #[test]
    fn rect_queries() {
        let r = Rect::new(1.0, 2.0, 2.0, 1.0, std::f64::consts::FRAC_PI_2);
        assert!(r.contains(1.0, 2.9));
        assert!(!r.contains(1.9, 2.0));
        let (x0, y0, x1, y1) = r.aabb();
        assert!(
            (x0 - 0.5).abs() < 1e-12
                && (y1 - 3.0).abs() < 1e-12
                && (x1 - 1.5).abs() < 1e-12
                && (y0 - 1.0).abs() < 1e-12
        );
        let other = Rect::new(1.0, 3.2, 0.5, 0.5, 0.3);
        assert!(r.intersects(&other));
        assert!(!r.intersects(&Rect::new(3.0, 2.0, 0.5, 0.5, 0.0)));
    }

    #[test]
    fn scan_matches_point_tests() {
        let rect = Rect::new(5.3, 4.1, 4.0, 2.5, 0.7);
        let poly = rect.corners();
        let mut grid = [[false; 12]; 10];
        scan_convex(&poly, 10, 12, |r, c0, c1| {
            grid[r][c0..=c1].fill(true);
        });
        for (r, row) in grid.iter().enumerate() {
            for (c, &cell) in row.iter().enumerate() {
                assert_eq!(
                    cell,
                    rect.contains(c as f64 + 0.5, r as f64 + 0.5),
                    "cell {r},{c}"
                );
            }
        }
    }

    /// Separation along the best separating axis of the two rectangles'
    /// four edge normals (f64): positive when apart, negative when overlapping.
    fn sat_margin(a: &Rect, b: &Rect) -> f64 {
        let axes = [a.yaw, a.yaw + FRAC_PI_2, b.yaw, b.yaw + FRAC_PI_2];
        axes.iter()
            .map(|&t| {
                let (s, c) = t.sin_cos();
                let project = |r: &Rect| {
                    let k = r.corners().map(|p| c * p[0] + s * p[1]);
                    let lo = k.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = k.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    (lo, hi)
                };
                let ((alo, ahi), (blo, bhi)) = (project(a), project(b));
                (blo - ahi).max(alo - bhi)
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    #[test]
    fn ray_entry_and_support() {
        let r = Rect::new(3.0, 0.0, 2.0, 1.0, 0.0);
        assert_eq!(r.ray_entry([0.0, 0.0], [1.0, 0.0], 10.0), Some(2.0));
        assert_eq!(r.ray_entry([0.0, 0.0], [1.0, 0.0], 1.5), None, "beyond max");
        assert_eq!(r.ray_entry([0.0, 0.0], [-1.0, 0.0], 10.0), None, "behind");
        assert_eq!(
            r.ray_entry([3.0, 0.0], [0.0, 1.0], 10.0),
            Some(0.0),
            "inside"
        );
        // Turned by 90 degrees the rectangle is 1 m wide along x.
        let t = Rect::new(3.0, 0.0, 2.0, 1.0, std::f64::consts::FRAC_PI_2);
        let hit = t.ray_entry([0.0, 0.0], [1.0, 0.0], 10.0).expect("hit");
        assert!((hit - 2.5).abs() < 1e-12, "{hit}");
        // A 2 x 1 rectangle's boundary from its centre.
        assert!((r.support_along(1.0, 0.0) - 1.0).abs() < 1e-12);
        assert!((r.support_along(0.0, -1.0) - 0.5).abs() < 1e-12);
        let d = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (r.support_along(d, d) - 0.5 / d).abs() < 1e-12,
            "the long side's corner is farther"
        );
    }

    #[test]
    fn segment_queries() {
        let r = Rect::new(0.0, 0.0, 2.0, 1.0, 0.5);
        // Through the centre, wholly inside, wholly outside, touching a corner.
        assert!(r.intersects_segment([-3.0, 0.0], [3.0, 0.0]));
        assert!(r.intersects_segment([0.1, 0.1], [0.2, 0.0]));
        assert!(!r.intersects_segment([3.0, 3.0], [4.0, 2.0]));
        let corner = r.corners()[2];
        assert!(r.intersects_segment(corner, [corner[0] + 1.0, corner[1] + 2.0]));
        // Against dense point sampling along random segments.
        for i in 0..500 {
            let f = f64::from(i);
            let a = [(f * 0.37).sin() * 2.5, (f * 0.91).cos() * 2.5];
            let b = [(f * 0.53).cos() * 2.5, (f * 0.29).sin() * 2.5];
            let sampled = (0..=4000).any(|k| {
                let t = f64::from(k) / 4000.0;
                r.contains(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            });
            if sampled {
                assert!(r.intersects_segment(a, b), "{a:?} {b:?}");
            } else if r.intersects_segment(a, b) {
                // Only grazing contacts may slip between the samples.
                assert!(!r.inflated(-1e-3).intersects_segment(a, b), "{a:?} {b:?}");
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn intersects_matches_an_exact_separating_axis_test(
            ax in -3.0..3.0f64, ay in -3.0..3.0f64, asx in 0.05..6.0f64, asy in 0.05..2.0f64, ayaw in -4.0..4.0f64,
            bx in -3.0..3.0f64, by in -3.0..3.0f64, bsx in 0.05..2.0f64, bsy in 0.05..2.0f64, byaw in -4.0..4.0f64,
        ) {
            let a = Rect::new(ax, ay, asx, asy, ayaw);
            let b = Rect::new(bx, by, bsx, bsy, byaw);
            let margin = sat_margin(&a, &b);
            // parry works in f32: leave out contacts within its precision.
            proptest::prop_assume!(margin.abs() > 1e-4);
            proptest::prop_assert_eq!(a.intersects(&b), margin < 0.0);
            proptest::prop_assert_eq!(b.intersects(&a), margin < 0.0);
        }
    }
}
