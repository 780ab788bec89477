//! Known-answer checks of `mm-kinematics` at a scale unit tests cannot afford.

use std::time::Instant;

use mm_core::derive_seed;
use mm_kinematics::{JOINTS, Ur5, wrap_angle};
use nalgebra::{Isometry3, Translation3};

/// A uniform value in `[0, 1)` from the seed path.
fn uniform(seed: u64, path: &[u64]) -> f64 {
    (derive_seed(seed, path) >> 11) as f64 / (1u64 << 53) as f64
}

fn random_q(ur5: &Ur5, i: u64) -> [f64; JOINTS] {
    let lim = ur5.limits();
    std::array::from_fn(|j| {
        lim.lower[j] + (lim.upper[j] - lim.lower[j]) * uniform(1, &[i, j as u64])
    })
}

fn rotation_angle(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let q = (a.rotation.inverse() * b.rotation).into_inner();
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// One million random configurations within the limits: `ik(fk(q))` must
/// contain `q` (mod 2 pi, 1e-6 rad) and every solution must reproduce the
/// pose within 1e-9 m and 1e-9 rad.
pub(crate) fn ik_roundtrip() -> Result<(), String> {
    const N: u64 = 1_000_000;
    let ur5 = Ur5::default();
    let (mut missing, mut max_dp, mut max_dr, mut solutions) = (0u64, 0.0f64, 0.0f64, 0u64);
    let start = Instant::now();
    for i in 0..N {
        let q = random_q(&ur5, i);
        let target = ur5.fk(&q);
        let sols = ur5.ik(&target);
        solutions += sols.len() as u64;
        if !sols.iter().any(|s| {
            s.iter()
                .zip(&q)
                .all(|(a, b)| wrap_angle(a - b).abs() < 1e-6)
        }) {
            missing += 1;
        }
        for s in &sols {
            let t = ur5.fk(s);
            max_dp = max_dp.max((t.translation.vector - target.translation.vector).norm());
            max_dr = max_dr.max(rotation_angle(&t, &target));
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "configurations: {N}, solutions: {solutions} ({:.2} per pose)",
        solutions as f64 / N as f64
    );
    println!("configurations not recovered: {missing}");
    println!("largest FK error over all solutions: {max_dp:.3e} m, {max_dr:.3e} rad");
    println!("wall time: {secs:.2} s (fk + ik + fk per solution)");
    if missing > 0 {
        return Err(format!(
            "{missing} configurations not among their IK solutions"
        ));
    }
    if max_dp > 1e-9 || max_dr > 1e-9 {
        return Err(format!(
            "a solution is off by {max_dp:.3e} m / {max_dr:.3e} rad (limit 1e-9)"
        ));
    }
    Ok(())
}

/// Targets 1-5 cm beyond the arm's reach, seeded from the configuration that
/// reached the boundary (as when the arm tracks a moving target out of reach):
/// the QP fallback must end no farther from the target than that boundary
/// pose, and within the environment's failure threshold.
pub(crate) fn ik_fallback() -> Result<(), String> {
    const N: u64 = 2_000;
    let ur5 = Ur5::default();
    let (mut tried, mut within, mut worst) = (0u64, 0u64, 0.0f64);
    let mut residuals = Vec::new();
    let start = Instant::now();
    for i in 0..N {
        let q = random_q(&ur5, i);
        let t = ur5.fk(&q);
        let p = t.translation.vector;
        // Walk outward in 5 mm steps to the last reachable point, then push
        // the target 1-5 cm beyond it.
        let dir = p.normalize();
        let step = 0.005;
        let Some(boundary) = (1..400)
            .map(|k| k as f64 * step)
            .take_while(|&s| {
                !ur5.ik(&Isometry3::from_parts(
                    Translation3::from(p + dir * s),
                    t.rotation,
                ))
                .is_empty()
            })
            .last()
        else {
            continue;
        };
        let push = 0.01 + 0.04 * uniform(2, &[i]);
        let far = Isometry3::from_parts(
            Translation3::from(p + dir * (boundary + step + push)),
            t.rotation,
        );
        if !ur5.ik(&far).is_empty() {
            continue;
        }
        // The arm tracked the target up to the boundary: seed from there.
        let at_boundary = Isometry3::from_parts(Translation3::from(p + dir * boundary), t.rotation);
        let seed = ur5
            .ik_nearest(&at_boundary, &q)
            .map_err(|e| e.to_string())?
            .q;
        let push = push + step;
        tried += 1;
        let sol = ur5.ik_nearest(&far, &seed).map_err(|e| e.to_string())?;
        if sol.q.iter().any(|v| !v.is_finite()) {
            return Err(format!("non-finite fallback result for target {i}"));
        }
        // A reachable pose was at most `push` metres away: the fallback may not be worse.
        let excess = sol.position_residual - push;
        worst = worst.max(excess);
        residuals.push(sol.position_residual);
        if sol.position_residual <= 0.1 && sol.rotation_residual <= 0.05 {
            within += 1;
        }
    }
    residuals.sort_by(f64::total_cmp);
    let median = residuals.get(residuals.len() / 2).copied().unwrap_or(0.0);
    let secs = start.elapsed().as_secs_f64();
    println!("unreachable targets: {tried}; within 0.1 m / 0.05 rad after fallback: {within}");
    println!("median position residual: {median:.4} m; worst excess over the push: {worst:.4} m");
    println!(
        "mean time per fallback: {:.1} us",
        secs * 1e6 / tried.max(1) as f64
    );
    if tried < 500 {
        return Err(format!("only {tried} unreachable targets were generated"));
    }
    if worst > 1e-3 {
        return Err(format!(
            "the fallback ended {worst:.4} m worse than a pose it could have reached"
        ));
    }
    if (within as f64) < 0.99 * tried as f64 {
        return Err(format!(
            "only {within} of {tried} fallbacks within the failure threshold"
        ));
    }
    Ok(())
}
