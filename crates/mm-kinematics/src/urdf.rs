//! The robot as described by a URDF: arm DH parameters and limits, the mount
//! transform and the base footprint, read with `urdf-rs`.
//!
//! Conventions the file must follow (those of `assets/husky_ur5.urdf`):
//! - the root link is the mobile base, on the ground under its centre, with a
//!   box collision whose x/y extents are the footprint;
//! - the arm is a chain of exactly six `revolute` joints turning about their z
//!   axes; the fixed transforms from the root to the first arm joint (plus that
//!   joint's own origin) form the mount;
//! - the origin of arm joint `k + 1` is `Tz(d_k) Tx(a_k) Rx(alpha_k)` (xyz
//!   `"a_k 0 d_k"`, rpy `"alpha_k 0 0"`), and one `fixed` joint after the sixth
//!   carries link 6's parameters to the flange.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use urdf_rs::{Geometry, Joint, JointType, Robot};

use crate::dh::{DhParams, JOINTS, JointLimits, Ur5};
use crate::{Error, Result};

/// The bundled Husky + UR5 description.
const HUSKY_UR5: &str = include_str!("../../../assets/husky_ur5.urdf");

/// Where the bundled URDF lives in a checkout.
pub fn default_urdf_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/husky_ur5.urdf")
}

/// The base's rectangular footprint, centred on the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Extent along the base's x (forward) axis, m.
    pub length: f64,
    /// Extent along the base's y (left) axis, m.
    pub width: f64,
    /// Offset of the box centre from the base frame in x, m.
    pub center_x: f64,
    /// Offset of the box centre from the base frame in y, m.
    pub center_y: f64,
}

/// Everything the toolkit reads from the URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// The robot's name.
    pub name: String,
    /// The arm.
    pub arm: Ur5,
    /// The arm's DH base frame in the base frame.
    pub mount: Isometry3<f64>,
    /// The base's footprint.
    pub footprint: Footprint,
    /// Names of the six arm joints, in order.
    pub joint_names: [String; JOINTS],
}

fn pose_of(origin: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = origin.xyz.0;
    let [r, p, yw] = origin.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yw),
    )
}

impl RobotModel {
    /// The bundled Husky A200 + UR5 (`assets/husky_ur5.urdf`).
    pub fn husky_ur5() -> Self {
        Self::from_urdf_str(HUSKY_UR5).expect("the bundled URDF is valid")
    }

