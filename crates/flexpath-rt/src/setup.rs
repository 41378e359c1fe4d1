//! Setting up a run from plain values, before the loop: the compensator and interpolation,
//! the path rate's ramps, the precomputed offset sequences and the offsets file. The
//! command-line tool and the Python package both build their runs here, so the two check
//! the same things and say the same words.

use std::str::FromStr;

use flexpath_core::plan::PlanHead;
use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::compensation::{Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S};
use crate::executor::{Interpolation, Offset, TimingOptions};
use crate::offsets;

/// A run that cannot be set up as asked (offline: before the loop starts).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SetupError {
    /// An option's value is outside its range; the message names the option (as the
    /// command-line flag) and the value.
    #[error("{0}")]
    Option(String),
    /// An offsets file is malformed; the message names the row.
    #[error("offsets file {0}")]
    OffsetsFile(String),
    /// The plan cannot be executed (see [`crate::executor::Executor::new`]).
    #[error("{0}")]
    Run(crate::Error),
}

fn option_error(message: String) -> SetupError {
    SetupError::Option(message)
}

/// Motion compensation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CompensatorKind {
    /// The paper's Algorithm 2 ([`PaperCompensator`]).
    #[default]
    Paper,
    /// Jerk-limited online trajectory generation ([`RuckigCompensator`]).
    Ruckig,
}

impl CompensatorKind {
    /// `"paper"` or `"ruckig"` (the compensator's own name).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Ruckig => "ruckig",
        }
    }
}

impl FromStr for CompensatorKind {
    type Err = SetupError;
    fn from_str(s: &str) -> Result<Self, SetupError> {
        match s {
            "paper" => Ok(Self::Paper),
            "ruckig" => Ok(Self::Ruckig),
            other => Err(option_error(format!(
                "unknown compensator `{other}`: use `paper` or `ruckig`"
            ))),
        }
    }
}

/// The default of [`ExecOptions::limit_use`] (`--limit-use`), shared by `run`, `simulate` and
/// the Python package: the fraction of the robot's acceleration and jerk limits every stage
/// that shapes the motion may use (the compensators, their fallback and the brake). The rest
/// is a margin for timing jitter between the control PC and the robot, which differentiates
/// the commands: at 0.995 franka-sim reported occasional jerk steps of 1.5x under load.
pub const DEFAULT_LIMIT_USE: f64 = 0.9;

/// The working limits for a margin `limit_use` (in (0, 1]): the robot's `limits` with the
/// acceleration and jerk limits scaled by it. Positions and velocities stay the robot's (the
/// planner keeps the velocity, with `--velocity-scale`).
///
/// # Errors
/// [`SetupError::Option`] for a fraction outside (0, 1].
pub fn working_limits(limits: &JointLimits, limit_use: f64) -> Result<JointLimits, SetupError> {
    let f = limit_use;
    if !(f > 0.0 && f <= 1.0) {
        return Err(option_error(format!(
            "--limit-use must be in (0, 1], got {f}"
        )));
    }
    Ok(JointLimits {
        qdd_max_rad_s2: limits.qdd_max_rad_s2.map(|v| v * f),
        qddd_max_rad_s3: limits.qddd_max_rad_s3.map(|v| v * f),
        ..*limits
    })
}

/// The default time constant of each q7 filter stage, seconds of path time.
pub const Q7_FILTER_S: f64 = 0.15;

/// How a plan is executed (the command-line flags of `simulate` and `run`, and the keyword
/// arguments of the Python package).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecOptions {
    /// Motion compensation.
    pub compensator: CompensatorKind,
    /// Joint reference between sampling points on the self-motion manifold (otherwise linear
    /// in joint space between the nodes: the paper's own).
    pub manifold: bool,
    /// Time constant of each of the q7 filter's three stages (manifold interpolation),
    /// seconds of path time.
    pub q7_filter_s: f64,
    /// Fraction of the acceleration and jerk limits the compensator, its fallback and the
    /// brake may use ([`working_limits`]; default [`DEFAULT_LIMIT_USE`]).
    pub limit_use: f64,
    /// Fraction of each joint's acceleration limit the path rate's ramps may use (jerk: 0.375
    /// of it).
    pub ramp_limit_use: f64,
    /// Longest start or end ramp of the path rate, seconds.
    pub ramp_max_s: f64,
    /// The strict clearance guard ([`crate::control::RunOptions::guard_strict`]), where a
    /// guard runs.
    pub guard_strict: bool,
}

impl Default for ExecOptions {
    fn default() -> Self {
        Self {
            compensator: CompensatorKind::Paper,
            manifold: true,
            q7_filter_s: Q7_FILTER_S,
            limit_use: DEFAULT_LIMIT_USE,
            ramp_limit_use: 0.04,
            ramp_max_s: 0.95,
            guard_strict: false,
        }
    }
}

