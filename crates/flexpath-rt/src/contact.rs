//! A simulated robot pressing a probe on simulated tissue: the joints follow the commands
//! through a servo lag, the arm gives way along the normal like a spring in series with the
//! tissue, and a force sensor reports the tissue's force with noise and a bias
//! (`shared/FORCE.md`).

use flexpath_core::kinematics::fk_tool;
use flexpath_core::path::PathPoint;
use flexpath_core::{Joints, RobotModel};
use nalgebra::Vector3;
use rand::{rngs::StdRng, Rng, SeedableRng};

use crate::control::{RobotIo, RobotState, TissueTruth};
use crate::force::{Surface, Tissue};
use crate::setup::SetupError;
use crate::CYCLE_S;

/// The simulated contact's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactSim {
    /// The tissue.
    pub tissue: Tissue,
    /// The skin's motion.
    pub surface: Surface,
    /// Standard deviation of the sensor's noise per 1 ms sample, N.
    pub noise_n: f64,
    /// The sensor's bias (base frame), N: what taring removes.
    pub bias_n: [f64; 3],
    /// Time constant of the joint servo's lag behind the commands, seconds (0: none).
    pub servo_lag_s: f64,
    /// The arm's stiffness at the probe along the normal, N/m (in series with the tissue;
    /// infinite: rigid).
    pub arm_stiffness_n_m: f64,
    /// The noise's seed.
    pub seed: u64,
}

impl Default for ContactSim {
    fn default() -> Self {
        Self {
            tissue: Tissue {
                law: crate::force::TissueLaw::KelvinVoigt,
                k: 1000.0,
                b: 10.0,
            },
            surface: Surface::Still,
            noise_n: 0.0,
            // franka_ros #404: the FCI estimate at rest in free air.
            bias_n: [1.40, -0.37, 1.72],
            servo_lag_s: 0.003,
            // franka-sim's joint servo at the probe (FORCE.md).
            arm_stiffness_n_m: 7300.0,
            seed: 1,
        }
    }
}

impl ContactSim {
    /// The simulated contact from its settings as given (the command-line flags `--tissue`,
    /// `--surface`, `--force-noise`, `--force-bias`, `--servo-lag`, `--arm-stiffness` and
    /// `--seed`; the Python keywords of the same names), checked against `plan`'s offset band.
    ///
    /// # Errors
    /// [`SetupError::Option`] naming the flag: a tissue or surface that does not parse, a skin
    /// that moves outside the band, negative noise or lag, a non-finite bias, a non-positive
    /// arm stiffness.
    #[allow(clippy::too_many_arguments)]
    pub fn from_settings(
        plan: &flexpath_core::plan::PlanHead,
        tissue: &str,
        surface: &str,
        noise_n: f64,
        bias_n: &[f64],
        servo_lag_s: f64,
        arm_stiffness_n_m: f64,
        seed: u64,
    ) -> Result<Self, SetupError> {
        let bad = |m: String| SetupError::Option(m);
        let tissue_law = Tissue::parse(tissue)?;
        let skin = Surface::parse(surface)?;
        let (lo, hi) = skin.range();
        let g = &plan.grid;
        if lo < g.offset_min_m - 1e-12 || hi > g.offset_max_m + 1e-12 {
            return Err(bad(format!(
                "--surface {surface}: the skin moves over {:.1}..{:.1} mm, outside the plan's \
                 offset band {:.1}..{:.1} mm (plan with a wider --offset-range)",
                lo * 1e3,
                hi * 1e3,
                g.offset_min_m * 1e3,
                g.offset_max_m * 1e3
            )));
        }
        if !(noise_n.is_finite() && noise_n >= 0.0) {
            return Err(bad(format!(
                "--force-noise must be 0 or more N, got {noise_n}"
            )));
        }
        let &[bx, by, bz] = bias_n else {
            return Err(bad("--force-bias takes three numbers FX,FY,FZ (N)".into()));
        };
        if ![bx, by, bz].iter().all(|v| v.is_finite()) {
            return Err(bad("--force-bias must be finite".into()));
        }
        if !(servo_lag_s.is_finite() && servo_lag_s >= 0.0) {
            return Err(bad(format!(
                "--servo-lag must be 0 or more seconds, got {servo_lag_s}"
            )));
        }
        if arm_stiffness_n_m.is_nan() || arm_stiffness_n_m <= 0.0 {
            return Err(bad(format!(
                "--arm-stiffness must be a positive stiffness in N/m (inf: rigid), got \
                 {arm_stiffness_n_m}"
            )));
        }
        Ok(Self {
            tissue: tissue_law,
            surface: skin,
            noise_n,
            bias_n: [bx, by, bz],
            servo_lag_s,
            arm_stiffness_n_m,
            seed,
        })
    }

    /// The offset that presses the still skin with `force_n` (the tissue's static depth plus
    /// the arm's own give in series), metres: the position-only baseline's preload.
    pub fn preload_m(&self, force_n: f64) -> f64 {
        let arm = if self.arm_stiffness_n_m.is_finite() && self.arm_stiffness_n_m > 0.0 {
            force_n / self.arm_stiffness_n_m
        } else {
            0.0
        };
        self.tissue.depth_for(force_n) + arm
    }
}

/// Draws a standard normal number (Box-Muller).
fn gaussian(rng: &mut StdRng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// The simulated robot; see the module documentation.
#[derive(Debug)]
pub struct ContactRobot<'a> {
    model: &'a RobotModel,
    path: &'a [PathPoint],
    sim: ContactSim,
    rng: StdRng,
    q_cmd: Joints,
    q: Joints,
    /// The path segment the probe was last nearest to.
    seg: usize,
    delta_prev: f64,
    cycle: u64,
    truth: TissueTruth,
    normal: Vector3<f64>,
}

