//! The IK grid: which node exists where, evaluated one layer (sampling point) at a time.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Instant;

use rayon::prelude::*;

use super::{Branches, EnforcedLimits, GridSpec, NoNodeReason, PlanError};
use crate::collision::Checker;
use crate::ik::{ArmIk, Parameter, PsiPick, PsiStep, RedundantIk, ShoulderTurn};
use crate::path::{Path, PathPoint};
use crate::robot::RobotModel;
use crate::Joints;

/// Branch slots per (offset, parameter) cell.
pub(super) const B: usize = 8;

/// Everything the passes share: the solver, the resampled path, grid values and limits.
#[derive(Debug)]
pub(super) struct GridContext {
    pub(super) model: RobotModel,
    pub(super) ik: ArmIk,
    /// The redundancy parameter (q7 or psi).
    pub(super) param: Parameter,
    pub(super) spec: GridSpec,
    pub(super) points: Vec<PathPoint>,
    pub(super) offsets_m: Vec<f64>,
    pub(super) param_values: Vec<f64>,
    pub(super) limits: EnforcedLimits,
    /// Largest joint change per sampling step, `qd_max * dt`.
    pub(super) step_max: Joints,
    /// Weights of the motion cost, `1 / (qd_max dt)^2`.
    pub(super) motion_weight: Joints,
    /// Parameter window half-width in samples: how far the parameter can move in one step,
    /// per offset-row difference `|k' - k|` of the edge (`0..=2o`; all equal for q7).
    pub(super) windows: Vec<usize>,
    /// For psi (the SRS arms), per offset-row difference: the bound that narrows
    /// [`GridContext::windows`] per node from its shoulder's joints ([`PsiStep`]); empty
    /// for the other parameters.
    psi_steps: Vec<PsiStep>,
    /// One over the parameter's sample spacing.
    inv_spacing: f64,
    pub(super) n_points: usize,
    pub(super) n_offsets: usize,
    pub(super) m: usize,
    /// `D = 2o`.
    pub(super) d_sat: i8,
    /// Collision checking, if the plan has any.
    pub(super) checker: Option<Checker>,
    /// Entries of a node's collision record (0 without collision checking).
    pub(super) rec_len: usize,
    /// What collision checking cost: nanoseconds in node records, edges certified by the
    /// quick test, edges that needed the full test and nanoseconds in those.
    pub(super) cost: CollisionCost,
}

/// Counters of collision checking, shared by the threads.
#[derive(Debug, Default)]
pub(super) struct CollisionCost {
    pub(super) record_ns: AtomicU64,
    pub(super) records: AtomicU64,
    pub(super) edges_full: AtomicU64,
    pub(super) edge_full_ns: AtomicU64,
}

/// How many parameter samples an edge may move: the whole samples within one step of
/// `step` (a wrapping parameter at most half way round).
pub(super) fn param_window(step: f64, spacing: f64, wraps: bool, m: usize) -> usize {
    let w = ((step / spacing) * (1.0 + 1e-12)).floor() as usize;
    if wraps {
        w.min((m - 1) / 2)
    } else {
        w
    }
}

