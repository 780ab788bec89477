//! The mobile manipulator: the base's SE(2) pose, the mount and the arm.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::dh::JOINTS;
use crate::{FallbackSettings, IkSolution, Result, RobotModel};

/// A planar base pose in the world: position and heading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BasePose {
    /// World x, m.
    pub x: f64,
    /// World y, m.
    pub y: f64,
    /// Heading about world z, rad.
    pub yaw: f64,
}

impl BasePose {
    /// A pose.
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    /// The base frame in the world, as a 3D transform (z up, on the ground).
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x, self.y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, self.yaw),
        )
    }
}

/// A base carrying an arm, as described by a [`RobotModel`].
#[derive(Debug, Clone, PartialEq)]
pub struct MobileManipulator {
    /// The robot description.
    pub model: RobotModel,
}

impl Default for MobileManipulator {
    /// The bundled Husky + UR5.
    fn default() -> Self {
        Self::new(RobotModel::husky_ur5())
    }
}

impl MobileManipulator {
    /// A manipulator from its model.
    pub fn new(model: RobotModel) -> Self {
        Self { model }
    }

    /// The arm's DH base frame in the world.
    pub fn arm_base(&self, base: &BasePose) -> Isometry3<f64> {
        base.isometry() * self.model.mount
    }

    /// The flange pose in the world for base pose `base` and joints `q`.
    pub fn ee_in_world(&self, base: &BasePose, q: &[f64; JOINTS]) -> Isometry3<f64> {
        self.arm_base(base) * self.model.arm.fk(q)
    }

    /// A world pose expressed in the arm's DH base frame (the IK target).
    pub fn world_to_arm(&self, base: &BasePose, world: &Isometry3<f64>) -> Isometry3<f64> {
        self.arm_base(base).inverse() * world
    }

    /// [`crate::Ur5::ik_nearest_with`] for a world target seen from `base`.
    pub fn ik_nearest_world(
        &self,
        base: &BasePose,
        world_target: &Isometry3<f64>,
        seed: &[f64; JOINTS],
        settings: &FallbackSettings,
    ) -> Result<IkSolution> {
        self.model
            .arm
            .ik_nearest_with(&self.world_to_arm(base, world_target), seed, settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_and_arm_frames_round_trip() {
        let mm = MobileManipulator::default();
        let base = BasePose::new(1.5, -2.0, 0.7);
        let q = [0.3, -1.0, 1.2, -0.5, 1.1, 0.4];
        let world = mm.ee_in_world(&base, &q);
        let back = mm.world_to_arm(&base, &world);
        let direct = mm.model.arm.fk(&q);
        assert!((back.translation.vector - direct.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&direct.rotation) < 1e-12);
        let sol = mm
            .ik_nearest_world(&base, &world, &q, &FallbackSettings::default())
            .expect("valid");
        assert!(sol.exact && sol.position_residual < 1e-9);
        // The arm base sits 0.3 m ahead of the base centre, 0.38 m up.
        let ab = mm.arm_base(&base).translation.vector;
        assert!((ab.x - (1.5 + 0.3 * 0.7f64.cos())).abs() < 1e-12);
        assert!((ab.z - 0.38).abs() < 1e-12);
    }
}
