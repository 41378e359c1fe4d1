//! Path-consistent timing: the path time `s(t)` the executor runs on, and its rate
//! `ds/dt`.
//!
//! A plan is made for the path's own timing (`ds/dt = 1`), but a robot starts and ends at
//! rest. Rather than letting each joint catch up with a reference that starts at full speed
//! (which leaves the path), the executor moves along the path at a rate `ds/dt` that ramps
//! from 0 to 1 at the start, from 1 to 0 at the end so that the arm arrives at rest exactly at
//! the last point, and from wherever it is to 0 when a stop is requested. Every joint then
//! moves along the same geometric curve as at full speed, only slower: the arm stays on the
//! (offset) path while it speeds up and slows down.
//!
//! The ramps are jerk-limited S-curves of the rate ([`RateRamp`], closed form, so the end ramp
//! lands exactly on the path's last point), with limits on `d^2 s/dt^2` and `d^3 s/dt^3` that
//! the executor derives from the joints' speeds along the plan ([`RateLimits`]). A slower
//! traversal only shrinks the joint velocity of every edge, so the plan's guarantee still
//! holds: the offset revealed at a sampling point applies to that point, at whatever time the
//! arm reaches it.

use crate::CYCLE_S;

/// Limits on the path rate `r = ds/dt`: its first and second time derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimits {
    /// Largest `|dr/dt|`, 1/s.
    pub accel_per_s: f64,
    /// Largest `|d^2 r/dt^2|`, 1/s^2.
    pub jerk_per_s2: f64,
}

/// A jerk-limited change of the path rate from 0 to `peak` (an S-curve: jerk up, constant
/// acceleration, jerk down), in closed form. Mirrored (`peak - rate(t)`) it brings the rate
/// from `peak` to 0 over the same time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateRamp {
    peak: f64,
    jerk: f64,
    t_j: f64,
    t_a: f64,
}

impl RateRamp {
    /// The time-optimal S-curve from 0 to `peak` within `limits`.
    pub fn new(peak: f64, limits: RateLimits) -> Self {
        let (a, j) = (limits.accel_per_s.max(1e-9), limits.jerk_per_s2.max(1e-9));
        let peak = peak.max(0.0);
        // Jerk phases of a / j each; if the peak is reached before the acceleration limit,
        // two jerk phases of sqrt(peak / j) and no constant part.
        let t_j = (a / j).min((peak / j).sqrt());
        let a_peak = j * t_j;
        let t_a = if a_peak > 0.0 {
            (peak / a_peak - t_j).max(0.0)
        } else {
            0.0
        };
        Self {
            peak,
            jerk: j,
            t_j,
            t_a,
        }
    }

    /// Duration, seconds.
    pub fn duration_s(&self) -> f64 {
        2.0 * self.t_j + self.t_a
    }

    /// The path time covered while ramping (`peak * duration / 2`, by symmetry), seconds.
    pub fn distance_s(&self) -> f64 {
        0.5 * self.peak * self.duration_s()
    }

    /// The rate `tau` seconds into the ramp (0 before, `peak` after).
    pub fn rate(&self, tau: f64) -> f64 {
        let (j, tj, t) = (self.jerk, self.t_j, self.duration_s());
        if tau <= 0.0 {
            0.0
        } else if tau < tj {
            0.5 * j * tau * tau
        } else if tau < tj + self.t_a {
            0.5 * j * tj * tj + j * tj * (tau - tj)
        } else if tau < t {
            let r = t - tau;
            self.peak - 0.5 * j * r * r
        } else {
            self.peak
        }
    }

    /// The path time covered `tau` seconds into the ramp, seconds (continues at `peak` after).
    pub fn distance(&self, tau: f64) -> f64 {
        let (j, tj, t) = (self.jerk, self.t_j, self.duration_s());
        if tau <= 0.0 {
            0.0
        } else if tau < tj {
            j * tau * tau * tau / 6.0
        } else if tau < tj + self.t_a {
            let x = tau - tj;
            j * tj * tj * tj / 6.0 + 0.5 * j * tj * tj * x + 0.5 * j * tj * x * x
        } else if tau < t {
            // By symmetry: the whole ramp covers peak * t / 2; subtract what remains.
            let r = t - tau;
            self.distance_s() - (self.peak * r - j * r * r * r / 6.0)
        } else {
            self.distance_s() + self.peak * (tau - t)
        }
    }
}

/// Where the path timing is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Ramping the rate up from rest.
    Start,
    /// At the full rate.
    Cruise,
    /// Ramping down to arrive at rest at the last point.
    End,
    /// Decelerating to rest after a stop request.
    Stopping,
    /// At rest after a stop request (short of the end).
    Stopped,
    /// At rest at the last point.
    Done,
}

