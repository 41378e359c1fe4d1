//! Force following: the offset comes from the probe's contact force.
//!
//! [`ForceFollower`] is an [`OffsetSource`] like the others: every 1 ms cycle it is shown the
//! measured external wrench ([`Observation`]) and, at each sampling point, it hands the executor
//! the next offset in metres. Between sampling points the executor's offset curve makes the
//! motion smooth at 1 kHz, and every offset it hands over lies inside the planned band and
//! within `d` offset steps of the last one, so the plan's guarantee covers whatever the tissue
//! does: the force loop can never drive the arm into a joint limit or force a stop.
//!
//! # Conventions (`shared/FORCE.md`)
//! The offsets act along the path normal `N`, the probe axis pointing into the tissue: a larger
//! offset presses deeper. The normal force is `F = -sign * (f - f_tare) . N` for the measured
//! external force `f` (libfranka's `O_F_ext_hat_K`: the force acting on the robot, in the base
//! frame), positive when pressing; `sign` is a setting because the FCI estimate's sign is
//! reported both ways.
//!
//! # The law
//! An admittance `dy/dt = -(F - F_target) / B` with the damping scheduled on an online stiffness
//! estimate, `B = k_hat / omega` (so that the loop gain `k / B` stays at `omega` from soft to
//! stiff tissue), and an integral term (a PI law on the depth error `(F - F_target) / k_hat`)
//! that removes the lag behind a breathing surface:
//!
//! `v = -omega (e + omega_i * integral(e))`, `e = (F_mean - F_target) / k_hat`,
//!
//! updated once per sampling interval from the mean force over the interval.
//!
//! The stiffness `k_hat` is measured, not assumed: while in contact, the offset carries a small
//! sinusoidal probe (a force ripple of [`ForceConfig::probe_n`], at [`ForceConfig::probe_hz`],
//! far above breathing), and `k_hat` is the ratio of the force's and the offset's components
//! at that frequency (a lock-in over about a second). The surface's own motion and the sensor
//! noise have no component there, so the estimate is the tissue's (and the arm's series
//! compliance's) dynamic stiffness, whatever the loop does.
//!
//! # Modes
//! - *Approach* (no contact yet, or contact lost: the force below [`ForceConfig::contact_n`]
//!   for [`ForceConfig::contact_loss_s`]): the offset advances along the normal at
//!   [`ForceConfig::approach_m_s`] until contact; reaching the band's end without contact
//!   stops the run along the path ("surface out of range").
//! - *Contact*: the PI law above.
//! - *Ceiling*: a force above [`ForceConfig::max_n`] retracts at the full rate the plan allows;
//!   above it for longer than [`ForceConfig::ceiling_stop_s`], the run stops along the path.
//!
//! Missing or non-finite force samples are counted; none for longer than
//! [`ForceConfig::stale_timeout_s`] stops the run along the path, as lost offsets do.
//!
//! Per cycle nothing is allocated and nothing can panic.

use flexpath_core::plan::PlanHead;
use nalgebra::Vector3;

use crate::control::{OffsetSource, StopReason};
use crate::executor::Offset;
use crate::setup::SetupError;
use crate::CYCLE_S;

/// The memory of the stiffness probe's lock-in (an exponential window), seconds.
pub const LOCK_IN_S: f64 = 0.5;

/// The time constant the stiffness estimate follows the lock-in's ratio with, seconds.
pub const STIFFNESS_FILTER_S: f64 = 0.1;

/// The integral term integrates only while the force is within this of the target, N (no
/// wind-up while the force rises after contact).
pub const INTEGRAL_BAND_N: f64 = 1.0;

/// How many sampling intervals ahead the ceiling looks at the force's rate.
pub const CEILING_LEAD_INTERVALS: f64 = 2.0;

/// The largest acceleration of the loop's offset along the normal, m/s^2 (not for the ceiling's
/// retraction).
pub const OFFSET_ACCEL_M_S2: f64 = 2.0;

