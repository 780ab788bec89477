//! The UR5's standard DH model: forward kinematics and the Jacobian.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{Error, Result};

/// Number of arm joints.
pub const JOINTS: usize = 6;

/// Standard DH parameters: link `i` is `Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhParams {
    /// Offsets along the previous z axis, m.
    pub d: [f64; JOINTS],
    /// Lengths along the new x axis, m.
    pub a: [f64; JOINTS],
    /// Twists about the new x axis, rad.
    pub alpha: [f64; JOINTS],
}

impl DhParams {
    /// The UR5's published parameters.
    pub const UR5: Self = Self {
        d: [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823],
        a: [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0],
        alpha: [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0],
    };

    /// Checks that the parameters have the UR structure the closed-form IK
    /// relies on: `a1 = a4 = a5 = a6 = 0`, `d2 = d3 = 0`,
    /// `alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]`, `a2, a3, d6 != 0`.
    pub fn check_ur_structure(&self) -> Result<()> {
        const TOL: f64 = 1e-9;
        let expect_alpha = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
        let all = self.d.iter().chain(&self.a).chain(&self.alpha);
        if all.clone().any(|v| !v.is_finite()) {
            return Err(Error::Model("DH parameters must be finite".into()));
        }
        for (i, (&al, &want)) in self.alpha.iter().zip(&expect_alpha).enumerate() {
            if (al - want).abs() > TOL {
                return Err(Error::Model(format!(
                    "joint {}: DH twist alpha = {al} but the UR structure needs {want}",
                    i + 1
                )));
            }
        }
        for (what, v) in [
            ("a1", self.a[0]),
            ("a4", self.a[3]),
            ("a5", self.a[4]),
            ("a6", self.a[5]),
            ("d2", self.d[1]),
            ("d3", self.d[2]),
        ] {
            if v.abs() > TOL {
                return Err(Error::Model(format!(
                    "DH {what} = {v} but the UR structure needs 0"
                )));
            }
        }
        for (what, v) in [("a2", self.a[1]), ("a3", self.a[2]), ("d6", self.d[5])] {
            if v.abs() < TOL {
                return Err(Error::Model(format!("DH {what} must be non-zero")));
            }
        }
        Ok(())
    }
}

/// Position and velocity limits of the arm's joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limits, rad.
    pub lower: [f64; JOINTS],
    /// Upper position limits, rad.
    pub upper: [f64; JOINTS],
    /// Velocity limits, rad/s.
    pub velocity: [f64; JOINTS],
}

impl JointLimits {
    /// The UR5's limits: +-2 pi on every joint but the elbow (+-pi), 180 deg/s.
    pub const UR5: Self = Self {
        lower: [-TAU, -TAU, -PI, -TAU, -TAU, -TAU],
        upper: [TAU, TAU, PI, TAU, TAU, TAU],
        velocity: [PI; JOINTS],
    };

    /// Checks that every limit is finite, `lower <= upper` and velocities are positive.
    pub fn validate(&self) -> Result<()> {
        for i in 0..JOINTS {
            let (lo, hi, v) = (self.lower[i], self.upper[i], self.velocity[i]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(Error::Model(format!(
                    "joint {}: position limits [{lo}, {hi}] are invalid",
                    i + 1
                )));
            }
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Model(format!(
                    "joint {}: velocity limit {v} must be > 0",
                    i + 1
                )));
            }
        }
        Ok(())
    }

    /// Whether `q` is within the limits.
    pub fn contains(&self, q: &[f64; JOINTS]) -> bool {
        (0..JOINTS).all(|i| self.lower[i] <= q[i] && q[i] <= self.upper[i])
    }

    /// The range of `k` for which `angle + 2 pi k` lies within joint `i`'s
    /// limits (empty if `k_min > k_max`), with a 1e-12 rad allowance.
    fn equivalents(&self, i: usize, angle: f64) -> (f64, f64) {
        const EPS: f64 = 1e-12;
        let k_min = ((self.lower[i] - EPS - angle) / TAU).ceil();
        let k_max = ((self.upper[i] + EPS - angle) / TAU).floor();
        (k_min, k_max)
    }

    /// Whether some `angle + 2 pi k` lies within joint `i`'s limits.
    pub(crate) fn admits(&self, i: usize, angle: f64) -> bool {
        let (k_min, k_max) = self.equivalents(i, angle);
        k_min <= k_max
    }

    /// The `angle + 2 pi k` within joint `i`'s limits closest to `seed`.
    /// The distance is convex in `k`, so the clamped rounding is the optimum.
    pub(crate) fn nearest_equivalent(&self, i: usize, angle: f64, seed: f64) -> Option<f64> {
        let (k_min, k_max) = self.equivalents(i, angle);
        (k_min <= k_max).then(|| {
            let k = ((seed - angle) / TAU).round().clamp(k_min, k_max);
            (angle + k * TAU).clamp(self.lower[i], self.upper[i])
        })
    }
}

