//! Closed-form inverse kinematics with a redundancy parameter: every in-limit solution, up to
//! 8, each with a stable branch label.
//!
//! [`RedundantIk`] is the concept the planner, the executor and the verifier work with: a
//! [`Parameter`] (its name, range, and whether it wraps around), `solve(pose, parameter)`, the
//! parameter and branch of a configuration, and where the parameterisation is singular
//! ([`SingularityFactors`]). Two solvers implement it:
//!
//! - [`FrankaIk`] (Panda, FR3): the parameter is joint 7, `q7` (`shared/IK.md` section 3).
//!   q7 fixes frame 6 and the wrist point `W`; `|S - W|` fixes q4 (elbow, two roots), one
//!   scalar equation fixes q6 (wrist, two roots), q5 follows by `atan2`, and `(q1, q2, q3)`
//!   is a ZYZ decomposition (shoulder, two roots).
//! - [`SrsIk`] (KUKA LBR iiwa / Med): the arm angle `psi` of the elbow about the
//!   shoulder-wrist line (`shared/ARMS.md` section 3), an angle on the circle.
//!
//! [`ArmIk`] picks the solver that fits a robot model. Branch labels are the same three signs
//! for both families: `A` the elbow, `B` the wrist, `C` the shoulder (see [`Branch`]).
//!
//! ```
//! use flexpath_core::{ik::FrankaIk, kinematics::fk, RobotModel};
//! let model = RobotModel::panda();
//! let ik = FrankaIk::new(&model).unwrap();
//! let q = [0.1, -0.6, 0.2, -2.2, 0.3, 1.7, 0.5];
//! let solutions = ik.solve(&fk(&model, &q), q[6]).unwrap();
//! assert!(solutions.iter().any(|s| s.distance_to(&q) < 1e-9));
//! ```

use std::f64::consts::{PI, TAU};

use arrayvec::ArrayVec;

pub use crate::kinematics::SingularityFactors;
use crate::pose::Pose;
use crate::robot::RobotModel;
use crate::{Error, Joints, Result};

mod franka;
mod locked;
mod numeric;
mod srs;
pub mod subproblem;

pub use franka::FrankaIk;
pub use locked::{
    LockedFamily, LockedIk, INTERSECT_TOLERANCE_M, POLISH_TOLERANCE, SNAP_ANGLE_RAD, SNAP_LENGTH_M,
};
pub use numeric::{NumericIk, NUMERIC_ITERATIONS, NUMERIC_SEEDS};
pub(crate) use srs::{PsiPick, PsiStep, ShoulderTurn};
pub use srs::{SrsIk, REFERENCE_SINGULAR_EPS};

/// Tolerance on joint limits: a solution within 1e-9 rad outside a limit is kept and clamped.
pub const LIMIT_TOLERANCE_RAD: f64 = 1e-9;
/// Tolerance on the `acos`/`asin` arguments before a pose counts as unreachable.
pub const TRIG_TOLERANCE: f64 = 1e-9;
/// Below this `|sin q2|` the shoulder is singular: only `q1 + q3` is defined.
pub const SHOULDER_SINGULAR_EPS: f64 = 1e-12;
/// Two elbow or wrist roots closer than this (rad) are one double root, emitted once.
///
/// Merging moves the pose by second-order amounts only (about 1e-14 m at this separation),
/// while the two joint vectors of a near-double root differ by up to this much.
pub const DOUBLE_ROOT_RAD: f64 = 1e-6;

/// Which of the three binary choices a solution took (IK.md section 3.8 for the Franka arms,
/// ARMS.md section 3 step 6 for the SRS arms).
///
/// | sign | Franka (q7) | SRS (psi) |
/// |---|---|---|
/// | `A+` elbow | `q4 > gamma` | `q4 > 0` (GC4 = +1) |
/// | `B+` wrist | `cos q5 >= 0` | `q6 >= 0` (GC6 = +1) |
/// | `C+` shoulder | `q2 >= 0` | `q2 >= 0` (GC2 = +1) |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Branch {
    /// Elbow: `true` for A+ (`q4 > gamma`), `false` for A- (`q4 < gamma`).
    pub elbow_up: bool,
    /// Wrist: `true` for B+ (`cos q5 >= 0`), `false` for B-.
    pub wrist_pos: bool,
    /// Shoulder: `true` for C+ (`q2 >= 0`), `false` for C-.
    pub shoulder_pos: bool,
}

