//! Command-line flags, as close to what the user types as possible.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

/// flexpath: redundancy resolution along prescribed paths with real-time offset adjustment.
#[derive(Debug, Parser)]
#[command(name = "flexpath", version, about, long_about = None)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// Forward kinematics: flange pose, Jacobian and singularity measures.
    ///
    /// With --q, one query; otherwise one JSON request per line from --input or stdin,
    /// e.g. {"q":[0,-0.785,0,-2.356,0,1.571,0.785]}, one JSON result per line on stdout.
    Fk(FkArgs),
    /// Inverse kinematics: every in-limit solution for a flange pose and a value of the
    /// redundancy parameter (q7 for the Franka arms, the arm angle psi for the KUKA LBR).
    ///
    /// With --pose and --param (or --q7 for Franka), one query; otherwise one JSON request per
    /// line from --input or stdin, e.g. {"pose":[16 numbers, row-major 4x4],"param":0.785}.
    Ik(IkArgs),
    /// Print a robot description (a template for your own robot file).
    Robot(RobotArgs),
    /// Plan a path: the largest guaranteed offset step d and its policy, written to a plan file.
    Plan(PlanArgs),
    /// Check a plan file independently of the planner (FK, limits, every allowed edge).
    Verify(VerifyArgs),
    /// Draw feasibility maps: where IK nodes exist over (t, parameter) and (t, y, parameter),
    /// PNG and SVG (the parameter: q7 for Franka, psi for KUKA LBR).
    Map(MapArgs),
    /// Run a plan at 1 kHz against a simulated robot: CSV log, summary.json, figures and a 3D view.
    Simulate(SimulateArgs),
    /// A 3D view of a plan or a run: one standalone HTML file (three.js inlined, no network)
    /// with the arm, the path and its offset band, the commanded and expected flange, the
    /// scene; play, pause, a time slider, an orbiting camera and a readout.
    View(ViewArgs),
    /// A plan or a run as an MCAP file with ROS 2 messages (joint states, /tf from flexpath's
    /// own kinematics, poses, the path and its band, the offset, the force, events, the arm's
    /// capsules and the scene as markers), for Foxglove, rerun, `ros2 bag play` and rosbags.
    Mcap(McapArgs),
    /// Plan the paper circle, verify it, simulate it, run the baseline, and write every figure
    /// and report.html into flexpath-demo/.
    Demo(DemoArgs),
    /// Run a plan on a Franka arm (FR3 or Panda) over FCI, with offsets from a precomputed
    /// kind or live over UDP; writes the same log and summary as `simulate`.
    ///
    /// SAFETY: the arm moves. Keep the user stop button in reach.
    Run(RunArgs),
    /// Send offsets over UDP to `flexpath run` (for tests and for wiring a sensor): a sine,
    /// a CSV file, or numbers read from stdin.
    SendOffsets(SendOffsetsArgs),
    /// Make a shared key for authenticated live inputs (`run --key`, `send-offsets --key`):
    /// 32 random bytes as 64 hexadecimal digits, in a file only its owner can read.
    Keygen(KeygenArgs),
    /// The baseline: an online Cartesian follower (damped least squares, no look-ahead) along
    /// the plan's path from the plan's start, stopped at the first limit it would break.
    Baseline(BaselineArgs),
}