impl GridContext {
    pub(super) fn new(
        model: &RobotModel,
        path: &Path,
        spec: &GridSpec,
        checker: Option<Checker>,
    ) -> Result<Self, PlanError> {
        let ik = ArmIk::new(model)?.with_near_singular_threshold(spec.singularity_threshold);
        let param = ik.parameter();
        let limits = EnforcedLimits::new(model, spec);
        let dt = spec.dt_s;
        let step_max: Joints = std::array::from_fn(|c| limits.qd_max_rad_s[c] * dt);
        let param_values = param.samples(spec.param_samples);
        let spacing = param_values[1] - param_values[0];
        for (i, p) in path.points().iter().enumerate() {
            for y in [spec.offset_min_m, spec.offset_max_m] {
                crate::pose::check_pose(&p.adjusted(y), "path pose").map_err(|e| {
                    PlanError::InvalidSpec {
                        field: "path",
                        reason: format!("sampling point {i}: {e}"),
                    }
                })?;
            }
            if !(p.normal.iter().all(|v| v.is_finite()) && (p.normal.norm() - 1.0).abs() < 1e-9) {
                return Err(PlanError::InvalidSpec {
                    field: "path",
                    reason: format!("sampling point {i}: the normal is not a unit vector"),
                });
            }
        }
        let mut psi_steps = Vec::new();
        let param_steps = match &ik {
            // q7 is joint 7: it moves at most its own velocity step.
            ArmIk::Franka(_) => vec![step_max[6]; 2 * spec.offset_steps + 1],
            ArmIk::Srs(srs) => {
                let (steps, frame) = srs_param_steps(srs, path, spec, &step_max);
                let h = [step_max[0], step_max[1], step_max[2]];
                psi_steps = steps
                    .iter()
                    .zip(&frame)
                    .map(|(&w, &e)| PsiStep::new(h, e, w))
                    .collect();
                steps
            }
            // A locked joint likewise.
            ArmIk::Locked(ik) => vec![step_max[ik.locked_joint()]; 2 * spec.offset_steps + 1],
            ArmIk::Numeric(ik) => vec![step_max[ik.locked_joint()]; 2 * spec.offset_steps + 1],
        };
        let windows: Vec<usize> = param_steps
            .iter()
            .map(|step| param_window(*step, spacing, param.wraps, param_values.len()))
            .collect();
        let o = spec.offset_steps;
        if 2 * o > i8::MAX as usize {
            return Err(PlanError::InvalidSpec {
                field: "offset_steps",
                reason: format!("{o} is too large (at most 63)"),
            });
        }
        Ok(Self {
            model: model.clone(),
            ik,
            param,
            spec: spec.clone(),
            points: path.points().to_vec(),
            offsets_m: spec.offsets_m(),
            windows,
            psi_steps,
            inv_spacing: 1.0 / spacing,
            motion_weight: std::array::from_fn(|c| 1.0 / (step_max[c] * step_max[c])),
            step_max,
            n_points: path.len(),
            n_offsets: 2 * o + 1,
            m: param_values.len(),
            param_values,
            limits,
            d_sat: (2 * o) as i8,
            rec_len: checker.as_ref().map_or(0, Checker::record_len),
            checker,
            cost: CollisionCost::default(),
        })
    }