/// The force loop's settings (the command-line flags `--force-*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceConfig {
    /// The contact force to hold, N (`--force-target`).
    pub target_n: f64,
    /// The hard ceiling, N (`--force-max`): above it the offset retracts at the full rate.
    pub max_n: f64,
    /// Above this force the probe is in contact, N.
    pub contact_n: f64,
    /// Below [`ForceConfig::contact_n`] for this long, contact is lost, seconds.
    pub contact_loss_s: f64,
    /// Speed of the approach along the normal when there is no contact, m/s.
    pub approach_m_s: f64,
    /// The loop gain `k / B`, rad/s (`B`, the damping, is scheduled on the stiffness estimate).
    pub omega_rad_s: f64,
    /// The integral term's corner frequency, rad/s (0: a pure admittance).
    pub integral_rad_s: f64,
    /// The stiffness estimate before it is measured, N/m (high: the loop starts slow).
    pub stiffness_init_n_m: f64,
    /// The range the estimate is kept in, N/m.
    pub stiffness_min_n_m: f64,
    /// As above, N/m.
    pub stiffness_max_n_m: f64,
    /// The stiffness probe's force ripple, N (its offset amplitude is this over the estimate).
    pub probe_n: f64,
    /// The stiffness probe's frequency, Hz.
    pub probe_hz: f64,
    /// Above the ceiling for longer than this, the run stops along the path, seconds.
    pub ceiling_stop_s: f64,
    /// No valid force sample for longer than this stops the run along the path, seconds.
    pub stale_timeout_s: f64,
    /// `+1`: the wrench is the force acting on the robot (libfranka's documentation); `-1`:
    /// the force the robot exerts (`--force-sign`).
    pub sign: f64,
}

impl Default for ForceConfig {
    fn default() -> Self {
        Self {
            target_n: 5.0,
            max_n: 15.0,
            contact_n: 1.0,
            contact_loss_s: 0.05,
            approach_m_s: 0.03,
            omega_rad_s: 25.0,
            integral_rad_s: 8.0,
            stiffness_init_n_m: 2000.0,
            stiffness_min_n_m: 100.0,
            stiffness_max_n_m: 50_000.0,
            probe_n: 0.1,
            probe_hz: 6.0,
            ceiling_stop_s: 0.05,
            stale_timeout_s: 0.1,
            sign: 1.0,
        }
    }
}

fn bad(message: String) -> SetupError {
    SetupError::Option(message)
}

impl ForceConfig {
    /// Checks the settings against each other and against `plan`.
    ///
    /// # Errors
    /// [`SetupError::Option`] naming the flag: a target at or above the ceiling, a non-positive
    /// target, a sign other than +-1, a plan whose offset cannot move (d = 0 or an empty band).
    pub fn check(&self, plan: &PlanHead) -> Result<(), SetupError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.target_n) {
            return Err(bad(format!(
                "--force-target must be a positive force in N, got {}",
                self.target_n
            )));
        }
        if !(self.max_n.is_finite() && self.max_n > self.target_n) {
            return Err(bad(format!(
                "--force-max ({} N) must be above --force-target ({} N)",
                self.max_n, self.target_n
            )));
        }
        if !(pos(self.contact_n) && self.contact_n < self.target_n) {
            return Err(bad(format!(
                "--force-contact ({} N) must be positive and below --force-target ({} N)",
                self.contact_n, self.target_n
            )));
        }
        if !(self.sign == 1.0 || self.sign == -1.0) {
            return Err(bad(format!(
                "--force-sign must be 1 or -1, got {}",
                self.sign
            )));
        }
        for (v, name) in [
            (self.approach_m_s, "--force-approach"),
            (self.omega_rad_s, "--force-bandwidth"),
            (self.stiffness_init_n_m, "--force-stiffness-init"),
            (self.probe_hz, "the stiffness probe's frequency"),
            (self.ceiling_stop_s, "the ceiling's time"),
            (self.stale_timeout_s, "--force-timeout"),
            (self.contact_loss_s, "the contact loss time"),
        ] {
            if !pos(v) {
                return Err(bad(format!("{name} must be a positive number, got {v}")));
            }
        }
        if !(self.integral_rad_s.is_finite() && self.integral_rad_s >= 0.0) {
            return Err(bad("--force-integral must be 0 or more".into()));
        }
        if !(self.probe_n.is_finite() && self.probe_n >= 0.0) {
            return Err(bad("--force-probe must be 0 or more N".into()));
        }
        let g = &plan.grid;
        if plan.d < 1 || g.offset_max_m - g.offset_min_m <= 0.0 {
            return Err(bad(format!(
                "--offsets force needs a plan whose offset can move along the normal (its d is {}, \
                 its band {:.1}..{:.1} mm): plan with --offset-range and --offset-steps",
                plan.d,
                g.offset_min_m * 1e3,
                g.offset_max_m * 1e3
            )));
        }
        Ok(())
    }
}

/// What the loop is shown every cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The cycle.
    pub cycle: u64,
    /// The path normal where the arm is (unit, base frame).
    pub normal: Vector3<f64>,
    /// The offset commanded in the last cycle (the executor's curve), metres.
    pub offset_m: f64,
    /// The measured external wrench (force, torque; base frame, libfranka's `O_F_ext_hat_K`),
    /// `None` when the robot gives none this cycle.
    pub wrench: Option<[f64; 6]>,
    /// A normal force measured directly along the probe axis by an external sensor, N
    /// (positive when pressing, before the tare and the sign setting); when given, the wrench
    /// is not used.
    pub normal_force_n: Option<f64>,
}