#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    /// The plan file (made for this robot: `flexpath plan --robot fr3` for an FR3).
    pub(crate) plan: PathBuf,
    /// The robot's address (FCI port 1337), e.g. 172.16.0.2.
    #[arg(long)]
    pub(crate) robot_ip: String,
    /// Robot model, if not the plan's own (the plan is refused for another one).
    #[arg(long, value_name = "panda|fr3|FILE")]
    pub(crate) robot: Option<String>,
    /// Offsets: as for `simulate`, or `udp://127.0.0.1:PORT` for live offsets (see
    /// `send-offsets`; the receiver binds loopback unless another address is named).
    #[command(flatten)]
    pub(crate) offsets: OffsetArgs,
    #[command(flatten)]
    pub(crate) force: ForceArgs,
    /// Force following (`--offsets force`): where the force comes from: `fci`, the robot's
    /// estimate O_F_ext_hat_K, or `udp://127.0.0.1:PORT`, an external force sensor sending
    /// force datagrams (see `send-offsets --force`).
    #[arg(long, default_value = "fci", value_name = "fci|udp://HOST:PORT")]
    pub(crate) force_source: String,
    /// Force following: the tare's length, seconds: the force is averaged where the arm
    /// stands when `run` starts (the probe in free air), before it moves to the plan's start.
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    pub(crate) force_tare_s: f64,
    /// Stop (braking within the limits) when live offsets stop arriving for this long, ms.
    #[arg(long, default_value_t = 100.0)]
    pub(crate) offset_timeout_ms: f64,
    /// Stop along the path when the robot's cycle count says more than this passed between
    /// two states, ms (lost state packets: 20 ms = 19 in a row).
    #[arg(long, default_value_t = 20.0, value_name = "MS")]
    pub(crate) max_link_gap_ms: f64,
    /// Stop along the path when a state arrives later than this after the one before by the
    /// clock, ms (a robot, or simulator, that stalls while its count goes on by one).
    #[arg(long, default_value_t = 75.0, value_name = "MS")]
    pub(crate) max_state_interval_ms: f64,
    /// Drop live offsets whose time stamp is older than this, ms (0: no age check).
    #[arg(long, default_value_t = 100.0)]
    pub(crate) offset_max_age_ms: f64,
    /// Use the newest live offset as it is at each sampling point, instead of moving it along
    /// the last two to the moment it is read (at most one sending interval, 20 ms).
    #[arg(long)]
    pub(crate) offset_hold: bool,
    /// A shared key (made by `flexpath keygen`, or any 32 random bytes) for live inputs over
    /// UDP (offsets, and the force sensor's samples): only datagrams with its HMAC-SHA256
    /// tag, a new sequence number and a send time within --offset-max-age-ms of this
    /// machine's clock are used. Needed to listen on an address other than loopback.
    #[arg(long, value_name = "FILE")]
    pub(crate) key: Option<PathBuf>,
    /// Wait at most this long for the first live offset before moving, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) wait_offsets_s: f64,
    #[command(flatten)]
    pub(crate) exec: ExecArgs,
    #[command(flatten)]
    pub(crate) scene: SceneCheckArgs,
    /// Fraction of the velocity, acceleration and jerk limits for the move to the start.
    #[arg(long, default_value_t = 0.1)]
    pub(crate) move_speed: f64,
    /// Move to the plan's start without asking.
    #[arg(long)]
    pub(crate) yes: bool,
    /// Do not require real-time scheduling (for simulators only; a real arm needs it).
    #[arg(long)]
    pub(crate) no_realtime: bool,
    /// Output directory.
    #[arg(long, short, default_value = "flexpath-run")]
    pub(crate) out: PathBuf,
    /// Skip the figures (CSV and summary only).
    #[arg(long)]
    pub(crate) no_plots: bool,
    /// Also write run.mcap (ROS 2 messages: commanded and measured joints, /tf, poses, the
    /// force, events; see `flexpath mcap`).
    #[arg(long)]
    pub(crate) mcap: bool,
}

#[derive(Debug, Args)]
pub(crate) struct SendOffsetsArgs {
    /// Where to send: udp://HOST:PORT (udp://:PORT is loopback).
    pub(crate) to: String,
    /// A sine `AMPLITUDE_M,PERIOD_S` (breathing), e.g. 0.005,4.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, conflicts_with_all = ["csv", "stdin"])]
    pub(crate) sine: Option<Vec<f64>>,
    /// A CSV file with header `t,y` (metres) or `t,k` (index), sent at its times.
    #[arg(long, conflicts_with = "stdin")]
    pub(crate) csv: Option<PathBuf>,
    /// Read one offset in metres per line from stdin and send each at once.
    #[arg(long)]
    pub(crate) stdin: bool,
    /// Datagrams per second for `--sine`.
    #[arg(long, default_value_t = 200.0)]
    pub(crate) rate_hz: f64,
    /// Stop after this long, seconds (default: the CSV's end; forever for `--sine`).
    #[arg(long)]
    pub(crate) duration_s: Option<f64>,
    /// Wait this long before the first datagram, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) delay_s: f64,
    /// Send force datagrams (an external force sensor for `run --offsets force
    /// --force-source udp://...`): the values are normal forces in newtons (`--sine` in N, a
    /// CSV with header `t,f`, one force a line on stdin).
    #[arg(long)]
    pub(crate) force: bool,
    /// Authenticate every datagram with this shared key (the receiver's `--key`).
    #[arg(long, value_name = "FILE")]
    pub(crate) key: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct KeygenArgs {
    /// The key file to write.
    pub(crate) out: PathBuf,
    /// Replace an existing key file (every sender with the old key is then locked out).
    #[arg(long)]
    pub(crate) force: bool,
}

#[derive(Debug, Args)]
pub(crate) struct DemoArgs {
    /// A quicker configuration (360 q7 samples instead of the headline H's 720).
    #[arg(long)]
    pub(crate) quick: bool,
    /// A much smaller configuration for tests (20 ms sampling, 240 q7 samples).
    #[arg(long, hide = true)]
    pub(crate) tiny: bool,
    /// Output directory.
    #[arg(long, short, default_value = "flexpath-demo")]
    pub(crate) out: PathBuf,
    /// The robot: `panda` (the paper's), `fr3`, `iiwa7`, `iiwa14`, `med7`, `med14`, `xarm7`,
    /// `gen3`, or a robot file. The KUKA LBR arms get the paper circle with 0.75 probe turns
    /// (one turn is more than their joints can absorb), the xArm7 the circle at 0.45,0,0.3 and
    /// the Gen3 at 0.5,0,0.2 with 0.75 turns (the paper's centre is out of their reach); a
    /// robot file the paper's circle unless `--circle-center` and `--probe-turns` say
    /// otherwise. The patient scan runs on arms with collision capsules, with the same probe
    /// on every arm's flange.
    #[arg(long, default_value = "panda", value_name = "NAME|FILE")]
    pub(crate) robot: String,
    /// Centre of the demo's circle `x,y,z`, metres (default: the robot's, see `--robot`).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "X,Y,Z"
    )]
    pub(crate) circle_center: Option<Vec<f64>>,
    /// Turns of the probe about its own axis over the demo's circle (default: the robot's,
    /// see `--robot`).
    #[arg(long, value_name = "TURNS")]
    pub(crate) probe_turns: Option<f64>,
}