    /// The collision record of slot `slot` in a layer's record array.
    #[inline]
    pub(super) fn rec<'a>(&self, recs: &'a [u16], slot: usize) -> &'a [u16] {
        &recs[slot * self.rec_len..(slot + 1) * self.rec_len]
    }

    /// Slots per layer.
    pub(super) fn layer_slots(&self) -> usize {
        self.n_offsets * self.m * B
    }

    /// Offset index `k` of a cell row `kk = k + o`.
    pub(super) fn k_of(&self, kk: usize) -> i32 {
        kk as i32 - self.spec.offset_steps as i32
    }

    /// Whether an edge from `a` (at one sampling point) to `b` (at the next) respects the
    /// velocity limits, the position-dependent ones included, and (with collision checking;
    /// `ra`, `rb` are the nodes' records) is certified collision-free.
    #[inline(always)]
    pub(super) fn edge_ok(&self, a: &Joints, ra: &[u16], b: &Joints, rb: &[u16]) -> bool {
        if !self.edge_in_limits(a, b) {
            return false;
        }
        let Some(c) = &self.checker else {
            return true;
        };
        // Quick certificates are not counted: an atomic add per edge would cost more than
        // the test (the cache line bounces between the threads).
        if c.edge_quick(a, ra, b, rb) {
            return true;
        }
        let t = Instant::now();
        let ok = c.edge_full(a, ra, b, rb);
        self.cost.edges_full.fetch_add(1, Relaxed);
        self.cost
            .edge_full_ns
            .fetch_add(t.elapsed().as_nanos() as u64, Relaxed);
        ok
    }

    /// The velocity part of [`GridContext::edge_ok`].
    #[inline(always)]
    pub(super) fn edge_in_limits(&self, a: &Joints, b: &Joints) -> bool {
        let mut ok = true;
        for c in 0..7 {
            ok &= (a[c] - b[c]).abs() <= self.step_max[c];
        }
        if ok && self.limits.qd_position_based.is_some() {
            for c in 0..7 {
                ok &= self
                    .limits
                    .edge_in_position_based(c, a[c], b[c], self.spec.dt_s);
            }
        }
        ok
    }

    /// The parameter value of a layer slot (its sample's value).
    #[inline]
    pub(super) fn param_of_slot(&self, slot: usize) -> f64 {
        self.param_values[(slot / B) % self.m]
    }

    /// Weighted joint motion of an edge.
    #[inline]
    pub(super) fn motion(&self, a: &Joints, b: &Joints) -> f64 {
        (0..7)
            .map(|c| (a[c] - b[c]).powi(2) * self.motion_weight[c])
            .sum()
    }

    /// The parameter samples that can follow sample `j` on an edge between offset rows `dk`
    /// apart (around the circle for psi).
    #[inline]
    pub(super) fn window_of(&self, j: usize, dk: usize) -> Window {
        let window = self.windows[dk];
        if self.param.wraps {
            // 2 window + 1 <= m: every sample at most once.
            Window {
                next: j + self.m - window,
                end: j + self.m + window + 1,
                m: self.m,
            }
        } else {
            Window {
                next: j.saturating_sub(window),
                end: (j + window).min(self.m - 1) + 1,
                m: usize::MAX,
            }
        }
    }

    /// The samples of [`GridContext::window_of`]`(j, dk)`, nearest `j` first (`j`, then
    /// `j - 1`, `j + 1`, `j - 2`, ...): the same set, in the order in which a successor
    /// within the velocity limits is likeliest, so that a scan that stops at its first
    /// good enough successor stops sooner.
    #[inline]
    #[cfg(test)]
    pub(super) fn window_near(&self, j: usize, dk: usize) -> NearWindow {
        self.window_near_width(j, self.windows[dk])
    }

    /// The unit shoulder-wrist vectors of every offset row at sampling point `i`, for
    /// [`GridContext::shoulder_pick`]; empty unless the parameter is psi.
    pub(super) fn shoulder_wrist_dirs(&self, i: usize) -> Vec<Option<nalgebra::Vector3<f64>>> {
        let ArmIk::Srs(srs) = &self.ik else {
            return Vec::new();
        };
        if self.psi_steps.is_empty() {
            return Vec::new();
        }
        self.offsets_m
            .iter()
            .map(|&y| {
                srs.circle_frame(&self.points[i].adjusted(y))
                    .map(|(f, _)| f.column(0).into_owned())
            })
            .collect()
    }

    /// How the shoulder of the nodes of cell row `kk` with joints `q` turns with psi (`dirs`
    /// from [`GridContext::shoulder_wrist_dirs`] of their sampling point), as the joint whose
    /// bound is the tightest ([`PsiStep::pick`]); `None` for the other parameters. The eight
    /// branches of a cell share it (a branch flips `(q1, q2)` to `(q1 + pi, -q2)` or keeps
    /// them, which changes no `|n_j|`, `g_j`; tested), so one node per cell is enough.
    #[inline]
    pub(super) fn shoulder_pick(
        &self,
        dirs: &[Option<nalgebra::Vector3<f64>>],
        kk: usize,
        q: &Joints,
    ) -> Option<PsiPick> {
        let u = dirs.get(kk)?.as_ref()?;
        Some(self.psi_steps[0].pick(&ShoulderTurn::new(q, u)))
    }

    /// The half-width of the window of a node whose shoulder is `pick`, for an edge between
    /// offset rows `dk` apart: [`GridContext::windows`]`[dk]`, narrowed for psi by the node's
    /// own bound ([`PsiStep::bound_of`]); every successor within the velocity limits lies
    /// inside it.
    #[inline]
    pub(super) fn node_window(&self, dk: usize, pick: Option<&PsiPick>) -> usize {
        let w = self.windows[dk];
        match pick {
            Some(p) => {
                let b = self.psi_steps[dk].bound_of(p) * (1.0 + 1e-9) + 1e-12;
                w.min((b * self.inv_spacing * (1.0 + 1e-12)) as usize)
            }
            None => w,
        }
    }

    /// The branches a successor of node `q` on branch `own` within the velocity steps can
    /// be on (a mask; every branch unless the solver can say, the SRS arms so far:
    /// [`crate::ik::SrsIk::successor_branches`]).
    #[inline]
    pub(super) fn successor_branches(&self, q: &Joints, own: usize) -> u8 {
        match &self.ik {
            ArmIk::Srs(_) => crate::ik::SrsIk::successor_branches(q, own as u8, &self.step_max),
            _ => u8::MAX,
        }
    }

    /// The samples within `w` of `j`, nearest `j` first (`j`, then `j - 1`, `j + 1`,
    /// `j - 2`, ...; around the circle for psi), `w` from [`GridContext::node_window`].
    #[inline]
    pub(super) fn window_near_width(&self, j: usize, w: usize) -> NearWindow {
        NearWindow {
            j,
            t: 0,
            side: 0,
            w,
            m: self.m,
            wraps: self.param.wraps,
        }
    }

    /// Evaluates one cell: writes the node joint vectors into `q` (8 slots) and their
    /// collision records into `rec` (8 records) and returns the branch mask plus the
    /// diagnostic class of the cell.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn eval_cell(
        &self,
        i: usize,
        kk: usize,
        j: usize,
        q: &mut [Joints],
        rec: &mut [u16],
        spent: &mut (u64, u64),
        seeds: &[Joints],
        full: bool,
        raw: Option<&mut ([Joints; B], u8)>,
    ) -> (u8, CellClass) {
        let pose = self.points[i].adjusted(self.offsets_m[kk]);
        // Poses were validated once in `new`; the samples lie inside the parameter's range.
        let sols = self
            .ik
            .solve_seeded(&pose, self.param_values[j], 0.0, seeds, full);
        if let Some(raw) = raw {
            for (slot, s) in raw.0.iter_mut().zip(&sols) {
                *slot = s.q;
            }
            raw.1 = sols.len() as u8;
        }
        let mut mask = 0u8;
        let mut class = CellClass::NoIk;
        for s in &sols {
            if !self.limits.contains(&s.q) {
                class = class.max(CellClass::OutsideLimits);
                continue;
            }
            let t = self.spec.singularity_threshold;
            if t > 0.0 && s.factors.min() < t {
                class = class.max(CellClass::NearSingular);
                continue;
            }
            if let Branches::Single(b) = self.spec.branches {
                if s.branch != b {
                    class = class.max(CellClass::OtherBranch);
                    continue;
                }
            }
            let b = s.branch.id() as usize;
            if let Some(checker) = &self.checker {
                let r = checker.record(&s.q);
                spent.1 += 1;
                if !checker.free(&r) {
                    class = class.max(CellClass::Collision);
                    continue;
                }
                checker.encode_record(&r, &mut rec[b * self.rec_len..(b + 1) * self.rec_len]);
            }
            q[b] = s.q;
            mask |= 1 << b;
            class = CellClass::Node;
        }
        (mask, class)
    }
}

