//! Rigid poses: the [`Pose`] type, validated construction, and error measures.
//!
//! A pose is `nalgebra::IsometryMatrix3<f64>`, the rotation stored as a 3x3 matrix (no
//! quaternion round trip). Name poses by the frames they relate: `base_from_flange` maps
//! flange coordinates into base coordinates.

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};

use crate::{Error, Result};

/// A rigid transform (rotation matrix and translation in metres).
pub type Pose = nalgebra::IsometryMatrix3<f64>;

/// Largest accepted `||R^T R - I||` (Frobenius) for a rotation given as input.
pub const ROTATION_TOLERANCE: f64 = 1e-9;

/// Checks that `r` is a proper rotation: finite, `||R^T R - I|| <= 1e-9`, `det R > 0`.
///
/// # Errors
/// [`Error::NonFinite`] or [`Error::NotARotation`].
pub fn check_rotation(r: &Matrix3<f64>, what: &'static str) -> Result<()> {
    if !r.iter().all(|x| x.is_finite()) {
        return Err(Error::NonFinite { what });
    }
    let orthonormality_error = (r.transpose() * r - Matrix3::identity()).norm();
    let det = r.determinant();
    if orthonormality_error > ROTATION_TOLERANCE || det <= 0.0 {
        return Err(Error::NotARotation {
            orthonormality_error,
            det,
        });
    }
    Ok(())
}

/// Checks a pose: finite translation and a proper rotation (see [`check_rotation`]).
///
/// # Errors
/// [`Error::NonFinite`] or [`Error::NotARotation`].
pub fn check_pose(pose: &Pose, what: &'static str) -> Result<()> {
    if !pose.translation.vector.iter().all(|x| x.is_finite()) {
        return Err(Error::NonFinite { what });
    }
    check_rotation(pose.rotation.matrix(), what)
}

/// Builds a pose from a rotation matrix and a translation, validating both.
///
/// # Errors
/// See [`check_pose`].
pub fn pose_from_parts(rotation: Matrix3<f64>, translation_m: Vector3<f64>) -> Result<Pose> {
    let pose = Pose::from_parts(
        Translation3::from(translation_m),
        Rotation3::from_matrix_unchecked(rotation),
    );
    check_pose(&pose, "pose")?;
    Ok(pose)
}

/// Builds a pose from 16 numbers, a row-major 4x4 homogeneous matrix, validating it.
///
/// # Errors
/// [`Error::NonFinite`], [`Error::NotHomogeneous`] or [`Error::NotARotation`].
///
/// ```
/// let p = flexpath_core::pose::pose_from_row_major(&[
///     1.0, 0.0, 0.0, 0.5,
///     0.0, 1.0, 0.0, 0.0,
///     0.0, 0.0, 1.0, 0.3,
///     0.0, 0.0, 0.0, 1.0,
/// ]).unwrap();
/// assert_eq!(p.translation.vector.x, 0.5);
/// ```
pub fn pose_from_row_major(m: &[f64; 16]) -> Result<Pose> {
    if !m.iter().all(|x| x.is_finite()) {
        return Err(Error::NonFinite { what: "pose" });
    }
    let last = [m[12], m[13], m[14], m[15]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::NotHomogeneous { row: last });
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    pose_from_parts(r, Vector3::new(m[3], m[7], m[11]))
}

/// The pose as 16 numbers, a row-major 4x4 homogeneous matrix.
pub fn pose_to_row_major(pose: &Pose) -> [f64; 16] {
    let r = pose.rotation.matrix();
    let p = &pose.translation.vector;
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        p.x,
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        p.y,
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
        p.z,
        0.0,
        0.0,
        0.0,
        1.0,
    ]
}

/// Angle of the rotation `R_a^T R_b`, in radians, accurate down to 1e-16.
///
/// Uses `atan2(||vee(M - M^T)|| / 2, (tr M - 1) / 2)` with `M = R_a^T R_b`; the textbook
/// `acos((tr M - 1) / 2)` cannot resolve angles below about 1e-8 rad.
pub fn rotation_error_rad(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let m = a.transpose() * b;
    let vee = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    );
    let s = 0.5 * vee.norm();
    let c = 0.5 * (m.trace() - 1.0);
    s.atan2(c)
}

/// Position and rotation distance between two poses: `(metres, radians)`.
pub fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        rotation_error_rad(a.rotation.matrix(), b.rotation.matrix()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_error_resolves_tiny_angles() {
        let a = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let b = a * Rotation3::from_axis_angle(&Vector3::z_axis(), 1e-13);
        let e = rotation_error_rad(a.matrix(), b.matrix());
        assert!((e - 1e-13).abs() < 1e-15, "{e}");
    }

    #[test]
    fn rejects_non_rotations() {
        let mut m = Matrix3::identity();
        m[(0, 0)] = 1.0 + 1e-6;
        assert!(matches!(
            check_rotation(&m, "pose"),
            Err(Error::NotARotation { .. })
        ));
        let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!(matches!(
            check_rotation(&reflection, "pose"),
            Err(Error::NotARotation { .. })
        ));
        let mut n = Matrix3::identity();
        n[(1, 2)] = f64::NAN;
        assert_eq!(
            check_rotation(&n, "pose"),
            Err(Error::NonFinite { what: "pose" })
        );
    }

    #[test]
    fn row_major_round_trip() {
        let r = Rotation3::from_euler_angles(0.1, 0.2, 0.3);
        let p = Pose::from_parts(Translation3::new(0.1, -0.2, 0.3), r);
        let m = pose_to_row_major(&p);
        let q = pose_from_row_major(&m).unwrap();
        assert_eq!(p, q);
        let mut bad = m;
        bad[15] = 2.0;
        assert!(matches!(
            pose_from_row_major(&bad),
            Err(Error::NotHomogeneous { .. })
        ));
    }
}
