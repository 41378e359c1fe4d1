//! The backward pass: `L` of every grid node, from the last sampling point to the first.

use std::time::Instant;

use rayon::prelude::*;

use super::grid::{CellClass, GridContext, Layer, B};
use super::{PlanError, PlanStats, Progress};
use crate::ik::RedundantIk;
use crate::Joints;

/// What the backward pass leaves for the forward pass.
#[derive(Debug)]
pub(super) struct Backward {
    /// `L` per grid slot, one vector per layer (`-1` for no node or no guarantee); the
    /// forward pass frees each layer once it is done with it.
    pub(super) l: Vec<Vec<i8>>,
    /// The joint vectors of the live nodes (`L >= 0`), which are the only candidates of
    /// any policy.
    pub(super) live: LiveStore,
    /// `max_s L(0, 0, s)`.
    pub(super) d_max: i8,
}

/// Joint vectors of the live nodes, compact: per layer, in slot order, with the index of each
/// cell's first live node.
#[derive(Debug, Default)]
pub(super) struct LiveStore {
    /// Per layer, the live joint vectors in slot order (one allocation per layer, sized
    /// exactly: no reallocation copies of the whole store).
    pub(super) q: Vec<Vec<Joints>>,
    /// Per layer, the live nodes' collision records (`rec_len` each, same order; empty
    /// without collision checking).
    pub(super) rec: Vec<Vec<u16>>,
    rec_len: usize,
    /// Per layer and cell (`n_points * cells` entries), the index in the layer's `q` of the
    /// cell's first live node.
    cell_start: Vec<u32>,
    cells: usize,
}

impl LiveStore {
    fn new(ctx: &GridContext) -> Self {
        let cells = ctx.n_offsets * ctx.m;
        Self {
            q: vec![Vec::new(); ctx.n_points],
            rec: vec![Vec::new(); ctx.n_points],
            rec_len: ctx.rec_len,
            cell_start: vec![0; ctx.n_points * cells],
            cells,
        }
    }

    /// Appends the live nodes of layer `i` (layers are added from the last to the first, so
    /// the store keeps its own per-layer base offsets).
    fn push_layer(&mut self, i: usize, layer: &Layer, l: &[i8]) {
        let base = i * self.cells;
        let live = l.iter().filter(|&&v| v >= 0).count();
        let rl = self.rec_len;
        let mut q = Vec::with_capacity(live);
        let mut rec = Vec::with_capacity(live * rl);
        for cell in 0..self.cells {
            self.cell_start[base + cell] = q.len() as u32;
            let mut mask = layer.mask[cell];
            while mask != 0 {
                let b = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let slot = cell * B + b;
                if l[slot] >= 0 {
                    q.push(layer.q[slot]);
                    rec.extend_from_slice(&layer.rec[slot * rl..(slot + 1) * rl]);
                }
            }
        }
        self.q[i] = q;
        self.rec[i] = rec;
    }

    /// Index in [`LiveStore::layer_q`] of the first live node of `cell` in layer `i`.
    #[inline]
    pub(super) fn cell_start(&self, i: usize, cell: usize) -> usize {
        self.cell_start[i * self.cells + cell] as usize
    }

    /// The live joint vectors of layer `i`.
    pub(super) fn layer_q(&self, i: usize) -> &[Joints] {
        &self.q[i]
    }

    /// The index in the layer's store of slot `(cell, b)` of layer `i`, which must be live;
    /// `l_layer` is the layer's `L` row.
    #[inline]
    pub(super) fn index(&self, i: usize, cell: usize, b: usize, l_layer: &[i8]) -> usize {
        let start = self.cell_start[i * self.cells + cell] as usize;
        let before = l_layer[cell * B..cell * B + b]
            .iter()
            .filter(|&&v| v >= 0)
            .count();
        start + before
    }

    /// The joint vector of slot `(cell, b)` of layer `i`, which must be live; `l_layer` is
    /// the layer's `L` row.
    #[inline]
    pub(super) fn get(&self, i: usize, cell: usize, b: usize, l_layer: &[i8]) -> &Joints {
        &self.q[i][self.index(i, cell, b, l_layer)]
    }
}

