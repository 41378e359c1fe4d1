//! libfranka's view of a command stream: velocity, acceleration and jerk as backward
//! differences of the commanded positions at 1 ms, checked against the robot's limits.

use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::CYCLE_S;

/// The derivatives of one commanded position and which limits it breaks.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Derivatives {
    /// Commanded position, rad.
    pub q: Joints,
    /// Backward-difference velocity, rad/s.
    pub qd: Joints,
    /// Backward-difference acceleration, rad/s^2.
    pub qdd: Joints,
    /// Backward-difference jerk, rad/s^3.
    pub qddd: Joints,
    /// Bit `c` set: joint `c` is outside its position limits.
    pub q_violation: u8,
    /// Bit `c` set: joint `c` exceeds its velocity limit.
    pub qd_violation: u8,
    /// Bit `c` set: joint `c` exceeds its acceleration limit.
    pub qdd_violation: u8,
    /// Bit `c` set: joint `c` exceeds its jerk limit.
    pub qddd_violation: u8,
}

impl Derivatives {
    /// Whether any limit is broken.
    pub fn any_violation(&self) -> bool {
        (self.q_violation | self.qd_violation | self.qdd_violation | self.qddd_violation) != 0
    }
}

/// `|v| <= limit`, false for NaN (a NaN command is a violation).
#[inline]
fn within(v: f64, limit: f64) -> bool {
    v.abs() <= limit
}

/// Keeps the last three commanded positions; starts at rest.
#[derive(Debug, Clone)]
pub struct CommandMonitor {
    limits: JointLimits,
    last: Derivatives,
    /// Tolerance on the limit checks (relative), absorbing float rounding only.
    rel_tol: f64,
}

impl CommandMonitor {
    /// A monitor for a robot at rest at `q0`.
    pub fn new(limits: JointLimits, q0: Joints) -> Self {
        Self {
            limits,
            last: Derivatives {
                q: q0,
                ..Derivatives::default()
            },
            rel_tol: 1e-9,
        }
    }

    /// The derivatives of the newest command.
    pub fn last(&self) -> &Derivatives {
        &self.last
    }

    /// Takes the next commanded position (one cycle after the previous one).
    pub fn push(&mut self, q: &Joints) -> Derivatives {
        let prev = self.last;
        let l = &self.limits;
        let mut d = Derivatives {
            q: *q,
            ..Derivatives::default()
        };
        let tol = 1.0 + self.rel_tol;
        for c in 0..7 {
            d.qd[c] = (q[c] - prev.q[c]) / CYCLE_S;
            d.qdd[c] = (d.qd[c] - prev.qd[c]) / CYCLE_S;
            d.qddd[c] = (d.qdd[c] - prev.qdd[c]) / CYCLE_S;
            let bit = 1u8 << c;
            if !(q[c] >= l.q_min_rad[c] && q[c] <= l.q_max_rad[c]) {
                d.q_violation |= bit;
            }
            // The velocity limit at the last commanded position (libfranka evaluates the
            // FR3's position-dependent limits there).
            let (v_lo, v_hi) = (
                l.qd_lower_rad_s(c, prev.q[c]),
                l.qd_upper_rad_s(c, prev.q[c]),
            );
            let slack = l.qd_max_rad_s[c] * self.rel_tol;
            if !(d.qd[c] <= v_hi + slack && d.qd[c] >= v_lo - slack) {
                d.qd_violation |= bit;
            }
            if !within(d.qdd[c], l.qdd_max_rad_s2[c] * tol) {
                d.qdd_violation |= bit;
            }
            if !within(d.qddd[c], l.qddd_max_rad_s3[c] * tol) {
                d.qddd_violation |= bit;
            }
        }
        self.last = d;
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexpath_core::RobotModel;

    #[test]
    fn detects_each_kind_of_violation() {
        let l = *RobotModel::panda().limits();
        let q0 = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
        let mut m = CommandMonitor::new(l, q0);
        assert!(!m.push(&q0).any_violation());
        // A 1 mrad step in one cycle: 1 rad/s (fine), 1000 rad/s^2 and 1e6 rad/s^3 (not).
        let mut q = q0;
        q[0] += 1e-3;
        let d = m.push(&q);
        assert_eq!(d.qd_violation, 0);
        assert_eq!(d.qdd_violation, 1);
        assert_eq!(d.qddd_violation, 1);
        let mut m = CommandMonitor::new(l, q0);
        q[3] = 0.0; // outside joint 4's range, and far too fast
        let d = m.push(&q);
        assert_eq!(d.q_violation & (1 << 3), 1 << 3);
        assert_eq!(d.qd_violation & (1 << 3), 1 << 3);
    }
}