/// Wraps an angle into `[-pi, pi)`.
pub fn wrap_angle(x: f64) -> f64 {
    // Fast path: the IK's sums of angles are within one turn of the interval.
    if (-PI..PI).contains(&x) {
        return x;
    } else if (PI..3.0 * PI).contains(&x) {
        let y = x - TAU;
        return if y >= PI { y - TAU } else { y };
    } else if (-3.0 * PI..-PI).contains(&x) {
        let y = x + TAU;
        return if y < -PI {
            y + TAU
        } else if y >= PI {
            y - TAU
        } else {
            y
        };
    }
    let y = x - TAU * ((x + PI) / TAU).floor();
    // Rounding can land exactly on +pi.
    if y >= PI { y - TAU } else { y }
}

/// A rigid transform as a row-major 3x4 matrix `[R | p]`.
pub(crate) type Affine = [[f64; 4]; 3];

pub(crate) fn mul(a: &Affine, b: &Affine) -> Affine {
    let mut out = [[0.0; 4]; 3];
    for r in 0..3 {
        for c in 0..4 {
            let mut v = a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c];
            if c == 3 {
                v += a[r][3];
            }
            out[r][c] = v;
        }
    }
    out
}

pub(crate) fn to_isometry(m: &Affine) -> Isometry3<f64> {
    let r = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), rot)
}

pub(crate) fn from_isometry(iso: &Isometry3<f64>) -> Affine {
    let r = iso.rotation.to_rotation_matrix();
    let r = r.matrix();
    let p = iso.translation.vector;
    [
        [r[(0, 0)], r[(0, 1)], r[(0, 2)], p.x],
        [r[(1, 0)], r[(1, 1)], r[(1, 2)], p.y],
        [r[(2, 0)], r[(2, 1)], r[(2, 2)], p.z],
    ]
}

/// The UR5 arm: DH parameters and joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Ur5 {
    pub(crate) dh: DhParams,
    pub(crate) limits: JointLimits,
    pub(crate) sin_alpha: [f64; JOINTS],
    pub(crate) cos_alpha: [f64; JOINTS],
    /// Joints whose limits contain `[-pi, pi]`: every wrapped angle is admissible.
    pub(crate) covers_circle: [bool; JOINTS],
}

impl Default for Ur5 {
    /// The UR5 with its published parameters and limits.
    fn default() -> Self {
        Self::new(DhParams::UR5, JointLimits::UR5).expect("the published UR5 parameters are valid")
    }
}

impl Ur5 {
    /// An arm with the given parameters; they must have the UR structure
    /// ([`DhParams::check_ur_structure`]) and valid limits.
    pub fn new(dh: DhParams, limits: JointLimits) -> Result<Self> {
        dh.check_ur_structure()?;
        limits.validate()?;
        // Exact values for the structural twists, so FK carries no 6e-17 noise.
        let exact = |a: f64| -> (f64, f64) {
            if a.abs() < 1e-9 {
                (0.0, 1.0)
            } else if (a - FRAC_PI_2).abs() < 1e-9 {
                (1.0, 0.0)
            } else if (a + FRAC_PI_2).abs() < 1e-9 {
                (-1.0, 0.0)
            } else {
                a.sin_cos()
            }
        };
        let mut sin_alpha = [0.0; JOINTS];
        let mut cos_alpha = [0.0; JOINTS];
        for i in 0..JOINTS {
            (sin_alpha[i], cos_alpha[i]) = exact(dh.alpha[i]);
        }
        let covers_circle =
            std::array::from_fn(|i| limits.lower[i] <= -PI && limits.upper[i] >= PI);
        Ok(Self {
            dh,
            limits,
            sin_alpha,
            cos_alpha,
            covers_circle,
        })
    }

    /// DH parameters.
    pub fn dh(&self) -> &DhParams {
        &self.dh
    }

    /// Joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The transform of DH link `i` at joint angle `q`.
    pub(crate) fn link(&self, i: usize, q: f64) -> Affine {
        let (s, c) = q.sin_cos();
        let (sa, ca) = (self.sin_alpha[i], self.cos_alpha[i]);
        let (a, d) = (self.dh.a[i], self.dh.d[i]);
        [
            [c, -s * ca, s * sa, a * c],
            [s, c * ca, -c * sa, a * s],
            [0.0, sa, ca, d],
        ]
    }

    pub(crate) fn fk_affine(&self, q: &[f64; JOINTS]) -> Affine {
        let mut t = self.link(0, q[0]);
        for (i, &qi) in q.iter().enumerate().skip(1) {
            t = mul(&t, &self.link(i, qi));
        }
        t
    }

    /// Forward kinematics: the flange pose in the DH base frame.
    pub fn fk(&self, q: &[f64; JOINTS]) -> Isometry3<f64> {
        to_isometry(&self.fk_affine(q))
    }

    /// The frame after each joint (link `i + 1`'s frame; the last is the
    /// flange) at `q`, in the DH base frame: what a visualiser draws.
    pub fn link_frames(&self, q: &[f64; JOINTS]) -> [Isometry3<f64>; JOINTS] {
        let mut t = self.link(0, q[0]);
        let mut out = [Isometry3::identity(); JOINTS];
        out[0] = to_isometry(&t);
        for i in 1..JOINTS {
            t = mul(&t, &self.link(i, q[i]));
            out[i] = to_isometry(&t);
        }
        out
    }