/// The force loop's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForceMode {
    /// No contact: advancing along the normal.
    Approach,
    /// In contact: holding the target.
    Contact,
    /// Above the ceiling: retracting at the full rate.
    Ceiling,
}

/// The loop's state for the log, each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceStatus {
    /// The measured normal force (tared, signed), N; NaN when none arrived this cycle.
    pub force_n: f64,
    /// The target, N.
    pub target_n: f64,
    /// The probe is in contact.
    pub contact: bool,
    /// The stiffness estimate, N/m.
    pub stiffness_n_m: f64,
}

/// Why the force loop asks for a stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ForceStop {
    /// Above the ceiling for too long.
    Ceiling {
        /// The force, N.
        force_n: f64,
        /// The ceiling, N.
        max_n: f64,
    },
    /// The offset reached the planned band's end without finding the surface (or without
    /// relieving the force).
    OutOfRange {
        /// The band's end reached, metres.
        at_m: f64,
    },
    /// No valid force sample for too long.
    Stale {
        /// Silence, seconds.
        silent_s: f64,
    },
}

impl std::fmt::Display for ForceStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Ceiling { force_n, max_n } => write!(
                f,
                "contact force {force_n:.1} N above the ceiling of {max_n:.1} N for too long"
            ),
            Self::OutOfRange { at_m } => write!(
                f,
                "surface out of range: the offset reached the planned band's end at {:.1} mm",
                at_m * 1e3
            ),
            Self::Stale { silent_s } => write!(
                f,
                "force samples stopped arriving ({:.0} ms without one)",
                silent_s * 1e3
            ),
        }
    }
}

/// Counters and estimates of a force-following run.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ForceCounts {
    /// Force samples that were missing or not finite.
    pub invalid_samples: u64,
    /// Times the force rose above the ceiling.
    pub ceiling_events: u64,
    /// Times contact was lost after it had been found.
    pub contact_losses: u64,
    /// The last stiffness estimate, N/m.
    pub stiffness_n_m: f64,
    /// The damping it schedules, N s/m.
    pub damping_n_s_m: f64,
    /// The tare subtracted from the wrench's force (base frame), N.
    pub tare_n: [f64; 3],
    /// The tare subtracted from a directly measured normal force, N.
    pub tare_normal_n: f64,
}

/// The force-following offset source; see the module documentation.
#[derive(Debug, Clone)]
pub struct ForceFollower {
    cfg: ForceConfig,
    /// The plan's band and the largest offset change per sampling interval, metres.
    lo_m: f64,
    hi_m: f64,
    max_step_m: f64,
    dt_s: f64,
    tare: [f64; 3],
    /// The tare of a directly measured normal force, N.
    tare_normal_n: f64,
    /// The offset handed over last (for the coming point), the loop's part of it, metres.
    y_cmd: f64,
    y_loop: f64,
    integral_m: f64,
    v_m_s: f64,
    mode: ForceMode,
    found: bool,
    last_point: Option<u32>,
    /// Over the current interval: the force sum and count, the commanded offset sum and count.
    f_sum: f64,
    f_count: u32,
    y_sum: f64,
    y_count: u32,
    /// The newest valid normal force, N, and cycles since it arrived.
    force_n: f64,
    last_valid_cycle: Option<u64>,
    above_ms: u64,
    below_ms: u64,
    peak_n: f64,
    stop: Option<ForceStop>,
    /// Lock-in sums (real, imaginary) of the force and the offset at the probe frequency.
    lock_f: (f64, f64),
    lock_y: (f64, f64),
    lock_weight: f64,
    /// The last interval's mean force, N (NaN before the first).
    f_prev: f64,
    /// The last two interval means of force and offset (the lock-in works on second
    /// differences, which leave breathing and drift out).
    hist_f: [f64; 2],
    hist_y: [f64; 2],
    hist_len: u32,
    k_hat: f64,
    /// Interval index (time of the sampling points since the start of contact).
    intervals: u64,
    counts: ForceCounts,
    sample_valid: bool,
}

