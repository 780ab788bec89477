//! `mm-kinematics` owns the robot model of the toolkit: a Husky A200 base with
//! a UR5 arm on its top plate.
//!
//! - [`Ur5`]: the standard DH model, `T = prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`
//!   from the DH base frame to the flange (no extra base or tool transform),
//!   with [`Ur5::fk`], the geometric [`Ur5::jacobian`], the closed-form
//!   [`Ur5::ik`] (every branch, allocation-free) and [`Ur5::ik_nearest`],
//!   which falls back to a damped least-squares QP solved with clarabel when
//!   no exact solution exists.
//! - [`RobotModel`]: the robot as described by `assets/husky_ur5.urdf`, read
//!   with `urdf-rs`: the arm's DH parameters and limits, the mount transform
//!   and the base footprint all come from the file.
//! - [`MobileManipulator`]: the composition of the base's SE(2) pose, the mount
//!   and the arm.
//!
//! Poses are `nalgebra::Isometry3<f64>`; angles are radians.

mod dh;
mod error;
mod fallback;
mod ik;
mod mobile;
mod urdf;

pub use dh::{DhParams, JOINTS, JointLimits, Ur5, wrap_angle};
pub use error::{Error, IkError, Result};
pub use fallback::{FallbackSettings, IkSolution};
pub use ik::IkSolutions;
pub use mobile::{BasePose, MobileManipulator};
pub use urdf::{Footprint, RobotModel, default_urdf_path};
