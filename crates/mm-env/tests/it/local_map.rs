//! The local map against a brute-force rasterisation: one point-in-shape test
//! per cell centre.

use mm_env::{EnvConfig, Layout, MmEnv, Rect, SceneConfig, World};
use mm_kinematics::BasePose;

/// Occupancy of a world point by the same rule the map states: inside a
/// static obstacle, the door, a mover, or outside the bounds. Also whether the
/// point is within `eps` of any boundary (where two exact methods may differ
/// by rounding).
fn brute(world: &World, x: f64, y: f64, eps: f64) -> (bool, bool) {
    let (x0, y0, x1, y1) = world.bounds;
    let mut rects: Vec<Rect> = world.statics.iter().map(|o| o.rect).collect();
    rects.extend(world.door.map(|d| d.panel()));
    rects.extend(world.movers.iter().map(|m| m.rect));
    let inside = |r: &Rect, m: f64| r.inflated(m).contains(x, y);
    let occupied = x < x0 || x > x1 || y < y0 || y > y1 || rects.iter().any(|r| inside(r, 0.0));
    let near = rects.iter().any(|r| inside(r, eps) != inside(r, -eps))
        || [x - x0, x1 - x, y - y0, y1 - y]
            .iter()
            .any(|d| d.abs() < eps);
    (occupied, near)
}

#[test]
fn local_map_matches_brute_force() {
    let config = EnvConfig::default();
    let (side, res) = (config.map_side, f64::from(config.map_resolution));
    let mut checked = 0;
    for layout in [
        Layout::CrossRoom,
        Layout::Warehouse,
        Layout::HomeScene,
        Layout::DynamicScene,
    ] {
        let scene_config = SceneConfig {
            layout,
            dynamic_obstacles: 3,
            ..SceneConfig::default()
        };
        let mut env = MmEnv::new(config.clone(), scene_config, 20).expect("valid config");
        for seed in 0..3 {
            mm_core::Env::reset(&mut env, seed).expect("reset");
            let world = &env.scene().world;
            let (x0, y0, x1, y1) = world.bounds;
            for k in 0..20 {
                // Poses all over the world, including next to its edges.
                let t = (seed * 20 + k) as f64;
                let base = BasePose::new(
                    x0 + (x1 - x0) * (0.5 + 0.49 * (1.7 * t).sin()),
                    y0 + (y1 - y0) * (0.5 + 0.49 * (2.3 * t).cos()),
                    3.0 * (0.9 * t).sin(),
                );
                let mut map = vec![0.0; side * side];
                world.local_map(&base, side, res, &mut map);
                let (s, c) = base.yaw.sin_cos();
                for row in 0..side {
                    for col in 0..side {
                        let fwd = (side as f64 / 2.0 - row as f64 - 0.5) * res;
                        let left = (side as f64 / 2.0 - col as f64 - 0.5) * res;
                        let (x, y) = (base.x + c * fwd - s * left, base.y + s * fwd + c * left);
                        let (occupied, near) = brute(world, x, y, 1e-6);
                        if near {
                            continue;
                        }
                        checked += 1;
                        assert_eq!(
                            map[row * side + col] == 1.0,
                            occupied,
                            "{layout:?} seed {seed} pose {k} cell ({row}, {col})"
                        );
                    }
                }
            }
        }
    }
    assert!(checked > 200_000, "{checked}");
}