    /// Reads a URDF file.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::Urdf {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        Self::from_urdf_str(&text).map_err(|e| match e {
            Error::Urdf { message, .. } => Error::Urdf {
                path: path.to_owned(),
                message,
            },
            other => other,
        })
    }

    /// Parses URDF text.
    pub fn from_urdf_str(text: &str) -> Result<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| Error::Urdf {
            path: PathBuf::from("<string>"),
            message: e.to_string().replace('\n', " "),
        })?;
        Self::from_robot(&robot)
    }

    fn from_robot(robot: &Robot) -> Result<Self> {
        let child_of = |link: &str| robot.joints.iter().find(|j| j.child.link == link);
        let root = robot
            .links
            .iter()
            .find(|l| child_of(&l.name).is_none())
            .ok_or_else(|| {
                Error::Model("no root link (every link is some joint's child)".into())
            })?;

        // The arm: six revolute joints, each the child of the previous one's link.
        let revolute: Vec<&Joint> = robot
            .joints
            .iter()
            .filter(|j| matches!(j.joint_type, JointType::Revolute))
            .collect();
        if revolute.len() != JOINTS {
            return Err(Error::Model(format!(
                "expected {JOINTS} revolute arm joints, found {}",
                revolute.len()
            )));
        }
        let first = revolute
            .iter()
            .find(|j| !revolute.iter().any(|o| o.child.link == j.parent.link))
            .ok_or_else(|| Error::Model("the revolute joints form a loop".into()))?;
        let mut chain: Vec<&Joint> = vec![first];
        while chain.len() < JOINTS {
            let last = chain[chain.len() - 1];
            let next = revolute
                .iter()
                .find(|j| j.parent.link == last.child.link)
                .ok_or_else(|| {
                    Error::Model(format!(
                        "joint `{}` is not followed directly by a revolute joint",
                        last.name
                    ))
                })?;
            chain.push(next);
        }
        let flange = robot
            .joints
            .iter()
            .find(|j| {
                j.parent.link == chain[JOINTS - 1].child.link
                    && matches!(j.joint_type, JointType::Fixed)
            })
            .ok_or_else(|| {
                Error::Model(format!(
                    "no fixed flange joint after `{}`",
                    chain[JOINTS - 1].name
                ))
            })?;

        // Mount: fixed joints from the root to the first arm joint, then its origin.
        let mut mount = pose_of(&first.origin);
        let mut link = first.parent.link.as_str();
        while link != root.name {
            let j = child_of(link)
                .ok_or_else(|| Error::Model(format!("link `{link}` has no parent")))?;
            if !matches!(j.joint_type, JointType::Fixed) {
                return Err(Error::Model(format!(
                    "joint `{}` between the base and the arm is not fixed",
                    j.name
                )));
            }
            mount = pose_of(&j.origin) * mount;
            link = j.parent.link.as_str();
        }

        // DH parameters from the origins of joints 2..6 and the flange joint.
        let mut dh = DhParams {
            d: [0.0; JOINTS],
            a: [0.0; JOINTS],
            alpha: [0.0; JOINTS],
        };
        for (k, j) in chain[1..].iter().copied().chain([flange]).enumerate() {
            let [x, y, z] = j.origin.xyz.0;
            let [r, p, yw] = j.origin.rpy.0;
            if y.abs() > 1e-9 || p.abs() > 1e-9 || yw.abs() > 1e-9 {
                return Err(Error::Model(format!(
                    "joint `{}`: origin is not of DH form (y, pitch and yaw must be 0)",
                    j.name
                )));
            }
            (dh.a[k], dh.d[k], dh.alpha[k]) = (x, z, r);
        }
        let mut limits = JointLimits {
            lower: [0.0; JOINTS],
            upper: [0.0; JOINTS],
            velocity: [0.0; JOINTS],
        };
        for (i, j) in chain.iter().enumerate() {
            let [ax, ay, az] = j.axis.xyz.0;
            if (Vector3::new(ax, ay, az) - Vector3::z()).norm() > 1e-9 {
                return Err(Error::Model(format!(
                    "joint `{}`: axis must be \"0 0 1\"",
                    j.name
                )));
            }
            (limits.lower[i], limits.upper[i], limits.velocity[i]) =
                (j.limit.lower, j.limit.upper, j.limit.velocity);
        }
        let arm = Ur5::new(dh, limits)?;

        let footprint = root
            .collision
            .iter()
            .find_map(|c| match &c.geometry {
                Geometry::Box { size } => Some(Footprint {
                    length: size.0[0],
                    width: size.0[1],
                    center_x: c.origin.xyz.0[0],
                    center_y: c.origin.xyz.0[1],
                }),
                _ => None,
            })
            .ok_or_else(|| {
                Error::Model(format!(
                    "root link `{}` has no box collision (the footprint)",
                    root.name
                ))
            })?;
        if !(footprint.length > 0.0 && footprint.width > 0.0) {
            return Err(Error::Model(
                "the footprint box must have positive size".into(),
            ));
        }
        let joint_names = std::array::from_fn(|i| chain[i].name.clone());
        Ok(Self {
            name: robot.name.clone(),
            arm,
            mount,
            footprint,
            joint_names,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_model_has_the_published_facts() {
        let m = RobotModel::husky_ur5();
        // The DH constants in code equal what the URDF states.
        let (got, want) = (m.arm.dh(), &DhParams::UR5);
        for i in 0..JOINTS {
            assert!((got.d[i] - want.d[i]).abs() < 1e-12, "d{}", i + 1);
            assert!((got.a[i] - want.a[i]).abs() < 1e-12, "a{}", i + 1);
            assert!(
                (got.alpha[i] - want.alpha[i]).abs() < 1e-12,
                "alpha{}",
                i + 1
            );
        }
        assert_eq!(m.arm.limits(), &JointLimits::UR5);
        let t = m.mount.translation.vector;
        assert!((t - Vector3::new(0.3, 0.0, 0.38)).norm() < 1e-12);
        assert!(
            (m.footprint.length - 0.99).abs() < 1e-12 && (m.footprint.width - 0.67).abs() < 1e-12
        );
        assert_eq!(m.arm.limits().upper[2], std::f64::consts::PI);
        assert_eq!(m.joint_names[0], "shoulder_pan_joint");
    }

    #[test]
    fn malformed_urdf_is_a_clear_error() {
        let e = RobotModel::from_urdf_str("<robot name=\"x\"><link").expect_err("not XML");
        assert!(e.to_string().starts_with("<string>:"), "{e}");
        let e = RobotModel::from_urdf_str("<robot name=\"x\"><link name=\"a\"/></robot>")
            .expect_err("no arm");
        assert!(
            e.to_string()
                .contains("expected 6 revolute arm joints, found 0"),
            "{e}"
        );
        let bent = HUSKY_UR5.replacen(
            "xyz=\"-0.425 0 0\" rpy=\"0 0 0\"",
            "xyz=\"-0.425 0.1 0\" rpy=\"0 0 0\"",
            1,
        );
        let e = RobotModel::from_urdf_str(&bent).expect_err("not DH");
        assert!(
            e.to_string()
                .contains("`elbow_joint`: origin is not of DH form"),
            "{e}"
        );
        let e = RobotModel::from_urdf_file("/no/such/file.urdf").expect_err("missing");
        assert!(e.to_string().starts_with("/no/such/file.urdf:"), "{e}");
    }
}