impl Branch {
    /// All eight branches in the order of [`Branch::id`].
    pub const ALL: [Branch; 8] = {
        let mut all = [Branch {
            elbow_up: false,
            wrist_pos: false,
            shoulder_pos: false,
        }; 8];
        let mut i = 0;
        while i < 8 {
            all[i] = Branch::from_id(i as u8);
            i += 1;
        }
        all
    };

    /// The branch of a Franka configuration, by the signs of the three determinant factors
    /// (for any robot: [`RedundantIk::branch_of`]).
    pub fn of(q: &Joints, gamma_rad: f64) -> Self {
        Self {
            elbow_up: q[3] > gamma_rad,
            wrist_pos: q[4].cos() >= 0.0,
            shoulder_pos: q[1] >= 0.0,
        }
    }

    /// A compact id in `0..8`: bit 2 elbow A+, bit 1 wrist B-, bit 0 shoulder C-
    /// (so 0 is `A-B+C+`, the most common branch).
    pub const fn id(&self) -> u8 {
        ((self.elbow_up as u8) << 2) | ((!self.wrist_pos as u8) << 1) | (!self.shoulder_pos as u8)
    }

    /// The branch of an id from [`Branch::id`] (only the low three bits are used).
    pub const fn from_id(id: u8) -> Self {
        Self {
            elbow_up: id & 4 != 0,
            wrist_pos: id & 2 == 0,
            shoulder_pos: id & 1 == 0,
        }
    }

    /// The label, e.g. `"A-B+C-"`.
    pub fn label(&self) -> &'static str {
        const LABELS: [&str; 8] = [
            "A-B+C+", "A-B+C-", "A-B-C+", "A-B-C-", "A+B+C+", "A+B+C-", "A+B-C+", "A+B-C-",
        ];
        LABELS[self.id() as usize]
    }

    /// Parses a label such as `"A-B+C-"`.
    pub fn from_label(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|b| b.label() == s)
    }
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.label())
    }
}

/// Flags on a solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IkFlags {
    /// A joint lay up to [`LIMIT_TOLERANCE_RAD`] outside its limit and was clamped onto it;
    /// the pose then holds to about 1e-9 m instead of 1e-12 m.
    pub clamped: bool,
    /// `|sin q2| <= 1e-12`: q1 was taken from the caller's reference, only `q1 + q3` is defined.
    pub shoulder_singular: bool,
    /// `|sin q2|` below the solver's near-singular threshold.
    pub near_shoulder: bool,
    /// `|cos q5|` below the threshold.
    pub near_wrist: bool,
    /// `|sin(q4 - gamma)|` below the threshold.
    pub near_elbow: bool,
}

impl IkFlags {
    /// The names of the set flags, in field order (`clamped`, `shoulder_singular`,
    /// `near_shoulder`, `near_wrist`, `near_elbow`).
    pub fn names(&self) -> Vec<&'static str> {
        [
            (self.clamped, "clamped"),
            (self.shoulder_singular, "shoulder_singular"),
            (self.near_shoulder, "near_shoulder"),
            (self.near_wrist, "near_wrist"),
            (self.near_elbow, "near_elbow"),
        ]
        .into_iter()
        .filter_map(|(on, name)| on.then_some(name))
        .collect()
    }

    /// Whether any near-singular flag is set.
    pub fn near_singular(&self) -> bool {
        self.shoulder_singular || self.near_shoulder || self.near_wrist || self.near_elbow
    }
}

