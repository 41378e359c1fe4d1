//! The forward pass: the start node and, for every node reachable under the policy and every
//! next offset within `d`, the successor to take.

use super::dp::Backward;
use super::grid::{GridContext, Layer, B};
use super::{Plan, PlanConfig, PlanError, PlanNode, PlanRuleKey, PlanStats, PolicyRule, Progress, NO_NODE};
use crate::Joints;

/// The start slot in row `k = 0` of layer 0: the largest `L` (ties: nearest the middle of the
/// joint ranges), or, with `start_q`, the live node nearest `start_q`.
fn choose_start(ctx: &GridContext, bw: &Backward, start_q: Option<&Joints>) -> Option<(usize, i8)> {
    let kk0 = ctx.spec.offset_steps;
    let lim = &ctx.limits;
    let mid: Joints = std::array::from_fn(|c| 0.5 * (lim.q_min_rad[c] + lim.q_max_rad[c]));
    let mut best: Option<(usize, i8, f64)> = None;
    for j in 0..ctx.m {
        let cell = kk0 * ctx.m + j;
        for b in 0..B {
            if bw.layer0.mask[cell] & (1 << b) == 0 {
                continue;
            }
            let slot = cell * B + b;
            let l = bw.l[slot];
            if l < 0 {
                continue;
            }
            let q = &bw.layer0.q[slot];
            let better = match (start_q, best) {
                (_, None) => true,
                (Some(sq), Some((_, _, dist))) => ctx.motion(q, sq) < dist,
                (None, Some((_, bl, dist))) => l > bl || (l == bl && ctx.motion(q, &mid) < dist),
            };
            if better {
                let dist = match start_q {
                    Some(sq) => ctx.motion(q, sq),
                    None => ctx.motion(q, &mid),
                };
                best = Some((slot, l, dist));
            }
        }
    }
    best.map(|(s, l, _)| (s, l))
}

/// A cache of the next layer's cells, evaluated on demand (identical to the backward pass's
/// values: the same deterministic IK on the same inputs).
struct LazyLayer {
    layer: Layer,
    done: Vec<bool>,
    touched: Vec<usize>,
    /// Node index in the plan for each slot, `NO_NODE` if not yet a plan node.
    index: Vec<u32>,
    indexed: Vec<usize>,
}

impl LazyLayer {
    fn new(ctx: &GridContext) -> Self {
        Self {
            layer: Layer::new(ctx),
            done: vec![false; ctx.n_offsets * ctx.m],
            touched: Vec::new(),
            index: vec![NO_NODE; ctx.layer_slots()],
            indexed: Vec::new(),
        }
    }

    fn reset(&mut self) {
        for c in self.touched.drain(..) {
            self.done[c] = false;
        }
        for s in self.indexed.drain(..) {
            self.index[s] = NO_NODE;
        }
    }

    fn cell(&mut self, ctx: &GridContext, i: usize, kk: usize, j: usize, stats: &mut PlanStats) -> usize {
        let cell = kk * ctx.m + j;
        if !self.done[cell] {
            let (mask, _) = ctx.eval_cell(i, kk, j, &mut self.layer.q[cell * B..(cell + 1) * B]);
            self.layer.mask[cell] = mask;
            self.done[cell] = true;
            self.touched.push(cell);
            stats.ik_calls_forward += 1;
        }
        cell
    }
}

pub(super) fn forward(
    ctx: &GridContext,
    bw: &Backward,
    config: &PlanConfig,
    progress: &mut dyn Progress,
    stats: &mut PlanStats,
) -> Result<Plan, PlanError> {
    let slots = ctx.layer_slots();
    let n = ctx.n_points - 1;
    let o = ctx.spec.offset_steps as i32;
    let Some((start_slot, start_l)) = choose_start(ctx, bw, config.start_q.as_ref()) else {
        return Err(PlanError::Internal("no live start node although d_max >= 0".into()));
    };
    let d = i32::from(start_l);
    let d_i8 = start_l;
    let start_cell = start_slot / B;
    let mut nodes = vec![PlanNode {
        i: 0,
        k: 0,
        j: (start_cell % ctx.m) as u32,
        branch: (start_slot % B) as u8,
        l: start_l,
        q: bw.layer0.q[start_slot],
    }];
    let mut next = Vec::new();
    let mut lazy = LazyLayer::new(ctx);
    let mut layer_begin = 0usize;
    progress.start("policy", n as u64);
    for i in 0..n {
        lazy.reset();
        let layer_end = nodes.len();
        let l_next = &bw.l[(i + 1) * slots..(i + 2) * slots];
        for x in layer_begin..layer_end {
            let node = nodes[x];
            let kk = (node.k + o) as usize;
            for kp_signed in node.k - d..=node.k + d {
                if kp_signed.abs() > o {
                    next.push(NO_NODE);
                    continue;
                }
                let kp = (kp_signed + o) as usize;
                let mut best: Option<(usize, PlanRuleKey)> = None;
                for jp in ctx.window_of(node.j as usize) {
                    let cell = lazy.cell(ctx, i + 1, kp, jp, stats);
                    let mut mask = lazy.layer.mask[cell];
                    while mask != 0 {
                        let b = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        let slot = cell * B + b;
                        let lp = l_next[slot];
                        if lp < d_i8 || !ctx.edge_ok(&node.q, &lazy.layer.q[slot]) {
                            continue;
                        }
                        let motion = ctx.motion(&node.q, &lazy.layer.q[slot]);
                        let key = match config.policy {
                            PolicyRule::MinMotion => PlanRuleKey(0, motion),
                            PolicyRule::MaxL => PlanRuleKey(-i32::from(lp), motion),
                        };
                        if best.as_ref().is_none_or(|(_, k)| key < *k) {
                            best = Some((slot, key));
                        }
                    }
                }
                let Some((slot, _)) = best else {
                    return Err(PlanError::Internal(format!(
                        "node at point {i}, offset {}, q7 sample {} has L = {} >= d = {d} but no \
                         successor at offset {kp_signed}",
                        node.k, node.j, node.l
                    )));
                };
                let _ = kk;
                if lazy.index[slot] == NO_NODE {
                    let cell = slot / B;
                    lazy.index[slot] = nodes.len() as u32;
                    lazy.indexed.push(slot);
                    nodes.push(PlanNode {
                        i: (i + 1) as u32,
                        k: kp_signed,
                        j: (cell % ctx.m) as u32,
                        branch: (slot % B) as u8,
                        l: l_next[slot],
                        q: lazy.layer.q[slot],
                    });
                }
                next.push(lazy.index[slot]);
            }
        }
        layer_begin = layer_end;
        progress.advance((i + 1) as u64);
    }
    progress.finish();
    stats.nodes_kept = nodes.len() as u64;
    Ok(Plan {
        robot: ctx.model.spec().clone(),
        grid: ctx.spec.clone(),
        policy: config.policy,
        limits: ctx.limits,
        path: ctx.points.clone(),
        q7_values_rad: ctx.q7_values.clone(),
        d,
        d_max: i32::from(bw.d_max),
        start: 0,
        nodes,
        next,
    })
}
