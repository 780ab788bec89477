//! Integration tests of mm-kinematics: IK/FK properties, singularities and the
//! URDF chain against the DH model.

mod ik_properties;
mod urdf_chain;

use nalgebra::{Isometry3, UnitQuaternion};

/// Position and rotation error between two poses; the rotation angle is
/// computed as `2 atan2(|v|, |w|)`, exact near zero (unlike `acos`).
pub(crate) fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    (dp, rotation_angle(&(a.rotation.inverse() * b.rotation)))
}

pub(crate) fn rotation_angle(r: &UnitQuaternion<f64>) -> f64 {
    let q = r.quaternion();
    2.0 * q.imag().norm().atan2(q.w.abs())
}