impl ExecOptions {
    /// The path rate's ramps.
    ///
    /// # Errors
    /// [`SetupError::Option`] for a ramp fraction outside (0, 1], a non-positive ramp time or
    /// q7 filter.
    pub fn timing(&self) -> Result<TimingOptions, SetupError> {
        let f = self.ramp_limit_use;
        if !(f > 0.0 && f <= 1.0) {
            return Err(option_error(format!(
                "--ramp-limit-use must be in (0, 1], got {f}"
            )));
        }
        if !(self.ramp_max_s.is_finite() && self.ramp_max_s > 0.0) {
            return Err(option_error(
                "--ramp-max-s must be a positive number of seconds".into(),
            ));
        }
        if !(self.q7_filter_s.is_finite() && self.q7_filter_s > 0.0) {
            return Err(option_error(
                "--q7-filter must be a positive number of seconds".into(),
            ));
        }
        Ok(TimingOptions {
            ramp_limit_use: (f, 0.375 * f),
            ramp_max_s: self.ramp_max_s,
            ..TimingOptions::default()
        })
    }

    /// The compensator, at rest at `q0`, within the working limits of `limits` (the robot's;
    /// acceleration and jerk scaled by `limit_use`, see [`working_limits`]), and the
    /// interpolation it works with.
    ///
    /// # Errors
    /// [`SetupError::Option`] for a limit fraction outside (0, 1].
    pub fn compensator(
        &self,
        limits: &JointLimits,
        q0: Joints,
    ) -> Result<(Box<dyn Compensator>, Interpolation), SetupError> {
        let limits = working_limits(limits, self.limit_use)?;
        let comp: Box<dyn Compensator> = match self.compensator {
            CompensatorKind::Paper if self.manifold => {
                Box::new(PaperCompensator::new(&limits, q0).tracking(TRACKING_HORIZON_S))
            }
            CompensatorKind::Paper => Box::new(PaperCompensator::new(&limits, q0)),
            CompensatorKind::Ruckig => Box::new(RuckigCompensator::new(&limits, q0)),
        };
        let interpolation = if self.manifold {
            Interpolation::Manifold {
                q7_time_constant_s: self.q7_filter_s,
            }
        } else {
            Interpolation::Joint
        };
        Ok((comp, interpolation))
    }
}

/// A precomputed offset sequence (see [`crate::offsets`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OffsetKind {
    /// Every point at offset 0.
    Zero,
    /// Random steps of at most `step` offset indices (the plan's d if `None`), seeded.
    Random {
        /// Largest step, offset indices (0..=d).
        step: Option<i32>,
        /// Seed.
        seed: u64,
    },
    /// A random walk in metres, steps of at most `step_mm`, seeded.
    RandomMetres {
        /// Largest step, millimetres.
        step_mm: f64,
        /// Seed.
        seed: u64,
    },
    /// `amplitude sin(2 pi t / period)`, metres.
    Sine {
        /// Amplitude, metres.
        amplitude_m: f64,
        /// Period, seconds.
        period_s: f64,
    },
    /// Between the range's ends at +-d.
    Bang,
    /// Alternating +d / -d.
    Zigzag,
}

impl OffsetKind {
    /// The kind called `name` (`zero`, `random`, `random-m`, `sine`, `bang`, `zigzag`) with
    /// the given parameters (each kind uses its own); `None` for another name (a file, say).
    pub fn from_name(
        name: &str,
        step: Option<i32>,
        step_mm: f64,
        amplitude_m: f64,
        period_s: f64,
        seed: u64,
    ) -> Option<Self> {
        Some(match name {
            "zero" => Self::Zero,
            "random" => Self::Random { step, seed },
            "random-m" => Self::RandomMetres { step_mm, seed },
            "sine" => Self::Sine {
                amplitude_m,
                period_s,
            },
            "bang" => Self::Bang,
            "zigzag" => Self::Zigzag,
            _ => return None,
        })
    }

