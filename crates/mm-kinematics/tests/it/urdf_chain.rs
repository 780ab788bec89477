//! FK through the URDF's joint chain, computed independently of the crate's
//! DH extraction, agrees with mount * DH FK.

use mm_kinematics::{JOINTS, RobotModel, default_urdf_path};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use crate::pose_error;

/// Walks the URDF from its root to `flange`, composing joint origins and,
/// for revolute joints, rotations about their axes by the next angle of `q`.
fn urdf_fk(robot: &urdf_rs::Robot, q: &[f64; JOINTS]) -> Isometry3<f64> {
    let mut chain = Vec::new();
    let mut link = "flange".to_owned();
    while let Some(j) = robot.joints.iter().find(|j| j.child.link == link) {
        chain.push(j);
        link = j.parent.link.clone();
    }
    chain.reverse();
    let mut t = Isometry3::identity();
    let mut k = 0;
    for j in chain {
        let [x, y, z] = j.origin.xyz.0;
        let [r, p, yw] = j.origin.rpy.0;
        t *= Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yw),
        );
        if matches!(j.joint_type, urdf_rs::JointType::Revolute) {
            let [ax, ay, az] = j.axis.xyz.0;
            let axis = nalgebra::Unit::new_normalize(Vector3::new(ax, ay, az));
            t *= UnitQuaternion::from_axis_angle(&axis, q[k]);
            k += 1;
        }
    }
    assert_eq!(k, JOINTS);
    t
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn urdf_chain_and_dh_model_agree(q in proptest::array::uniform6(-6.0f64..6.0)) {
        let robot = urdf_rs::read_file(default_urdf_path()).expect("bundled URDF parses");
        let model = RobotModel::from_urdf_file(default_urdf_path()).expect("bundled URDF loads");
        let (dp, dr) = pose_error(&urdf_fk(&robot, &q), &(model.mount * model.arm.fk(&q)));
        prop_assert!(dp < 1e-9 && dr < 1e-9, "{} m, {} rad", dp, dr);
    }
}