/// `min(cap, max L')` over the velocity-feasible successors of `q` (at offset row `kk`, cell
/// `j`, branch `own`) among the nodes of offset row `kp` of the next layer; `-1` if there is
/// none. Successors on the node's own branch are tried first (a branch change moves some joint
/// by far more than a step except next to a singular set), and the scan stops as soon as a
/// successor reaches `cap`: the caller only uses the value through a minimum with it, so the
/// order changes nothing but the time.
#[inline]
#[allow(clippy::too_many_arguments)]
fn best_successor(
    ctx: &GridContext,
    q: &Joints,
    rq: &[u16],
    own: usize,
    kk: usize,
    kp: usize,
    j: usize,
    next: &Layer,
    l_next: &[i8],
    cap: i8,
) -> i8 {
    let mut best = -1i8;
    let window = ctx.window_of(j, kp.abs_diff(kk));
    for jp in window {
        let cell = kp * ctx.m + jp;
        if next.mask[cell] & (1 << own) == 0 {
            continue;
        }
        let slot = cell * B + own;
        let lp = l_next[slot];
        if lp > best && ctx.edge_ok(q, rq, &next.q[slot], ctx.rec(&next.rec, slot)) {
            best = lp;
            if best >= cap {
                return cap;
            }
        }
    }
    for jp in window {
        let cell = kp * ctx.m + jp;
        let mut mask = next.mask[cell] & !(1u8 << own);
        while mask != 0 {
            let b = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let slot = cell * B + b;
            let lp = l_next[slot];
            if lp > best && ctx.edge_ok(q, rq, &next.q[slot], ctx.rec(&next.rec, slot)) {
                best = lp;
                if best >= cap {
                    return cap;
                }
            }
        }
    }
    best
}

/// `L` of a node with joints `q` at offset row `kk`, q7 sample `j` (DESIGN.md section 4):
/// `-1` if no live successor at the same offset, else the largest `t <= D` with
/// `min over k' in [k - t, k + t] of B(k') >= t`, scanning `t` upwards.
#[allow(clippy::too_many_arguments)]
fn node_l(
    ctx: &GridContext,
    q: &Joints,
    rq: &[u16],
    own: usize,
    kk: usize,
    j: usize,
    next: &Layer,
    l_next: &[i8],
) -> i8 {
    let b0 = best_successor(ctx, q, rq, own, kk, kk, j, next, l_next, ctx.d_sat);
    if b0 < 0 {
        return -1;
    }
    let mut run_min = b0;
    let mut t: i8 = 0;
    while t < ctx.d_sat {
        let tn = t + 1;
        let step = tn as usize;
        if kk >= step {
            run_min = run_min.min(best_successor(
                ctx,
                q,
                rq,
                own,
                kk,
                kk - step,
                j,
                next,
                l_next,
                run_min,
            ));
            if run_min < tn {
                return t;
            }
        }
        if kk + step < ctx.n_offsets {
            run_min = run_min.min(best_successor(
                ctx,
                q,
                rq,
                own,
                kk,
                kk + step,
                j,
                next,
                l_next,
                run_min,
            ));
        }
        if run_min < tn {
            return t;
        }
        t = tn;
    }
    t
}

fn hint(reason: super::NoNodeReason) -> &'static str {
    use super::NoNodeReason::*;
    match reason {
        NoIk => "a smaller offset range (--offset-range), or a path closer to the robot",
        OutsideLimits => {
            "a smaller offset range (--offset-range), --no-braking-margins, or a path further from the joint limits"
        }
        NearSingular => "a lower --singularity-threshold (0 disables the filter), or a path away from singular configurations",
        OtherBranch => "--branches all, or another --branch",
        Collision => {
            "a smaller --clearance, moving the path or the objects apart, or a smaller offset range; `flexpath map --scene FILE` shows where collisions remove nodes"
        }
    }
}