/// One IK solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, rad, inside the limits.
    pub q: Joints,
    /// The branch this solution lies on.
    pub branch: Branch,
    /// The three singularity factors of `q`.
    pub factors: SingularityFactors,
    /// Singularity flags.
    pub flags: IkFlags,
}

impl IkSolution {
    /// Largest absolute joint difference to `q`, rad.
    pub fn distance_to(&self, q: &Joints) -> f64 {
        self.q
            .iter()
            .zip(q)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    }
}

/// Up to eight solutions, stored inline (no heap allocation).
pub type IkSolutions = ArrayVec<IkSolution, 8>;

/// Where a singular joint pair can only be split: `a + b = sum` (mod 2 pi) with `a` in
/// `range_a`, `b` in `range_b`; returns the `a` closest to `a_ref` (or `None`).
pub(crate) fn singular_split(
    sum: f64,
    a_ref: f64,
    range_a: (f64, f64),
    range_b: (f64, f64),
) -> Option<f64> {
    let mut best: Option<f64> = None;
    for k in -2..=2 {
        let s = sum + TAU * f64::from(k);
        let lo = range_a.0.max(s - range_b.1);
        let hi = range_a.1.min(s - range_b.0);
        if lo > hi {
            continue;
        }
        let cand = a_ref.clamp(lo, hi);
        if best.is_none_or(|b| (cand - a_ref).abs() < (b - a_ref).abs()) {
            best = Some(cand);
        }
    }
    best
}

/// A redundancy parameter: its name, its range, and whether it is an angle on the circle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parameter {
    /// `"q7"` (the Franka arms), `"psi"` (the arm angle of SRS arms), or the locked joint
    /// (`"q1"` to `"q7"`) of the locked-joint solver.
    pub name: &'static str,
    /// Lower end of the range, rad.
    pub min_rad: f64,
    /// Upper end of the range, rad (for a wrapping parameter `min + 2 pi`).
    pub max_rad: f64,
    /// Whether `min` and `max` are the same point (psi): neighbours across the ends are
    /// neighbours.
    pub wraps: bool,
}

impl Parameter {
    /// `m` grid samples: over `[min, max]` with both ends for a range,
    /// `min + j 2 pi / m` (`j < m`, no duplicate end) for a circle.
    pub fn samples(&self, m: usize) -> Vec<f64> {
        let m = m.max(2);
        if self.wraps {
            (0..m)
                .map(|j| self.min_rad + TAU * j as f64 / m as f64)
                .collect()
        } else {
            (0..m)
                .map(|j| self.min_rad + (self.max_rad - self.min_rad) * j as f64 / (m - 1) as f64)
                .collect()
        }
    }

    /// The signed change from `a` to `b`: `b - a`, for a circle taken into `[-pi, pi)`.
    #[inline]
    pub fn diff(&self, a: f64, b: f64) -> f64 {
        let d = b - a;
        if self.wraps {
            (d + PI).rem_euclid(TAU) - PI
        } else {
            d
        }
    }

    /// `x` in the parameter's range: clamped for a range, wrapped for a circle.
    #[inline]
    pub fn normalize(&self, x: f64) -> f64 {
        if self.wraps {
            self.min_rad + (x - self.min_rad).rem_euclid(TAU)
        } else {
            x.clamp(self.min_rad, self.max_rad)
        }
    }

    /// The joint the parameter is (0-based: 6 for `"q7"`, 2 for `"q3"`), `None` for psi.
    pub fn joint(&self) -> Option<usize> {
        let n = self.name.strip_prefix('q')?.parse::<usize>().ok()?;
        (1..=crate::DOF).contains(&n).then(|| n - 1)
    }

    /// Whether `x` lies in the range (within `tol`); every finite value does on a circle.
    pub fn contains(&self, x: f64, tol: f64) -> bool {
        x.is_finite() && (self.wraps || (x >= self.min_rad - tol && x <= self.max_rad + tol))
    }
}