/// The probe turns of the demo's circle for robots that cannot turn the probe once.
pub(crate) const KUKA_PROBE_TURNS: f64 = 0.75;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum NullSpaceArg {
    /// Minimum-norm joint velocities.
    None,
    /// Pull the joints toward the middle of their ranges.
    Center,
}

#[derive(Debug, Args)]
pub(crate) struct BaselineArgs {
    /// A plan file (its path, offset grid and start configuration are used); without one,
    /// the path given by --path is planned first (grid options as for `plan`) to get them.
    pub(crate) plan: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) path: PathSelect,
    #[command(flatten)]
    pub(crate) grid: GridArgs,
    /// Robot model: a built-in name or a robot file (default: the plan's own robot, or
    /// `panda` when the path is planned here).
    #[arg(long, value_name = "NAME|FILE")]
    pub(crate) robot: Option<String>,
    #[command(flatten)]
    pub(crate) offsets: OffsetArgs,
    /// Slow the path by this factor (>= 1).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) time_scale: f64,
    /// Ramp the path speed in over this many seconds of path time (0: full speed at once).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) ramp: f64,
    /// Null-space term.
    #[arg(long, value_enum, default_value = "none")]
    pub(crate) nullspace: NullSpaceArg,
    /// Output directory.
    #[arg(long, short, default_value = "flexpath-baseline")]
    pub(crate) out: PathBuf,
}

