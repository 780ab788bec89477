//! Properties of the closed-form IK (issue: "ik(fk(q)) contains q").

use std::f64::consts::PI;

use mm_kinematics::{JOINTS, Ur5, wrap_angle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use crate::pose_error;

fn joints_within_limits() -> impl Strategy<Value = [f64; JOINTS]> {
    let lim = *Ur5::default().limits();
    (0..JOINTS)
        .map(move |i| lim.lower[i]..lim.upper[i])
        .collect::<Vec<_>>()
        .prop_map(|v| std::array::from_fn(|i| v[i]))
}

fn same_mod_tau(a: &[f64; JOINTS], b: &[f64; JOINTS], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| wrap_angle(x - y).abs() < tol)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn ik_of_fk_contains_the_configuration(q in joints_within_limits()) {
        let ur5 = Ur5::default();
        let target = ur5.fk(&q);
        let sols = ur5.ik(&target);
        prop_assert!(!sols.is_empty());
        prop_assert!(sols.len() <= 8);
        prop_assert!(
            sols.iter().any(|s| same_mod_tau(s, &q, 1e-6)),
            "q = {:?} not among {:?}", q, sols.as_slice()
        );
        for s in &sols {
            prop_assert!(s.iter().all(|v| (-PI..PI).contains(v)), "{:?} not in [-pi, pi)", s);
            let (dp, dr) = pose_error(&ur5.fk(s), &target);
            prop_assert!(dp < 1e-9 && dr < 1e-9, "solution {:?}: {} m, {} rad", s, dp, dr);
        }
    }

    #[test]
    fn targets_beyond_reach_have_no_solution(
        dir in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0).prop_filter("non-zero", |(x, y, z)| x * x + y * y + z * z > 1e-3),
        dist in 1.3f64..5.0,
        (r, p, y) in (-PI..PI, -1.5f64..1.5, -PI..PI),
    ) {
        // The flange is never farther than |a2| + |a3| + d4 + d5 + d6 + d1 < 1.2 m
        // from the DH base origin.
        let ur5 = Ur5::default();
        let d = Vector3::new(dir.0, dir.1, dir.2).normalize() * dist;
        let target = Isometry3::from_parts(Translation3::from(d), UnitQuaternion::from_euler_angles(r, p, y));
        prop_assert!(ur5.ik(&target).is_empty());
    }

    #[test]
    fn ik_nearest_returns_the_seed_for_its_own_pose(q in joints_within_limits()) {
        let ur5 = Ur5::default();
        let sol = ur5.ik_nearest(&ur5.fk(&q), &q).expect("valid input");
        prop_assert!(sol.exact);
        for (i, (got, want)) in sol.q.iter().zip(&q).enumerate() {
            prop_assert!((got - want).abs() < 1e-6, "joint {}: {} vs {}", i, got, want);
        }
    }
}

fn check_finite_and_exact(ur5: &Ur5, target: &Isometry3<f64>) -> usize {
    let sols = ur5.ik(target);
    for s in &sols {
        assert!(s.iter().all(|v| v.is_finite()), "{s:?}");
        let (dp, dr) = pose_error(&ur5.fk(s), target);
        assert!(dp < 1e-9 && dr < 1e-9, "{s:?}: {dp} m, {dr} rad");
    }
    sols.len()
}

#[test]
fn wrist_singularity_gives_finite_solutions_with_free_q6() {
    let ur5 = Ur5::default();
    for q in [
        [0.3, -1.2, 1.0, -0.4, 0.0, 0.7],
        [-2.0, -0.5, -1.4, 2.0, 0.0, -3.0],
        [1.0, -1.0, 1.0, -1.0, PI, 0.5],
    ] {
        let target = ur5.fk(&q);
        assert!(check_finite_and_exact(&ur5, &target) > 0, "{q:?}");
        // ik takes q6 = 0 where it is free; ik_nearest keeps the seed's q6.
        let sols = ur5.ik(&target);
        assert!(sols.iter().any(|s| s[5] == 0.0), "{:?}", sols.as_slice());
        let sol = ur5.ik_nearest(&target, &q).expect("valid");
        assert!(sol.exact);
        assert!((sol.q[5] - q[5]).abs() < 1e-12);
        assert!(sol.position_residual < 1e-9 && sol.rotation_residual < 1e-9);
    }
}

