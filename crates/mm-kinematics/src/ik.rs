//! Closed-form inverse kinematics of the UR5: all eight branches
//! (shoulder x wrist x elbow), allocation-free.
//!
//! With `M = A1(q1)^-1 T` (the target seen from DH frame 1) the UR structure
//! gives, writing `q234 = q2 + q3 + q4`:
//!
//! - `M[2][2] = cos q5`, `M[2][0] = sin q5 cos q6`, `M[2][1] = -sin q5 sin q6`;
//! - `M[0][2] = -sin q5 cos q234`, `M[1][2] = -sin q5 sin q234`;
//! - the top-left 2x2 block is `R(q234) diag(cos q5, 1) R(q6)`;
//! - `M[0][3] = a2 c2 + a3 c23 + d5 s234 - d6 s5 c234` and
//!   `M[1][3] = a2 s2 + a3 s23 - d5 c234 - d6 s5 s234`, a planar 2R problem.
//!
//! `q1` follows from the wrist centre `p05 = p - d6 z6`, whose distance to the
//! arm plane must equal `d4`: `sin(q1 - atan2(p05y, p05x)) = d4 / |p05_xy|`.

use nalgebra::Isometry3;

use crate::dh::{Affine, DhParams, JOINTS, Ur5, from_isometry, wrap_angle};
use crate::{Error, Result};

/// Largest number of closed-form solutions.
const MAX_SOLUTIONS: usize = 8;

/// |sin q5| below which the wrist is singular and q6 is free.
const WRIST_SINGULAR: f64 = 1e-10;

/// Allowance on `|cos| <= 1` (and `|sin| <= 1`) before a pose counts as
/// unreachable rather than on the boundary.
const REACH_TOL: f64 = 1e-9;

/// One (shoulder, wrist) branch of the closed form: sines and cosines of
/// q1, q5, q6 and q234, and the planar elbow problem `(x, y)` with `cos q3`.
struct Branch {
    s1: f64,
    c1: f64,
    s5: f64,
    c5: f64,
    s6: f64,
    c6: f64,
    /// q6 when it is free (wrist singularity).
    q6: Option<f64>,
    s234: f64,
    c234: f64,
    x: f64,
    y: f64,
    c3: f64,
}

/// The closed-form IK solutions of one target, each `[q1, .., q6]` with every
/// angle in `[-pi, pi)`. Fixed capacity, no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolutions {
    solutions: [[f64; JOINTS]; MAX_SOLUTIONS],
    len: usize,
}

impl Default for IkSolutions {
    fn default() -> Self {
        Self {
            solutions: [[0.0; JOINTS]; MAX_SOLUTIONS],
            len: 0,
        }
    }
}

impl IkSolutions {
    /// Number of solutions (0 when the pose is unreachable).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there is no solution.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The solutions as a slice.
    pub fn as_slice(&self) -> &[[f64; JOINTS]] {
        &self.solutions[..self.len]
    }

    /// Iterates over the solutions.
    pub fn iter(&self) -> std::slice::Iter<'_, [f64; JOINTS]> {
        self.as_slice().iter()
    }

    fn push(&mut self, q: [f64; JOINTS]) {
        if self.len < MAX_SOLUTIONS {
            self.solutions[self.len] = q;
            self.len += 1;
        }
    }
}

impl IntoIterator for IkSolutions {
    type Item = [f64; JOINTS];
    type IntoIter = std::iter::Take<std::array::IntoIter<[f64; JOINTS], MAX_SOLUTIONS>>;

    fn into_iter(self) -> Self::IntoIter {
        self.solutions.into_iter().take(self.len)
    }
}

impl<'a> IntoIterator for &'a IkSolutions {
    type Item = &'a [f64; JOINTS];
    type IntoIter = std::slice::Iter<'a, [f64; JOINTS]>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

/// Checks that a target is a finite rigid transform.
pub(crate) fn check_target(target: &Isometry3<f64>) -> Result<()> {
    let t = target.translation.vector;
    let q = target.rotation.quaternion().coords;
    if !(t.iter().all(|v| v.is_finite())) {
        return Err(Error::InvalidTarget("translation is not finite"));
    }
    if !(q.iter().all(|v| v.is_finite())) {
        return Err(Error::InvalidTarget("rotation is not finite"));
    }
    if (q.norm() - 1.0).abs() > 1e-6 {
        return Err(Error::InvalidTarget(
            "rotation is not orthonormal (its quaternion's norm differs from 1 by more than 1e-6)",
        ));
    }
    Ok(())
}

impl Ur5 {
    /// Every closed-form IK solution for `target` (the flange pose in the DH
    /// base frame) that lies within the joint limits, each angle in
    /// `[-pi, pi)`. A joint admits a solution when some 2 pi-equivalent of its
    /// angle is within its limits.
    ///
    /// Unreachable targets give an empty set. At a wrist singularity
    /// (`sin q5 = 0`) q6 is free and is taken as 0. An invalid target (not
    /// finite, not orthonormal) also gives an empty set; [`Ur5::try_ik`] says why.
    pub fn ik(&self, target: &Isometry3<f64>) -> IkSolutions {
        self.try_ik(target).unwrap_or_default()
    }