/// The offset sequence of `simulate` and `baseline`.
#[derive(Debug, Args)]
pub(crate) struct OffsetArgs {
    /// Offsets: `zero`, `random` (uniform steps in -S..S indices), `random-m` (a random walk
    /// in metres, steps up to --step-mm), `sine` (breathing, in metres), `bang`
    /// (+-d between the range ends), `zigzag` (+d, -d alternating), or a CSV file with a header
    /// `t,y` (metres) or `t,k` (offset index); for `run` also `udp://127.0.0.1:PORT`, live
    /// offsets from a sensor (see `send-offsets`); `force`: force following, the offset from
    /// the probe's contact force (see --force-*; `simulate` presses on a simulated tissue,
    /// --tissue and --surface); `preload` (`simulate`): the position-only baseline, a fixed
    /// offset that gives the target force on the still tissue.
    #[arg(long, default_value = "zero")]
    pub(crate) offsets: String,
    /// Seed of `random`.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Largest step S of `random`, offset indices (default: the plan's d; at most d).
    #[arg(long)]
    pub(crate) step: Option<i32>,
    /// Largest step of `random-m` (a random walk in metres), millimetres per sampling step.
    #[arg(long, default_value_t = 0.5)]
    pub(crate) step_mm: f64,
    /// Amplitude of `sine`, metres.
    #[arg(long, default_value_t = 0.01)]
    pub(crate) amplitude: f64,
    /// Period of `sine`, seconds.
    #[arg(long, default_value_t = 4.0)]
    pub(crate) period: f64,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum CompensatorArg {
    /// The paper's Algorithm 2 with cautionary velocity and smooth stop.
    Paper,
    /// Jerk-limited online trajectory generation (the ruckig crate).
    Ruckig,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum InterpolationArg {
    /// Linear in joint space between nodes.
    Joint,
    /// On the self-motion manifold (IK per cycle).
    Manifold,
}

/// The default time constant of each q7 filter stage, seconds of path time.
pub(crate) const Q7_FILTER_S: f64 = flexpath_rt::setup::Q7_FILTER_S;
pub(crate) const DEFAULT_LIMIT_USE: f64 = flexpath_rt::setup::DEFAULT_LIMIT_USE;

/// Force following (`--offsets force`, `simulate` and `run`).
#[derive(Debug, Args)]
pub(crate) struct ForceArgs {
    /// Force following: the contact force to hold, N [default: 5].
    #[arg(long, value_name = "N")]
    pub(crate) force_target: Option<f64>,
    /// Force following: the hard ceiling, N: above it the offset retracts at the full rate the
    /// plan allows, and above it for more than 50 ms the arm stops along the path [default: 15].
    #[arg(long, value_name = "N")]
    pub(crate) force_max: Option<f64>,
    /// Force following: above this force the probe is in contact, N [default: 1].
    #[arg(long, value_name = "N")]
    pub(crate) force_contact: Option<f64>,
    /// Force following: 1 if the robot's wrench is the force acting on the robot
    /// (libfranka's documentation of O_F_ext_hat_K), -1 if it is the force the robot exerts;
    /// check once by pressing on the probe by hand [default: 1].
    #[arg(long, value_name = "1|-1", allow_hyphen_values = true)]
    pub(crate) force_sign: Option<f64>,
    /// Force following: the loop gain k/B, rad/s (the damping B is scheduled on the measured
    /// stiffness) [default: 25].
    #[arg(long, value_name = "RAD_S")]
    pub(crate) force_bandwidth: Option<f64>,
    /// Force following: the integral term's corner frequency, rad/s (0: a pure admittance)
    /// [default: 8].
    #[arg(long, value_name = "RAD_S")]
    pub(crate) force_integral: Option<f64>,
    /// Force following: the stiffness assumed before it is measured, N/m [default: 2000].
    #[arg(long, value_name = "N_PER_M")]
    pub(crate) force_stiffness_init: Option<f64>,
    /// Force following: the approach speed along the normal without contact, m/s
    /// [default: 0.03].
    #[arg(long, value_name = "M_S")]
    pub(crate) force_approach: Option<f64>,
    /// Force following: the stiffness probe's force ripple, N (0: off) [default: 0.1].
    #[arg(long, value_name = "N")]
    pub(crate) force_probe: Option<f64>,
    /// Force following: stop along the path when no valid force sample arrived for this
    /// long, ms [default: 100].
    #[arg(long, value_name = "MS")]
    pub(crate) force_timeout_ms: Option<f64>,
}

impl ForceArgs {
    /// The force loop's settings: the flags given over the defaults.
    pub(crate) fn config(&self) -> flexpath_rt::force::ForceConfig {
        let d = flexpath_rt::force::ForceConfig::default();
        flexpath_rt::force::ForceConfig {
            target_n: self.force_target.unwrap_or(d.target_n),
            max_n: self.force_max.unwrap_or(d.max_n),
            contact_n: self.force_contact.unwrap_or(d.contact_n),
            sign: self.force_sign.unwrap_or(d.sign),
            omega_rad_s: self.force_bandwidth.unwrap_or(d.omega_rad_s),
            integral_rad_s: self.force_integral.unwrap_or(d.integral_rad_s),
            stiffness_init_n_m: self.force_stiffness_init.unwrap_or(d.stiffness_init_n_m),
            approach_m_s: self.force_approach.unwrap_or(d.approach_m_s),
            probe_n: self.force_probe.unwrap_or(d.probe_n),
            stale_timeout_s: self
                .force_timeout_ms
                .map_or(d.stale_timeout_s, |v| v * 1e-3),
            ..d
        }
    }
}

/// The simulated tissue (`simulate --offsets force|preload`).
#[derive(Debug, Args)]
pub(crate) struct TissueArgs {
    /// The simulated tissue: `k=N_PER_M[,b=NS_PER_M][,model=linear|kv|hc]` (with `b`, model
    /// `kv` unless named; `hc`: k in N/m^1.5, b in N s/m^2.5).
    #[arg(long, default_value = "k=1000,b=10", value_name = "SPEC")]
    pub(crate) tissue: String,
    /// Where the undeformed skin lies along the normal over time, relative to the path (which
    /// lies on the still skin), metres: `still`, `sine:AMPLITUDE_M,PERIOD_S`,
    /// `retract:DEPTH_M,SPEED_M_S,AT_S` (away from the probe), `advance:DEPTH_M,SPEED_M_S,AT_S`.
    #[arg(long, default_value = "still", value_name = "SPEC")]
    pub(crate) surface: String,
    /// The simulated force sensor's noise, N (standard deviation per 1 ms sample and axis);
    /// seeded by --seed.
    #[arg(long, default_value_t = 0.0, value_name = "SIGMA_N")]
    pub(crate) force_noise: f64,
    /// The simulated force sensor's bias in the base frame, N (what taring removes; the FCI
    /// estimate's at rest in free air, franka_ros #404).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "1.40,-0.37,1.72",
        value_name = "FX,FY,FZ"
    )]
    pub(crate) force_bias: Vec<f64>,
    /// The simulated joint servo's lag behind the commands, seconds (a first-order time
    /// constant per joint).
    #[arg(long, default_value_t = 0.003, value_name = "S")]
    pub(crate) servo_lag: f64,
    /// The simulated arm's stiffness at the probe along the normal, N/m (in series with the
    /// tissue: the commanded offset is not the depth reached; franka-sim's servo gives about
    /// 7300).
    #[arg(long, default_value_t = 7300.0, value_name = "N_PER_M")]
    pub(crate) arm_stiffness: f64,
}

