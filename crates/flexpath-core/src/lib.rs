//! # flexpath-core
//!
//! The offline core of flexpath: the robot as data ([`RobotModel`]), forward kinematics and
//! the geometric Jacobian ([`kinematics`]), and a complete closed-form inverse kinematics for
//! the Franka arms with q7 as the redundancy parameter ([`ik`]). Everything here is a pure
//! function of its inputs; nothing allocates per call on the kinematics and IK paths.
//!
//! ```
//! use flexpath_core::{ik::FrankaIk, kinematics::fk, RobotModel};
//!
//! let panda = RobotModel::panda();
//! let ik = FrankaIk::new(&panda)?;
//! let q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
//! let base_from_flange = fk(&panda, &q);
//! for s in ik.solve(&base_from_flange, q[6])? {
//!     println!("{} {:?}", s.branch, s.q);
//! }
//! # Ok::<(), flexpath_core::Error>(())
//! ```

pub mod collision;
pub mod error;
pub mod ik;
pub mod kinematics;
pub mod path;
pub mod plan;
pub mod pose;
pub mod robot;
pub mod trig;
pub mod verify;

pub use error::{Error, Result};
/// The linear-algebra crate of the public API (poses, Jacobians), re-exported.
pub use nalgebra;
pub use pose::Pose;
pub use robot::RobotModel;

/// Number of joints of the arms flexpath supports.
pub const DOF: usize = 7;

/// A joint vector, radians (or rad/s etc. where the name says so).
pub type Joints = [f64; DOF];