/// A redundancy-resolved closed-form IK: for a target pose and a value of the redundancy
/// parameter, every in-limit solution with its branch.
///
/// ```
/// use flexpath_core::ik::{ArmIk, RedundantIk};
/// use flexpath_core::{kinematics::fk, RobotModel};
/// for model in [RobotModel::panda(), RobotModel::iiwa14()] {
///     let ik = ArmIk::new(&model)?;
///     let q = [0.3, 0.6, -0.2, -1.4, 0.4, 1.1, 0.2];
///     let q = if ik.parameter().name == "q7" { [0.1, -0.6, 0.2, -2.2, 0.3, 1.7, 0.5] } else { q };
///     let sols = ik.solve(&fk(&model, &q), ik.param_of(&q))?;
///     let own = sols.iter().find(|s| s.branch == ik.branch_of(&q)).unwrap();
///     assert!(own.distance_to(&q) < 1e-9);
/// }
/// # Ok::<(), flexpath_core::Error>(())
/// ```
pub trait RedundantIk {
    /// The redundancy parameter.
    fn parameter(&self) -> Parameter;

    /// All in-limit solutions for the target pose (the tool if the model has one, else the
    /// flange) at parameter value `param_rad`.
    ///
    /// # Errors
    /// [`Error::NonFinite`], [`Error::NotARotation`], or the parameter outside its range
    /// ([`Error::Q7OutOfRange`] for q7; psi wraps).
    fn solve(&self, target: &Pose, param_rad: f64) -> Result<IkSolutions>;

    /// [`RedundantIk::solve`] without input checks, for poses already validated; at a
    /// singular shoulder `q1` stays near `q1_ref_rad`. Never panics, never allocates.
    fn solve_unchecked(&self, target: &Pose, param_rad: f64, q1_ref_rad: f64) -> IkSolutions;

    /// [`RedundantIk::solve_unchecked`] with the solutions of a neighbouring pose as seeds
    /// (the planner passes a cell's nodes at the neighbouring path point). The closed forms
    /// ignore them; the numeric solver ([`NumericIk`]) starts from them, and from its fixed
    /// seeds too only when `full`.
    fn solve_seeded(
        &self,
        target: &Pose,
        param_rad: f64,
        q1_ref_rad: f64,
        seeds: &[Joints],
        full: bool,
    ) -> IkSolutions {
        let _ = (seeds, full);
        self.solve_unchecked(target, param_rad, q1_ref_rad)
    }

    /// Whether [`RedundantIk::solve_seeded`] uses its seeds.
    fn uses_seeds(&self) -> bool {
        false
    }

    /// The parameter of a configuration.
    fn param_of(&self, q: &Joints) -> f64;

    /// The branch of a configuration.
    fn branch_of(&self, q: &Joints) -> Branch;

    /// How far a configuration is from where the parameterisation is singular: a factor
    /// near 0 means the joints move without bound per unit of the parameter (or a branch
    /// changes) there.
    fn factors_of(&self, q: &Joints) -> SingularityFactors;
}

/// The closed-form solver that fits a robot model: [`FrankaIk`], [`SrsIk`] or [`LockedIk`].
// Built once per planner, executor or verifier and called in place: its size (the locked
// solver's 616 bytes) costs nothing, a box would cost an indirection per call.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum ArmIk {
    /// The Franka arms, parameter q7.
    Franka(FrankaIk),
    /// SRS arms (KUKA LBR iiwa / Med), parameter psi.
    Srs(SrsIk),
    /// One joint locked as the parameter, the other six by subproblems.
    Locked(LockedIk),
    /// One joint locked as the parameter, the other six by damped Newton steps from fixed
    /// seeds: for arms no closed form fits (probabilistically complete, see [`NumericIk`]).
    Numeric(NumericIk),
}