/// How a plan is executed (`simulate` and `run`).
#[derive(Debug, Args)]
pub(crate) struct ExecArgs {
    /// Motion compensation.
    #[arg(long, value_enum, default_value = "paper")]
    pub(crate) compensator: CompensatorArg,
    /// Joint reference between sampling points: `manifold` (q7 filtered, joints 1-6 by IK of
    /// the interpolated pose; with `paper`, the compensator tracks this reference) or `joint`
    /// (linear between nodes, and `paper` aims at the next sampling point: the paper's own).
    #[arg(long, value_enum, default_value = "manifold")]
    pub(crate) interpolation: InterpolationArg,
    /// Time constant of each of the q7 filter's three stages for `--interpolation manifold`,
    /// seconds of path time (larger: smoother commands, further from the plan's q7 nodes).
    #[arg(long, default_value_t = Q7_FILTER_S)]
    pub(crate) q7_filter: f64,
    /// Fraction of each joint's acceleration limit that the path rate's start and end ramps
    /// may use (jerk: 0.375 of it); the ramps last longer the smaller it is.
    #[arg(long, default_value_t = 0.04)]
    pub(crate) ramp_limit_use: f64,
    /// Longest start or end ramp of the path rate, seconds (the fraction above grows if needed).
    #[arg(long, default_value_t = 0.95)]
    pub(crate) ramp_max_s: f64,
    /// Fraction (0, 1] of the robot's acceleration and jerk limits that the compensator, its
    /// fallback and the brake may use: one margin for every stage that shapes the motion, the
    /// same default for `run` and `simulate` (the rest leaves room for timing jitter on a real
    /// robot). Velocity limits are the plan's; the command monitor checks the full limits.
    #[arg(long, default_value_t = DEFAULT_LIMIT_USE)]
    pub(crate) limit_use: f64,
    /// With a scene or self-collision: the strict clearance guard. Every command sent, the
    /// stops' included, keeps a certified way to rest: a command whose joint brake could not
    /// be certified to keep the clearance is not sent and every joint brakes from the last
    /// one (which leaves the path); a stop along the path begins once less than two brakes'
    /// room is left. Stops sooner than the default guard, which certifies each command's
    /// motion and stops along the path when it cannot, without certifying that stop.
    #[arg(long)]
    pub(crate) guard_strict: bool,
}