impl ForceFollower {
    /// A follower for `plan` with `cfg` (checked with [`ForceConfig::check`]); `tare` is the
    /// mean external force measured in free air (subtracted from every sample), N.
    ///
    /// # Errors
    /// As [`ForceConfig::check`].
    pub fn new(plan: &PlanHead, cfg: ForceConfig, tare: [f64; 3]) -> Result<Self, SetupError> {
        cfg.check(plan)?;
        let g = &plan.grid;
        // A hair under d steps, so that the executor's quantization never sees more than d.
        let max_step_m = plan.d_m_per_step() * (1.0 - 1e-6);
        let y0 = g.offset_m(0);
        Ok(Self {
            cfg,
            lo_m: g.offset_min_m,
            hi_m: g.offset_max_m,
            max_step_m,
            dt_s: g.dt_s,
            tare,
            tare_normal_n: 0.0,
            y_cmd: y0,
            y_loop: y0,
            integral_m: 0.0,
            v_m_s: 0.0,
            mode: ForceMode::Approach,
            found: false,
            last_point: None,
            f_sum: 0.0,
            f_count: 0,
            y_sum: 0.0,
            y_count: 0,
            force_n: f64::NAN,
            last_valid_cycle: None,
            above_ms: 0,
            below_ms: 0,
            peak_n: 0.0,
            stop: None,
            lock_f: (0.0, 0.0),
            lock_y: (0.0, 0.0),
            lock_weight: 0.0,
            f_prev: f64::NAN,
            hist_f: [0.0; 2],
            hist_y: [0.0; 2],
            hist_len: 0,
            k_hat: cfg.stiffness_init_n_m,
            intervals: 0,
            counts: ForceCounts {
                stiffness_n_m: cfg.stiffness_init_n_m,
                damping_n_s_m: cfg.stiffness_init_n_m / cfg.omega_rad_s,
                tare_n: tare,
                ..ForceCounts::default()
            },
            sample_valid: false,
        })
    }

    /// The tare of a directly measured normal force ([`Observation::normal_force_n`]), N:
    /// the sensor's mean reading in free air.
    #[must_use]
    pub fn with_normal_tare(mut self, tare_n: f64) -> Self {
        self.tare_normal_n = tare_n;
        self.counts.tare_normal_n = tare_n;
        self
    }

    /// The settings.
    pub fn config(&self) -> &ForceConfig {
        &self.cfg
    }

    /// The counters so far.
    pub fn counts(&self) -> ForceCounts {
        self.counts
    }

    /// The current mode.
    pub fn mode(&self) -> ForceMode {
        self.mode
    }

    /// The normal force of a wrench, tared and signed, N.
    #[inline]
    pub fn normal_force(&self, wrench: &[f64; 6], normal: &Vector3<f64>) -> f64 {
        let f = Vector3::new(
            wrench[0] - self.tare[0],
            wrench[1] - self.tare[1],
            wrench[2] - self.tare[2],
        );
        -self.cfg.sign * f.dot(normal)
    }

    /// Shows the loop this cycle's measurement. Allocation-free.
    pub fn observe_one(&mut self, obs: &Observation) {
        let f = match (obs.normal_force_n, obs.wrench) {
            (Some(f), _) => Some(self.cfg.sign * (f - self.tare_normal_n)),
            (None, Some(w)) => Some(self.normal_force(&w, &obs.normal)),
            (None, None) => None,
        };
        self.sample_valid = false;
        match f {
            Some(f) if f.is_finite() => {
                self.sample_valid = true;
                self.force_n = f;
                self.last_valid_cycle = Some(obs.cycle);
                self.f_sum += f;
                self.f_count += 1;
                if f > self.cfg.max_n {
                    if self.above_ms == 0 {
                        self.counts.ceiling_events += 1;
                    }
                    self.above_ms += 1;
                    self.peak_n = self.peak_n.max(f);
                    if self.above_ms as f64 * CYCLE_S > self.cfg.ceiling_stop_s + 1e-9 {
                        self.stop.get_or_insert(ForceStop::Ceiling {
                            force_n: self.peak_n,
                            max_n: self.cfg.max_n,
                        });
                    }
                } else {
                    self.above_ms = 0;
                    self.peak_n = 0.0;
                }
                if f < self.cfg.contact_n {
                    self.below_ms += 1;
                } else {
                    self.below_ms = 0;
                }
            }
            _ => {
                self.counts.invalid_samples += 1;
                let silent = obs.cycle.saturating_sub(self.last_valid_cycle.unwrap_or(0));
                if silent as f64 * CYCLE_S > self.cfg.stale_timeout_s {
                    self.stop.get_or_insert(ForceStop::Stale {
                        silent_s: silent as f64 * CYCLE_S,
                    });
                }
            }
        }
        if obs.offset_m.is_finite() {
            self.y_sum += obs.offset_m;
            self.y_count += 1;
        }
    }