/// The path time `s(t)` of one execution: build once, call [`PathTiming::advance`] once per
/// 1 ms cycle. Allocation-free and panic-free.
#[derive(Debug, Clone, PartialEq)]
pub struct PathTiming {
    duration_s: f64,
    up: RateRamp,
    down: RateRamp,
    stop: RateLimits,
    phase: Phase,
    /// Time since the current ramp began, seconds.
    tau: f64,
    /// Path time where the current ramp began (down ramp), seconds.
    s_from: f64,
    s: f64,
    rate: f64,
    rate_dot: f64,
}

impl PathTiming {
    /// Timing for a path of `duration_s`: ramps within `up` at the start, `down` at the end,
    /// and `stop` for stop requests. If the two ramps at the full rate would not fit into the
    /// path, the peak rate is lowered until they do.
    pub fn new(duration_s: f64, up: RateLimits, down: RateLimits, stop: RateLimits) -> Self {
        let duration_s = duration_s.max(0.0);
        let fits = |peak: f64| {
            RateRamp::new(peak, up).distance_s() + RateRamp::new(peak, down).distance_s()
                <= duration_s
        };
        let mut peak = 1.0;
        if !fits(peak) {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if fits(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            peak = lo;
        }
        Self {
            duration_s,
            up: RateRamp::new(peak, up),
            down: RateRamp::new(peak, down),
            stop,
            phase: if duration_s > 0.0 {
                Phase::Start
            } else {
                Phase::Done
            },
            tau: 0.0,
            s_from: 0.0,
            s: 0.0,
            rate: 0.0,
            rate_dot: 0.0,
        }
    }

    /// Path time, seconds.
    pub fn s(&self) -> f64 {
        self.s
    }

    /// The rate `ds/dt`.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// Its time derivative, 1/s.
    pub fn rate_dot(&self) -> f64 {
        self.rate_dot
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The path's duration at full rate, seconds.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The wall time an uninterrupted execution takes, seconds.
    pub fn total_s(&self) -> f64 {
        let peak = self.up.peak.max(1e-12);
        let cruise = (self.duration_s - self.up.distance_s() - self.down.distance_s()) / peak;
        self.up.duration_s() + cruise.max(0.0) + self.down.duration_s()
    }

    /// The ramps `(start, end)`.
    pub fn ramps(&self) -> (RateRamp, RateRamp) {
        (self.up, self.down)
    }

    /// Path time where the end ramp begins, seconds.
    pub fn down_from(&self) -> f64 {
        self.duration_s - self.down.distance_s()
    }

    /// Replaces the end ramp by one within `limits`, if that one is no longer (so that it
    /// begins no earlier) and the end ramp has not begun. Returns whether it was replaced.
    pub fn refine_end(&mut self, limits: RateLimits) -> bool {
        let ramp = RateRamp::new(self.down.peak, limits);
        let due = matches!(self.phase, Phase::Start | Phase::Cruise)
            && ramp.distance_s() <= self.down.distance_s()
            && self.s < self.duration_s - ramp.distance_s();
        if due {
            self.down = ramp;
        }
        due
    }

    /// Asks for a stop: the rate decelerates to 0 within the stop limits, along the path. If the
    /// end ramp would bring the arm to rest sooner than that (it has begun, or the stop would
    /// run past its start), the end ramp goes on instead. Returns whether a stop short of the
    /// end began.
    pub fn request_stop(&mut self) -> bool {
        match self.phase {
            Phase::Start | Phase::Cruise => {
                // While accelerating, the rate still rises by a^2 / 2j before it can fall.
                let a = self.rate_dot.max(0.0);
                let peak = self.rate + a * a / (2.0 * self.stop.jerk_per_s2.max(1e-9));
                let ramp = RateRamp::new(peak, self.stop);
                if self.s + ramp.distance_s() >= self.down_from() {
                    return false;
                }
                self.phase = Phase::Stopping;
                true
            }
            Phase::Stopping => true,
            Phase::End | Phase::Stopped | Phase::Done => false,
        }
    }

    /// Advances one 1 ms cycle.
    pub fn advance(&mut self) {
        let t0 = CYCLE_S;
        let before = self.rate;
        match self.phase {
            Phase::Start => {
                self.tau += t0;
                self.s = self.up.distance(self.tau);
                self.rate = self.up.rate(self.tau);
                if self.tau >= self.up.duration_s() {
                    self.phase = Phase::Cruise;
                }
                self.enter_end_if_due();
            }
            Phase::Cruise => {
                self.s += self.rate * t0;
                self.enter_end_if_due();
            }
            Phase::End => {
                self.tau += t0;
                self.set_down();
            }
            Phase::Stopping => {
                let (a, v) = crate::jerk::joint_step(
                    self.rate,
                    self.rate_dot,
                    0.0,
                    (-2.0, 2.0),
                    self.stop.accel_per_s,
                    self.stop.jerk_per_s2,
                );
                let (a, v) = if v.abs() < 1e-9 || v < 0.0 {
                    (0.0, 0.0)
                } else {
                    (a, v)
                };
                self.s = (self.s + v * t0).min(self.duration_s);
                self.rate = v;
                self.rate_dot = a;
                if v == 0.0 {
                    self.phase = Phase::Stopped;
                }
                return;
            }
            Phase::Stopped | Phase::Done => {
                self.rate = 0.0;
                self.rate_dot = 0.0;
                return;
            }
        }
        self.rate_dot = (self.rate - before) / t0;
    }

    /// In the start or cruise phase: once the path time has passed the start of the end ramp,
    /// continue on the end ramp from where the rate would have been (the crossing happened
    /// part of the way through this cycle, at the full rate).
    fn enter_end_if_due(&mut self) {
        let from = self.down_from();
        if self.s >= from {
            let peak = self.up.peak.max(1e-12);
            self.tau = (self.s - from) / peak;
            self.s_from = from;
            self.phase = Phase::End;
            self.set_down();
        }
    }

    fn set_down(&mut self) {
        let d = &self.down;
        if self.tau >= d.duration_s() {
            self.s = self.duration_s;
            self.rate = 0.0;
            self.phase = Phase::Done;
        } else {
            // Mirrored ramp: rate peak - up(tau), distance peak tau - up_distance(tau).
            self.s = (self.s_from + d.peak * self.tau - d.distance(self.tau)).min(self.duration_s);
            self.rate = d.peak - d.rate(self.tau);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: RateLimits = RateLimits {
        accel_per_s: 2.0,
        jerk_per_s2: 20.0,
    };

    #[test]
    fn the_ramp_is_continuous_and_covers_half_its_time() {
        for peak in [1.0, 0.3, 0.01] {
            let r = RateRamp::new(peak, LIM);
            let t = r.duration_s();
            // Numerical integral of the rate equals the closed-form distance.
            let n = 100_000;
            let h = t / f64::from(n);
            let mut acc = 0.0;
            for k in 0..n {
                acc += r.rate((f64::from(k) + 0.5) * h) * h;
            }
            assert!(
                (acc - r.distance(t)).abs() < 1e-9,
                "{peak}: {acc} {}",
                r.distance(t)
            );
            assert!((r.distance(t) - 0.5 * peak * t).abs() < 1e-12);
            for k in 1..n {
                let x = f64::from(k) * h;
                let dr = (r.rate(x + 1e-7) - r.rate(x - 1e-7)) / 2e-7;
                assert!(
                    dr <= LIM.accel_per_s * (1.0 + 1e-6) + 1e-6,
                    "{peak} {x}: {dr}"
                );
            }
            assert!((r.rate(t) - peak).abs() < 1e-15);
        }
    }

    #[test]
    fn an_execution_ends_exactly_at_rest_at_the_path_end() {
        for duration in [10.0, 2.0, 0.5, 0.05] {
            let mut t = PathTiming::new(duration, LIM, LIM, LIM);
            let mut cycles = 0u64;
            let mut prev = (0.0, 0.0);
            while t.phase() != Phase::Done {
                t.advance();
                cycles += 1;
                assert!(t.s() >= prev.0 - 1e-15, "s went back");
                assert!(t.rate() >= 0.0 && t.rate() <= 1.0 + 1e-12);
                // The rate changes within its acceleration limit (plus one jerk step).
                let dr = (t.rate() - prev.1) / CYCLE_S;
                assert!(
                    dr.abs() <= LIM.accel_per_s * 1.01 + 1e-9,
                    "{duration}: {dr}"
                );
                prev = (t.s(), t.rate());
                assert!(cycles < 1_000_000);
            }
            assert_eq!(t.s(), duration);
            assert_eq!(t.rate(), 0.0);
            let total = cycles as f64 * CYCLE_S;
            assert!(
                (total - t.total_s()).abs() < 2.0 * CYCLE_S,
                "{total} {}",
                t.total_s()
            );
        }
    }

    #[test]
    fn a_stop_decelerates_to_rest_short_of_the_end() {
        let mut t = PathTiming::new(10.0, LIM, LIM, LIM);
        for _ in 0..3000 {
            t.advance();
        }
        assert_eq!(t.phase(), Phase::Cruise);
        assert!(t.request_stop());
        let s0 = t.s();
        let mut cycles = 0;
        while t.phase() != Phase::Stopped {
            t.advance();
            cycles += 1;
            assert!(cycles < 5000);
        }
        assert!(t.s() > s0 && t.s() < 10.0);
        assert_eq!(t.rate(), 0.0);
        for _ in 0..10 {
            t.advance();
        }
        assert_eq!(t.phase(), Phase::Stopped);
        // A request during the end ramp leaves the end ramp in charge.
        let mut t = PathTiming::new(10.0, LIM, LIM, LIM);
        while t.phase() != Phase::End {
            t.advance();
        }
        assert!(!t.request_stop());
        while t.phase() == Phase::End {
            t.advance();
        }
        assert_eq!(t.phase(), Phase::Done);
    }
}