/// The parameter samples of a window, `j mod m` for `j` in `next..end` (no wrap: `m = MAX`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Window {
    next: usize,
    end: usize,
    m: usize,
}

impl Window {
    /// The window as at most two runs of consecutive samples, `[a, b)` each (the second
    /// empty unless the window wraps around the circle's end).
    #[inline]
    pub(super) fn runs(&self) -> [(usize, usize); 2] {
        if self.m == usize::MAX {
            return [(self.next, self.end), (0, 0)];
        }
        let len = self.end.saturating_sub(self.next);
        let a = self.next % self.m;
        if a + len <= self.m {
            [(a, a + len), (0, 0)]
        } else {
            [(a, self.m), (0, a + len - self.m)]
        }
    }
}

impl Iterator for Window {
    type Item = usize;

    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.next >= self.end {
            return None;
        }
        let j = self.next;
        self.next += 1;
        Some(if j >= self.m { j % self.m } else { j })
    }
}

/// The samples of a window, nearest its centre first ([`GridContext::window_near_width`]).
#[derive(Debug, Clone)]
pub(super) struct NearWindow {
    j: usize,
    /// Distance from the centre of the next candidate pair.
    t: usize,
    /// 0: `j - t` next, 1: `j + t` next.
    side: u8,
    w: usize,
    m: usize,
    wraps: bool,
}

