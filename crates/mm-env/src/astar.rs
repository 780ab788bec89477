//! A* on an occupancy grid (8-connected, octile heuristic) with
//! line-of-sight smoothing of the result.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// A boolean grid of blocked cells, row-major, with its world placement.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Cell size, m.
    pub resolution: f64,
    /// World x of the left edge.
    pub x0: f64,
    /// World y of the bottom edge.
    pub y0: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Blocked cells.
    pub blocked: Vec<bool>,
}

#[derive(Clone, Copy, PartialEq)]
struct Node {
    f: f64,
    index: usize,
}

impl Eq for Node {}

impl Ord for Node {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on f, ties broken by index for determinism.
        other
            .f
            .total_cmp(&self.f)
            .then_with(|| other.index.cmp(&self.index))
    }
}

impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The 8 neighbour offsets, straight ones first.
const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, 0),
    (1, 0),
    (0, -1),
    (0, 1),
    (-1, -1),
    (-1, 1),
    (1, -1),
    (1, 1),
];

impl Grid {
    /// The free neighbours of cell `index` with their step lengths in cells,
    /// without cutting corners past blocked cells.
    fn free_neighbours(&self, index: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (w, h) = (self.width as isize, self.height as isize);
        let (r, c) = ((index / self.width) as isize, (index % self.width) as isize);
        NEIGHBOURS.iter().filter_map(move |&(dr, dc)| {
            let (nr, nc) = (r + dr, c + dc);
            if nr < 0 || nc < 0 || nr >= h || nc >= w {
                return None;
            }
            let ni = (nr * w + nc) as usize;
            let diagonal = dr != 0 && dc != 0;
            let corner = diagonal
                && (self.blocked[((r + dr) * w + c) as usize]
                    || self.blocked[(r * w + c + dc) as usize]);
            (!self.blocked[ni] && !corner).then_some((
                ni,
                if diagonal {
                    std::f64::consts::SQRT_2
                } else {
                    1.0
                },
            ))
        })
    }

    /// The cell of a world point, clamped into the grid.
    pub fn cell(&self, p: [f64; 2]) -> (usize, usize) {
        let c = ((p[0] - self.x0) / self.resolution)
            .floor()
            .clamp(0.0, self.width as f64 - 1.0);
        let r = ((p[1] - self.y0) / self.resolution)
            .floor()
            .clamp(0.0, self.height as f64 - 1.0);
        (r as usize, c as usize)
    }

    /// The world centre of a cell.
    pub fn centre(&self, (r, c): (usize, usize)) -> [f64; 2] {
        [
            self.x0 + (c as f64 + 0.5) * self.resolution,
            self.y0 + (r as f64 + 0.5) * self.resolution,
        ]
    }

    /// Whether the cell is blocked.
    pub fn is_blocked(&self, (r, c): (usize, usize)) -> bool {
        self.blocked[r * self.width + c]
    }

    /// Unblocks every cell within `radius` of `p`.
    pub fn clear_disk(&mut self, p: [f64; 2], radius: f64) {
        let (r0, c0) = self.cell([p[0] - radius, p[1] - radius]);
        let (r1, c1) = self.cell([p[0] + radius, p[1] + radius]);
        for r in r0..=r1 {
            for c in c0..=c1 {
                let q = self.centre((r, c));
                if (q[0] - p[0]).hypot(q[1] - p[1]) <= radius {
                    self.blocked[r * self.width + c] = false;
                }
            }
        }
    }

