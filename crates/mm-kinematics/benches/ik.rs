//! Benchmarks of the UR5 kinematics: `cargo bench -p mm-kinematics`.
//!
//! Each benchmark cycles through 1,024 precomputed inputs so that branch
//! prediction cannot memorise one pose.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_kinematics::{JOINTS, Ur5};
use nalgebra::{Isometry3, Translation3};

/// A small deterministic generator (the benchmark needs no statistics).
fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

fn configurations(n: usize) -> Vec<[f64; JOINTS]> {
    let ur5 = Ur5::default();
    let lim = *ur5.limits();
    let mut s = 7;
    (0..n)
        .map(|_| {
            std::array::from_fn(|i| lim.lower[i] + (lim.upper[i] - lim.lower[i]) * lcg(&mut s))
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let ur5 = Ur5::default();
    let qs = configurations(1024);
    let targets: Vec<Isometry3<f64>> = qs.iter().map(|q| ur5.fk(q)).collect();
    // Unreachable: each reachable target pushed 25% farther from the arm base.
    let far: Vec<Isometry3<f64>> = targets
        .iter()
        .map(|t| {
            Isometry3::from_parts(
                Translation3::from(
                    t.translation.vector * 1.25 + t.translation.vector.normalize() * 0.2,
                ),
                t.rotation,
            )
        })
        .filter(|t| ur5.ik(t).is_empty())
        .collect();
    assert!(far.len() > 500, "enough unreachable targets");

    let mut i = 0;
    c.bench_function("fk", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ur5.fk(black_box(&qs[i])))
        })
    });
    let mut i = 0;
    c.bench_function("ik_analytic_all_branches", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ur5.ik(black_box(&targets[i])))
        })
    });
    let mut i = 0;
    c.bench_function("reachable", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ur5.reachable(black_box(&targets[i])))
        })
    });
    let mut i = 0;
    c.bench_function("ik_nearest_exact", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ur5.ik_nearest(black_box(&targets[i]), &qs[i]))
        })
    });
    let mut i = 0;
    c.bench_function("jacobian", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ur5.jacobian(black_box(&qs[i])))
        })
    });
    let mut i = 0;
    let n = far.len();
    c.bench_function("ik_nearest_qp_fallback", |b| {
        b.iter(|| {
            i = (i + 1) % n;
            black_box(ur5.ik_nearest(black_box(&far[i]), &qs[i]))
        })
    });
}

criterion_group!(kinematics, benches);
criterion_main!(kinematics);