impl<'a> ContactRobot<'a> {
    /// A robot at rest at `q0` over `path` (the plan's resampled path).
    pub fn new(model: &'a RobotModel, path: &'a [PathPoint], q0: Joints, sim: ContactSim) -> Self {
        Self {
            model,
            path,
            sim,
            rng: StdRng::seed_from_u64(sim.seed),
            q_cmd: q0,
            q: q0,
            seg: 0,
            delta_prev: 0.0,
            cycle: 0,
            truth: TissueTruth {
                force_n: 0.0,
                surface_m: sim.surface.at(0.0),
                depth_m: 0.0,
            },
            normal: path.first().map_or(Vector3::z(), |p| p.normal),
        }
    }

    /// The mean of `cycles` sensor readings in free air (the bias and the noise): what a
    /// tare measures before the scan.
    pub fn free_air_mean(&mut self, cycles: u32) -> [f64; 3] {
        let mut sum = [0.0; 3];
        for _ in 0..cycles.max(1) {
            let n = self.noise();
            for c in 0..3 {
                sum[c] += self.sim.bias_n[c] + n[c];
            }
        }
        sum.map(|s| s / f64::from(cycles.max(1)))
    }

    fn noise(&mut self) -> [f64; 3] {
        if self.sim.noise_n > 0.0 {
            let s = self.sim.noise_n;
            [
                s * gaussian(&mut self.rng),
                s * gaussian(&mut self.rng),
                s * gaussian(&mut self.rng),
            ]
        } else {
            [0.0; 3]
        }
    }

    /// The probe tip's offset along the path normal from the nearest point of the nominal path,
    /// metres, and that normal.
    fn tip_offset(&mut self) -> (f64, Vector3<f64>) {
        let p = fk_tool(self.model, &self.q).translation.vector;
        let n = self.path.len();
        if n < 2 {
            let pp = self.path.first();
            return pp.map_or((0.0, Vector3::z()), |pp| {
                (
                    (p - pp.base_from_target.translation.vector).dot(&pp.normal),
                    pp.normal,
                )
            });
        }
        // The segment whose span holds the tip's projection, searched near the last one.
        let fraction = |s: usize| {
            let (a, b) = (&self.path[s], &self.path[s + 1]);
            let pa = a.base_from_target.translation.vector;
            let ab = b.base_from_target.translation.vector - pa;
            let len2 = ab.norm_squared();
            if len2 > 0.0 {
                (p - pa).dot(&ab) / len2
            } else {
                0.0
            }
        };
        let mut s = self.seg.min(n - 2);
        for _ in 0..n {
            let u = fraction(s);
            if u > 1.0 && s + 2 < n {
                s += 1;
            } else if u < 0.0 && s > 0 && fraction(s - 1) <= 1.0 {
                s -= 1;
                break;
            } else {
                break;
            }
        }
        self.seg = s;
        let u = fraction(s).clamp(0.0, 1.0);
        let (pp, nn) = self.path[s].lerp_position_normal(&self.path[s + 1], u);
        ((p - pp).dot(&nn), nn)
    }

    /// The tissue's force now, with the arm's series compliance: the depth `delta` solves
    /// `delta = y_tip - y_surface - F(delta) / k_arm` (bisection; the left side minus the right
    /// grows with delta).
    fn contact(&mut self) -> TissueTruth {
        let t = self.cycle as f64 * CYCLE_S;
        let (y_tip, normal) = self.tip_offset();
        self.normal = normal;
        let surface = self.sim.surface.at(t);
        let rigid = y_tip - surface;
        let tissue = self.sim.tissue;
        let k_arm = self.sim.arm_stiffness_n_m;
        let prev = self.delta_prev;
        let force = |d: f64| tissue.force(d, (d - prev) / CYCLE_S);
        let delta = if rigid <= 0.0 || !(k_arm.is_finite() && k_arm > 0.0) {
            rigid
        } else {
            let (mut lo, mut hi) = (0.0, rigid);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if mid - (rigid - force(mid) / k_arm) > 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            0.5 * (lo + hi)
        };
        let f = force(delta);
        self.delta_prev = delta;
        TissueTruth {
            force_n: f,
            surface_m: surface,
            depth_m: delta,
        }
    }
}

impl RobotIo for ContactRobot<'_> {
    type Error = std::convert::Infallible;

    fn read(&mut self) -> Result<RobotState, Self::Error> {
        self.truth = self.contact();
        let noise = self.noise();
        let f = self.truth.force_n;
        let b = self.sim.bias_n;
        // The force acting on the robot: the tissue pushes the probe back along -N.
        let wrench = [
            -f * self.normal.x + b[0] + noise[0],
            -f * self.normal.y + b[1] + noise[1],
            -f * self.normal.z + b[2] + noise[2],
            0.0,
            0.0,
            0.0,
        ];
        Ok(RobotState {
            q_measured: self.q,
            q_commanded: self.q_cmd,
            period_cycles: 1,
            since_last_s: 0.0,
            wrench: Some(wrench),
            tissue: Some(self.truth),
        })
    }

    fn write(&mut self, q: &Joints, _finished: bool) -> Result<(), Self::Error> {
        self.q_cmd = *q;
        let a = if self.sim.servo_lag_s > 0.0 {
            1.0 - (-CYCLE_S / self.sim.servo_lag_s).exp()
        } else {
            1.0
        };
        for c in 0..7 {
            self.q[c] += (self.q_cmd[c] - self.q[c]) * a;
        }
        self.cycle += 1;
        Ok(())
    }
}
