//! A finished plan checked against a collision checker: a scene it was not made with, or
//! another clearance (`flexpath simulate --scene`, `run --scene`).

use super::{Plan, NO_NODE};
use crate::collision::Checker;

/// A plan node or edge that a scene rules out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("node {node} (sampling point {i}, t = {t_s:.3} s, offset index {k}) {what}")]
pub struct PlanClash {
    /// Node index.
    pub node: usize,
    /// Sampling point.
    pub i: u32,
    /// Its time, seconds.
    pub t_s: f64,
    /// Offset index.
    pub k: i32,
    /// What collides.
    pub what: String,
}

impl Plan {
    /// Checks every node of this plan and every edge of its successor table against
    /// `checker` (for a plan made without its scene, or with another clearance).
    ///
    /// # Errors
    /// The first [`PlanClash`].
    pub fn check_against(&self, checker: &Checker) -> Result<usize, PlanClash> {
        let plan = self;
        let rl = checker.record_len();
        let mut recs = vec![0u16; plan.nodes.len() * rl];
        for (x, n) in plan.nodes.iter().enumerate() {
            let rec = checker.record(&n.q);
            if !checker.free(&rec) {
                let c = checker.contacts(&n.q);
                let what = c.first().map_or_else(
                    || "collides".to_string(),
                    |c| {
                        format!(
                            "brings {} to {:.4} m (must keep {:.3} m)",
                            c.what, c.distance_m, c.keep_m
                        )
                    },
                );
                return Err(PlanClash {
                    node: x,
                    i: n.i,
                    t_s: plan.path[n.i as usize].t_s,
                    k: n.k,
                    what,
                });
            }
            checker.encode_record(&rec, &mut recs[x * rl..(x + 1) * rl]);
        }
        let w = (2 * plan.d + 1) as usize;
        let mut edges = 0;
        for (x, n) in plan.nodes.iter().enumerate() {
            for e in 0..w {
                let Some(&s) = plan.next.get(x * w + e) else {
                    break;
                };
                if s == NO_NODE {
                    continue;
                }
                let s = s as usize;
                edges += 1;
                let b = &plan.nodes[s];
                if !checker.edge_ok(
                    &n.q,
                    &recs[x * rl..(x + 1) * rl],
                    &b.q,
                    &recs[s * rl..(s + 1) * rl],
                ) {
                    return Err(PlanClash {
                        node: x,
                        i: n.i,
                        t_s: plan.path[n.i as usize].t_s,
                        k: n.k,
                        what: format!(
                            "has an edge to node {s} that cannot be certified collision-free"
                        ),
                    });
                }
            }
        }
        Ok(edges)
    }
}