    /// The stiffness probe's offset at interval `i` (from the start of the probe), metres.
    fn probe_m(&self, i: u64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * self.cfg.probe_hz * self.dt_s;
        self.cfg.probe_n / self.k_hat * (w * i as f64).sin()
    }

    /// One update of the law at a sampling point: the offset for the coming point.
    fn update(&mut self) {
        let c = self.cfg;
        let t = self.dt_s;
        let mean_f = if self.f_count > 0 {
            Some(self.f_sum / f64::from(self.f_count))
        } else {
            None
        };
        let mean_y = if self.y_count > 0 {
            self.y_sum / f64::from(self.y_count)
        } else {
            self.y_cmd
        };
        (self.f_sum, self.f_count, self.y_sum, self.y_count) = (0.0, 0, 0.0, 0);
        let Some(f) = mean_f else {
            // Nothing valid arrived: hold (the stale timeout stops the run).
            self.v_m_s = 0.0;
            return;
        };
        let loss_ms = c.contact_loss_s / CYCLE_S;
        let was = self.mode;
        // The force two intervals ahead at its current rate: the ceiling acts before the
        // force gets there (what is commanded now takes effect over the next interval).
        let f_ahead = if self.f_prev.is_finite() {
            f + CEILING_LEAD_INTERVALS * (f - self.f_prev)
        } else {
            f
        };
        self.f_prev = f;
        self.mode = if self.above_ms > 0 || f > c.max_n || f_ahead > c.max_n {
            ForceMode::Ceiling
        } else if f >= c.contact_n {
            ForceMode::Contact
        } else if self.mode != ForceMode::Approach && (self.below_ms as f64) < loss_ms {
            // Below the contact force, but not for long enough to call it lost.
            ForceMode::Contact
        } else {
            ForceMode::Approach
        };
        if self.mode == ForceMode::Approach && was != ForceMode::Approach && self.found {
            self.counts.contact_losses += 1;
        }
        if self.mode == ForceMode::Contact {
            self.found = true;
        }
        let k = self.k_hat;
        let v = match self.mode {
            ForceMode::Ceiling => {
                // Back toward the target in one interval, at most at the full rate the plan
                // allows.
                self.integral_m = 0.0;
                let back_m = (f_ahead.max(f) - c.target_n) / k;
                -(back_m / t).clamp(0.0, self.max_step_m / t)
            }
            ForceMode::Approach => {
                self.integral_m = 0.0;
                // Ease into the approach speed (no step in velocity from a retraction).
                let a = c.approach_m_s / 0.1;
                (self.v_m_s + a * t).min(c.approach_m_s)
            }
            ForceMode::Contact => {
                let e = (f - c.target_n) / k;
                let v = -c.omega_rad_s * (e + c.integral_rad_s * self.integral_m);
                let v_max = self.max_step_m / t;
                // Anti-windup: the integral only grows near the target (not while the force
                // rises after contact) and while the output is not saturated.
                let near = (f - c.target_n).abs() < INTEGRAL_BAND_N;
                if near && (v.abs() < v_max || v.signum() != e.signum()) {
                    self.integral_m += e * t;
                }
                v.clamp(-v_max, v_max)
            }
        };
        // The offset's acceleration is bounded (the change from the approach to holding the
        // force, say, is no jerk for the arm), except when the ceiling retracts.
        let dv = OFFSET_ACCEL_M_S2 * t;
        let v = if self.mode == ForceMode::Ceiling {
            v
        } else {
            v.clamp(self.v_m_s - dv, self.v_m_s + dv)
        };
        self.v_m_s = v;
        // The stiffness probe: a lock-in of force and offset at the probe frequency.
        // The probe's ratio holds only while the offset moves freely (not pinned at the band's
        // end, where the force still moves with the surface but the offset does not).
        let pinned = self.y_cmd <= self.lo_m || self.y_cmd >= self.hi_m;
        if self.mode != ForceMode::Contact || pinned {
            self.hist_len = 0;
        }
        if self.mode == ForceMode::Contact && !pinned {
            let w = 2.0 * std::f64::consts::PI * c.probe_hz * t;
            let ph = w * self.intervals as f64;
            let (s, co) = ph.sin_cos();
            let lambda = (-t / LOCK_IN_S).exp();
            if self.hist_len >= 2 {
                let d2f = f - 2.0 * self.hist_f[1] + self.hist_f[0];
                let d2y = mean_y - 2.0 * self.hist_y[1] + self.hist_y[0];
                self.lock_f = (
                    lambda * self.lock_f.0 + d2f * co,
                    lambda * self.lock_f.1 + d2f * s,
                );
                self.lock_y = (
                    lambda * self.lock_y.0 + d2y * co,
                    lambda * self.lock_y.1 + d2y * s,
                );
                self.lock_weight = lambda * self.lock_weight + 1.0;
            }
            self.hist_f = [self.hist_f[1], f];
            self.hist_y = [self.hist_y[1], mean_y];
            self.hist_len = (self.hist_len + 1).min(2);
            // After a period of probing, trust the ratio.
            if self.lock_weight * c.probe_hz * t > 1.0 && c.probe_n > 0.0 {
                let mf = self.lock_f.0.hypot(self.lock_f.1);
                let my = self.lock_y.0.hypot(self.lock_y.1);
                if my > 0.0 && mf.is_finite() {
                    let est = (mf / my).clamp(c.stiffness_min_n_m, c.stiffness_max_n_m);
                    // Move toward it over STIFFNESS_FILTER_S.
                    let g = (t / STIFFNESS_FILTER_S).min(1.0);
                    self.k_hat = (self.k_hat * (1.0 - g) + est * g)
                        .clamp(c.stiffness_min_n_m, c.stiffness_max_n_m);
                }
            }
            self.intervals += 1;
        }
        self.counts.stiffness_n_m = self.k_hat;
        self.counts.damping_n_s_m = self.k_hat / c.omega_rad_s;
        // The next offset: the loop's part, plus the probe in contact; inside the band and
        // within d steps of the last.
        self.y_loop += v * t;
        let probe = if self.mode == ForceMode::Contact {
            self.probe_m(self.intervals)
        } else {
            0.0
        };
        let want = self.y_loop + probe;
        let step = (want - self.y_cmd).clamp(-self.max_step_m, self.max_step_m);
        let y = (self.y_cmd + step).clamp(self.lo_m, self.hi_m);
        if (y >= self.hi_m && self.mode == ForceMode::Approach)
            || (y <= self.lo_m && self.mode != ForceMode::Approach && f > c.target_n)
        {
            self.stop.get_or_insert(ForceStop::OutOfRange {
                at_m: y.clamp(self.lo_m, self.hi_m),
            });
        }
        self.y_cmd = y;
        self.y_loop = y - probe;
    }