#[derive(Debug, Args)]
pub(crate) struct ViewArgs {
    /// A plan file (the zero-offset policy is animated) or a run directory of `flexpath
    /// simulate` or `flexpath run` (its sim.csv or run.csv is replayed).
    pub(crate) input: PathBuf,
    /// The page to write (default: view.html in the run directory, or beside the plan).
    #[arg(long, short)]
    pub(crate) out: Option<PathBuf>,
    /// Draw this scene (default: the plan's own scene, if it was planned with one).
    #[arg(long, value_name = "FILE")]
    pub(crate) scene: Option<PathBuf>,
    /// The plan of a run directory (default: the plan named in its summary.json, refused if
    /// the file has changed since the run; for older runs plan.fxp in it or in its parent, as
    /// `flexpath demo` leaves them).
    #[arg(long, value_name = "FILE")]
    pub(crate) plan: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct McapArgs {
    /// A plan file (its zero-offset policy, replayed at the plan's sampling rate, and the
    /// policy as a JointTrajectory) or a run directory of `flexpath simulate` or `flexpath
    /// run` (its sim.csv or run.csv at 1 kHz, the events of its summary.json).
    pub(crate) input: PathBuf,
    /// The file to write (default: run.mcap in the run directory, or the plan file's name
    /// with .mcap).
    #[arg(long, short, value_name = "FILE.mcap")]
    pub(crate) out: Option<PathBuf>,
    /// Draw this scene (default: the plan's own scene, if it was planned with one).
    #[arg(long, value_name = "FILE")]
    pub(crate) scene: Option<PathBuf>,
    /// The plan of a run directory (default: as for `flexpath view`).
    #[arg(long, value_name = "FILE")]
    pub(crate) plan: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct SimulateArgs {
    /// The plan file.
    pub(crate) plan: PathBuf,
    /// Robot model, if not the plan's own (`panda`, `fr3` or a robot file; the plan is
    /// refused for another robot).
    #[arg(long, value_name = "panda|fr3|FILE")]
    pub(crate) robot: Option<String>,
    #[command(flatten)]
    pub(crate) offsets: OffsetArgs,
    #[command(flatten)]
    pub(crate) force: ForceArgs,
    #[command(flatten)]
    pub(crate) tissue: TissueArgs,
    #[command(flatten)]
    pub(crate) exec: ExecArgs,
    #[command(flatten)]
    pub(crate) scene: SceneCheckArgs,
    /// Request a stop at this time, seconds (as Ctrl-C would on a robot): the arm decelerates
    /// along the path to rest at the current offset.
    #[arg(long, value_name = "SECONDS")]
    pub(crate) stop_at: Option<f64>,
    /// Output directory.
    #[arg(long, short, default_value = "flexpath-sim")]
    pub(crate) out: PathBuf,
    /// Skip the figures and the 3D view (CSV and summary only).
    #[arg(long)]
    pub(crate) no_plots: bool,
    /// Also write run.mcap (ROS 2 messages for Foxglove, rerun and `ros2 bag play`; see
    /// `flexpath mcap`).
    #[arg(long)]
    pub(crate) mcap: bool,
    /// A soak: run the plan this many times in one process, each time from rest at its start
    /// to rest at its end (the simulated arm is put back at the start, where `run` would
    /// move it), and write soak.csv (one row per repetition: cycles, cycles over a limit,
    /// compute time percentiles, resident memory) and soak.json; sim.csv, summary.json and
    /// the figures are the last repetition's. Offsets sequences only.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub(crate) repeat: u32,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum MapColorArg {
    /// Number of IK branches with a node.
    Branches,
    /// The dynamic program's L (runs the backward pass too).
    L,
}

#[derive(Debug, Args)]
pub(crate) struct MapArgs {
    #[command(flatten)]
    pub(crate) robot: RobotSelect,
    #[command(flatten)]
    pub(crate) path: PathSelect,
    #[command(flatten)]
    pub(crate) grid: GridArgs,
    #[command(flatten)]
    pub(crate) collision: CollisionArgs,
    /// What the colour shows.
    #[arg(long, value_enum, default_value = "branches")]
    pub(crate) color: MapColorArg,
    /// Directory for the figures (`--out-dir` is the old name).
    #[arg(long = "out", short, alias = "out-dir", default_value = "flexpath-map")]
    pub(crate) out_dir: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum BranchesArg {
    /// Every IK branch is a separate grid node.
    All,
    /// One branch only (see --branch), as in the paper.
    Single,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum PolicyArg {
    /// Smallest weighted joint motion among successors that keep the guarantee.
    MinMotion,
    /// Largest L among successors (the paper's rule).
    MaxL,
    /// Closest to a smooth q7 schedule through the band of nodes that keep the guarantee,
    /// then the smallest motion (smoother motion at 1 kHz).
    SmoothQ7,
}

#[derive(Debug, Args)]
pub(crate) struct PathSelect {
    /// The path: `paper-circle` (built in) or a path file (.csv or .json).
    #[arg(long, default_value = "paper-circle", value_name = "paper-circle|FILE")]
    pub(crate) path: String,
    /// Duration of the built-in paper circle, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) tmax: f64,
    /// Centre of the built-in paper circle `x,y,z`, metres (the paper's: 0.6,0,0.1).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_name = "X,Y,Z"
    )]
    pub(crate) circle_center: Option<Vec<f64>>,
    /// Turns of the probe about its own axis over the built-in circle (the paper's: 1; the
    /// KUKA LBR arms cannot absorb a whole turn, 0.75 plans).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) probe_turns: f64,
}

#[derive(Debug, Args)]
pub(crate) struct GridArgs {
    /// Sampling interval, seconds (a multiple of 1 ms); the path is resampled at it.
    #[arg(long, default_value_t = 0.01)]
    pub(crate) dt: f64,
    /// Number of samples m of the redundancy parameter: q7 over joint 7's range (Franka),
    /// psi around the circle (KUKA LBR). `--q7-samples` is the old name.
    #[arg(long = "samples", visible_alias = "q7-samples", default_value_t = 360)]
    pub(crate) param_samples: usize,
    /// Offset range `ymin,ymax`, metres.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "-0.02,0.02"
    )]
    pub(crate) offset_range: Vec<f64>,
    /// Offset steps o on each side (2o + 1 offsets).
    #[arg(long, default_value_t = 10)]
    pub(crate) offset_steps: usize,
    /// Which IK branches become grid nodes.
    #[arg(long, value_enum, default_value = "all")]
    pub(crate) branches: BranchesArg,
    /// The branch for `--branches single`, e.g. A-B+C+.
    #[arg(long, default_value = "A-B+C+", allow_hyphen_values = true)]
    pub(crate) branch: String,
    /// Drop nodes near a singularity of the parameterisation: a factor below this (Franka
    /// |sin q2|, |cos q5|, |sin(q4 - gamma)|; KUKA |sin q2|, |sin q6|, |sin q4|; 0 disables).
    #[arg(long, default_value_t = 0.05)]
    pub(crate) singularity_threshold: f64,
    /// Do not shrink the joint limits by the braking distance.
    #[arg(long)]
    pub(crate) no_braking_margins: bool,
    /// Factor (0, 1] on the velocity limits the DP enforces.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) velocity_scale: f64,
}

