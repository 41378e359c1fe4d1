//! A finished plan checked against a collision checker: a scene it was not made with, or
//! another clearance (`flexpath simulate --scene`, `run --scene`).

use rayon::prelude::*;

use super::{Layer, Layers, NodeBlocks, Plan, NO_NODE};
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
    /// What collides (or why the nodes could not be read).
    pub what: String,
}

impl Plan {
    /// Checks every node of this plan and every edge of its successor table against
    /// `checker` (for a plan made without its scene, or with another clearance).
    ///
    /// # Errors
    /// The first [`PlanClash`].
    pub fn check_against(&self, checker: &Checker) -> Result<usize, PlanClash> {
        check_nodes_against(&mut self.blocks(), checker)
    }
}

/// [`Plan::check_against`] for a plan read a block at a time (a plan file through
/// [`super::PlanBlocks`]): two sampling points' nodes and their collision records in memory.
/// Returns the number of edges checked.
///
/// # Errors
/// The first [`PlanClash`]; an edge to a node that is not among the next point's, or nodes
/// the source cannot give, are one too.
pub fn check_nodes_against<S: NodeBlocks + ?Sized>(
    src: &mut S,
    checker: &Checker,
) -> Result<usize, PlanClash> {
    let t_of: Vec<f64> = src.head().path.iter().map(|p| p.t_s).collect();
    let clash = |layer: &Layer, p: usize, what: String| {
        let n = &layer.nodes[p];
        PlanClash {
            node: layer.begin + p,
            i: n.i,
            t_s: t_of.get(n.i as usize).copied().unwrap_or(f64::NAN),
            k: n.k,
            what,
        }
    };
    let rl = checker.record_len();
    let w = (2 * src.head().d + 1).max(1) as usize;
    let mut layers = Layers::new(src);
    let mut read = |out: &mut (Layer, Vec<u16>)| -> Result<bool, PlanClash> {
        let at = layers.index();
        let more = layers.next_into(&mut out.0).map_err(|e| PlanClash {
            node: at,
            i: 0,
            t_s: f64::NAN,
            k: 0,
            what: format!("could not be read: {e}"),
        })?;
        let (layer, recs) = out;
        recs.clear();
        recs.resize(layer.nodes.len() * rl, 0);
        let records: Vec<_> = layer
            .nodes
            .par_iter()
            .map(|n| checker.record(&n.q))
            .collect();
        for (p, (n, rec)) in layer.nodes.iter().zip(&records).enumerate() {
            if !checker.free(rec) {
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
                return Err(clash(layer, p, what));
            }
            checker.encode_record(rec, &mut recs[p * rl..(p + 1) * rl]);
        }
        Ok(more)
    };
    // The edges from the nodes of `cur` into `nxt` (`more`: `nxt` holds nodes); the first
    // that cannot be certified.
    let edges_into = |cur: &(Layer, Vec<u16>),
                      nxt: &(Layer, Vec<u16>),
                      more: bool,
                      edges: &mut usize|
     -> Option<PlanClash> {
        let (layer, recs) = cur;
        for (p, n) in layer.nodes.iter().enumerate() {
            for &s in &layer.rows[p * w..(p + 1) * w] {
                if s == NO_NODE {
                    continue;
                }
                let s = s as usize;
                if !more || !nxt.0.holds(s) {
                    return Some(clash(
                        layer,
                        p,
                        format!("has an edge to node {s}, which is not a node of the next point"),
                    ));
                }
                *edges += 1;
                let sp = s - nxt.0.begin;
                if !checker.edge_ok(
                    &n.q,
                    &recs[p * rl..(p + 1) * rl],
                    &nxt.0.nodes[sp].q,
                    &nxt.1[sp * rl..(sp + 1) * rl],
                ) {
                    return Some(clash(
                        layer,
                        p,
                        format!("has an edge to node {s} that cannot be certified collision-free"),
                    ));
                }
            }
        }
        None
    };
    // As for a plan in memory, every node is checked before any edge counts: the first node
    // that collides is the answer if there is one, else the first edge that cannot be
    // certified (once one is found, only nodes are checked).
    let (mut cur, mut nxt) = (
        (Layer::default(), Vec::new()),
        (Layer::default(), Vec::new()),
    );
    let mut edges = 0;
    let mut bad_edge = None;
    let mut more = read(&mut cur)?;
    while more {
        more = read(&mut nxt)?;
        if bad_edge.is_none() {
            bad_edge = edges_into(&cur, &nxt, more, &mut edges);
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    match bad_edge {
        Some(clash) => Err(clash),
        None => Ok(edges),
    }
}