impl ArmIk {
    /// The solver for `model`: the closed form that fits ([`ArmIk::closed_form`]), else the
    /// numeric solver with q7 locked ([`NumericIk`]). A robot file's `[ik] locked_joint`
    /// names the locked joint (closed form if one fits with it, snapped or not, else numeric),
    /// and `[ik] numeric = true` asks for the numeric solver whatever fits.
    ///
    /// # Errors
    /// A model the solvers cannot be built for (none of the built-in or valid robot files).
    pub fn new(model: &RobotModel) -> Result<Self> {
        match Self::closed_form(model) {
            Err(Error::UnsupportedGeometry { .. }) => Ok(Self::Numeric(NumericIk::new(model, 6)?)),
            other => other,
        }
    }

    /// The closed-form solver for `model`: the locked-joint solver on the joint the robot
    /// file names (`[ik] locked_joint`; numeric there if no closed form fits it, or with
    /// `[ik] numeric = true`), else the Franka solver if its geometry fits, else the SRS
    /// solver, else the locked-joint solver on the first joint that fits, trying q7, then q1
    /// to q6, else the same on a snapped copy of the arm, refined on the arm
    /// ([`LockedIk::new_near`]: for arms a closed form fits only up to rounding).
    ///
    /// # Errors
    /// [`Error::UnsupportedGeometry`] when none fits (naming why, for each).
    pub fn closed_form(model: &RobotModel) -> Result<Self> {
        let reason = |e: Error| match e {
            Error::UnsupportedGeometry { reason } => Ok(reason),
            e => Err(e),
        };
        if let Some(ik) = &model.spec().ik {
            let lock = ik.locked_joint - 1;
            if ik.numeric {
                return Ok(Self::Numeric(NumericIk::new(model, lock)?));
            }
            match LockedIk::new(model, lock) {
                Ok(ik) => return Ok(Self::Locked(ik)),
                Err(e) => reason(e)?,
            };
            return Ok(match LockedIk::new_near(model, lock) {
                Ok(ik) => Self::Locked(ik),
                Err(e) => {
                    reason(e)?;
                    Self::Numeric(NumericIk::new(model, lock)?)
                }
            });
        }
        let franka = match FrankaIk::new(model) {
            Ok(ik) => return Ok(Self::Franka(ik)),
            Err(e) => reason(e)?,
        };
        let srs = match SrsIk::new(model) {
            Ok(ik) => return Ok(Self::Srs(ik)),
            Err(e) => reason(e)?,
        };
        const ORDER: [usize; crate::DOF] = [6, 0, 1, 2, 3, 4, 5];
        let mut locked = Vec::new();
        for lock in ORDER {
            match LockedIk::new(model, lock) {
                Ok(ik) => return Ok(Self::Locked(ik)),
                Err(e) => locked.push(reason(e)?),
            }
        }
        // Closed-form only up to rounding: the snapped copy's closed form, refined.
        let mut near = Vec::new();
        for lock in ORDER {
            match LockedIk::new_near(model, lock) {
                Ok(ik) => return Ok(Self::Locked(ik)),
                Err(e) => near.push(reason(e)?),
            }
        }
        near.dedup();
        Err(Error::UnsupportedGeometry {
            reason: format!(
                "not the Franka structure ({franka}), nor an SRS arm ({srs}), nor closed-form \
                 with one joint locked ({}), nor after snapping DH angles within {} rad of a \
                 right angle and lengths within {} m of 0 ({})",
                locked.join("; "),
                locked::SNAP_ANGLE_RAD,
                locked::SNAP_LENGTH_M,
                near.join("; ")
            ),
        })
    }

    /// Every solution of `target` at the parameter `param_rad` (q7 or psi), with the
    /// caller's reference for q1 at the shoulder singularity (see [`FrankaIk::solve_near`],
    /// [`SrsIk::solve_near`]).
    ///
    /// # Errors
    /// As the solver's `solve_near`.
    pub fn solve_near(
        &self,
        target: &Pose,
        param_rad: f64,
        q1_ref_rad: f64,
    ) -> Result<IkSolutions> {
        match self {
            Self::Franka(ik) => ik.solve_near(target, param_rad, q1_ref_rad),
            Self::Srs(ik) => ik.solve_near(target, param_rad, q1_ref_rad),
            Self::Locked(ik) => {
                if !q1_ref_rad.is_finite() {
                    return Err(Error::NonFinite { what: "q1_ref" });
                }
                ik.check_input(target, param_rad)?;
                Ok(ik.solve_unchecked(target, param_rad, q1_ref_rad))
            }
            Self::Numeric(ik) => {
                if !q1_ref_rad.is_finite() {
                    return Err(Error::NonFinite { what: "q1_ref" });
                }
                RedundantIk::solve(ik, target, param_rad)
            }
        }
    }