    /// Whether the straight segment between two world points crosses no
    /// blocked cell (sampled every quarter cell).
    pub fn line_of_sight(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / (0.25 * self.resolution)).ceil().max(1.0) as usize;
        (0..=n).all(|i| {
            let t = i as f64 / n as f64;
            !self.is_blocked(self.cell([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]))
        })
    }

    /// The free cells 8-connected to `start`'s cell without cutting corners
    /// (as `path` moves). A diagonal step is allowed only when both cells
    /// beside it are free, so it can be replaced by two side steps: the set is
    /// the 4-connected component, filled here with a plain stack.
    pub fn flood(&self, start: [f64; 2]) -> Vec<bool> {
        let (w, h) = (self.width, self.height);
        let s = self.cell(start);
        let mut seen = vec![false; w * h];
        let first = s.0 * w + s.1;
        if self.blocked[first] {
            return seen;
        }
        let mut stack = Vec::with_capacity(w + h);
        stack.push(first);
        seen[first] = true;
        while let Some(i) = stack.pop() {
            let (r, c) = (i / w, i % w);
            let mut visit = |j: usize| {
                if !seen[j] && !self.blocked[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if c > 0 {
                visit(i - 1);
            }
            if c + 1 < w {
                visit(i + 1);
            }
            if r > 0 {
                visit(i - w);
            }
            if r + 1 < h {
                visit(i + w);
            }
        }
        seen
    }

    /// Path lengths (m) of the shortest 8-connected paths (no corner
    /// cutting, as in `path`) from `start` to every cell (infinite where
    /// unreachable), by Dijkstra.
    pub fn distance_field(&self, start: [f64; 2]) -> Vec<f64> {
        let (w, h) = (self.width, self.height);
        let s = self.cell(start);
        let si = s.0 * w + s.1;
        let mut dist = vec![f64::INFINITY; w * h];
        let mut open = BinaryHeap::new();
        dist[si] = 0.0;
        open.push(Node { f: 0.0, index: si });
        while let Some(Node { f, index }) = open.pop() {
            if f > dist[index] {
                continue;
            }
            for (ni, step) in self.free_neighbours(index) {
                let d = f + step * self.resolution;
                if d < dist[ni] {
                    dist[ni] = d;
                    open.push(Node { f: d, index: ni });
                }
            }
        }
        dist
    }

    /// The shortest 8-connected path of cells from `start` to `goal` (both
    /// world points), as world points from `start` to `goal` smoothed by line
    /// of sight. `None` if the goal cannot be reached.
    pub fn path(&self, start: [f64; 2], goal: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let (w, h) = (self.width, self.height);
        let s = self.cell(start);
        let g = self.cell(goal);
        let (si, gi) = (s.0 * w + s.1, g.0 * w + g.1);
        if self.blocked[si] || self.blocked[gi] {
            return None;
        }
        let heuristic = |i: usize| {
            let (r, c) = (i / w, i % w);
            let dr = r.abs_diff(g.0) as f64;
            let dc = c.abs_diff(g.1) as f64;
            dr.max(dc) + (std::f64::consts::SQRT_2 - 1.0) * dr.min(dc)
        };
        let mut cost = vec![f64::INFINITY; w * h];
        let mut parent = vec![usize::MAX; w * h];
        let mut closed = vec![false; w * h];
        let mut open = BinaryHeap::new();
        cost[si] = 0.0;
        open.push(Node {
            f: heuristic(si),
            index: si,
        });
        while let Some(Node { index, .. }) = open.pop() {
            if index == gi {
                break;
            }
            if closed[index] {
                continue;
            }
            closed[index] = true;
            for (ni, step) in self.free_neighbours(index) {
                let nc_cost = cost[index] + step;
                if !closed[ni] && nc_cost < cost[ni] {
                    cost[ni] = nc_cost;
                    parent[ni] = index;
                    open.push(Node {
                        f: nc_cost + heuristic(ni),
                        index: ni,
                    });
                }
            }
        }
        if !cost[gi].is_finite() {
            return None;
        }
        let mut cells = vec![gi];
        let mut i = gi;
        while i != si {
            i = parent[i];
            cells.push(i);
        }
        cells.reverse();
        let mut points: Vec<[f64; 2]> =
            cells.iter().map(|&i| self.centre((i / w, i % w))).collect();
        points[0] = start;
        let last = points.len() - 1;
        points[last] = goal;
        // Line-of-sight smoothing (string pulling).
        let mut out = vec![points[0]];
        let mut anchor = 0;
        while anchor < last {
            let mut next = anchor + 1;
            for j in (anchor + 1..=last).rev() {
                if self.line_of_sight(points[anchor], points[j]) {
                    next = j;
                    break;
                }
            }
            out.push(points[next]);
            anchor = next;
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_goes_around_a_wall() {
        // 20 x 20 cells of 0.1 m with a wall at column 10, open at the top rows.
        let mut blocked = vec![false; 400];
        for r in 0..16 {
            blocked[r * 20 + 10] = true;
        }
        let grid = Grid {
            resolution: 0.1,
            x0: 0.0,
            y0: 0.0,
            width: 20,
            height: 20,
            blocked,
        };
        let path = grid.path([0.25, 0.25], [1.75, 0.25]).expect("reachable");
        assert_eq!(path[0], [0.25, 0.25]);
        assert_eq!(*path.last().expect("non-empty"), [1.75, 0.25]);
        for w in path.windows(2) {
            assert!(grid.line_of_sight(w[0], w[1]));
        }
        assert!(path.iter().any(|p| p[1] > 1.5), "goes over the wall's end");
        assert!(!grid.line_of_sight([0.25, 0.25], [1.75, 0.25]));
    }

    #[test]
    fn enclosed_goal_is_unreachable() {
        let mut blocked = vec![false; 100];
        for i in 0..10 {
            blocked[50 + i] = true;
        }
        let grid = Grid {
            resolution: 1.0,
            x0: 0.0,
            y0: 0.0,
            width: 10,
            height: 10,
            blocked,
        };
        assert!(grid.path([0.5, 0.5], [0.5, 9.5]).is_none());
    }

    #[test]
    fn flood_is_the_corner_free_8_connected_component() {
        let (w, h) = (41, 29);
        let grid = Grid {
            resolution: 0.1,
            x0: 0.0,
            y0: 0.0,
            width: w,
            height: h,
            blocked: (0..w * h).map(|i| (i * 7919 + i / 3) % 5 == 0).collect(),
        };
        let mut reached = 0;
        for start in [[0.05, 0.05], [2.0, 1.4], [3.9, 2.7]] {
            let fast = grid.flood(start);
            // Reference: a search over `free_neighbours` (8 moves, no corner cutting).
            let s = grid.cell(start);
            let mut seen = vec![false; w * h];
            let first = s.0 * w + s.1;
            if !grid.blocked[first] {
                let mut stack = vec![first];
                seen[first] = true;
                while let Some(i) = stack.pop() {
                    for (j, _) in grid.free_neighbours(i) {
                        if !seen[j] {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
            assert_eq!(fast, seen, "from {start:?}");
            reached += fast.iter().filter(|&&v| v).count();
        }
        assert!(reached > 100, "{reached}");
    }
}
