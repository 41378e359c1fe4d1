//! The backward pass: `L` of every grid node, from the last sampling point to the first.

use std::time::Instant;

use rayon::prelude::*;

use super::grid::{CellClass, GridContext, Layer, B};
use super::{PlanError, PlanStats, Progress};
use crate::ik::{PsiPick, RedundantIk};
use crate::Joints;

/// What the backward pass leaves for the forward pass.
#[derive(Debug)]
pub(super) struct Backward {
    /// Every finished layer: `L` per slot and the live nodes' joints (in memory up to the
    /// budget, the rest in a temporary file).
    pub(super) store: LayerStore,
    /// `L` of offset row 0 of every layer (`m * B` per layer; for the smooth schedule).
    pub(super) row0: Vec<Vec<i8>>,
    /// `max_s L(0, 0, s)`.
    pub(super) d_max: i8,
}

/// One finished layer of the backward pass, as the forward pass needs it: `L` per slot, and
/// the joint vectors (and collision records) of its live nodes (`L >= 0`, the only
/// candidates of any policy) in slot order, with the index of each cell's first one.
#[derive(Debug, Default, Clone, PartialEq)]
pub(super) struct LayerRecord {
    /// `L` per grid slot (`-1` for no node or no guarantee).
    pub(super) l: Vec<i8>,
    /// The live joint vectors in slot order.
    pub(super) q: Vec<Joints>,
    /// The live nodes' collision records (`rec_len` each, same order; empty without
    /// collision checking).
    pub(super) rec: Vec<u16>,
    /// Per cell, the index in `q` of its first live node.
    cell_start: Vec<u32>,
}

impl LayerRecord {
    fn new(layer: &Layer, l: Vec<i8>, cells: usize, rec_len: usize) -> Self {
        let live = l.iter().filter(|&&v| v >= 0).count();
        let mut q = Vec::with_capacity(live);
        let mut rec = Vec::with_capacity(live * rec_len);
        let mut cell_start = Vec::with_capacity(cells);
        for cell in 0..cells {
            cell_start.push(q.len() as u32);
            let mut mask = layer.mask[cell];
            while mask != 0 {
                let b = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let slot = cell * B + b;
                if l[slot] >= 0 {
                    q.push(layer.q[slot]);
                    rec.extend_from_slice(&layer.rec[slot * rec_len..(slot + 1) * rec_len]);
                }
            }
        }
        Self {
            l,
            q,
            rec,
            cell_start,
        }
    }

    /// Heap bytes held.
    fn bytes(&self) -> usize {
        self.l.len()
            + self.q.len() * std::mem::size_of::<Joints>()
            + 2 * self.rec.len()
            + 4 * self.cell_start.len()
    }

    /// Index in [`LayerRecord::q`] of the first live node of `cell`.
    #[inline]
    pub(super) fn cell_start(&self, cell: usize) -> usize {
        self.cell_start[cell] as usize
    }

    /// The index in [`LayerRecord::q`] of slot `(cell, b)`, which must be live.
    #[inline]
    pub(super) fn index(&self, cell: usize, b: usize) -> usize {
        let before = self.l[cell * B..cell * B + b]
            .iter()
            .filter(|&&v| v >= 0)
            .count();
        self.cell_start(cell) + before
    }

    /// The joint vector of slot `(cell, b)`, which must be live.
    #[inline]
    pub(super) fn get(&self, cell: usize, b: usize) -> &Joints {
        &self.q[self.index(cell, b)]
    }

    /// The record as bytes (native byte order: read back by the same process).
    fn write(&self, w: &mut impl std::io::Write) -> std::io::Result<()> {
        let mut buf = Vec::with_capacity(self.bytes());
        buf.extend(self.l.iter().map(|&v| v as u8));
        for q in &self.q {
            for v in q {
                buf.extend_from_slice(&v.to_ne_bytes());
            }
        }
        for v in &self.rec {
            buf.extend_from_slice(&v.to_ne_bytes());
        }
        for v in &self.cell_start {
            buf.extend_from_slice(&v.to_ne_bytes());
        }
        w.write_all(&buf)
    }

