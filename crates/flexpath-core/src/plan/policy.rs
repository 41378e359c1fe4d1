//! The forward pass: the start node and, for every node reachable under the policy and every
//! next offset within `d`, the successor to take.

use rayon::prelude::*;

use super::dp::{Backward, LayerRecord};
use super::grid::{GridContext, B};
use super::{
    Plan, PlanConfig, PlanError, PlanNode, PlanRuleKey, PlanStats, PolicyRule, Progress, NO_NODE,
};
use crate::Joints;

/// The start slot in row `k = 0` of layer 0: the largest `L` (ties: nearest the middle of the
/// joint ranges), or, with `start_q`, the live node nearest `start_q`.
fn choose_start(
    ctx: &GridContext,
    layer0: &LayerRecord,
    start_q: Option<&Joints>,
    prefer_q7: Option<f64>,
) -> Option<(usize, i8)> {
    let kk0 = ctx.spec.offset_steps;
    let lim = &ctx.limits;
    let mid: Joints = std::array::from_fn(|c| 0.5 * (lim.q_min_rad[c] + lim.q_max_rad[c]));
    let l0 = &layer0.l;
    let mut best: Option<(usize, i8, f64)> = None;
    for j in 0..ctx.m {
        let cell = kk0 * ctx.m + j;
        for b in 0..B {
            let slot = cell * B + b;
            let l = l0[slot];
            if l < 0 {
                continue;
            }
            let q = layer0.get(cell, b);
            let dist = match prefer_q7 {
                // Among the best starts, the one nearest the smooth schedule's start.
                Some(t) if start_q.is_none() => ctx.param.diff(t, ctx.param_values[j]).abs(),
                _ => ctx.motion(q, start_q.unwrap_or(&mid)),
            };
            let better = match best {
                None => true,
                Some((_, bl, bd)) => {
                    if start_q.is_some() {
                        dist < bd
                    } else {
                        l > bl || (l == bl && dist < bd)
                    }
                }
            };
            if better {
                best = Some((slot, l, dist));
            }
        }
    }
    best.map(|(s, l, _)| (s, l))
}

/// The candidates of one offset row of a layer: live nodes with `L >= d`, grouped by cell.
#[derive(Debug, Default, Clone)]
struct RowCandidates {
    /// Per parameter sample, the index of its first candidate (`m + 1` entries).
    start: Vec<u32>,
    slot: Vec<u32>,
    l: Vec<i8>,
    q: Vec<Joints>,
    /// Index of each candidate in the live store's layer (for its collision record).
    at: Vec<u32>,
}

/// The candidates of one layer, row by row (filled in parallel).
#[derive(Debug, Default)]
struct Candidates {
    rows: Vec<RowCandidates>,
}

impl Candidates {
    fn fill(&mut self, ctx: &GridContext, layer: &LayerRecord, d: i8) {
        let l_layer = &layer.l;
        let all_q = &layer.q;
        self.rows.resize_with(ctx.n_offsets, RowCandidates::default);
        self.rows.par_iter_mut().enumerate().for_each(|(kk, row)| {
            row.start.clear();
            row.slot.clear();
            row.l.clear();
            row.q.clear();
            row.at.clear();
            for j in 0..ctx.m {
                let cell = kk * ctx.m + j;
                row.start.push(row.slot.len() as u32);
                let mut at = layer.cell_start(cell);
                for (b, &l) in l_layer[cell * B..(cell + 1) * B].iter().enumerate() {
                    if l < 0 {
                        continue;
                    }
                    if l >= d {
                        row.slot.push((cell * B + b) as u32);
                        row.l.push(l);
                        row.q.push(all_q[at]);
                        row.at.push(at as u32);
                    }
                    at += 1;
                }
            }
            row.start.push(row.slot.len() as u32);
        });
    }
}

/// Standard deviation of the Gaussian that smooths the q7 target, seconds of path time.
const TARGET_SIGMA_S: f64 = 0.5;

/// Zero-phase Gaussian smoothing of `x` (standard deviation `sigma` samples; the ends
/// reflected).
fn gaussian_smooth(x: &[f64], sigma: f64) -> Vec<f64> {
    let n = x.len() as isize;
    let half = (3.0 * sigma).ceil() as isize;
    let w: Vec<f64> = (-half..=half)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = w.iter().sum();
    (0..n)
        .map(|i| {
            let mut acc = 0.0;
            for (k, wk) in (-half..=half).zip(&w) {
                let mut at = i + k;
                if at < 0 {
                    at = -at;
                }
                if at >= n {
                    at = 2 * (n - 1) - at;
                }
                acc += wk * x[at.clamp(0, n - 1) as usize];
            }
            acc / total
        })
        .collect()
}

