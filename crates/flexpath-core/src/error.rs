//! The one error type of `flexpath-core`.

/// Everything that can go wrong in the offline core.
///
/// Each module returns its own precise error ([`crate::path::PathError`],
/// [`crate::plan::PlanError`], [`crate::plan::file::PlanFileError`],
/// [`crate::verify::Violation`]); all convert into this one with `?`. The variants used by
/// [`crate::ik`] and [`crate::kinematics`] carry no heap data, so returning them never
/// allocates.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An input number was NaN or infinite.
    #[error("{what} is not finite (NaN or infinity)")]
    NonFinite {
        /// Which input it was, e.g. `"pose"` or `"q7"`.
        what: &'static str,
    },
    /// The rotation part of a pose is not a proper rotation matrix.
    #[error(
        "not a rotation matrix: ||R^T R - I|| = {orthonormality_error:.3e} (at most 1e-9 \
         allowed), det R = {det:.6} (must be positive)"
    )]
    NotARotation {
        /// Frobenius norm of `R^T R - I`.
        orthonormality_error: f64,
        /// Determinant of `R`.
        det: f64,
    },
    /// A pose's last row was not `[0, 0, 0, 1]`.
    #[error("the last row of a 4x4 pose must be [0, 0, 0, 1], got {row:?}")]
    NotHomogeneous {
        /// The row found.
        row: [f64; 4],
    },
    /// The redundancy parameter q7 lies outside joint 7's limits.
    #[error("q7 = {q7_rad} rad is outside joint 7's limits [{min_rad}, {max_rad}]")]
    Q7OutOfRange {
        /// The value given.
        q7_rad: f64,
        /// Lower limit of joint 7.
        min_rad: f64,
        /// Upper limit of joint 7.
        max_rad: f64,
    },
    /// A locked-joint redundancy parameter lies outside its joint's limits.
    #[error("{name} = {value_rad} rad is outside its joint's limits [{min_rad}, {max_rad}]")]
    ParameterOutOfRange {
        /// The parameter, e.g. `q3`.
        name: &'static str,
        /// The value given.
        value_rad: f64,
        /// Lower limit of the joint.
        min_rad: f64,
        /// Upper limit of the joint.
        max_rad: f64,
    },
    /// A robot description is invalid; `field` names the offending field.
    #[error("invalid robot model: {field}: {reason}")]
    InvalidModel {
        /// The field, e.g. `limits.q_min_rad[3]`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A robot description file could not be parsed.
    #[error("cannot parse robot model ({format}): {message}")]
    ModelParse {
        /// `"TOML"` or `"JSON"`.
        format: &'static str,
        /// The parser's message (it names the line and field).
        message: String,
    },
    /// `--robot NAME|FILE` names neither a built-in robot nor an existing file.
    #[error(
        "unknown robot `{name}`: use one of {builtin} or the path of a robot file (.toml or .json)"
    )]
    UnknownRobot {
        /// The name given.
        name: String,
        /// The built-in names, comma-separated.
        builtin: String,
    },
    /// A robot file could not be read (I/O).
    #[error("cannot read robot file {file}: {message}")]
    ReadRobotFile {
        /// The file.
        file: String,
        /// The I/O error.
        message: String,
    },
    /// A robot file could not be parsed or validated.
    #[error("robot file {file}: {reason}")]
    RobotFile {
        /// The file.
        file: String,
        /// What is wrong with it (the message carries it all: no separate cause).
        reason: Box<Error>,
    },
    /// A path is invalid (names the row).
    #[error(transparent)]
    Path(#[from] crate::path::PathError),
    /// Planning failed (names the sampling point, offset and reason).
    #[error(transparent)]
    Plan(Box<crate::plan::PlanError>),
    /// A plan file cannot be used.
    #[error(transparent)]
    PlanFile(#[from] crate::plan::file::PlanFileError),
    /// A plan failed verification.
    #[error(transparent)]
    Verify(#[from] crate::verify::Violation),
    /// No closed-form IK fits the model's geometry.
    #[error("no closed-form IK fits this arm: {reason}")]
    UnsupportedGeometry {
        /// Which structural condition fails.
        reason: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<crate::plan::PlanError> for Error {
    fn from(e: crate::plan::PlanError) -> Self {
        Self::Plan(Box::new(e))
    }
}