    fn read(bytes: &[u8], sizes: [usize; 4]) -> Self {
        let [nl, nq, nrec, ncells] = sizes;
        let (l, rest) = bytes.split_at(nl);
        let (qb, rest) = rest.split_at(nq * 56);
        let (rb, cb) = rest.split_at(nrec * 2);
        let f = |c: &[u8]| f64::from_ne_bytes(c.try_into().unwrap_or([0; 8]));
        Self {
            l: l.iter().map(|&v| v as i8).collect(),
            q: qb
                .chunks_exact(56)
                .map(|c| std::array::from_fn(|k| f(&c[8 * k..8 * k + 8])))
                .collect(),
            rec: rb
                .chunks_exact(2)
                .map(|c| u16::from_ne_bytes([c[0], c[1]]))
                .collect(),
            cell_start: cb
                .chunks_exact(4)
                .map(|c| u32::from_ne_bytes([c[0], c[1], c[2], c[3]]))
                .take(ncells)
                .collect(),
        }
    }

    fn sizes(&self) -> [usize; 4] {
        [
            self.l.len(),
            self.q.len(),
            self.rec.len(),
            self.cell_start.len(),
        ]
    }
}

/// Where a layer is.
#[derive(Debug)]
enum Stored {
    /// Not stored (not yet, or already taken).
    None,
    Memory(LayerRecord),
    /// In the spill file at this offset, with its vectors' lengths.
    File(u64, [usize; 4]),
}

/// The finished layers of the backward pass: in memory up to `budget` bytes, the rest in an
/// anonymous temporary file. The backward pass adds layers from the last to the first and the
/// forward pass takes them from the first to the last, so the layers written out are those
/// added first (needed last); what is read back is bit for bit what was written, so the plan
/// does not depend on the budget.
#[derive(Debug)]
pub(super) struct LayerStore {
    layers: Vec<Stored>,
    file: Option<std::fs::File>,
    file_len: u64,
    in_memory: usize,
    budget: usize,
    /// The highest layer that may still be in memory (everything above it is in the file).
    top: usize,
    /// Bytes written to the file.
    pub(super) spilled_bytes: u64,
}

fn spill_error(e: std::io::Error) -> PlanError {
    PlanError::Spill(e.to_string())
}

impl LayerStore {
    pub(super) fn new(n_layers: usize, budget: usize) -> Self {
        Self {
            layers: (0..n_layers).map(|_| Stored::None).collect(),
            file: None,
            file_len: 0,
            in_memory: 0,
            budget,
            top: n_layers.saturating_sub(1),
            spilled_bytes: 0,
        }
    }

    /// Stores layer `i`, then writes the highest layers in memory (other than `i`) to the file
    /// while the memory in use is over the budget.
    pub(super) fn push(&mut self, i: usize, record: LayerRecord) -> Result<(), PlanError> {
        self.in_memory += record.bytes();
        self.layers[i] = Stored::Memory(record);
        while self.in_memory > self.budget && self.top > i {
            let t = self.top;
            self.top -= 1;
            let Stored::Memory(r) = std::mem::replace(&mut self.layers[t], Stored::None) else {
                continue;
            };
            self.in_memory -= r.bytes();
            let file = match &mut self.file {
                Some(f) => f,
                None => self.file.insert(tempfile::tempfile().map_err(spill_error)?),
            };
            let mut w = std::io::BufWriter::new(&mut *file);
            r.write(&mut w).map_err(spill_error)?;
            std::io::Write::flush(&mut w).map_err(spill_error)?;
            drop(w);
            let len = r.bytes() as u64;
            self.layers[t] = Stored::File(self.file_len, r.sizes());
            self.file_len += len;
            self.spilled_bytes += len;
        }
        Ok(())
    }

    /// Takes layer `i` out of the store (reading it back from the file if it was written
    /// out).
    pub(super) fn take(&mut self, i: usize) -> Result<LayerRecord, PlanError> {
        match std::mem::replace(&mut self.layers[i], Stored::None) {
            Stored::None => Err(PlanError::Internal(format!(
                "layer {i} taken twice or never stored"
            ))),
            Stored::Memory(r) => {
                self.in_memory -= r.bytes();
                Ok(r)
            }
            Stored::File(at, sizes) => {
                use std::io::{Read, Seek, SeekFrom};
                let [nl, nq, nrec, ncells] = sizes;
                let len = nl + 56 * nq + 2 * nrec + 4 * ncells;
                let file = self
                    .file
                    .as_mut()
                    .ok_or_else(|| PlanError::Internal("spill file missing".into()))?;
                file.seek(SeekFrom::Start(at)).map_err(spill_error)?;
                let mut bytes = vec![0u8; len];
                file.read_exact(&mut bytes).map_err(spill_error)?;
                Ok(LayerRecord::read(&bytes, sizes))
            }
        }
    }
}

