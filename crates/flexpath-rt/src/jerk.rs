//! The per-joint law of the paper's Algorithm 2 for one 1 ms cycle: the jerk- and
//! acceleration-limited step toward a velocity that keeps the *cautionary velocity* (the
//! velocity after ramping the acceleration to zero at full jerk) inside its bounds. Shared by
//! the compensators, their brake ([`crate::compensation`]) and the path timing's stop
//! ([`crate::timing`]); it depends on nothing else in the crate.

use crate::CYCLE_S;

/// The acceleration `a` at which `v + a t0 + a |a| / (2 J) = v_target`: the velocity reached
/// when this cycle's acceleration is then ramped to zero at full jerk (the paper's
/// "cautionary velocity" read as a bound). Increasing in `a`.
#[inline]
pub(crate) fn accel_to_reach(v: f64, v_target: f64, jerk: f64) -> f64 {
    let t0 = CYCLE_S;
    let dv = v_target - v;
    if dv >= 0.0 {
        jerk * (-t0 + (t0 * t0 + 2.0 * dv / jerk).sqrt())
    } else {
        jerk * t0 - (jerk * jerk * t0 * t0 - 2.0 * jerk * dv).sqrt()
    }
}

/// The accelerations one cycle may command from velocity `v` and acceleration `a`: within the
/// jerk and acceleration limits, and such that the velocity after ramping the acceleration to
/// zero at full jerk stays within the cautionary bounds `v_bounds`. `None` only from a state
/// these rules did not produce (then the jerk-limited extreme that brakes is the way out).
#[inline]
pub(crate) fn accel_window(
    v: f64,
    a: f64,
    v_bounds: (f64, f64),
    am: f64,
    jm: f64,
) -> Option<(f64, f64)> {
    let t0 = CYCLE_S;
    // Hard: jerk and acceleration limits.
    let lo = (a - jm * t0).max(-am);
    let hi = (a + jm * t0).min(am);
    // Cautionary velocity: after ramping to zero acceleration, the velocity stays in bounds.
    let v_lo = accel_to_reach(v, v_bounds.0, jm);
    let v_hi = accel_to_reach(v, v_bounds.1, jm);
    let (lo2, hi2) = (lo.max(v_lo), hi.min(v_hi));
    (lo2 <= hi2).then_some((lo2, hi2))
}

/// `a_goal` limited to [`accel_window`] (or, from a state outside the rules, the extreme that
/// keeps jerk and acceleration and brakes as hard as they allow). Returns the new acceleration
/// and velocity.
#[inline]
pub(crate) fn limited_step(
    v: f64,
    a: f64,
    a_goal: f64,
    v_bounds: (f64, f64),
    am: f64,
    jm: f64,
) -> (f64, f64) {
    let t0 = CYCLE_S;
    let a_new = match accel_window(v, a, v_bounds, am, jm) {
        Some((lo, hi)) => a_goal.clamp(lo, hi),
        None if v > 0.0 => (a - jm * t0).max(-am),
        None => (a + jm * t0).min(am),
    };
    (a_new, v + a_new * t0)
}

/// One cycle of the per-joint law of Algorithm 2: from velocity `v` and acceleration `a`,
/// the acceleration that heads for `v_des` without overshoot, clipped to the jerk and
/// acceleration limits and to the cautionary velocity bounds `v_bounds`. Returns the new
/// acceleration and velocity.
#[inline]
pub(crate) fn joint_step(
    v: f64,
    a: f64,
    v_des: f64,
    v_bounds: (f64, f64),
    am: f64,
    jm: f64,
) -> (f64, f64) {
    limited_step(v, a, accel_to_reach(v, v_des, jm), v_bounds, am, jm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accel_to_reach_solves_its_equation() {
        for (v, vt, j) in [
            (0.0, 1.0, 5000.0),
            (1.0, -1.0, 3750.0),
            (0.5, 0.5, 1e4),
            (-2.0, 2.0, 7500.0),
        ] {
            let a = accel_to_reach(v, vt, j);
            let f = v + a * CYCLE_S + a * a.abs() / (2.0 * j);
            assert!((f - vt).abs() < 1e-9, "{v} {vt}: {f}");
        }
    }
}