/// The smooth parameter schedule of [`PolicyRule::SmoothQ7`]: per sampling point, the band
/// of parameter values of the slots that keep the guarantee (`L >= d`) at offset 0 (the arc
/// of it that continues the previous point's); its middle, then alternately smoothed (a
/// Gaussian of [`TARGET_SIGMA_S`]) and pulled back into the band's inner 60 %, twenty times;
/// the start pinned to the start node's parameter. For psi (a circle) the schedule is
/// unwrapped: continuous across +-pi.
pub(super) fn smooth_q7_target(
    ctx: &GridContext,
    bw: &Backward,
    d: i8,
    q7_start: Option<f64>,
) -> Vec<f64> {
    let n = ctx.n_points;
    let m = ctx.m;
    // Unpinned: the first point's band is that of the whole first layer's arc nearest the
    // middle of the parameter's range (q7) or psi = 0 (the elbow up).
    let mid7 = if ctx.param.wraps {
        0.0
    } else {
        0.5 * (ctx.param_values[0] + ctx.param_values[m - 1])
    };
    let pin = q7_start.unwrap_or(mid7);
    let (mut lo, mut hi) = (vec![pin; n], vec![pin; n]);
    let spacing = ctx.param_values[1] - ctx.param_values[0];
    // Per point, the feasible samples form one or more arcs (runs of samples no further
    // apart than the parameter can move in one step); keep the arc nearest the previous
    // point's, so that the band is one connected tube from the start.
    let mut prev_mid = pin;
    let mut arc: Option<(f64, f64)> = None;
    for i in usize::from(q7_start.is_some())..n {
        let row = &bw.row0[i];
        let feasible = |j: usize| {
            let j = j % m;
            row[j * B..(j + 1) * B].iter().any(|&l| l >= d)
        };
        // On a circle, scan from the start of a gap wider than the window (none: the arcs
        // join into one around the whole circle).
        let origin = if ctx.param.wraps {
            let mut run = 0;
            let mut at = None;
            for j in 0..2 * m {
                if feasible(j) {
                    run = 0;
                } else {
                    run += 1;
                    if run > ctx.windows[0] {
                        at = Some((j + 1) % m);
                        break;
                    }
                }
            }
            at
        } else {
            Some(0)
        };
        let mut best: Option<(f64, f64, f64)> = None;
        match origin {
            None => {
                if (0..m).any(feasible) {
                    let a = ctx.param_values[0];
                    best = Some((a, a + spacing * (m - 1) as f64, 0.0));
                }
            }
            Some(o) => {
                let mut j = 0;
                while j < m {
                    if !feasible(o + j) {
                        j += 1;
                        continue;
                    }
                    // One arc: feasible samples no further apart than one step's motion.
                    let (first, mut last) = (j, j);
                    j += 1;
                    while j < m && j - last <= ctx.windows[0] {
                        if feasible(o + j) {
                            last = j;
                        }
                        j += 1;
                    }
                    let (a, b) = if ctx.param.wraps {
                        // Unwrapped next to the previous middle.
                        let a0 = ctx.param_values[(o + first) % m];
                        let a = prev_mid + ctx.param.diff(prev_mid, a0);
                        (a, a + spacing * (last - first) as f64)
                    } else {
                        (ctx.param_values[first], ctx.param_values[last])
                    };
                    let dist_of = |a: f64, b: f64| (a - prev_mid).max(prev_mid - b).max(0.0);
                    let (a, b) = if ctx.param.wraps
                        && dist_of(a - std::f64::consts::TAU, b - std::f64::consts::TAU)
                            < dist_of(a, b)
                    {
                        (a - std::f64::consts::TAU, b - std::f64::consts::TAU)
                    } else {
                        (a, b)
                    };
                    let dist = dist_of(a, b);
                    if best.is_none_or(|(_, _, bd)| dist < bd) {
                        best = Some((a, b, dist));
                    }
                }
            }
        }
        if let Some((a, b, _)) = best {
            arc = Some((a, b));
        }
        if let Some((a, b)) = arc {
            (lo[i], hi[i]) = (a, b);
            prev_mid = prev_mid.clamp(lo[i], hi[i]);
        }
    }
    let sigma = (TARGET_SIGMA_S / ctx.spec.dt_s).max(1.0);
    let inner = |x: f64, i: usize| {
        let w = hi[i] - lo[i];
        x.clamp(lo[i] + 0.2 * w, hi[i] - 0.2 * w)
    };
    let mut x: Vec<f64> = (0..n).map(|i| 0.5 * (lo[i] + hi[i])).collect();
    for _ in 0..20 {
        x = gaussian_smooth(&x, sigma);
        for (i, v) in x.iter_mut().enumerate() {
            *v = inner(*v, i);
        }
    }
    x
}