    /// Sets the threshold of the `near_*` flags (default 0.05).
    #[must_use]
    pub fn with_near_singular_threshold(self, threshold: f64) -> Self {
        match self {
            Self::Franka(ik) => Self::Franka(ik.with_near_singular_threshold(threshold)),
            Self::Srs(ik) => Self::Srs(ik.with_near_singular_threshold(threshold)),
            Self::Locked(ik) => Self::Locked(ik.with_near_singular_threshold(threshold)),
            Self::Numeric(ik) => Self::Numeric(ik.with_near_singular_threshold(threshold)),
        }
    }
}

impl RedundantIk for ArmIk {
    fn parameter(&self) -> Parameter {
        match self {
            Self::Franka(ik) => ik.parameter(),
            Self::Srs(ik) => ik.parameter(),
            Self::Locked(ik) => ik.parameter(),
            Self::Numeric(ik) => ik.parameter(),
        }
    }

    fn solve(&self, target: &Pose, param_rad: f64) -> Result<IkSolutions> {
        match self {
            Self::Franka(ik) => RedundantIk::solve(ik, target, param_rad),
            Self::Srs(ik) => RedundantIk::solve(ik, target, param_rad),
            Self::Locked(ik) => RedundantIk::solve(ik, target, param_rad),
            Self::Numeric(ik) => RedundantIk::solve(ik, target, param_rad),
        }
    }

    #[inline]
    fn solve_unchecked(&self, target: &Pose, param_rad: f64, q1_ref_rad: f64) -> IkSolutions {
        match self {
            Self::Franka(ik) => ik.solve_near_unchecked(target, param_rad, q1_ref_rad),
            Self::Srs(ik) => ik.solve_unchecked(target, param_rad, q1_ref_rad),
            Self::Locked(ik) => ik.solve_unchecked(target, param_rad, q1_ref_rad),
            Self::Numeric(ik) => ik.solve_unchecked(target, param_rad, q1_ref_rad),
        }
    }

    fn solve_seeded(
        &self,
        target: &Pose,
        param_rad: f64,
        q1_ref_rad: f64,
        seeds: &[Joints],
        full: bool,
    ) -> IkSolutions {
        match self {
            Self::Numeric(ik) => ik.solve_seeded(target, param_rad, q1_ref_rad, seeds, full),
            _ => self.solve_unchecked(target, param_rad, q1_ref_rad),
        }
    }

    fn uses_seeds(&self) -> bool {
        matches!(self, Self::Numeric(_))
    }

    fn param_of(&self, q: &Joints) -> f64 {
        match self {
            Self::Franka(ik) => ik.param_of(q),
            Self::Srs(ik) => ik.param_of(q),
            Self::Locked(ik) => ik.param_of(q),
            Self::Numeric(ik) => ik.param_of(q),
        }
    }

    fn branch_of(&self, q: &Joints) -> Branch {
        match self {
            Self::Franka(ik) => ik.branch_of(q),
            Self::Srs(ik) => ik.branch_of(q),
            Self::Locked(ik) => ik.branch_of(q),
            Self::Numeric(ik) => ik.branch_of(q),
        }
    }

    fn factors_of(&self, q: &Joints) -> SingularityFactors {
        match self {
            Self::Franka(ik) => ik.factors_of(q),
            Self::Srs(ik) => ik.factors_of(q),
            Self::Locked(ik) => ik.factors_of(q),
            Self::Numeric(ik) => ik.factors_of(q),
        }
    }
}
