//! # flexpath-rt
//!
//! The real-time half of flexpath: everything that runs inside the robot's 1 kHz loop.
//!
//! - [`executor::Executor`]: built once from a plan; each cycle it advances the path time
//!   ([`timing`]: from rest to rest, and to rest along the path on a stop request), takes the
//!   newly read offset at sampling points, clamps it to what the plan guarantees, looks up the
//!   next node in the policy (O(1)) and forms the joint reference between the nodes.
//! - [`compensation`]: the [`compensation::Compensator`] trait with the paper's Algorithm 2
//!   ([`compensation::PaperCompensator`]) and jerk-limited online trajectory generation with
//!   the official `ruckig` crate ([`compensation::RuckigCompensator`]), which keep the
//!   commanded velocity, acceleration and jerk inside the robot's limits.
//! - [`monitor::CommandMonitor`]: libfranka's view of a command stream (backward differences
//!   of the commanded positions at 1 ms) checked against the limits.
//! - [`control`]: the one 1 kHz loop for the simulated and the real robot ([`control::RobotIo`]),
//!   with clean, limit-respecting stops on Ctrl-C, lost offsets or faults.
//! - [`udp`]: live offsets over UDP (a documented 32-byte datagram), received without
//!   blocking or allocating.
//! - [`force`]: force following, the offset from the probe's contact force (an admittance
//!   law scheduled on an online stiffness estimate), and the simulated tissue's laws and
//!   surface motions; [`contact`]: a simulated robot pressing on that tissue (servo lag, the
//!   arm's compliance, a noisy, biased force sensor).
//! - [`sim`]: the loop against a simulated robot that follows the commanded positions.
//! - [`setup`]: a run's compensator, ramps and offsets from plain values (shared by the
//!   command-line tool and the Python package).
//!
//! After construction, the executor, the paper compensator and the monitor allocate nothing
//! and cannot panic on any input (`tests/no_alloc.rs`); the `ruckig` crate's Rust wrapper
//! allocates three small vectors per update (see [`compensation::RuckigCompensator`]).

pub mod baseline;
pub mod compensation;
pub mod contact;
pub mod control;
pub mod executor;
pub mod force;
mod jerk;
pub mod monitor;
pub mod offsets;
pub mod setup;
pub mod sim;
pub mod timing;
pub mod udp;

/// The robot's communication period, seconds.
pub const CYCLE_S: f64 = 0.001;

/// Something the real-time path could not do (plain data: no heap, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The plan's sampling interval is not a whole number of 1 ms cycles.
    #[error("the plan's sampling interval {dt_s} s is not a whole number of 1 ms cycles")]
    Interval {
        /// The interval.
        dt_s: f64,
    },
    /// The plan has no nodes.
    #[error("the plan is empty")]
    EmptyPlan,
    /// The plan's robot description cannot be used (invalid, or not one the IK handles).
    #[error("the plan's robot description cannot be executed")]
    Robot,
    /// Ruckig returned an error code for this cycle.
    #[error("ruckig failed with code {code} at cycle {cycle}")]
    Ruckig {
        /// Ruckig's result code.
        code: i32,
        /// The cycle.
        cycle: u64,
    },
}
