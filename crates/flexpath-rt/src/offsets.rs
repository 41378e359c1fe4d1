//! Offset sequences for simulation and tests, made before the run (one entry per sampling
//! point `1..=n`), so the loop only indexes them.

use rand::{rngs::StdRng, Rng, SeedableRng};

use crate::executor::Offset;
use flexpath_core::plan::PlanHead;

/// Every point at offset 0.
pub fn zero(plan: &PlanHead) -> Vec<Offset> {
    vec![Offset::Index(0); plan.n()]
}

/// The paper's test: at each sampling point a new step drawn uniformly from `-step..=step`
/// offset indices (kept inside `-o..=o`), seeded.
pub fn random(plan: &PlanHead, step: i32, seed: u64) -> Vec<Offset> {
    let mut rng = StdRng::seed_from_u64(seed);
    let o = plan.o();
    let mut k = 0i32;
    (0..plan.n())
        .map(|_| {
            k = (k + rng.random_range(-step..=step)).clamp(-o, o);
            Offset::Index(k)
        })
        .collect()
}

/// A random walk in metres, as a noisy sensor would report it: at each sampling point a step
/// drawn uniformly from `-max_step_m..=max_step_m` (seeded), kept inside the offset range and
/// within `d` offset steps per sampling step.
pub fn random_metres(plan: &PlanHead, max_step_m: f64, seed: u64) -> Vec<Offset> {
    let g = &plan.grid;
    let step_m = (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64);
    let cap = (f64::from(plan.d) * step_m).min(max_step_m.abs());
    let mut rng = StdRng::seed_from_u64(seed);
    let mut y = g.offset_m(0);
    (0..plan.n())
        .map(|_| {
            let s = if cap > 0.0 {
                rng.random_range(-cap..=cap)
            } else {
                0.0
            };
            y = (y + s).clamp(g.offset_min_m, g.offset_max_m);
            Offset::Metres(y)
        })
        .collect()
}

/// Breathing: `y(t) = amplitude sin(2 pi t / period)` in metres (as a sensor would report
/// it), kept inside the offset range and rate-limited to `d` offset steps per sampling step.
pub fn sine(plan: &PlanHead, amplitude_m: f64, period_s: f64) -> Vec<Offset> {
    let g = &plan.grid;
    let step_m = (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64);
    let max_change = f64::from(plan.d) * step_m;
    let mut y = g.offset_m(0);
    plan.path[1..]
        .iter()
        .map(|p| {
            let want = (amplitude_m * (2.0 * std::f64::consts::PI * p.t_s / period_s).sin())
                .clamp(g.offset_min_m, g.offset_max_m);
            y += (want - y).clamp(-max_change, max_change);
            Offset::Metres(y)
        })
        .collect()
}

/// Steps of exactly `+d` until the top of the range, then `-d` until the bottom, and so on:
/// banging between the range ends as fast as `d` allows.
pub fn bang(plan: &PlanHead) -> Vec<Offset> {
    let (o, d) = (plan.o(), plan.d.max(1));
    let (mut k, mut dir) = (0i32, 1i32);
    (0..plan.n())
        .map(|_| {
            if k + dir * d > o || k + dir * d < -o {
                dir = -dir;
            }
            k = (k + dir * d).clamp(-o, o);
            Offset::Index(k)
        })
        .collect()
}

/// Alternating steps of `+d` and `-d` (the fastest reversals the plan allows).
pub fn zigzag(plan: &PlanHead) -> Vec<Offset> {
    let d = plan.d;
    (0..plan.n())
        .map(|x| Offset::Index(if x % 2 == 0 { d } else { 0 }))
        .collect()
}

/// Offsets from a time series: for each sampling point the newest sample at or before its
/// time; `Missing` before the first sample. `samples` are `(t_s, offset)`.
pub fn from_series(plan: &PlanHead, samples: &[(f64, Offset)]) -> Vec<Offset> {
    let mut at = 0usize;
    plan.path[1..]
        .iter()
        .map(|p| {
            while at < samples.len() && samples[at].0 <= p.t_s + 1e-9 {
                at += 1;
            }
            if at == 0 {
                Offset::Missing
            } else {
                samples[at - 1].1
            }
        })
        .collect()
}
