//! `cargo bench -p mm-nn`: pieces of the CPU training path on their own.
//! `adam_step/critic`: one Adam step over the SAC critic's parameters
//! (twin heads and the 8/16/16 map encoder: 315,000 values in 16 tensors)
//! with gradients of 1e-3; `adam_step/critic_tiny_grads` with gradients of
//! 1e-21, whose squares are subnormal (what entries with no gradient do to
//! Adam's moments in training).
#![expect(clippy::unwrap_used, reason = "benchmark setup")]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mm_nn::cpu::{Adam, Layout};
use mm_nn::{LrSchedule, OptimizerConfig};

fn adam(c: &mut Criterion) {
    let sizes = [
        80, 8, 1_168, 16, 2_320, 16, 47_360, 256, 66_048, 256, 65_536, 256, 66_048, 256, 65_536,
        256,
    ];
    let mut layout = Layout::default();
    for (i, &n) in sizes.iter().enumerate() {
        layout.add(format!("t{i}"), n);
    }
    let len = layout.len;
    for (name, scale) in [
        ("adam_step/critic", 1e-3),
        ("adam_step/critic_tiny_grads", 1e-21),
    ] {
        let mut params: Vec<f32> = (0..len).map(|i| (i as f32 * 0.37).sin()).collect();
        let grads: Vec<f32> = (0..len).map(|i| (i as f32 * 0.11).cos() * scale).collect();
        let mut g = grads.clone();
        let schedule = LrSchedule::paper(1_000_000);
        let mut opt = Adam::new(OptimizerConfig::adam(schedule), len).unwrap();
        c.bench_function(name, |b| {
            b.iter(|| {
                g.copy_from_slice(&grads);
                opt.step("critic", &layout, black_box(&mut params), &mut g)
                    .unwrap();
            });
        });
    }
}

criterion_group!(benches, adam);
criterion_main!(benches);