/// For a row of cells removed by collision: the solution closest to free and what blocks it.
fn collision_detail(ctx: &GridContext, i: usize, kk: usize) -> String {
    let Some(checker) = &ctx.checker else {
        return String::new();
    };
    let pose = ctx.points[i].adjusted(ctx.offsets_m[kk]);
    let mut best: Option<(f64, f64, String, Vec<crate::collision::Contact>)> = None;
    for &q7 in &ctx.param_values {
        for s in &ctx.ik.solve_unchecked(&pose, q7, 0.0) {
            if !ctx.limits.contains(&s.q) {
                continue;
            }
            let t = ctx.spec.singularity_threshold;
            if t > 0.0 && s.factors.min() < t {
                continue;
            }
            let contacts = checker.contacts(&s.q);
            let Some(worst) = contacts.first() else {
                continue;
            };
            let short = worst.keep_m - worst.distance_m;
            if best.as_ref().is_none_or(|b| short < b.0) {
                best = Some((short, q7, s.branch.label().to_string(), contacts));
            }
        }
    }
    match best {
        None => String::new(),
        Some((_, q7, branch, contacts)) => {
            let list: Vec<String> = contacts
                .iter()
                .take(3)
                .map(|c| {
                    format!(
                        "{} at {:.4} m (must keep {:.3} m)",
                        c.what, c.distance_m, c.keep_m
                    )
                })
                .collect();
            format!(
                "\n  Closest to free: {} = {q7:.4} rad, branch {branch}: {}",
                ctx.param.name,
                list.join("; ")
            )
        }
    }
}

fn no_node(ctx: &GridContext, i: usize, classes: &[CellClass]) -> Option<PlanError> {
    classes.iter().enumerate().find_map(|(kk, c)| {
        c.reason().map(|reason| PlanError::NoNode {
            i,
            t_s: ctx.points[i].t_s,
            k: ctx.k_of(kk),
            offset_mm: ctx.offsets_m[kk] * 1e3,
            reason,
            detail: if reason == super::NoNodeReason::Collision {
                collision_detail(ctx, i, kk)
            } else {
                String::new()
            },
            hint: hint(reason),
        })
    })
}

/// The backward pass. With `strict`, a sampling point without nodes at some offset, or
/// `d_max = -1`, is an error (planning); without, the table is returned anyway (maps).
pub(super) fn backward(
    ctx: &GridContext,
    progress: &mut dyn Progress,
    stats: &mut PlanStats,
    strict: bool,
) -> Result<Backward, PlanError> {
    let slots = ctx.layer_slots();
    let n = ctx.n_points - 1;
    let mut l: Vec<Vec<i8>> = vec![Vec::new(); ctx.n_points];
    l[n] = vec![-1i8; slots];
    let mut next = Layer::new(ctx);
    let mut cur = Layer::new(ctx);
    let mut ik_time = 0.0;
    let mut dp_time = 0.0;
    let mut store_time = 0.0;
    progress.start("IK grid and dynamic program", ctx.n_points as u64);

    let t = Instant::now();
    let classes = next.eval(ctx, n);
    ik_time += t.elapsed().as_secs_f64();
    if let Some(e) = no_node(ctx, n, &classes).filter(|_| strict) {
        progress.finish();
        return Err(first_failure(ctx, n, e));
    }
    stats.nodes_built += next.count();
    for (cell, &mask) in next.mask.iter().enumerate() {
        for b in 0..B {
            if mask & (1 << b) != 0 {
                l[n][cell * B + b] = ctx.d_sat;
            }
        }
    }
    let mut live = LiveStore::new(ctx);
    live.push_layer(n, &next, &l[n]);
    progress.advance(1);

    for i in (0..n).rev() {
        let t = Instant::now();
        let classes = cur.eval(ctx, i);
        ik_time += t.elapsed().as_secs_f64();
        if let Some(e) = no_node(ctx, i, &classes).filter(|_| strict) {
            progress.finish();
            return Err(first_failure(ctx, i, e));
        }
        stats.nodes_built += cur.count();
        let t_dp = Instant::now();
        let mut l_cur = vec![-1i8; slots];
        let l_next = &l[i + 1];
        let (cur_ref, next_ref) = (&cur, &next);
        l_cur.par_chunks_mut(B).enumerate().for_each(|(cell, out)| {
            let mut mask = cur_ref.mask[cell];
            let (kk, j) = (cell / ctx.m, cell % ctx.m);
            while mask != 0 {
                let b = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let slot = cell * B + b;
                let rq = ctx.rec(&cur_ref.rec, slot);
                out[b] = node_l(ctx, &cur_ref.q[slot], rq, b, kk, j, next_ref, l_next);
            }
        });
        dp_time += t_dp.elapsed().as_secs_f64();
        let t_store = Instant::now();
        live.push_layer(i, &cur, &l_cur);
        l[i] = l_cur;
        store_time += t_store.elapsed().as_secs_f64();
        std::mem::swap(&mut cur, &mut next);
        progress.advance((n - i + 1) as u64);
        if progress.cancelled() {
            progress.finish();
            return Err(PlanError::Cancelled);
        }
    }
    progress.finish();
    // After the last swap, `next` holds layer 0.
    let layer0 = next;
    let kk0 = ctx.spec.offset_steps;
    let row = kk0 * ctx.m * B..(kk0 + 1) * ctx.m * B;
    let d_max = l[0][row].iter().copied().max().unwrap_or(-1);
    stats.ik_calls = stats.grid_cells;
    stats.ik_s = ik_time;
    stats.dp_s = dp_time;
    stats.store_s = store_time;
    stats.nodes_live = l.iter().flatten().filter(|&&v| v >= 0).count() as u64;
    if d_max < 0 && strict {
        return Err(diagnose_no_plan(ctx, &layer0));
    }
    Ok(Backward { l, live, d_max })
}