impl Iterator for NearWindow {
    type Item = usize;

    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        while self.t <= self.w {
            let (t, side) = (self.t, self.side);
            if side == 0 {
                // The centre once, then `j - t`.
                self.side = 1;
                if t == 0 {
                    self.t = 1;
                    self.side = 0;
                    return Some(self.j);
                }
                if self.wraps {
                    return Some((self.j + self.m - t) % self.m);
                }
                if t <= self.j {
                    return Some(self.j - t);
                }
            } else {
                self.side = 0;
                self.t += 1;
                if self.wraps {
                    return Some((self.j + t) % self.m);
                }
                if self.j + t < self.m {
                    return Some(self.j + t);
                }
            }
        }
        None
    }
}

/// How far psi can move between two nodes at consecutive sampling points, per offset-row
/// difference `dk = |k' - k|` of the edge (ARMS.md section 3): frame 3 is
/// `F(u) Rx(psi) G(beta)` with `F = [u, r(u), u x r(u)]` fixed by the wrist point and `G` a
/// rotation about `F`'s third axis by the shoulder angle `beta`; frame 3 turns by at most
/// `|dq1| + |dq2| + |dq3|` (a product of three joint rotations), so by the triangle inequality
/// of rotation angles `|dpsi| <= sum of the three velocity steps + angle(F' F^T) + |d beta|`,
/// the last two taken as their largest over every pair of offset rows `dk` apart at every
/// pair of consecutive points.
///
/// Returns the bounds and, per `dk`, the frame term alone (for [`PsiStep`]).
fn srs_param_steps(
    srs: &crate::ik::SrsIk,
    path: &Path,
    spec: &GridSpec,
    step_max: &Joints,
) -> (Vec<f64>, Vec<f64>) {
    let offsets = spec.offsets_m();
    let rows = offsets.len();
    type CircleFrame = Option<(nalgebra::Matrix3<f64>, f64)>;
    let frames: Vec<Vec<CircleFrame>> = path
        .points()
        .par_iter()
        .map(|p| {
            offsets
                .iter()
                .map(|&y| srs.circle_frame(&p.adjusted(y)))
                .collect()
        })
        .collect();
    let extra = frames
        .par_windows(2)
        .map(|w| {
            let mut e = vec![0.0f64; rows];
            for (ka, a) in w[0].iter().enumerate() {
                for (kb, b) in w[1].iter().enumerate() {
                    if let (Some(a), Some(b)) = (a, b) {
                        let rel = a.0.transpose() * b.0;
                        let cos = ((rel.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
                        let dk = ka.abs_diff(kb);
                        e[dk] = e[dk].max(cos.acos() + (a.1 - b.1).abs());
                    }
                }
            }
            e
        })
        .reduce(
            || vec![0.0; rows],
            |a, b| a.iter().zip(&b).map(|(x, y)| x.max(*y)).collect(),
        );
    // A window for a larger offset change is never smaller than for a smaller one.
    let mut run = 0.0f64;
    extra
        .iter()
        .map(|e| {
            run = run.max(*e);
            (
                step_max[0] + step_max[1] + step_max[2] + run * (1.0 + 1e-9) + 1e-12,
                run * (1.0 + 1e-9) + 1e-12,
            )
        })
        .unzip()
}

/// The best that happened in a cell (ordered: a later class overrides an earlier one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum CellClass {
    NoIk,
    OutsideLimits,
    NearSingular,
    OtherBranch,
    Collision,
    Node,
}

impl CellClass {
    pub(super) fn reason(self) -> Option<NoNodeReason> {
        match self {
            Self::NoIk => Some(NoNodeReason::NoIk),
            Self::OutsideLimits => Some(NoNodeReason::OutsideLimits),
            Self::NearSingular => Some(NoNodeReason::NearSingular),
            Self::OtherBranch => Some(NoNodeReason::OtherBranch),
            Self::Collision => Some(NoNodeReason::Collision),
            Self::Node => None,
        }
    }
}

/// A numeric IK runs its fixed seeds on every this many layers (and on the path's last point);
/// in between it starts from the nodes of the same cell at the next path point only
/// ([`Layer::eval_from`]).
pub(super) const FULL_SEED_EVERY: usize = 20;

/// The nodes of one layer: joint vectors in slots `(kk * m + j) * 8 + branch`, and a branch
/// mask per cell `kk * m + j`.
#[derive(Debug)]
pub(super) struct Layer {
    pub(super) q: Vec<Joints>,
    pub(super) mask: Vec<u8>,
    /// Collision records, `rec_len` per slot (empty without collision checking).
    pub(super) rec: Vec<u16>,
    /// The class of each cell after the last [`Layer::eval`].
    pub(super) class: Vec<CellClass>,
    /// For a numeric IK ([`crate::ik::RedundantIk::uses_seeds`]), every solution of each
    /// cell, nodes or not (a branch filtered out here, near a singularity or a limit, still
    /// seeds the neighbouring point), and how many (0 for a closed form).
    pub(super) raw: Vec<([Joints; B], u8)>,
}

impl Layer {
    pub(super) fn new(ctx: &GridContext) -> Self {
        Self {
            q: vec![[0.0; 7]; ctx.layer_slots()],
            mask: vec![0; ctx.n_offsets * ctx.m],
            rec: vec![0; ctx.layer_slots() * ctx.rec_len],
            class: Vec::new(),
            raw: vec![([[0.0; 7]; B], 0); ctx.n_offsets * ctx.m],
        }
    }

    /// Number of nodes in the layer.
    pub(super) fn count(&self) -> u64 {
        self.mask.iter().map(|m| u64::from(m.count_ones())).sum()
    }

    /// Evaluates every cell of layer `i` in parallel; returns the best class per offset row.
    pub(super) fn eval(&mut self, ctx: &GridContext, i: usize) -> Vec<CellClass> {
        self.eval_from(ctx, i, None)
    }

    /// [`Layer::eval`], with the nodes of a neighbouring layer `prev` (the same cells at the
    /// neighbouring path point) as seeds for a numeric IK, which then also runs its fixed
    /// seeds only on every [`FULL_SEED_EVERY`]-th layer, on the path's last point and where
    /// `prev` is `None` (the closed forms ignore seeds).
    pub(super) fn eval_from(
        &mut self,
        ctx: &GridContext,
        i: usize,
        prev: Option<&Layer>,
    ) -> Vec<CellClass> {
        let m = ctx.m;
        let rl = (ctx.rec_len * B).max(1);
        let seeded = ctx.ik.uses_seeds();
        let full = prev.is_none() || i % FULL_SEED_EVERY == 0 || i + 1 == ctx.n_points;
        // Every solution of the cell in `prev`, at most B (none for a closed form).
        let seeds_of = |cell: usize| -> &[Joints] {
            match prev.filter(|_| seeded) {
                Some(p) => &p.raw[cell].0[..usize::from(p.raw[cell].1)],
                None => &[],
            }
        };
        let classes: Vec<(CellClass, (u64, u64))> = if ctx.rec_len > 0 {
            self.q
                .par_chunks_mut(B)
                .zip(self.mask.par_iter_mut())
                .zip(self.rec.par_chunks_mut(rl))
                .zip(self.raw.par_iter_mut())
                .enumerate()
                .map(|(cell, (((q, mask), rec), raw))| {
                    let mut spent = (0, 0);
                    let (mk, class) = ctx.eval_cell(
                        i,
                        cell / m,
                        cell % m,
                        q,
                        rec,
                        &mut spent,
                        seeds_of(cell),
                        full,
                        seeded.then_some(raw),
                    );
                    *mask = mk;
                    (class, spent)
                })
                .collect()
        } else {
            self.q
                .par_chunks_mut(B)
                .zip(self.mask.par_iter_mut())
                .zip(self.raw.par_iter_mut())
                .enumerate()
                .map(|(cell, ((q, mask), raw))| {
                    let (mk, class) = ctx.eval_cell(
                        i,
                        cell / m,
                        cell % m,
                        q,
                        &mut [],
                        &mut (0, 0),
                        seeds_of(cell),
                        full,
                        seeded.then_some(raw),
                    );
                    *mask = mk;
                    (class, (0, 0))
                })
                .collect()
        };
        let (ns, n) = classes
            .iter()
            .fold((0, 0), |acc, (_, s)| (acc.0 + s.0, acc.1 + s.1));
        if n > 0 {
            ctx.cost.record_ns.fetch_add(ns, Relaxed);
            ctx.cost.records.fetch_add(n, Relaxed);
        }
        let classes: Vec<CellClass> = classes.into_iter().map(|(c, _)| c).collect();
        let rows = classes
            .chunks(m)
            .map(|row| row.iter().copied().max().unwrap_or(CellClass::NoIk))
            .collect();
        self.class = classes;
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn context(model: &RobotModel, m: usize) -> GridContext {
        let path = Path::paper_circle(10.0, 0.01).unwrap();
        let short = Path::from_points_unchecked(path.points()[..3].to_vec());
        let spec = GridSpec {
            param_samples: m,
            ..GridSpec::default()
        };
        GridContext::new(model, &short, &spec, None).unwrap()
    }

    /// The centre-out order visits exactly the window's samples, each once, nearest first.
    fn near_window_is_the_window(ctx: &GridContext) {
        for j in [0, 1, 2, 5, ctx.m / 2, ctx.m - 3, ctx.m - 2, ctx.m - 1] {
            for dk in [0, 1, 5, 20] {
                let mut a: Vec<usize> = ctx.window_of(j, dk).collect();
                let mut b: Vec<usize> = ctx.window_near(j, dk).collect();
                assert_eq!(b[0], j);
                let dist = |x: usize| {
                    let d = x.abs_diff(j);
                    if ctx.param.wraps {
                        d.min(ctx.m - d)
                    } else {
                        d
                    }
                };
                assert!(b.windows(2).all(|p| dist(p[0]) <= dist(p[1])), "{b:?}");
                a.sort_unstable();
                b.sort_unstable();
                assert_eq!(a, b, "j {j} dk {dk}");
            }
        }
    }

    #[test]
    fn the_psi_window_wraps_around_the_circle_and_the_q7_window_does_not() {
        let ctx = context(&RobotModel::iiwa14(), 360);
        assert!(ctx.param.wraps);
        for dk in [0, 5, 20] {
            let w = ctx.windows[dk];
            assert!(w >= 1, "dk {dk}: window {w}");
            for j in 0..ctx.m {
                let mut got: Vec<usize> = ctx.window_of(j, dk).collect();
                let mut want: Vec<usize> =
                    (0..=2 * w).map(|d| (j + ctx.m + d - w) % ctx.m).collect();
                got.sort_unstable();
                want.sort_unstable();
                assert_eq!(got, want, "j {j}, dk {dk}");
                let mut runs: Vec<usize> = ctx
                    .window_of(j, dk)
                    .runs()
                    .iter()
                    .flat_map(|&(a, b)| a..b)
                    .collect();
                runs.sort_unstable();
                assert_eq!(runs, want, "runs of j {j}");
            }
        }
        near_window_is_the_window(&ctx);
        // Windows never shrink with the offset change, and a larger one is needed for
        // larger changes (the wrist point moves with the offset).
        assert!(ctx.windows.windows(2).all(|w| w[0] <= w[1]));
        assert!(ctx.windows[20] > ctx.windows[0]);
        // The Franka q7 window is joint 7's velocity step, clamped at the range's ends.
        let ctx = context(&RobotModel::panda(), 360);
        assert!(!ctx.param.wraps);
        assert!(ctx.windows.iter().all(|&w| w == ctx.windows[0]));
        let w = ctx.windows[0];
        assert_eq!(
            ctx.window_of(0, 0).collect::<Vec<_>>(),
            (0..=w).collect::<Vec<_>>()
        );
        near_window_is_the_window(&ctx);
        let last: Vec<usize> = ctx.window_of(ctx.m - 1, 3).collect();
        assert_eq!(last, (ctx.m - 1 - w..ctx.m).collect::<Vec<_>>());
        assert_eq!(ctx.window_of(7, 0).runs()[0], (7 - w, 8 + w));
    }
}