/// The successor of `node` for next offset row `kp` under `rule`: among the candidates
/// (`L >= d`) reachable within the velocity limits, the best key. Returns the index into
/// `cands`. `target_q7`: the smooth schedule's q7 at the next point ([`PolicyRule::SmoothQ7`]).
#[allow(clippy::too_many_arguments)]
fn successor(
    ctx: &GridContext,
    kk: usize,
    row: &RowCandidates,
    rule: PolicyRule,
    node: &PlanNode,
    node_rec: &[u16],
    layer_recs: &[u16],
    target_q7: f64,
) -> Option<usize> {
    let rl = ctx.rec_len;
    let spacing = ctx.param_values[1] - ctx.param_values[0];
    let mut best: Option<(usize, PlanRuleKey)> = None;
    let dk = (node.k + ctx.spec.offset_steps as i32).abs_diff(kk as i32) as usize;
    let runs = ctx.window_of(node.j as usize, dk).runs();
    let candidates = runs
        .iter()
        .flat_map(|&(a, b)| row.start[a] as usize..row.start[b] as usize);
    for x in candidates {
        let q = &row.q[x];
        let at = row.at[x] as usize;
        let rec = layer_recs.get(at * rl..(at + 1) * rl).unwrap_or(&[]);
        if !ctx.edge_ok(&node.q, node_rec, q, rec) {
            continue;
        }
        let motion = ctx.motion(&node.q, q);
        let key = match rule {
            PolicyRule::MinMotion => PlanRuleKey(0, motion),
            PolicyRule::MaxL => PlanRuleKey(-i32::from(row.l[x]), motion),
            PolicyRule::SmoothQ7 => {
                let p = ctx.param_of_slot(row.slot[x] as usize);
                let off = ctx.param.diff(target_q7, p) / spacing;
                PlanRuleKey(0, off * off + motion)
            }
        };
        if best.as_ref().is_none_or(|(_, k)| key < *k) {
            best = Some((x, key));
        }
    }
    best.map(|(x, _)| x)
}