#[test]
fn elbow_straight_gives_finite_solutions() {
    let ur5 = Ur5::default();
    for q in [
        [0.3, -1.2, 0.0, -0.4, 1.0, 0.7],
        [1.3, -0.2, 0.0, 1.4, -1.1, 0.0],
    ] {
        let target = ur5.fk(&q);
        let n = check_finite_and_exact(&ur5, &target);
        assert!((1..=8).contains(&n), "{n}");
        assert!(ur5.ik(&target).iter().any(|s| {
            s.iter()
                .zip(&q)
                .all(|(a, b)| wrap_angle(a - b).abs() < 1e-6)
        }));
    }
}

/// The wrist centre `p05` (the intersection of joint axes 5 and 6) in the
/// DH base frame.
fn wrist_centre(ur5: &Ur5, q: &[f64; JOINTS]) -> Vector3<f64> {
    let t = ur5.fk(q);
    t.translation.vector - ur5.dh().d[5] * (t.rotation * Vector3::z())
}

#[test]
fn shoulder_singularity_gives_finite_results() {
    // The shoulder singularity of the UR5: the wrist centre lies in the plane
    // of joint axes 1 and 2 (directly "above" the shoulder, at the d4 offset),
    // where the two shoulder branches merge. Find it by bisection on q2.
    let ur5 = Ur5::default();
    let (q1, q3, q4, q5, q6) = (0.4, 1.2, -0.6, 0.9, 0.3);
    let radial = |q2: f64| {
        let c = wrist_centre(&ur5, &[q1, q2, q3, q4, q5, q6]);
        c.x * q1.cos() + c.y * q1.sin()
    };
    let (mut lo, mut hi) = (-PI, 0.0);
    assert!(radial(lo).signum() != radial(hi).signum(), "bracket");
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if radial(mid).signum() == radial(lo).signum() {
            lo = mid
        } else {
            hi = mid
        }
    }
    let q = [q1, 0.5 * (lo + hi), q3, q4, q5, q6];
    let c = wrist_centre(&ur5, &q);
    assert!(
        (c.x.hypot(c.y) - ur5.dh().d[3]).abs() < 1e-9,
        "wrist centre at the d4 offset"
    );
    let target = ur5.fk(&q);
    assert!(check_finite_and_exact(&ur5, &target) >= 1);
    let sol = ur5.ik_nearest(&target, &q).expect("valid");
    assert!(sol.q.iter().all(|v| v.is_finite()));
    assert!(sol.position_residual < 1e-6, "{}", sol.position_residual);

    // A wrist centre exactly on the shoulder axis is out of reach for an arm
    // with an offset d4: empty, and no NaN anywhere.
    let on_axis = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.5 + ur5.dh().d[5]),
        UnitQuaternion::identity(),
    );
    assert!(ur5.ik(&on_axis).is_empty());
    let fallback = ur5.ik_nearest(&on_axis, &q).expect("valid input");
    assert!(!fallback.exact);
    assert!(fallback.q.iter().all(|v| v.is_finite()));
    assert!(fallback.position_residual.is_finite() && fallback.rotation_residual.is_finite());
}

#[test]
fn narrower_limits_filter_solutions() {
    use mm_kinematics::{DhParams, JointLimits};
    let mut lim = JointLimits::UR5;
    lim.lower[2] = 0.0; // elbow up only
    let ur5 = Ur5::new(DhParams::UR5, lim).expect("valid");
    let target = Ur5::default().fk(&[0.4, -1.2, 1.1, -0.8, 1.3, 0.2]);
    let sols = ur5.ik(&target);
    assert_eq!(sols.len(), 4);
    assert!(sols.iter().all(|s| s[2] >= 0.0));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn near_singular_wrists_stay_exact(q in joints_within_limits(), q5 in -1e-6f64..1e-6) {
        let ur5 = Ur5::default();
        let mut q = q;
        q[4] = q5;
        let target = ur5.fk(&q);
        let sols = ur5.ik(&target);
        prop_assert!(!sols.is_empty());
        for s in &sols {
            let (dp, dr) = pose_error(&ur5.fk(s), &target);
            prop_assert!(dp < 1e-9 && dr < 1e-9, "solution {:?}: {} m, {} rad", s, dp, dr);
        }
    }
}