    /// The sequence for `plan` (entry `i` for point `i + 1`) and a label that says what it is.
    ///
    /// # Errors
    /// [`SetupError::Option`] for a step outside `0..=d`, a negative or non-finite metre step,
    /// a non-finite amplitude or a non-positive period.
    pub fn sequence(&self, plan: &PlanHead) -> Result<(Vec<Offset>, String), SetupError> {
        Ok(match *self {
            Self::Zero => (offsets::zero(plan), "zero".into()),
            Self::Random { step, seed } => {
                let s = step.unwrap_or(plan.d);
                if s < 0 || s > plan.d {
                    return Err(option_error(format!(
                        "--step {s} must be between 0 and the plan's d = {}",
                        plan.d
                    )));
                }
                (
                    offsets::random(plan, s, seed),
                    format!("random steps in -{s}..{s}, seed {seed}"),
                )
            }
            Self::RandomMetres { step_mm, seed } => {
                if !(step_mm.is_finite() && step_mm >= 0.0) {
                    return Err(option_error(
                        "--step-mm must be a non-negative number".into(),
                    ));
                }
                (
                    offsets::random_metres(plan, step_mm * 1e-3, seed),
                    format!("random walk, steps up to {step_mm} mm, seed {seed}"),
                )
            }
            Self::Sine {
                amplitude_m,
                period_s,
            } => {
                if !(amplitude_m.is_finite() && period_s.is_finite() && period_s > 0.0) {
                    return Err(option_error(
                        "--amplitude must be finite and --period positive".into(),
                    ));
                }
                (
                    offsets::sine(plan, amplitude_m, period_s),
                    format!("sine {:.1} mm, period {period_s} s", amplitude_m * 1e3),
                )
            }
            Self::Bang => (
                offsets::bang(plan),
                "bang between the range ends at +-d".into(),
            ),
            Self::Zigzag => (offsets::zigzag(plan), "zigzag +d/-d".into()),
        })
    }
}

/// Parses an offsets file: a CSV with header `t,y` (metres) or `t,k` (offset index), one
/// sample a row; blank lines and lines starting with `#` are skipped. `nan` in metres is
/// allowed (the executor holds the previous offset and counts it).
///
/// # Errors
/// [`SetupError::OffsetsFile`] naming the row: a wrong header, a row without exactly two
/// values, a value that is not a number, a time that is not finite or goes backwards.
pub fn parse_offsets_csv(text: &str) -> Result<Vec<(f64, Offset)>, SetupError> {
    let err = |m: String| SetupError::OffsetsFile(m);
    let mut lines = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'));
    let header = lines.next().ok_or_else(|| err("is empty".into()))?;
    let metres = match header.replace(' ', "").as_str() {
        "t,y" => true,
        "t,k" => false,
        other => {
            return Err(err(format!(
                "header must be `t,y` (metres) or `t,k` (index), got `{other}`"
            )))
        }
    };
    let mut samples: Vec<(f64, Offset)> = Vec::new();
    for (r, line) in lines.enumerate() {
        let row = r + 1;
        let mut it = line.split(',').map(str::trim);
        let (Some(t), Some(v), None) = (it.next(), it.next(), it.next()) else {
            return Err(err(format!("row {row}: expected two values, got `{line}`")));
        };
        let t: f64 = t
            .parse()
            .map_err(|_| err(format!("row {row}: time `{t}` is not a number")))?;
        if !t.is_finite() {
            return Err(err(format!("row {row}: time `{t}` is not finite")));
        }
        if let Some(&(prev, _)) = samples.last() {
            if t < prev {
                return Err(err(format!(
                    "row {row}: time {t} s is before the previous row's {prev} s"
                )));
            }
        }
        let off = if metres {
            Offset::Metres(
                v.parse()
                    .map_err(|_| err(format!("row {row}: offset `{v}` is not a number")))?,
            )
        } else {
            Offset::Index(
                v.parse()
                    .map_err(|_| err(format!("row {row}: index `{v}` is not an integer")))?,
            )
        };
        samples.push((t, off));
    }
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_csv_rows_are_named() {
        let ok = parse_offsets_csv("# breathing\nt,y\n0,0.001\n\n0.5,nan\n").unwrap();
        assert_eq!(ok.len(), 2);
        assert!(matches!(ok[1].1, Offset::Metres(v) if v.is_nan()));
        let k = parse_offsets_csv("t, k\n0, 3\n").unwrap();
        assert_eq!(k[0].1, Offset::Index(3));
        for (text, words) in [
            ("", "is empty"),
            ("t,z\n", "header"),
            ("t,y\n0,1,2\n", "row 1: expected two values"),
            ("t,y\n0,1\nx,1\n", "row 2: time `x`"),
            ("t,y\ninf,1\n", "row 1: time `inf` is not finite"),
            ("t,y\n1,0\n0.5,0\n", "row 2: time 0.5 s is before"),
            ("t,k\n0,0.5\n", "row 1: index `0.5`"),
        ] {
            let e = parse_offsets_csv(text).unwrap_err().to_string();
            assert!(e.contains(words), "{text:?}: {e}");
        }
    }

    #[test]
    fn options_are_checked() {
        let bad = ExecOptions {
            limit_use: 1.5,
            ..ExecOptions::default()
        };
        let l = *flexpath_core::RobotModel::panda().limits();
        let e = bad.compensator(&l, [0.0; 7]).err().unwrap().to_string();
        assert!(e.contains("--limit-use"), "{e}");
        let bad = ExecOptions {
            ramp_max_s: 0.0,
            ..ExecOptions::default()
        };
        assert!(bad.timing().is_err());
        assert!("nope".parse::<CompensatorKind>().is_err());
        assert_eq!(
            "ruckig".parse::<CompensatorKind>(),
            Ok(CompensatorKind::Ruckig)
        );
    }
}

