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
    /// Inverse kinematics: every in-limit solution for a flange pose and a value of q7.
    ///
    /// With --pose and --q7, one query; otherwise one JSON request per line from --input or
    /// stdin, e.g. {"pose":[16 numbers, row-major 4x4],"q7":0.785}.
    Ik(IkArgs),
    /// Print a robot description (a template for your own robot file).
    Robot(RobotArgs),
}

#[derive(Debug, Args)]
pub(crate) struct RobotSelect {
    /// Robot model: `panda`, `fr3`, or a robot file (.toml or .json).
    #[arg(long, default_value = "panda", value_name = "panda|fr3|FILE")]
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
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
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
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        requires = "q7"
    )]
    pub(crate) pose: Option<Vec<f64>>,
    /// The redundancy parameter q7, radians (single query).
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
}