#[derive(Debug, Args)]
pub(crate) struct SceneCheckArgs {
    /// Check the plan against this scene first (refused if a node or an edge violates it;
    /// a plan made with this scene passes at once) and measure every command's clearance.
    #[arg(long, value_name = "FILE")]
    pub(crate) scene: Option<PathBuf>,
    /// Clearance for --scene, metres (default: the plan's own, else 0.03).
    #[arg(long, value_name = "M")]
    pub(crate) clearance: Option<f64>,
}

#[derive(Debug, Args)]
pub(crate) struct CollisionArgs {
    /// Scene file (TOML or JSON, robot base frame, metres): every node keeps --clearance
    /// from its objects, and every edge is certified free.
    #[arg(long, value_name = "FILE")]
    pub(crate) scene: Option<PathBuf>,
    /// Clearance every capsule keeps from the scene, metres (Franka's safety distance).
    #[arg(long, default_value_t = 0.03, value_name = "M")]
    pub(crate) clearance: f64,
    /// Do not check self-collision (checked by default for robots with collision geometry).
    #[arg(long)]
    pub(crate) no_self_collision: bool,
    /// Half-width of the certified tube around each edge, rad per joint: the executed motion
    /// may leave the straight joint segment between two nodes by this much.
    #[arg(long, default_value_t = 0.002, value_name = "RAD")]
    pub(crate) tube: f64,
}