/// `L` of the next layer's slots, and per cell the largest `L` of its branches (`-1`: none
/// live), which lets a successor scan skip a cell none of whose branches can raise its best.
#[derive(Clone, Copy)]
struct NextL<'a> {
    l: &'a [i8],
    cell_best: &'a [i8],
}

/// The largest `L` per cell of a layer's slots `l`.
fn cell_best_of(l: &[i8]) -> Vec<i8> {
    l.chunks(B)
        .map(|c| c.iter().copied().max().unwrap_or(-1))
        .collect()
}

/// What narrows a node's successor scan without changing its result: its psi window
/// ([`GridContext::node_window`]) and the other branches a successor within the velocity
/// steps can be on ([`GridContext::successor_branches`]).
struct NodeScan {
    pick: Option<PsiPick>,
    other_branches: u8,
    /// Successors tested against the velocity limits (the DP's work; [`PlanStats`]).
    tested: std::cell::Cell<u64>,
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
    scan: &NodeScan,
    own: usize,
    kk: usize,
    kp: usize,
    j: usize,
    next: &Layer,
    l_next: &NextL,
    cap: i8,
) -> i8 {
    let NextL {
        l: l_next,
        cell_best,
    } = *l_next;
    let mut best = -1i8;
    // Nearest `j` first: the result does not depend on the order (the largest `L` among the
    // good successors, capped), but the scan stops at the cap sooner. For psi the window is
    // the node's own (every successor within the velocity limits lies inside it).
    let dk = kp.abs_diff(kk);
    let window = ctx.window_near_width(j, ctx.node_window(dk, scan.pick.as_ref()));
    for jp in window.clone() {
        let cell = kp * ctx.m + jp;
        if next.mask[cell] & (1 << own) == 0 {
            continue;
        }
        let slot = cell * B + own;
        let lp = l_next[slot];
        if lp <= best {
            continue;
        }
        scan.tested.set(scan.tested.get() + 1);
        if ctx.edge_ok(q, rq, &next.q[slot], ctx.rec(&next.rec, slot)) {
            best = lp;
            if best >= cap {
                return cap;
            }
        }
    }
    if scan.other_branches == 0 {
        return best;
    }
    for jp in window {
        let cell = kp * ctx.m + jp;
        // No branch of this cell can raise `best`.
        if cell_best[cell] <= best {
            continue;
        }
        let mut mask = next.mask[cell] & scan.other_branches;
        while mask != 0 {
            let b = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let slot = cell * B + b;
            let lp = l_next[slot];
            if lp <= best {
                continue;
            }
            scan.tested.set(scan.tested.get() + 1);
            if ctx.edge_ok(q, rq, &next.q[slot], ctx.rec(&next.rec, slot)) {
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
    scan: &NodeScan,
    own: usize,
    kk: usize,
    j: usize,
    next: &Layer,
    l_next: &NextL,
) -> i8 {
    let b0 = best_successor(ctx, q, rq, scan, own, kk, kk, j, next, l_next, ctx.d_sat);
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
                scan,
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
                scan,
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
/// `budget`: bytes of finished layers kept in memory (the rest goes to a temporary file).
pub(super) fn backward(
    ctx: &GridContext,
    progress: &mut dyn Progress,
    stats: &mut PlanStats,
    strict: bool,
    budget: usize,
) -> Result<Backward, PlanError> {
    let slots = ctx.layer_slots();
    let n = ctx.n_points - 1;
    let cells = ctx.n_offsets * ctx.m;
    let mut store = LayerStore::new(ctx.n_points, budget);
    let row_range = |kk: usize| kk * ctx.m * B..(kk + 1) * ctx.m * B;
    let kk0 = ctx.spec.offset_steps;
    let mut row0: Vec<Vec<i8>> = vec![Vec::new(); ctx.n_points];
    let mut nodes_live = 0u64;
    let mut l_next = vec![-1i8; slots];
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
                l_next[cell * B + b] = ctx.d_sat;
            }
        }
    }
    nodes_live += l_next.iter().filter(|&&v| v >= 0).count() as u64;
    row0[n] = l_next[row_range(kk0)].to_vec();
    store.push(
        n,
        LayerRecord::new(&next, l_next.clone(), cells, ctx.rec_len),
    )?;
    progress.advance(1);

    // `L` of the layer in `next` whose record is still to be built: it is built while the
    // IK of the following layer runs (the record only reads `next`, the IK only writes `cur`).
    let mut pending: Option<Vec<i8>> = None;
    for i in (0..n).rev() {
        let next_ref = &next;
        let pending_l = pending.take();
        let ((classes, ik_s), built) = rayon::join(
            || {
                let t = Instant::now();
                // A numeric IK continues the next point's nodes (closed forms ignore them).
                let classes = cur.eval_from(ctx, i, Some(next_ref));
                (classes, t.elapsed().as_secs_f64())
            },
            || {
                pending_l.map(|l| {
                    let t = Instant::now();
                    let r = LayerRecord::new(next_ref, l, cells, ctx.rec_len);
                    (r, t.elapsed().as_secs_f64())
                })
            },
        );
        ik_time += ik_s;
        if let Some((record, s)) = built {
            let t = Instant::now();
            store.push(i + 1, record)?;
            store_time += s + t.elapsed().as_secs_f64();
        }
        if let Some(e) = no_node(ctx, i, &classes).filter(|_| strict) {
            progress.finish();
            return Err(first_failure(ctx, i, e));
        }
        stats.nodes_built += cur.count();
        let t_dp = Instant::now();
        let mut l_cur = vec![-1i8; slots];
        let cell_best = cell_best_of(&l_next);
        let l_next_ref = &NextL {
            l: &l_next,
            cell_best: &cell_best,
        };
        let (cur_ref, next_ref) = (&cur, &next);
        let dirs = ctx.shoulder_wrist_dirs(i);
        let tested: u64 = l_cur
            .par_chunks_mut(B)
            .enumerate()
            .map(|(cell, out)| {
                let mut mask = cur_ref.mask[cell];
                let (kk, j) = (cell / ctx.m, cell % ctx.m);
                if mask == 0 {
                    return 0;
                }
                let mut tested = 0;
                // The branches of a cell share their shoulder's turn.
                let first = cell * B + mask.trailing_zeros() as usize;
                let turn = ctx.shoulder_pick(&dirs, kk, &cur_ref.q[first]);
                while mask != 0 {
                    let b = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    let slot = cell * B + b;
                    let rq = ctx.rec(&cur_ref.rec, slot);
                    let q = &cur_ref.q[slot];
                    let scan = NodeScan {
                        pick: turn,
                        other_branches: ctx.successor_branches(q, b) & !(1u8 << b),
                        tested: std::cell::Cell::new(0),
                    };
                    out[b] = node_l(ctx, q, rq, &scan, b, kk, j, next_ref, l_next_ref);
                    tested += scan.tested.get();
                }
                tested
            })
            .sum();
        stats.edges_tested += tested;
        dp_time += t_dp.elapsed().as_secs_f64();
        nodes_live += l_cur.iter().filter(|&&v| v >= 0).count() as u64;
        row0[i] = l_cur[row_range(kk0)].to_vec();
        pending = Some(l_cur.clone());
        l_next = l_cur;
        std::mem::swap(&mut cur, &mut next);
        progress.advance((n - i + 1) as u64);
        if progress.cancelled() {
            progress.finish();
            return Err(PlanError::Cancelled);
        }
    }
    progress.finish();
    // After the last swap, `next` holds layer 0.
    if let Some(l) = pending.take() {
        let t = Instant::now();
        store.push(0, LayerRecord::new(&next, l, cells, ctx.rec_len))?;
        store_time += t.elapsed().as_secs_f64();
    }
    let layer0 = next;
    let d_max = row0[0].iter().copied().max().unwrap_or(-1);
    stats.ik_calls = stats.grid_cells;
    stats.ik_s = ik_time;
    stats.dp_s = dp_time;
    stats.store_s = store_time;
    stats.nodes_live = nodes_live;
    stats.spilled_bytes = store.spilled_bytes;
    if d_max < 0 && strict {
        return Err(diagnose_no_plan(ctx, &layer0));
    }
    Ok(Backward { store, row0, d_max })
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
            let (mask, _) = ctx.eval_cell(
                i + 1,
                kk0,
                jp,
                &mut q,
                &mut rec,
                &mut (0, 0),
                &[],
                true,
                None,
            );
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