    /// Why the loop wants the run to stop, if it does (the loop's
    /// [`OffsetSource::stop_request`] says it as a [`StopReason::Force`]).
    pub fn force_stop(&self) -> Option<ForceStop> {
        self.stop
    }

    /// The state for this cycle's log.
    pub fn status(&self) -> ForceStatus {
        ForceStatus {
            force_n: if self.sample_valid {
                self.force_n
            } else {
                f64::NAN
            },
            target_n: self.cfg.target_n,
            contact: self.mode != ForceMode::Approach,
            stiffness_n_m: self.k_hat,
        }
    }
}

impl OffsetSource for ForceFollower {
    fn poll(&mut self, point: u32, _cycle: u64) -> Offset {
        if self.last_point != Some(point) {
            if self.last_point.is_some() {
                self.update();
            }
            self.last_point = Some(point);
        }
        Offset::Metres(self.y_cmd)
    }

    fn observe(&mut self, obs: &Observation) {
        self.observe_one(obs);
    }

    fn stop_request(&self) -> Option<StopReason> {
        self.force_stop().map(StopReason::Force)
    }

    fn force_status(&self) -> Option<ForceStatus> {
        Some(self.status())
    }
}

/// Force following from an external force sensor over UDP ([`crate::udp::UdpForce`]): each
/// cycle the sensor's newest sample (if it is at most [`ExternalForce::HOLD_CYCLES`] old) is
/// the force the follower sees, instead of the robot's wrench.
#[derive(Debug)]
pub struct ExternalForce {
    /// The force loop.
    pub follower: ForceFollower,
    /// The sensor's receiver.
    pub sensor: crate::udp::UdpForce,
}

impl ExternalForce {
    /// A sample older than this many cycles is not used (a sensor sending at 500 Hz gives a
    /// new one every other cycle; nothing for longer counts as a missing sample).
    pub const HOLD_CYCLES: u64 = 5;
}

impl OffsetSource for ExternalForce {
    fn poll(&mut self, point: u32, cycle: u64) -> Offset {
        self.follower.poll(point, cycle)
    }

    fn observe(&mut self, obs: &Observation) {
        self.sensor.drain(obs.cycle);
        let f = self.sensor.current(obs.cycle, Self::HOLD_CYCLES);
        self.follower.observe_one(&Observation {
            normal_force_n: Some(f.unwrap_or(f64::NAN)),
            ..*obs
        });
    }