#[derive(Debug, Args)]
pub(crate) struct PlanArgs {
    #[command(flatten)]
    pub(crate) robot: RobotSelect,
    #[command(flatten)]
    pub(crate) path: PathSelect,
    #[command(flatten)]
    pub(crate) grid: GridArgs,
    #[command(flatten)]
    pub(crate) collision: CollisionArgs,
    /// Successor rule.
    #[arg(long, value_enum, default_value = "min-motion")]
    pub(crate) policy: PolicyArg,
    /// Start near this configuration (7 comma-separated radians), e.g. the robot's current one.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub(crate) start_q: Option<Vec<f64>>,
    /// Memory for the backward pass's finished layers, MiB (the rest goes to a temporary
    /// file and is read back; the plan is the same whatever the budget). Two layers of IK and
    /// the forward pass's current layer come on top (the plan goes to the file block by
    /// block, and --export-json reads it back a block at a time).
    #[arg(long, value_name = "MIB", default_value_t = 256)]
    pub(crate) max_memory: u64,
    /// Where to write the plan file.
    #[arg(long, short, default_value = "plan.fxp")]
    pub(crate) out: PathBuf,
    /// Also write the plan in the JSON exchange format.
    #[arg(long, value_name = "FILE")]
    pub(crate) export_json: Option<PathBuf>,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct VerifyArgs {
    /// The plan file.
    pub(crate) plan: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct RobotSelect {
    /// Robot model: `panda`, `fr3`, `iiwa7`, `iiwa14`, `med7`, `med14`, `xarm7`, `gen3`, or a
    /// robot file (.toml or .json; `flexpath robot --from-urdf` makes one from a URDF).
    #[arg(long, default_value = "panda", value_name = "NAME|FILE")]
    pub(crate) robot: String,
}

#[derive(Debug, Args)]
pub(crate) struct BatchInput {
    /// Read JSON requests, one per line, from this file (`-` for stdin, the default).
    #[arg(long, short, value_name = "FILE")]
    pub(crate) input: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct FkArgs {
    #[command(flatten)]
    pub(crate) robot: RobotSelect,
    /// Joint angles in radians, seven comma-separated numbers (single query).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub(crate) q: Option<Vec<f64>>,
    /// Also output the pose of every DH frame.
    #[arg(long)]
    pub(crate) frames: bool,
    #[command(flatten)]
    pub(crate) batch: BatchInput,
}

#[derive(Debug, Args)]
pub(crate) struct IkArgs {
    #[command(flatten)]
    pub(crate) robot: RobotSelect,
    /// Target pose of the flange (or the tool, if the robot file has one): 16 comma-separated
    /// numbers, a row-major 4x4 homogeneous matrix (single query).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub(crate) pose: Option<Vec<f64>>,
    /// The redundancy parameter, radians (single query): q7 for the Franka arms, psi for the
    /// KUKA LBR arms (any angle).
    #[arg(
        long,
        allow_negative_numbers = true,
        requires = "pose",
        conflicts_with = "q7"
    )]
    pub(crate) param: Option<f64>,
    /// q7, radians: the Franka arms' parameter under its own name (single query).
    #[arg(long, allow_negative_numbers = true, requires = "pose")]
    pub(crate) q7: Option<f64>,
    /// Reference for q1 when the shoulder is singular (q2 = 0), radians.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub(crate) q1_ref: f64,
    #[command(flatten)]
    pub(crate) batch: BatchInput,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum SpecFormat {
    Toml,
    Json,
}

#[derive(Debug, Args)]
pub(crate) struct RobotArgs {
    #[command(flatten)]
    pub(crate) robot: RobotSelect,
    /// Output format.
    #[arg(long, value_enum, default_value = "toml")]
    pub(crate) format: SpecFormat,
    /// Build the robot file from a URDF (plain URDF: expand xacro files first): the seven
    /// revolute joints between --base and --tip, their limits and collision primitives, taken
    /// as written. What it decided goes to stderr.
    #[arg(long, value_name = "FILE")]
    pub(crate) from_urdf: Option<PathBuf>,
    /// The URDF's base link (default: its root link).
    #[arg(long, value_name = "LINK", requires = "from_urdf")]
    pub(crate) base: Option<String>,
    /// The URDF's tip link, the flange (default: the child of the seventh revolute joint).
    #[arg(long, value_name = "LINK", requires = "from_urdf")]
    pub(crate) tip: Option<String>,
    /// The robot's name in the file (default: the URDF's robot name).
    #[arg(long, requires = "from_urdf")]
    pub(crate) name: Option<String>,
    /// Acceleration limits, rad/s^2: one value or seven (a URDF has none; default 5 x the
    /// velocity limit per second).
    #[arg(long, value_delimiter = ',', requires = "from_urdf")]
    pub(crate) qdd_max: Option<Vec<f64>>,
    /// Jerk limits, rad/s^3: one value or seven (default 500 x the acceleration limit).
    #[arg(long, value_delimiter = ',', requires = "from_urdf")]
    pub(crate) qddd_max: Option<Vec<f64>>,
    /// Take joint origin angles (`rpy`) within RAD of a multiple of pi/2 as that multiple
    /// (a URDF's rounded 1.5708; by default the chain is kept exactly as written, and then
    /// three axes that should meet in one point may miss it by a micrometre, so that the IK is
    /// a snapped copy's closed form refined on the arm). At most 0.01.
    #[arg(
        long,
        value_name = "RAD",
        requires = "from_urdf",
        allow_hyphen_values = true
    )]
    pub(crate) snap_angles: Option<f64>,
    /// Write the robot file here instead of to stdout.
    #[arg(long, short, value_name = "FILE")]
    pub(crate) out: Option<PathBuf>,
}