    /// The geometric Jacobian at `q`, in the DH base frame: rows 0-2 map joint
    /// rates to the flange's linear velocity, rows 3-5 to its angular velocity.
    pub fn jacobian(&self, q: &[f64; JOINTS]) -> Matrix6<f64> {
        let mut frames = [[[0.0; 4]; 3]; JOINTS];
        let mut t: Affine = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        for (i, &qi) in q.iter().enumerate() {
            frames[i] = t;
            t = mul(&t, &self.link(i, qi));
        }
        let pe = Vector3::new(t[0][3], t[1][3], t[2][3]);
        let mut j = Matrix6::zeros();
        for (i, f) in frames.iter().enumerate() {
            let z = Vector3::new(f[0][2], f[1][2], f[2][2]);
            let p = Vector3::new(f[0][3], f[1][3], f[2][3]);
            let v = z.cross(&(pe - p));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_lands_in_half_open_interval() {
        for x in [-10.0, -PI, -3.0, 0.0, 3.0, PI, 10.0, 3.0 * PI, -3.0 * PI] {
            let w = wrap_angle(x);
            assert!((-PI..PI).contains(&w), "{x} -> {w}");
            assert!(((x - w) / TAU - ((x - w) / TAU).round()).abs() < 1e-12);
        }
        assert_eq!(wrap_angle(PI), -PI);
    }

    #[test]
    fn zero_configuration_matches_the_published_geometry() {
        // At q = 0 the UR5 is stretched out along -x (a2, a3 < 0) with the
        // flange at x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
        let ur5 = Ur5::default();
        let p = ur5.fk(&[0.0; 6]).translation.vector;
        let d = DhParams::UR5;
        let expect = Vector3::new(d.a[1] + d.a[2], -(d.d[3] + d.d[5]), d.d[0] - d.d[4]);
        assert!((p - expect).norm() < 1e-12, "{p} vs {expect}");
    }

    #[test]
    fn link_frames_end_at_the_flange_and_start_at_joint_one() {
        let ur5 = Ur5::default();
        let q = [0.3, -1.1, 1.4, -0.7, 0.9, 2.1];
        let frames = ur5.link_frames(&q);
        let flange = ur5.fk(&q);
        assert!((frames[5].translation.vector - flange.translation.vector).norm() < 1e-12);
        assert!(frames[5].rotation.angle_to(&flange.rotation) < 1e-12);
        // The first frame is joint 1's: rotated by q0 about z, raised by d1.
        let d = DhParams::UR5;
        assert!((frames[0].translation.vector.z - d.d[0]).abs() < 1e-12);
        // Each frame moves with its own joint and not with later ones.
        let mut q2 = q;
        q2[3] += 0.5;
        let moved = ur5.link_frames(&q2);
        for i in 0..3 {
            assert!((moved[i].translation.vector - frames[i].translation.vector).norm() < 1e-12);
        }
        assert!(moved[3].rotation.angle_to(&frames[3].rotation) > 0.4);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let ur5 = Ur5::default();
        let q = [0.3, -1.1, 1.4, -0.7, 0.9, 2.1];
        let j = ur5.jacobian(&q);
        let t0 = ur5.fk(&q);
        let h = 1e-7;
        for i in 0..JOINTS {
            let mut qh = q;
            qh[i] += h;
            let t1 = ur5.fk(&qh);
            let dv = (t1.translation.vector - t0.translation.vector) / h;
            let dw = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((j[(r, i)] - dv[r]).abs() < 1e-5, "linear {r},{i}");
                assert!((j[(r + 3, i)] - dw[r]).abs() < 1e-5, "angular {r},{i}");
            }
        }
    }

    #[test]
    fn non_ur_structure_is_rejected() {
        let mut dh = DhParams::UR5;
        dh.alpha[1] = 0.3;
        assert!(Ur5::new(dh, JointLimits::UR5).is_err());
        let mut lim = JointLimits::UR5;
        lim.lower[0] = 7.0;
        assert!(Ur5::new(DhParams::UR5, lim).is_err());
    }

    #[test]
    fn nearest_equivalent_respects_limits() {
        let lim = JointLimits::UR5;
        // Elbow +-pi: 3.0 near seed -3.0 wraps only if within limits.
        assert_eq!(lim.nearest_equivalent(2, 3.0, -3.0), Some(3.0));
        let w = lim.nearest_equivalent(0, 3.0, -3.0).expect("admissible");
        assert!((w - (3.0 - TAU)).abs() < 1e-12);
        let w = lim.nearest_equivalent(0, -0.5, 6.0).expect("admissible");
        assert!((w - (-0.5 + TAU)).abs() < 1e-12);
        // 0.5 + 2 pi is beyond the +2 pi limit: 0.5 itself is the nearest admissible.
        assert_eq!(lim.nearest_equivalent(0, 0.5, 6.0), Some(0.5));
        assert!(lim.admits(2, -PI));
    }
}