    fn stop_request(&self) -> Option<StopReason> {
        self.follower.force_stop().map(StopReason::Force)
    }

    fn force_status(&self) -> Option<ForceStatus> {
        Some(self.follower.status())
    }
}

/// The tissue's law of force over depth (`shared/FORCE.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TissueLaw {
    /// `k delta`.
    Linear,
    /// Kelvin-Voigt: `max(0, k delta + b d(delta)/dt)`.
    KelvinVoigt,
    /// Hunt-Crossley: `max(0, k delta^1.5 + b delta^1.5 d(delta)/dt)` (k in N/m^1.5, b in
    /// N s/m^2.5).
    HuntCrossley,
}

/// A simulated tissue: its law and parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tissue {
    /// The law.
    pub law: TissueLaw,
    /// Stiffness, N/m (N/m^1.5 for Hunt-Crossley).
    pub k: f64,
    /// Damping, N s/m (N s/m^2.5 for Hunt-Crossley).
    pub b: f64,
}

/// Hunt-Crossley's exponent.
pub const HUNT_CROSSLEY_N: f64 = 1.5;

impl Tissue {
    /// Parses `k=N_PER_M[,b=NS_PER_M][,model=linear|kv|hc]` (model `kv` when `b` is given,
    /// else `linear`).
    ///
    /// # Errors
    /// [`SetupError::Option`] naming `--tissue`: unknown keys, non-positive stiffness, negative
    /// damping.
    pub fn parse(text: &str) -> Result<Self, SetupError> {
        let e = |m: String| bad(format!("--tissue {text}: {m}"));
        let (mut k, mut b, mut law) = (None, None, None);
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| e(format!("`{part}` is not KEY=VALUE")))?;
            let num = || {
                value
                    .trim()
                    .parse::<f64>()
                    .map_err(|_| e(format!("{key} = `{value}` is not a number")))
            };
            match key.trim() {
                "k" => k = Some(num()?),
                "b" => b = Some(num()?),
                "model" => {
                    law = Some(match value.trim() {
                        "linear" => TissueLaw::Linear,
                        "kv" => TissueLaw::KelvinVoigt,
                        "hc" => TissueLaw::HuntCrossley,
                        other => return Err(e(format!("model `{other}`: use linear, kv or hc"))),
                    })
                }
                other => return Err(e(format!("unknown key `{other}` (k, b, model)"))),
            }
        }
        let k = k.ok_or_else(|| e("k= (the stiffness, N/m) is missing".into()))?;
        if !(k.is_finite() && k > 0.0) {
            return Err(e(format!("the stiffness k must be positive, got {k}")));
        }
        let b = b.unwrap_or(0.0);
        if !(b.is_finite() && b >= 0.0) {
            return Err(e(format!("the damping b must be 0 or more, got {b}")));
        }
        let law = law.unwrap_or(if b > 0.0 {
            TissueLaw::KelvinVoigt
        } else {
            TissueLaw::Linear
        });
        Ok(Self { law, k, b })
    }

    /// The force at depth `delta_m` moving at `rate_m_s` (0 out of contact), N.
    pub fn force(&self, delta_m: f64, rate_m_s: f64) -> f64 {
        if delta_m <= 0.0 {
            return 0.0;
        }
        let f = match self.law {
            TissueLaw::Linear => self.k * delta_m,
            TissueLaw::KelvinVoigt => self.k * delta_m + self.b * rate_m_s,
            TissueLaw::HuntCrossley => {
                let p = delta_m.powf(HUNT_CROSSLEY_N);
                self.k * p + self.b * p * rate_m_s
            }
        };
        f.max(0.0)
    }

    /// The depth at which the static force is `force_n`, metres.
    pub fn depth_for(&self, force_n: f64) -> f64 {
        match self.law {
            TissueLaw::Linear | TissueLaw::KelvinVoigt => force_n / self.k,
            TissueLaw::HuntCrossley => (force_n / self.k).powf(1.0 / HUNT_CROSSLEY_N),
        }
    }

    /// A label, e.g. `kv k=1000 N/m b=10 N s/m`.
    pub fn label(&self) -> String {
        match self.law {
            TissueLaw::Linear => format!("linear k={} N/m", self.k),
            TissueLaw::KelvinVoigt => format!("kv k={} N/m b={} N s/m", self.k, self.b),
            TissueLaw::HuntCrossley => format!("hc k={} N/m^1.5 b={}", self.k, self.b),
        }
    }
}