/// The first failing sampling point: after a failure at `i`, earlier points are checked too
/// (cheaply, classes only), so the error names the earliest one.
fn first_failure(ctx: &GridContext, i: usize, mut err: PlanError) -> PlanError {
    let mut layer = Layer::new(ctx);
    for earlier in (0..i).rev() {
        let classes = layer.eval(ctx, earlier);
        if let Some(e) = no_node(ctx, earlier, &classes) {
            err = e;
        }
    }
    err
}

/// `d_max = -1`: follow offset 0 forward from the start nodes and name the first point
/// whose reachable nodes have no velocity-feasible successor.
fn diagnose_no_plan(ctx: &GridContext, layer0: &Layer) -> PlanError {
    let kk0 = ctx.spec.offset_steps;
    let m = ctx.m;
    let rl = ctx.rec_len;
    // reach[j]: joint vectors (and collision records) reachable at q7 sample j.
    let mut reach: Vec<Vec<(Joints, Vec<u16>)>> = vec![Vec::new(); m];
    for j in 0..m {
        let cell = kk0 * m + j;
        for b in 0..B {
            if layer0.mask[cell] & (1 << b) != 0 {
                let slot = cell * B + b;
                reach[j].push((layer0.q[slot], ctx.rec(&layer0.rec, slot).to_vec()));
            }
        }
    }
    let mut q = [[0.0; 7]; B];
    let mut rec = vec![0u16; B * rl];
    for i in 0..ctx.n_points - 1 {
        let mut next: Vec<Vec<(Joints, Vec<u16>)>> = vec![Vec::new(); m];
        let mut nodes_next = 0;
        let mut rejected = 0;
        for jp in 0..m {
            let (mask, _) = ctx.eval_cell(i + 1, kk0, jp, &mut q, &mut rec, &mut (0, 0));
            for b in 0..B {
                if mask & (1 << b) == 0 {
                    continue;
                }
                nodes_next += 1;
                let cand = q[b];
                let rc = &rec[b * rl..(b + 1) * rl];
                let mut ok = false;
                for j in ctx.window_of(jp, 0) {
                    for (r, rr) in &reach[j] {
                        if ctx.edge_in_limits(r, &cand) {
                            if ctx.edge_ok(r, rr, &cand, rc) {
                                ok = true;
                            } else {
                                rejected += 1;
                            }
                        }
                    }
                }
                if ok {
                    next[jp].push((cand, rc.to_vec()));
                }
            }
        }
        if next.iter().all(Vec::is_empty) {
            return PlanError::NoPlan {
                i,
                t_s: ctx.points[i].t_s,
                nodes_here: reach.iter().map(Vec::len).sum(),
                nodes_next,
                collision: if rejected > 0 {
                    format!(
                        "\n  {rejected} edge(s) within the velocity limits were rejected because they \
                         could not be certified collision-free (try a smaller --clearance or --tube, \
                         or move the objects)."
                    )
                } else {
                    String::new()
                },
            };
        }
        reach = next;
    }
    // Unreachable in theory (a constant-offset path to the end means L >= 0 at the start).
    PlanError::NoPlan {
        i: ctx.n_points - 2,
        t_s: ctx.points[ctx.n_points - 2].t_s,
        nodes_here: 0,
        nodes_next: 0,
        collision: String::new(),
    }
}