    /// [`Ur5::ik`], with an error for a target that is not a finite rigid transform.
    pub fn try_ik(&self, target: &Isometry3<f64>) -> Result<IkSolutions> {
        check_target(target)?;
        Ok(self.solve(&from_isometry(target), None))
    }

    /// The closed form on a 3x4 target. `free6` is the value given to q6 at a
    /// wrist singularity (0 when `None`). About 24 `atan2` for all eight
    /// solutions (see [`Ur5::branches`]).
    pub(crate) fn solve(&self, t: &Affine, free6: Option<f64>) -> IkSolutions {
        let mut out = IkSolutions::default();
        let DhParams { a, .. } = self.dh;
        let (a2, a3) = (a[1], a[2]);
        self.branches(t, free6, |b| {
            let q1 = b.s1.atan2(b.c1);
            let q5 = b.s5.atan2(b.c5);
            let q6 = b.q6.unwrap_or_else(|| b.s6.atan2(b.c6));
            let q234 = b.s234.atan2(b.c234);
            let s3_abs = (1.0 - b.c3 * b.c3).sqrt();
            let q3_pos = s3_abs.atan2(b.c3);
            let reach = b.y.atan2(b.x);
            let bend = (a3 * s3_abs).atan2(a2 + a3 * b.c3);
            let n_elbow = if s3_abs == 0.0 { 1 } else { 2 };
            for sign3 in [1.0, -1.0].into_iter().take(n_elbow) {
                let q3 = sign3 * q3_pos;
                let q2 = reach - sign3 * bend;
                let q4 = q234 - q2 - q3;
                let q = [q1, q2, q3, q4, q5, q6].map(wrap_angle);
                if self.admits(&q) {
                    out.push(q);
                }
            }
            false
        });
        out
    }

    /// Whether `target` (the flange pose in the DH base frame) has a
    /// closed-form IK solution within the joint limits: the same answer as
    /// `!ik(target).is_empty()`, several times cheaper when every joint's
    /// limits cover the circle (the UR5's), since then no angle is needed.
    pub fn reachable(&self, target: &Isometry3<f64>) -> bool {
        if check_target(target).is_err() {
            return false;
        }
        let t = from_isometry(target);
        if self.covers_circle.iter().all(|&c| c) {
            self.branches(&t, None, |_| true)
        } else {
            !self.solve(&t, None).is_empty()
        }
    }