/// What drives the offset in a run on simulated tissue ([`tissue_run`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TissueSource {
    /// Force following with these settings (tared over [`TARE_CYCLES`] in free air first).
    Force(crate::force::ForceConfig),
    /// The position-only baseline: the offset that gives this force on the still skin
    /// ([`crate::contact::ContactSim::preload_m`]), held; no feedback.
    Preload {
        /// The force the preload is sized for, N.
        force_n: f64,
    },
}

/// The tare before a simulated scan: this many 1 ms samples of the sensor in free air.
pub const TARE_CYCLES: u32 = 500;

/// A run of `plan` with `exec`'s compensator and interpolation against a simulated probe on
/// simulated tissue: the shared setup of `flexpath simulate --offsets force|preload` and the
/// Python package. Returns the run and, for force following, the loop's counters. `stop`
/// raised (by another thread) stops the run along the path.
///
/// # Errors
/// [`SetupError`] for bad options or settings (named), or a plan that cannot be executed.
pub fn tissue_run<S: flexpath_core::plan::PlanSource + ?Sized>(
    plan: &S,
    model: &flexpath_core::RobotModel,
    exec: &ExecOptions,
    contact: &crate::contact::ContactSim,
    source: TissueSource,
    options: &crate::control::RunOptions,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<(crate::sim::RunResult, Option<crate::force::ForceCounts>), SetupError> {
    tissue_run_with(plan, model, exec, contact, source, options, stop, None)
}

/// [`tissue_run`] that hands every cycle's row to `sink` as it is made and keeps none (the
/// result's `log` is empty; [`crate::sim::simulate_on_logged`]).
///
/// # Errors
/// As [`tissue_run`].
#[allow(clippy::too_many_arguments)]
pub fn tissue_run_logged<S: flexpath_core::plan::PlanSource + ?Sized>(
    plan: &S,
    model: &flexpath_core::RobotModel,
    exec: &ExecOptions,
    contact: &crate::contact::ContactSim,
    source: TissueSource,
    options: &crate::control::RunOptions,
    stop: &std::sync::atomic::AtomicBool,
    sink: &mut dyn FnMut(&crate::control::CycleLog),
) -> Result<(crate::sim::RunResult, Option<crate::force::ForceCounts>), SetupError> {
    tissue_run_with(
        plan,
        model,
        exec,
        contact,
        source,
        options,
        stop,
        Some(sink),
    )
}

#[allow(clippy::too_many_arguments)]
fn tissue_run_with<S: flexpath_core::plan::PlanSource + ?Sized>(
    plan: &S,
    model: &flexpath_core::RobotModel,
    exec: &ExecOptions,
    contact: &crate::contact::ContactSim,
    source: TissueSource,
    options: &crate::control::RunOptions,
    stop: &std::sync::atomic::AtomicBool,
    mut sink: Option<&mut dyn FnMut(&crate::control::CycleLog)>,
) -> Result<(crate::sim::RunResult, Option<crate::force::ForceCounts>), SetupError> {
    use crate::contact::ContactRobot;
    let limits = model.limits();
    let q0 = plan
        .node(plan.head().start)
        .ok_or(SetupError::Run(crate::Error::EmptyPlan))?
        .q;
    let (mut comp, interpolation) = exec.compensator(limits, q0)?;
    let timing = exec.timing()?;
    let mut robot = ContactRobot::new(model, &plan.head().path, q0, *contact);
    let mut run = |src: &mut dyn crate::control::OffsetSource, robot: &mut ContactRobot<'_>| {
        match sink.as_mut() {
            None => crate::sim::simulate_on(
                plan,
                limits,
                comp.as_mut(),
                src,
                robot,
                interpolation,
                &timing,
                options,
                stop,
            ),
            Some(sink) => crate::sim::simulate_on_logged(
                plan,
                limits,
                comp.as_mut(),
                src,
                robot,
                interpolation,
                &timing,
                options,
                stop,
                &mut **sink,
            ),
        }
        .map_err(SetupError::Run)
    };
    match source {
        TissueSource::Force(cfg) => {
            let tare = robot.free_air_mean(TARE_CYCLES);
            let mut follower = crate::force::ForceFollower::new(plan.head(), cfg, tare)?;
            let r = run(&mut follower, &mut robot)?;
            Ok((r, Some(follower.counts())))
        }
        TissueSource::Preload { force_n } => {
            let y = contact
                .preload_m(force_n)
                .clamp(plan.head().grid.offset_min_m, plan.head().grid.offset_max_m);
            Ok((run(&mut crate::sim::FixedOffset(y), &mut robot)?, None))
        }
    }
}
