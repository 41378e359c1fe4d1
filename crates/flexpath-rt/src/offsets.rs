//! Offset sequences for simulation and tests, made before the run (one entry per sampling
//! point `1..=n`), so the loop only indexes them.

use rand::{rngs::StdRng, Rng, SeedableRng};

use crate::executor::Offset;
use flexpath_core::plan::Plan;

/// Every point at offset 0.
pub fn zero(plan: &Plan) -> Vec<Offset> {
    vec![Offset::Index(0); plan.n()]
}

/// The paper's test: at each sampling point a new step drawn uniformly from `-step..=step`
/// offset indices (kept inside `-o..=o`), seeded.
pub fn random(plan: &Plan, step: i32, seed: u64) -> Vec<Offset> {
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

/// Breathing: `y(t) = amplitude sin(2 pi t / period)`, quantized to the grid and rate-limited
/// to `d` indices per sampling step.
pub fn sine(plan: &Plan, amplitude_m: f64, period_s: f64) -> Vec<Offset> {
    let g = &plan.grid;
    let step_m = (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64);
    let o = plan.o();
    let mut k = 0i32;
    plan.path[1..]
        .iter()
        .map(|p| {
            let y = amplitude_m * (2.0 * std::f64::consts::PI * p.t_s / period_s).sin();
            let want = (((y - g.offset_min_m) / step_m).round() as i32 - o).clamp(-o, o);
            k += (want - k).clamp(-plan.d, plan.d);
            Offset::Index(k)
        })
        .collect()
}

/// Steps of exactly `+d` until the top of the range, then `-d` until the bottom, and so on:
/// banging between the range ends as fast as `d` allows.
pub fn bang(plan: &Plan) -> Vec<Offset> {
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
pub fn zigzag(plan: &Plan) -> Vec<Offset> {
    let d = plan.d;
    (0..plan.n())
        .map(|x| Offset::Index(if x % 2 == 0 { d } else { 0 }))
        .collect()
}

/// Offsets from a time series: for each sampling point the newest sample at or before its
/// time; `Missing` before the first sample. `samples` are `(t_s, offset)`.
pub fn from_series(plan: &Plan, samples: &[(f64, Offset)]) -> Vec<Offset> {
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