    /// Calls `visit` on every (shoulder, wrist) branch whose planar elbow
    /// problem has a solution, stopping early when it returns `true`; returns
    /// whether it stopped.
    ///
    /// Sines and cosines are taken from the geometry rather than recomputed
    /// from angles, so that `visit` needs one `atan2` per output angle and a
    /// `-` branch is a negation. Norms use plain `sqrt` (libm's `hypot` is
    /// several times slower; every operand here is of order one, so overflow
    /// is impossible).
    fn branches(
        &self,
        t: &Affine,
        free6: Option<f64>,
        mut visit: impl FnMut(&Branch) -> bool,
    ) -> bool {
        let DhParams { d, a, .. } = self.dh;
        let (d1, a2, a3, d4, d5, d6) = (d[0], a[1], a[2], d[3], d[4], d[5]);

        // Shoulder: the wrist centre's distance to the arm plane is d4, i.e.
        // sin(q1 - psi) = d4 / r with psi the wrist centre's azimuth.
        let p05x = t[0][3] - d6 * t[0][2];
        let p05y = t[1][3] - d6 * t[1][2];
        let r = (p05x * p05x + p05y * p05y).sqrt();
        if r < 1e-12 {
            return false; // on the shoulder axis: unreachable with an offset d4
        }
        let sin_phi = d4 / r;
        if sin_phi.abs() > 1.0 + REACH_TOL {
            return false;
        }
        let sin_phi = sin_phi.clamp(-1.0, 1.0);
        let cos_phi = (1.0 - sin_phi * sin_phi).sqrt();
        let (cos_psi, sin_psi) = (p05x / r, p05y / r);
        // q1 = psi + phi and q1 = psi + pi - phi.
        let mut shoulders = [(0.0, 0.0); 2];
        for (k, cp) in [cos_phi, -cos_phi].into_iter().enumerate() {
            let s1 = sin_psi * cp + cos_psi * sin_phi;
            let c1 = cos_psi * cp - sin_psi * sin_phi;
            shoulders[k] = (s1, c1);
        }
        let n_shoulder = if cos_phi == 0.0 { 1 } else { 2 };

        for &(s1, c1) in &shoulders[..n_shoulder] {
            // M = A1^-1 T: rows of R1^T applied to T, translation relative to (0, 0, d1).
            let m0 = |j: usize| c1 * t[0][j] + s1 * t[1][j];
            let m2 = |j: usize| s1 * t[0][j] - c1 * t[1][j];
            let (m00, m01, m02, m03) = (m0(0), m0(1), m0(2), m0(3));
            let (m10, m11, m12, m13) = (t[2][0], t[2][1], t[2][2], t[2][3] - d1);
            let (m20, m21, m22) = (m2(0), m2(1), m2(2));

            // |sin q5| from row 2 keeps q5 exact near the singularity, where
            // acos(cos q5) would lose half the digits.
            let s5_abs = (m20 * m20 + m21 * m21).sqrt();
            let wrist_singular = s5_abs < WRIST_SINGULAR;
            let s5_abs = if wrist_singular { 0.0 } else { s5_abs };
            let norm5 = (s5_abs * s5_abs + m22 * m22).sqrt();
            let c5 = m22 / norm5;
            let n_wrist = if wrist_singular { 1 } else { 2 };
            for sign5 in [1.0, -1.0].into_iter().take(n_wrist) {
                let s5 = sign5 * s5_abs / norm5;
                let (s6, c6, q6) = if wrist_singular {
                    let q6 = free6.unwrap_or(0.0);
                    let (s6, c6) = q6.sin_cos();
                    (s6, c6, Some(q6))
                } else {
                    // M[2][0] = s5 c6, M[2][1] = -s5 s6.
                    (-m21 * sign5 / s5_abs, m20 * sign5 / s5_abs, None)
                };
                // q234 from the better-conditioned of two relations.
                let (s234, c234) = if s5_abs > 0.7 {
                    // M[0][2] = -s5 c234, M[1][2] = -s5 s234.
                    let (y, x) = (-m12 * sign5, -m02 * sign5);
                    let n = (y * y + x * x).sqrt();
                    (y / n, x / n)
                } else {
                    // Top-left block = R(q234) diag(c5, 1) R(q6).
                    let sg = c5.signum();
                    let (y, x) = (sg * (m10 * c6 - m11 * s6), sg * (m00 * c6 - m01 * s6));
                    let n = (y * y + x * x).sqrt();
                    (y / n, x / n)
                };
                // Planar 2R problem for q2, q3.
                let x = m03 - d5 * s234 + d6 * s5 * c234;
                let y = m13 + d5 * c234 + d6 * s5 * s234;
                let c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
                if c3.abs() > 1.0 + REACH_TOL || !c3.is_finite() {
                    continue;
                }
                let branch = Branch {
                    s1,
                    c1,
                    s5,
                    c5,
                    s6,
                    c6,
                    q6,
                    s234,
                    c234,
                    x,
                    y,
                    c3: c3.clamp(-1.0, 1.0),
                };
                if visit(&branch) {
                    return true;
                }
            }
        }
        false
    }

    /// Whether every joint of `q` (angles in `[-pi, pi)`) has a 2 pi-equivalent
    /// within its limits; free for joints whose limits cover `[-pi, pi)`.
    fn admits(&self, q: &[f64; JOINTS]) -> bool {
        (0..JOINTS).all(|i| self.covers_circle[i] || self.limits.admits(i, q[i]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_error(ur5: &Ur5, q: &[f64; JOINTS], target: &Isometry3<f64>) -> (f64, f64) {
        let t = ur5.fk(q);
        let dp = (t.translation.vector - target.translation.vector).norm();
        let dr = (t.rotation.inverse() * target.rotation).angle();
        (dp, dr)
    }

    #[test]
    fn a_generic_pose_has_eight_exact_solutions() {
        let ur5 = Ur5::default();
        let q = [0.4, -1.2, 1.1, -0.8, 1.3, 0.2];
        let target = ur5.fk(&q);
        let sols = ur5.ik(&target);
        assert_eq!(sols.len(), 8);
        for s in &sols {
            let (dp, dr) = pose_error(&ur5, s, &target);
            assert!(dp < 1e-12 && dr < 1e-12, "{s:?}: {dp} {dr}");
        }
        assert!(
            sols.iter()
                .any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-9))
        );
    }

    #[test]
    fn reachable_agrees_with_the_solution_set() {
        let ur5 = Ur5::default();
        let mut agree = 0;
        for i in 0..2000 {
            let f = f64::from(i);
            let target = Isometry3::new(
                nalgebra::Vector3::new(
                    (f * 0.37).sin() * 0.9,
                    (f * 0.71).cos() * 0.9,
                    (f * 0.13).sin() * 0.8,
                ),
                nalgebra::Vector3::new((f * 0.5).sin() * 3.0, (f * 0.3).cos() * 3.0, f * 0.1),
            );
            assert_eq!(
                ur5.reachable(&target),
                !ur5.ik(&target).is_empty(),
                "{target}"
            );
            agree += usize::from(ur5.reachable(&target));
        }
        // Both outcomes occur.
        assert!(agree > 100 && agree < 1900, "{agree}");
    }

    #[test]
    fn far_target_is_unreachable() {
        let ur5 = Ur5::default();
        let target = Isometry3::translation(2.0, 0.0, 0.0);
        assert!(ur5.ik(&target).is_empty());
    }
}