/// Where the undeformed skin lies along the normal over time, in the offsets' metres (0: on the
/// path; positive: further along the normal, away from the probe).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// At 0.
    Still,
    /// Breathing: `amplitude sin(2 pi t / period)`.
    Sine {
        /// Metres.
        amplitude_m: f64,
        /// Seconds.
        period_s: f64,
    },
    /// From `at_s` on, moving away from the probe by `depth_m` at `speed_m_s`.
    Retract {
        /// Metres.
        depth_m: f64,
        /// m/s.
        speed_m_s: f64,
        /// Seconds.
        at_s: f64,
    },
    /// From `at_s` on, moving toward the probe by `depth_m` at `speed_m_s`.
    Advance {
        /// Metres.
        depth_m: f64,
        /// m/s.
        speed_m_s: f64,
        /// Seconds.
        at_s: f64,
    },
}

impl Surface {
    /// Parses `still`, `sine:AMPLITUDE_M,PERIOD_S`, `retract:DEPTH_M,SPEED_M_S,AT_S` or
    /// `advance:DEPTH_M,SPEED_M_S,AT_S`.
    ///
    /// # Errors
    /// [`SetupError::Option`] naming `--surface`.
    pub fn parse(text: &str) -> Result<Self, SetupError> {
        let e = |m: &str| bad(format!("--surface {text}: {m}"));
        let (kind, args) = text.split_once(':').unwrap_or((text, ""));
        let nums: Vec<f64> = if args.trim().is_empty() {
            Vec::new()
        } else {
            args.split(',')
                .map(|v| v.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| e("the values must be numbers"))?
        };
        if nums.iter().any(|v| !v.is_finite()) {
            return Err(e("the values must be finite"));
        }
        let s =
            match (kind.trim(), nums.as_slice()) {
                ("still", []) => Self::Still,
                ("sine", [a, p]) if *p > 0.0 => Self::Sine {
                    amplitude_m: *a,
                    period_s: *p,
                },
                ("sine", _) => return Err(e("sine:AMPLITUDE_M,PERIOD_S with a positive period")),
                ("retract" | "advance", [d, v, at]) if *d >= 0.0 && *v > 0.0 && *at >= 0.0 => {
                    let (depth_m, speed_m_s, at_s) = (*d, *v, *at);
                    if kind.trim() == "retract" {
                        Self::Retract {
                            depth_m,
                            speed_m_s,
                            at_s,
                        }
                    } else {
                        Self::Advance {
                            depth_m,
                            speed_m_s,
                            at_s,
                        }
                    }
                }
                ("retract" | "advance", _) => return Err(e(
                    "retract|advance:DEPTH_M,SPEED_M_S,AT_S with depth >= 0, speed > 0, time >= 0",
                )),
                _ => return Err(e("use still, sine:A,P, retract:D,V,T or advance:D,V,T")),
            };
        Ok(s)
    }

    /// Where the skin is at `t_s`, metres.
    pub fn at(&self, t_s: f64) -> f64 {
        match *self {
            Self::Still => 0.0,
            Self::Sine {
                amplitude_m,
                period_s,
            } => amplitude_m * (2.0 * std::f64::consts::PI * t_s / period_s).sin(),
            Self::Retract {
                depth_m,
                speed_m_s,
                at_s,
            } => (speed_m_s * (t_s - at_s)).clamp(0.0, depth_m),
            Self::Advance {
                depth_m,
                speed_m_s,
                at_s,
            } => -(speed_m_s * (t_s - at_s)).clamp(0.0, depth_m),
        }
    }

    /// The lowest and highest the skin gets, metres.
    pub fn range(&self) -> (f64, f64) {
        match *self {
            Self::Still => (0.0, 0.0),
            Self::Sine { amplitude_m, .. } => (-amplitude_m.abs(), amplitude_m.abs()),
            Self::Retract { depth_m, .. } => (0.0, depth_m),
            Self::Advance { depth_m, .. } => (-depth_m, 0.0),
        }
    }

    /// A label.
    pub fn label(&self) -> String {
        match *self {
            Self::Still => "still".into(),
            Self::Sine {
                amplitude_m,
                period_s,
            } => format!("breathing +-{:.1} mm, {period_s} s", amplitude_m * 1e3),
            Self::Retract {
                depth_m,
                speed_m_s,
                at_s,
            } => format!(
                "retracting {:.0} mm at {:.0} mm/s from {at_s} s",
                depth_m * 1e3,
                speed_m_s * 1e3
            ),
            Self::Advance {
                depth_m,
                speed_m_s,
                at_s,
            } => format!(
                "advancing {:.0} mm at {:.0} mm/s from {at_s} s",
                depth_m * 1e3,
                speed_m_s * 1e3
            ),
        }
    }
}