/// The forward pass: the policy's nodes from the start, layer by layer. With `sink`, every
/// whole block of finished nodes goes to it as soon as its layers are done, and the plan
/// returned holds no nodes.
pub(super) fn forward(
    ctx: &GridContext,
    mut bw: Backward,
    config: &PlanConfig,
    progress: &mut dyn Progress,
    stats: &mut PlanStats,
    mut sink: Option<&mut super::file::BlockSink>,
) -> Result<Plan, PlanError> {
    let slots = ctx.layer_slots();
    let n = ctx.n_points - 1;
    let o = ctx.spec.offset_steps as i32;
    // The smooth schedule's own start (unpinned), to choose the start node by.
    let prefer_q7 = match config.policy {
        PolicyRule::SmoothQ7 => smooth_q7_target(ctx, &bw, bw.d_max, None).first().copied(),
        _ => None,
    };
    let mut here = bw.store.take(0)?;
    let Some((start_slot, start_l)) = choose_start(ctx, &here, config.start_q.as_ref(), prefer_q7)
    else {
        return Err(PlanError::Internal(
            "no live start node although d_max >= 0".into(),
        ));
    };
    let d = i32::from(start_l);
    if let Some(sink) = sink.as_deref_mut() {
        sink.width = (2 * d + 1) as usize;
    }
    let start_cell = start_slot / B;
    let rl = ctx.rec_len;
    // Collision records of the plan's nodes (`rl` each), for the edges out of them.
    let start_at = here.index(start_cell, start_slot % B);
    // Per plan node of the current layer (from `layer_begin`), and of the next one as it is
    // built: its index in the layer record (its collision record is there).
    let mut node_at: Vec<u32> = vec![start_at as u32];
    let mut next_at: Vec<u32> = Vec::new();
    let mut nodes = vec![PlanNode {
        i: 0,
        k: 0,
        j: (start_cell % ctx.m) as u32,
        branch: (start_slot % B) as u8,
        l: start_l,
        q: *here.get(start_cell, start_slot % B),
    }];
    let mut next = Vec::new();
    // Plan node index per slot of the layer being built.
    let mut index = vec![NO_NODE; slots];
    let mut indexed: Vec<usize> = Vec::new();
    let mut layer_begin = 0usize;
    let mut cands = Candidates::default();
    // The layer's successor choices, `2d + 1` per node (reused from layer to layer).
    let mut choices: Vec<u32> = Vec::new();
    let target = match config.policy {
        PolicyRule::SmoothQ7 => smooth_q7_target(
            ctx,
            &bw,
            start_l,
            Some(ctx.param_values[nodes[0].j as usize]),
        ),
        _ => Vec::new(),
    };
    // The global index of `nodes[0]` (the nodes before it went to the sink).
    let mut base = 0usize;
    progress.start("policy", n as u64);
    for i in 0..n {
        for s in indexed.drain(..) {
            index[s] = NO_NODE;
        }
        let layer_end = base + nodes.len();
        let next_layer = bw.store.take(i + 1)?;
        cands.fill(ctx, &next_layer, start_l);
        let cands = &cands;
        // Choose every successor of this layer in parallel ...
        let node_at_ref = &node_at;
        let (here_rec, there) = (&here.rec, &next_layer.rec);
        // One flat table of choices for the layer (no allocation per node); a node without a
        // successor where it needs one is a bug, reported after the parallel part.
        let width = (2 * d + 1) as usize;
        choices.clear();
        choices.resize((layer_end - layer_begin) * width, NO_NODE);
        let missing = std::sync::atomic::AtomicUsize::new(usize::MAX);
        let t = target.get(i + 1).copied().unwrap_or(0.0);
        choices
            .par_chunks_mut(width)
            .zip(nodes[layer_begin - base..layer_end - base].par_iter())
            .enumerate()
            .for_each(|(xi, (out, node))| {
                let at = node_at_ref[xi] as usize;
                let node_rec = here_rec.get(at * rl..(at + 1) * rl).unwrap_or(&[]);
                for (slot, kp) in out.iter_mut().zip(node.k - d..=node.k + d) {
                    if kp.abs() > o {
                        continue;
                    }
                    let kk = (kp + o) as usize;
                    match successor(
                        ctx,
                        kk,
                        &cands.rows[kk],
                        config.policy,
                        node,
                        node_rec,
                        there,
                        t,
                    ) {
                        Some(x) => *slot = ((kk as u32) << 24) | x as u32,
                        None => {
                            missing.fetch_min(
                                xi * width + (kp - node.k + d) as usize,
                                std::sync::atomic::Ordering::Relaxed,
                            );
                        }
                    }
                }
            });
        let first_missing = missing.into_inner();
        if first_missing != usize::MAX {
            let node = &nodes[layer_begin - base + first_missing / width];
            let kp = node.k - d + (first_missing % width) as i32;
            return Err(PlanError::Internal(format!(
                "node at point {i}, offset {}, {} sample {} has L = {} >= d = {d} \
                     but no successor at offset {kp}",
                node.k, ctx.param.name, node.j, node.l
            )));
        }
        // ... then number the new nodes in a fixed order (deterministic plan files).
        for &x in &choices {
            {
                if x == NO_NODE {
                    next.push(NO_NODE);
                    continue;
                }
                let row = &cands.rows[(x >> 24) as usize];
                let x = (x & 0x00FF_FFFF) as usize;
                let slot = row.slot[x] as usize;
                if index[slot] == NO_NODE {
                    let cell = slot / B;
                    index[slot] = (base + nodes.len()) as u32;
                    indexed.push(slot);
                    nodes.push(PlanNode {
                        i: (i + 1) as u32,
                        k: (cell / ctx.m) as i32 - o,
                        j: (cell % ctx.m) as u32,
                        branch: (slot % B) as u8,
                        l: row.l[x],
                        q: row.q[x],
                    });
                    next_at.push(row.at[x]);
                }
                next.push(index[slot]);
            }
        }
        layer_begin = layer_end;
        // Every node before this layer's successors has its row now: whole blocks of them go.
        if let Some(sink) = sink.as_deref_mut() {
            sink.flush(&mut nodes, &mut next, layer_begin, false)
                .map_err(|e| PlanError::Write(e.to_string()))?;
            base = sink.written;
        }
        // Layer i is done: its record goes (the next one's is kept for the next step).
        here = next_layer;
        std::mem::swap(&mut node_at, &mut next_at);
        next_at.clear();
        progress.advance((i + 1) as u64);
        if progress.cancelled() {
            progress.finish();
            return Err(PlanError::Cancelled);
        }
    }
    progress.finish();
    stats.nodes_kept = (base + nodes.len()) as u64;
    if let Some(sink) = sink {
        sink.flush(&mut nodes, &mut next, usize::MAX, true)
            .map_err(|e| PlanError::Write(e.to_string()))?;
    }
    Ok(Plan {
        head: super::PlanHead {
            robot: ctx.model.spec().clone(),
            grid: ctx.spec.clone(),
            policy: config.policy,
            limits: ctx.limits,
            path: ctx.points.clone(),
            param_values_rad: ctx.param_values.clone(),
            d,
            d_max: i32::from(bw.d_max),
            start: 0,
            collision: config.collision.as_ref().map(super::CollisionSetup::record),
        },
        nodes,
        next,
    })
}
