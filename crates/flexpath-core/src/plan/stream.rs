//! A plan read through a window of layers instead of held whole (issue 25): what an executor
//! needs of a plan whose nodes do not fit in memory, or should not have to.
//!
//! [`StreamedPlan::open`] reads the file once from end to end: it checks everything
//! [`Plan::from_bytes`] checks (the file's checksum, every block's own, the structure of
//! every node and successor), keeps the path and the header ([`PlanHead`]), and remembers for
//! every node block where it lies and the CRC-32 of its bytes, the first node of every layer
//! and the largest joint speeds of every layer's edges. It holds no node beyond a few blocks
//! at a time. Then a reader thread keeps the blocks that cover the layers from the executor's
//! current one to [`StreamOptions::read_ahead_s`] of path time ahead decoded in a ring of
//! slots, reading each block again from the file and refusing it if its bytes are not the
//! ones checked.
//!
//! The executor's look-ups ([`PlanSource`]) never wait for the reader: a slot is read with
//! `try_read`, and a node that is not in the window is not there (`None`). Before each
//! segment the executor asks [`PlanSource::window_ok`]: once less than
//! [`StreamOptions::min_ahead_s`] of path time is read ahead (the reader lags, or found the
//! file truncated or changed), it stops along the path on the layers it still has.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use super::file::{
    corrupt, decode_node_block, node_rows_bytes, point_from, unpack, PlanFileError, PlanHeader,
    BLOCK, FORMAT_VERSION, MAGIC, NODE_COLUMN_BYTES, OLDEST_VERSION, POINT_BYTES,
};
use super::{Plan, PlanHead, PlanNode, NO_NODE};
use crate::{Joints, RobotModel};

/// Where an executor looks up a plan's nodes: the whole [`Plan`] in memory, or a window of
/// its layers read ahead from the file ([`StreamedPlan`]). Look-ups never allocate, never
/// block and never panic.
pub trait PlanSource {
    /// Everything but the nodes.
    fn head(&self) -> &PlanHead;
    /// Node `x` (`None` out of range, or outside the window).
    fn node(&self, x: u32) -> Option<PlanNode>;
    /// The successor of node `x` for the next offset index `k_next`, as
    /// [`Plan::successor`] (`None` also outside the window).
    fn successor(&self, x: u32, k_next: i32) -> Option<u32>;
    /// The executor's current segment starts at node `x`: nothing before its layer is needed
    /// any more, and the window may move on. Nothing for a plan in memory.
    fn hold_from(&self, _x: u32) {}
    /// Moves the window to node `x` and waits until it is read (for an executor being built,
    /// not for the 1 kHz loop). Nothing for a plan in memory.
    fn prepare(&self, _x: u32) {}
    /// Whether the nodes from layer `layer` on are available far enough ahead for the run to
    /// go on (always, for a plan in memory). Once `false`, the executor stops along the path.
    fn window_ok(&self, _layer: u32) -> bool {
        true
    }
    /// Why the window failed, in words, if it did (`None` for a plan in memory, or a reader
    /// that is only behind).
    fn window_fault(&self) -> Option<String> {
        None
    }
    /// The largest joint speeds `|dq/ds|` over the edges leaving the kept nodes, rad/s:
    /// `(over the layers from from_layer on, over all layers)`.
    fn joint_speeds(&self, from_layer: usize) -> (Joints, Joints);
}

/// Raises `v` to the joint speeds of the edge from `a` to `b` at the path's own rate, rad/s.
#[inline]
fn note_edge_speed(v: &mut Joints, a: &Joints, b: &Joints, dt: f64) {
    for c in 0..7 {
        v[c] = v[c].max((b[c] - a[c]).abs() / dt);
    }
}

impl PlanSource for Plan {
    fn head(&self) -> &PlanHead {
        &self.head
    }
    #[inline]
    fn node(&self, x: u32) -> Option<PlanNode> {
        self.nodes.get(x as usize).copied()
    }
    #[inline]
    fn successor(&self, x: u32, k_next: i32) -> Option<u32> {
        Plan::successor(self, x, k_next)
    }
    fn joint_speeds(&self, from_layer: usize) -> (Joints, Joints) {
        let (mut tail, mut all) = ([0.0f64; 7], [0.0f64; 7]);
        let w = (2 * self.d + 1).max(1) as usize;
        let dt = self.grid.dt_s;
        for (x, node) in self.nodes.iter().enumerate() {
            if node.i as usize >= self.n() {
                continue;
            }
            let mut v = [0.0f64; 7];
            for &s in self.next.get(x * w..(x + 1) * w).unwrap_or(&[]) {
                if let Some(b) = self.nodes.get(s as usize) {
                    note_edge_speed(&mut v, &node.q, &b.q, dt);
                }
            }
            for c in 0..7 {
                all[c] = all[c].max(v[c]);
                if node.i as usize >= from_layer {
                    tail[c] = tail[c].max(v[c]);
                }
            }
        }
        (tail, all)
    }
}

/// `PlanSource` for a pointer to one: every method forwarded.
macro_rules! forward_plan_source {
    ($($ptr:ty),*) => {$(
        impl<T: PlanSource + ?Sized> PlanSource for $ptr {
            fn head(&self) -> &PlanHead {
                (**self).head()
            }
            #[inline]
            fn node(&self, x: u32) -> Option<PlanNode> {
                (**self).node(x)
            }
            #[inline]
            fn successor(&self, x: u32, k_next: i32) -> Option<u32> {
                (**self).successor(x, k_next)
            }
            fn hold_from(&self, x: u32) {
                (**self).hold_from(x);
            }
            fn prepare(&self, x: u32) {
                (**self).prepare(x);
            }
            fn window_ok(&self, layer: u32) -> bool {
                (**self).window_ok(layer)
            }
            fn window_fault(&self) -> Option<String> {
                (**self).window_fault()
            }
            fn joint_speeds(&self, from_layer: usize) -> (Joints, Joints) {
                (**self).joint_speeds(from_layer)
            }
        }
    )*};
}

forward_plan_source!(&T, Arc<T>);

/// How far a [`StreamedPlan`] reads ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOptions {
    /// Path time the reader keeps decoded ahead of the executor's current segment, seconds.
    pub read_ahead_s: f64,
    /// Least path time that must be decoded ahead for the run to go on, seconds: below it the
    /// executor stops along the path (on the layers still in the window; a stop from full
    /// speed covers at most the executor's longest stop, 0.6 s by default).
    pub min_ahead_s: f64,
    /// A pause before each block read after the first window (a disk that slows down), for
    /// tests.
    pub read_delay: Duration,
    /// Let [`PlanSource::window_ok`] wait for the reader instead of answering at once: for a
    /// simulation, which runs faster than real time and has no deadline (its runs are then
    /// the same as with the plan in memory). Never for a robot.
    pub wait_for_reader: bool,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self {
            read_ahead_s: 4.0,
            min_ahead_s: 1.0,
            read_delay: Duration::ZERO,
            wait_for_reader: false,
        }
    }
}

/// Where a node block lies in the file, and what its bytes were when they were checked.
#[derive(Debug, Clone, Copy)]
struct BlockAt {
    offset: u64,
    packed_len: u32,
    raw_len: u32,
    crc: u32,
}

/// One decoded node block in the ring.
#[derive(Debug)]
struct Slot {
    /// The block held (`u32::MAX`: none).
    block: u32,
    nodes: Vec<PlanNode>,
    /// Successor rows, absolute indices, `2d + 1` per node before the last layer.
    next: Vec<u32>,
}

impl Slot {
    fn empty() -> Self {
        Self {
            block: u32::MAX,
            nodes: Vec::new(),
            next: Vec::new(),
        }
    }
}

#[derive(Debug)]
struct Shared {
    slots: Vec<RwLock<Slot>>,
    /// The node the executor's current segment starts at.
    hold: AtomicU32,
    /// The hold the reader last worked from (high 32 bits) and one past the last layer whose
    /// nodes are all in the window from that hold's layer on (low 32 bits).
    ready: AtomicU64,
    faulted: AtomicBool,
    fault: Mutex<Option<String>>,
    quit: AtomicBool,
    /// The first window is read (`open` returned).
    opened: AtomicBool,
    /// Blocks the reader has read and decoded.
    loads: AtomicU64,
}

/// A plan file read through a window of layers (see the module's documentation). Its
/// memory does not grow with the path beyond the path itself and a few numbers per layer.
#[derive(Debug)]
pub struct StreamedPlan {
    head: PlanHead,
    n_nodes: u32,
    width: usize,
    /// The first node of each layer, then the number of nodes (`n + 2` entries).
    layer_first: Arc<Vec<u32>>,
    /// The largest joint speeds over the edges leaving each layer's nodes (`n` entries).
    layer_speeds: Vec<Joints>,
    start_node: PlanNode,
    min_ahead_layers: u32,
    wait_for_reader: bool,
    shared: Arc<Shared>,
    reader: Option<std::thread::JoinHandle<()>>,
}

/// Reads a file front to back, keeping a CRC-32 of every byte read.
struct CheckedReader {
    inner: std::io::BufReader<File>,
    crc: crc32fast::Hasher,
    at: u64,
    len: u64,
}

impl CheckedReader {
    fn take(&mut self, n: usize, buf: &mut Vec<u8>) -> Result<(), PlanFileError> {
        if self.at + n as u64 > self.len.saturating_sub(4) {
            return Err(corrupt("truncated"));
        }
        buf.resize(n, 0);
        self.inner
            .read_exact(buf)
            .map_err(|e| corrupt(format!("read: {e}")))?;
        self.crc.update(buf);
        self.at += n as u64;
        Ok(())
    }
    fn u32(&mut self) -> Result<u32, PlanFileError> {
        if self.at + 4 > self.len.saturating_sub(4) {
            return Err(corrupt("truncated"));
        }
        let mut b = [0u8; 4];
        self.inner
            .read_exact(&mut b)
            .map_err(|e| corrupt(format!("read: {e}")))?;
        self.crc.update(&b);
        self.at += 4;
        Ok(u32::from_le_bytes(b))
    }
}

fn io_error(path: &Path, e: &std::io::Error) -> PlanFileError {
    corrupt(format!("cannot read {}: {e}", path.display()))
}

impl StreamedPlan {
    /// Opens a plan file for streaming with the default read-ahead.
    ///
    /// # Errors
    /// As [`StreamedPlan::open_with`].
    pub fn open(path: &Path) -> Result<Self, PlanFileError> {
        Self::open_with(path, StreamOptions::default())
    }

    /// Checks the whole file (one pass, a few blocks in memory at a time), then starts the
    /// reader thread and returns once the window from the start is read.
    ///
    /// # Errors
    /// What [`Plan::from_bytes`] would refuse, with the same messages; a version 1 file
    /// (uncompressed, read whole) is refused as [`PlanFileError::Version`]; the reader's
    /// failure on the first window.
    pub fn open_with(file_path: &Path, options: StreamOptions) -> Result<Self, PlanFileError> {
        let checked = check_file(file_path)?;
        let (head, n_nodes, width, blocks) =
            (checked.head, checked.n_nodes, checked.width, checked.blocks);
        let (layer_first, layer_speeds, start_node) = (
            checked.layer_first,
            checked.layer_speeds,
            checked.start_node,
        );
        let n = head.n();
        let last = n as u32;
        let block_count = blocks.len();
        let per_s = 1.0 / head.grid.dt_s;
        let ahead_layers = (options.read_ahead_s.max(0.0) * per_s).ceil() as usize + 1;
        let min_ahead_layers = (options.min_ahead_s.max(0.0) * per_s).ceil() as u32;
        // Enough slots for the blocks of any window of `ahead_layers + 1` layers, plus one.
        let mut slots_needed = 1;
        for i in 0..=n {
            let hi = (i + ahead_layers).min(n);
            let lo_b = layer_first[i] as usize / BLOCK;
            let hi_b = (layer_first[hi + 1] as usize - 1) / BLOCK;
            slots_needed = slots_needed.max(hi_b - lo_b + 2);
        }
        let slots_needed = slots_needed.min(block_count);
        let shared = Arc::new(Shared {
            slots: (0..slots_needed)
                .map(|_| RwLock::new(Slot::empty()))
                .collect(),
            hold: AtomicU32::new(head.start),
            ready: AtomicU64::new(u64::from(NO_NODE) << 32),
            faulted: AtomicBool::new(false),
            fault: Mutex::new(None),
            quit: AtomicBool::new(false),
            opened: AtomicBool::new(false),
            loads: AtomicU64::new(0),
        });
        let file = File::open(file_path).map_err(|e| io_error(file_path, &e))?;
        let layer_first = Arc::new(layer_first);
        let reader = Reader {
            blocks: BlockReader {
                file,
                blocks,
                n_nodes: n_nodes as usize,
                last,
                width,
                packed: Vec::new(),
                raw: Vec::new(),
            },
            layer_first: Arc::clone(&layer_first),
            shared: Arc::clone(&shared),
            ahead_layers,
            n_nodes: n_nodes as usize,
            delay: options.read_delay,
            scratch: Slot::empty(),
        };
        let handle = std::thread::Builder::new()
            .name("flexpath-plan-reader".into())
            .spawn(move || reader.run())
            .map_err(|e| corrupt(format!("cannot start the plan reader: {e}")))?;
        let plan = Self {
            head,
            n_nodes,
            width,
            layer_first,
            layer_speeds,
            start_node,
            min_ahead_layers,
            wait_for_reader: options.wait_for_reader,
            shared,
            reader: Some(handle),
        };
        // Wait (here, not in the loop) for the first window.
        plan.prepare(plan.head.start);
        if let Some(f) = plan.window_fault() {
            return Err(corrupt(f));
        }
        plan.shared.opened.store(true, Ordering::Release);
        Ok(plan)
    }

    /// Number of nodes in the plan.
    pub fn node_count(&self) -> usize {
        self.n_nodes as usize
    }

    /// Node blocks the reader has read and decoded so far.
    pub fn blocks_read(&self) -> u64 {
        self.shared.loads.load(Ordering::Relaxed)
    }

    /// How many node blocks the window holds at most (each up to 65 536 nodes).
    pub fn window_blocks(&self) -> usize {
        self.shared.slots.len()
    }
}

/// A plan file checked from end to end: its head, and where its node blocks lie.
struct CheckedFile {
    head: PlanHead,
    n_nodes: u32,
    width: usize,
    blocks: Vec<BlockAt>,
    /// The first node of each layer, then the number of nodes (`n + 2` entries).
    layer_first: Vec<u32>,
    layer_speeds: Vec<Joints>,
    start_node: PlanNode,
}

/// The one checking pass of [`StreamedPlan::open_with`] and [`PlanBlocks::open`]: everything
/// [`Plan::from_bytes`] checks, with a few blocks in memory at a time.
fn check_file(file_path: &Path) -> Result<CheckedFile, PlanFileError> {
    let file = File::open(file_path).map_err(|e| io_error(file_path, &e))?;
    let len = file.metadata().map_err(|e| io_error(file_path, &e))?.len();
    let mut r = CheckedReader {
        inner: std::io::BufReader::with_capacity(1 << 20, file),
        crc: crc32fast::Hasher::new(),
        at: 0,
        len,
    };
    let mut buf = Vec::new();
    if len < 8 {
        return Err(PlanFileError::NotAPlan);
    }
    r.take(8, &mut buf).map_err(|_| PlanFileError::NotAPlan)?;
    if &buf[..] != MAGIC {
        return Err(PlanFileError::NotAPlan);
    }
    let version = r.u32()?;
    if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&version) || version < 2 {
        return Err(PlanFileError::Version { found: version });
    }
    let h_len = r.u32()? as usize;
    if h_len as u64 > len {
        return Err(corrupt("truncated"));
    }
    r.take(h_len, &mut buf)?;
    let header: PlanHeader =
        serde_json::from_slice(&buf).map_err(|e| corrupt(format!("header: {e}")))?;
    RobotModel::new(header.robot.clone()).map_err(|e| corrupt(format!("header robot: {e}")))?;
    let bad_size = || corrupt("sizes overflow");
    let n_points = usize::try_from(header.n_points).map_err(|_| bad_size())?;
    let n_nodes = u32::try_from(header.n_nodes).map_err(|_| bad_size())?;
    if n_points < 2 {
        return Err(corrupt("empty path"));
    }
    // What the header claims must be plausible for a file of this length (as
    // `Plan::from_bytes` checks), before anything is sized by it.
    let plausible = |count: usize, bytes_each: usize| {
        count
            .checked_mul(bytes_each)
            .is_some_and(|b| b as u64 <= 64 * len + (1 << 20))
    };
    if !plausible(n_points, POINT_BYTES) || !plausible(n_nodes as usize, NODE_COLUMN_BYTES) {
        return Err(corrupt(
            "the header's sizes are not plausible for a file of this length",
        ));
    }
    let n = n_points - 1;
    let o = header.grid.offset_steps as i32;
    if header.d < 0 || header.d > 2 * o {
        return Err(corrupt(format!("d = {} out of range", header.d)));
    }
    if n_nodes == 0 || header.start >= n_nodes || n_nodes == NO_NODE {
        return Err(corrupt("start node out of range"));
    }
    let width = (2 * header.d + 1) as usize;
    // The path.
    let mut path = Vec::with_capacity(n_points.min(len as usize / 8 + 16));
    let mut raw = Vec::new();
    let mut packed = Vec::new();
    while path.len() < n_points {
        let c = (n_points - path.len()).min(BLOCK);
        let (stored, comp) = (r.u32()? as usize, r.u32()? as usize);
        if stored != c * POINT_BYTES {
            return Err(corrupt(format!(
                "path block: block of {stored} bytes where {} were expected",
                c * POINT_BYTES
            )));
        }
        r.take(comp, &mut packed)?;
        unpack(&packed, stored, "path block", &mut raw)?;
        let mut v = [0.0; 16];
        for p in raw.chunks_exact(POINT_BYTES) {
            for (k, b) in p.chunks_exact(8).enumerate() {
                v[k] = f64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
            }
            path.push(point_from(&v));
        }
    }
    // The node blocks: each checked, indexed, and its edges' speeds taken (the successors
    // lie in the next layer, in this block or the following ones).
    let last = n as u32;
    let mut blocks: Vec<BlockAt> = Vec::new();
    let mut layer_first: Vec<u32> = Vec::with_capacity(n + 2);
    let mut layer_speeds: Vec<Joints> = vec![[0.0; 7]; n];
    let mut decoded: std::collections::VecDeque<(usize, Vec<PlanNode>, Vec<u32>)> =
        std::collections::VecDeque::new();
    let mut read = 0usize;
    let mut prev_i = 0u32;
    let mut before_last = 0u64;
    let mut start_node = None;
    let dt = header.grid.dt_s;
    let total = n_nodes as usize;
    let block_count = total.div_ceil(BLOCK);
    let mut decode_next =
        |r: &mut CheckedReader,
         decoded: &mut std::collections::VecDeque<(usize, Vec<PlanNode>, Vec<u32>)>,
         blocks: &mut Vec<BlockAt>|
         -> Result<(), PlanFileError> {
            let b = blocks.len();
            let first = b * BLOCK;
            let c = (total - first).min(BLOCK);
            let offset = r.at;
            let (stored, comp) = (r.u32()? as usize, r.u32()? as usize);
            node_rows_bytes(stored, first, c, width)?;
            r.take(comp, &mut packed)?;
            unpack(&packed, stored, "node block", &mut raw)?;
            let (mut nodes, mut next) = (Vec::with_capacity(c), Vec::new());
            decode_node_block(&raw, first, c, last, width, &mut nodes, &mut next)?;
            let mut crc = crc32fast::Hasher::new();
            crc.update(&(stored as u32).to_le_bytes());
            crc.update(&(comp as u32).to_le_bytes());
            crc.update(&packed);
            blocks.push(BlockAt {
                offset,
                packed_len: comp as u32,
                raw_len: stored as u32,
                crc: crc.finalize(),
            });
            decoded.push_back((b, nodes, next));
            Ok(())
        };
    while read < total {
        let b = read / BLOCK;
        while decoded.back().is_none_or(|d| d.0 < b) {
            decode_next(&mut r, &mut decoded, &mut blocks)?;
        }
        while decoded.front().is_some_and(|d| d.0 < b) {
            decoded.pop_front();
        }
        let front_len = decoded.front().map_or(0, |d| d.1.len());
        for dx in 0..front_len {
            let x = b * BLOCK + dx;
            let nd = decoded[0].1[dx];
            if nd.i > last || nd.i < prev_i || nd.k.abs() > o || nd.branch >= 8 {
                return Err(corrupt(format!("node {x} has invalid indices")));
            }
            if nd.j as usize >= header.param_values_rad.len() {
                return Err(corrupt(format!(
                    "node {x}: q7 sample {} out of range",
                    nd.j
                )));
            }
            while layer_first.len() <= nd.i as usize {
                layer_first.push(x as u32);
            }
            prev_i = nd.i;
            if x as u32 == header.start {
                start_node = Some(nd);
            }
            if nd.i >= last {
                continue;
            }
            before_last += 1;
            let mut v = [0.0f64; 7];
            for e in 0..width {
                let s = decoded[0].2[dx * width + e];
                if s == NO_NODE {
                    continue;
                }
                if s as usize >= total {
                    return Err(corrupt(format!("successor index {s} out of range")));
                }
                if s as usize <= x {
                    return Err(corrupt(format!(
                        "node {x}: successor {s} is not in the next layer"
                    )));
                }
                let sb = s as usize / BLOCK;
                while decoded.back().is_none_or(|d| d.0 < sb) {
                    decode_next(&mut r, &mut decoded, &mut blocks)?;
                }
                let front = decoded[0].0;
                let succ = decoded[sb - front].1[s as usize - sb * BLOCK];
                if succ.i != nd.i + 1 {
                    return Err(corrupt(format!(
                        "node {x}: successor {s} is not in the next layer"
                    )));
                }
                note_edge_speed(&mut v, &nd.q, &succ.q, dt);
            }
            let ls = &mut layer_speeds[nd.i as usize];
            for c in 0..7 {
                ls[c] = ls[c].max(v[c]);
            }
        }
        read += front_len.max(1);
    }
    drop(decoded);
    if blocks.len() != block_count {
        return Err(corrupt("node blocks do not match the header"));
    }
    if before_last * width as u64 != header.n_next {
        return Err(corrupt("successor table size does not match the header"));
    }
    if layer_first.len() != n + 1 {
        return Err(corrupt("a sampling point has no node"));
    }
    layer_first.push(n_nodes);
    if r.at + 4 != len {
        return Err(corrupt("bytes after the last section"));
    }
    let mut tail = [0u8; 4];
    r.inner
        .read_exact(&mut tail)
        .map_err(|e| corrupt(format!("read: {e}")))?;
    if r.crc.clone().finalize() != u32::from_le_bytes(tail) {
        return Err(corrupt(
            "checksum mismatch (the file was modified or truncated)",
        ));
    }
    let head = header.into_head(path);
    if let Some(c) = &head.collision {
        c.setup()
            .map_err(|e| corrupt(format!("its scene does not validate: {e}")))?;
    }
    let start_node = start_node.ok_or_else(|| corrupt("start node out of range"))?;
    Ok(CheckedFile {
        head,
        n_nodes,
        width,
        blocks,
        layer_first,
        layer_speeds,
        start_node,
    })
}

impl std::ops::Deref for StreamedPlan {
    type Target = PlanHead;
    fn deref(&self) -> &PlanHead {
        &self.head
    }
}

impl Drop for StreamedPlan {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::Release);
        if let Some(h) = self.reader.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

impl PlanSource for StreamedPlan {
    fn head(&self) -> &PlanHead {
        &self.head
    }

    #[inline]
    fn node(&self, x: u32) -> Option<PlanNode> {
        if x == self.head.start {
            return Some(self.start_node);
        }
        if x >= self.n_nodes {
            return None;
        }
        let b = x as usize / BLOCK;
        let slot = self.shared.slots[b % self.shared.slots.len()]
            .try_read()
            .ok()?;
        if slot.block as usize != b {
            return None;
        }
        slot.nodes.get(x as usize - b * BLOCK).copied()
    }

    #[inline]
    fn successor(&self, x: u32, k_next: i32) -> Option<u32> {
        if x >= self.n_nodes {
            return None;
        }
        let b = x as usize / BLOCK;
        let slot = self.shared.slots[b % self.shared.slots.len()]
            .try_read()
            .ok()?;
        if slot.block as usize != b {
            return None;
        }
        let dx = x as usize - b * BLOCK;
        let node = slot.nodes.get(dx)?;
        let d = self.head.d;
        if (k_next - node.k).abs() > d
            || k_next.abs() > self.head.o()
            || node.i as usize >= self.head.n()
        {
            return None;
        }
        let at = dx * self.width + (k_next - node.k + d) as usize;
        slot.next.get(at).copied().filter(|&s| s != NO_NODE)
    }

    fn hold_from(&self, x: u32) {
        self.shared.hold.store(x, Ordering::Release);
    }

    fn prepare(&self, x: u32) {
        self.shared.hold.store(x, Ordering::Release);
        if let Some(r) = &self.reader {
            r.thread().unpark();
        }
        let layer = self
            .layer_first
            .partition_point(|&f| f <= x)
            .saturating_sub(1) as u32;
        let want = (layer + self.min_ahead_layers).min(self.head.n() as u32);
        // Until the reader has worked from this hold (it may have gone backwards: a second
        // run of the same plan) and read far enough ahead; a minute at most.
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while !self.shared.faulted.load(Ordering::Acquire) && std::time::Instant::now() < deadline {
            let r = self.shared.ready.load(Ordering::Acquire);
            if (r >> 32) as u32 == x && (r & 0xffff_ffff) as u32 > want {
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn window_ok(&self, layer: u32) -> bool {
        let want = (layer + self.min_ahead_layers).min(self.head.n() as u32);
        loop {
            if self.shared.faulted.load(Ordering::Acquire) {
                return false;
            }
            // Published for an earlier hold, it still holds: the reader drops only blocks
            // before the layer it works from.
            if (self.shared.ready.load(Ordering::Acquire) & 0xffff_ffff) as u32 > want {
                return true;
            }
            if !self.wait_for_reader {
                return false;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }

    fn window_fault(&self) -> Option<String> {
        if !self.shared.faulted.load(Ordering::Acquire) {
            return None;
        }
        self.shared.fault.lock().ok().and_then(|f| f.clone())
    }

    fn joint_speeds(&self, from_layer: usize) -> (Joints, Joints) {
        let (mut tail, mut all) = ([0.0f64; 7], [0.0f64; 7]);
        for (i, v) in self.layer_speeds.iter().enumerate() {
            for c in 0..7 {
                all[c] = all[c].max(v[c]);
                if i >= from_layer {
                    tail[c] = tail[c].max(v[c]);
                }
            }
        }
        (tail, all)
    }
}

/// Reads a checked file's node blocks again, each refused if its bytes changed.
struct BlockReader {
    file: File,
    blocks: Vec<BlockAt>,
    n_nodes: usize,
    last: u32,
    width: usize,
    packed: Vec<u8>,
    raw: Vec<u8>,
}

impl BlockReader {
    /// Node block `b` into `nodes` and `next` (cleared first).
    fn read(
        &mut self,
        b: usize,
        nodes: &mut Vec<PlanNode>,
        next: &mut Vec<u32>,
    ) -> Result<(), String> {
        let at = self.blocks[b];
        let total = 8 + at.packed_len as usize;
        self.packed.resize(total, 0);
        self.file
            .seek(SeekFrom::Start(at.offset))
            .and_then(|_| self.file.read_exact(&mut self.packed))
            .map_err(|e| format!("the plan file could not be read again at node block {b}: {e}"))?;
        if crc32fast::hash(&self.packed) != at.crc {
            return Err(format!(
                "the plan file changed after it was checked (node block {b}, nodes from {})",
                b * BLOCK
            ));
        }
        unpack(
            &self.packed[8..],
            at.raw_len as usize,
            "node block",
            &mut self.raw,
        )
        .map_err(|e| e.to_string())?;
        let first = b * BLOCK;
        let c = (self.n_nodes - first).min(BLOCK);
        nodes.clear();
        next.clear();
        decode_node_block(&self.raw, first, c, self.last, self.width, nodes, next)
            .map_err(|e| e.to_string())
    }
}

/// The reader thread's state.
struct Reader {
    blocks: BlockReader,
    layer_first: Arc<Vec<u32>>,
    shared: Arc<Shared>,
    ahead_layers: usize,
    n_nodes: usize,
    delay: Duration,
    scratch: Slot,
}

impl Reader {
    fn run(mut self) {
        while !self.shared.quit.load(Ordering::Acquire) {
            match self.pass() {
                Ok(true) => {}
                Ok(false) => std::thread::park_timeout(Duration::from_millis(1)),
                Err(e) => {
                    if let Ok(mut f) = self.shared.fault.lock() {
                        *f = Some(e);
                    }
                    self.shared.faulted.store(true, Ordering::Release);
                    return;
                }
            }
        }
    }

    fn layer_of(&self, x: u32) -> usize {
        self.layer_first
            .partition_point(|&f| f <= x)
            .saturating_sub(1)
    }

    fn holds(&self, b: usize) -> bool {
        let s = &self.shared.slots[b % self.shared.slots.len()];
        s.read().is_ok_and(|s| s.block as usize == b)
    }

    /// Reads the nearest missing block of the window, and publishes how far the window is
    /// complete. `Ok(false)`: nothing was missing.
    fn pass(&mut self) -> Result<bool, String> {
        let n = self.layer_first.len() - 2;
        let hold = self.shared.hold.load(Ordering::Acquire);
        let layer = self.layer_of(hold);
        let hi_layer = (layer + self.ahead_layers).min(n);
        let lo_b = self.layer_first[layer] as usize / BLOCK;
        let hi_b = (self.layer_first[hi_layer + 1] as usize - 1) / BLOCK;
        let hi_b = hi_b.min(lo_b + self.shared.slots.len() - 1);
        let mut loaded = false;
        let mut complete_to = lo_b;
        for b in lo_b..=hi_b {
            if self.holds(b) {
                complete_to = b + 1;
                continue;
            }
            self.load(b)?;
            loaded = true;
            complete_to = b + 1;
            break;
        }
        // Every node before block `complete_to` (from the hold's layer on) is in the window.
        let end_node = (complete_to * BLOCK).min(self.n_nodes) as u32;
        let ready_end = if end_node as usize >= self.n_nodes {
            n + 1
        } else {
            // Layers whose last node lies before `end_node`.
            self.layer_first
                .partition_point(|&f| f <= end_node)
                .saturating_sub(1)
        };
        let ready_end = ready_end.max(layer) as u64;
        self.shared
            .ready
            .store(u64::from(hold) << 32 | ready_end, Ordering::Release);
        Ok(loaded)
    }

    fn load(&mut self, b: usize) -> Result<(), String> {
        if !self.delay.is_zero() && self.shared.opened.load(Ordering::Acquire) {
            // (Woken early when the plan is dropped.)
            std::thread::park_timeout(self.delay);
        }
        self.blocks
            .read(b, &mut self.scratch.nodes, &mut self.scratch.next)?;
        self.scratch.block = b as u32;
        let mut slot = self.shared.slots[b % self.shared.slots.len()]
            .write()
            .map_err(|_| "the plan window's lock is poisoned".to_string())?;
        std::mem::swap(&mut *slot, &mut self.scratch);
        drop(slot);
        self.shared.loads.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// A plan's nodes read front to back, a block at a time: what [`crate::verify`] reads a plan
/// through, whole in memory ([`Plan::blocks`]) or from its file ([`PlanBlocks`]).
pub trait NodeBlocks {
    /// Everything but the nodes.
    fn head(&self) -> &PlanHead;
    /// Number of nodes.
    fn node_count(&self) -> usize;
    /// Replaces `nodes` with the next nodes in index order and `next` with the successor
    /// rows of those of them before the last sampling point (`2d + 1` each, absolute
    /// indices, in the same order). Returns how many nodes it gave, 0 after the last.
    ///
    /// # Errors
    /// Why the nodes could not be read, in words (the file changed since it was checked).
    fn read_nodes(
        &mut self,
        nodes: &mut Vec<PlanNode>,
        next: &mut Vec<u32>,
    ) -> Result<usize, String>;
}

/// A [`Plan`] in memory, read a block at a time ([`Plan::blocks`]).
#[derive(Debug)]
pub struct PlanInMemory<'a> {
    plan: &'a Plan,
    at: usize,
}

impl Plan {
    /// The plan's nodes as [`NodeBlocks`], from the first.
    pub fn blocks(&self) -> PlanInMemory<'_> {
        PlanInMemory { plan: self, at: 0 }
    }
}

impl NodeBlocks for PlanInMemory<'_> {
    fn head(&self) -> &PlanHead {
        &self.plan.head
    }
    fn node_count(&self) -> usize {
        self.plan.nodes.len()
    }
    fn read_nodes(
        &mut self,
        nodes: &mut Vec<PlanNode>,
        next: &mut Vec<u32>,
    ) -> Result<usize, String> {
        let all = &self.plan.nodes;
        let (a, b) = (self.at, (self.at + BLOCK).min(all.len()));
        let w = (2 * self.plan.d + 1).max(1) as usize;
        nodes.clear();
        nodes.extend_from_slice(&all[a..b]);
        next.clear();
        let rows = &self.plan.next;
        next.extend_from_slice(&rows[(a * w).min(rows.len())..(b * w).min(rows.len())]);
        self.at = b;
        Ok(b - a)
    }
}

/// A plan file's nodes read front to back, a block at a time, after one checking pass (as
/// [`StreamedPlan::open`] makes): each block is read again and refused if its bytes changed
/// since. Holds one block of nodes at a time.
pub struct PlanBlocks {
    head: PlanHead,
    reader: BlockReader,
    block: usize,
}

impl std::fmt::Debug for PlanBlocks {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlanBlocks")
            .field("nodes", &self.reader.n_nodes)
            .field("block", &self.block)
            .finish_non_exhaustive()
    }
}

impl PlanBlocks {
    /// Checks the file as [`StreamedPlan::open`] does and gets ready to read its nodes.
    ///
    /// # Errors
    /// As [`StreamedPlan::open_with`] (a version 1 file is [`PlanFileError::Version`]).
    pub fn open(file_path: &Path) -> Result<Self, PlanFileError> {
        let checked = check_file(file_path)?;
        let file = File::open(file_path).map_err(|e| io_error(file_path, &e))?;
        let last = checked.head.n() as u32;
        Ok(Self {
            head: checked.head,
            reader: BlockReader {
                file,
                blocks: checked.blocks,
                n_nodes: checked.n_nodes as usize,
                last,
                width: checked.width,
                packed: Vec::new(),
                raw: Vec::new(),
            },
            block: 0,
        })
    }
}

impl std::ops::Deref for PlanBlocks {
    type Target = PlanHead;
    fn deref(&self) -> &PlanHead {
        &self.head
    }
}

impl NodeBlocks for PlanBlocks {
    fn head(&self) -> &PlanHead {
        &self.head
    }
    fn node_count(&self) -> usize {
        self.reader.n_nodes
    }
    fn read_nodes(
        &mut self,
        nodes: &mut Vec<PlanNode>,
        next: &mut Vec<u32>,
    ) -> Result<usize, String> {
        if self.block >= self.reader.blocks.len() {
            nodes.clear();
            next.clear();
            return Ok(0);
        }
        self.reader.read(self.block, nodes, next)?;
        self.block += 1;
        Ok(nodes.len())
    }
}

/// The nodes of a plan's zero-offset policy: from the start along the successors for
/// offset 0, one per sampling point. Reads any [`PlanSource`], moving a [`StreamedPlan`]'s
/// window along as it goes (not for the 1 kHz loop: it waits for the window).
pub fn zero_offset_chain<P: PlanSource + ?Sized>(plan: &P) -> Vec<PlanNode> {
    let head = plan.head();
    let mut chain = Vec::with_capacity(head.path.len());
    let mut x = head.start;
    // The start node is always at hand (a streamed plan keeps it), its successor row is not:
    // bring the window back to it first.
    plan.prepare(x);
    loop {
        plan.hold_from(x);
        let node = match plan.node(x) {
            Some(nd) => nd,
            None => {
                plan.prepare(x);
                match plan.node(x) {
                    Some(nd) => nd,
                    None => break,
                }
            }
        };
        chain.push(node);
        // With node `x` in the window, its successors are too (they are read from its row).
        match plan.successor(x, 0) {
            Some(s) if chain.len() < head.path.len() => x = s,
            _ => break,
        }
    }
    chain
}

/// The nodes of one sampling point as a plan holds them (from [`Layers`]).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Layer {
    /// Index of the first node in the plan.
    pub begin: usize,
    /// The nodes, in the plan's order.
    pub nodes: Vec<PlanNode>,
    /// `2d + 1` successors per node, for next offsets `k - d ..= k + d` ([`NO_NODE`] for
    /// none, and for every entry of the last point's nodes).
    pub rows: Vec<u32>,
}

impl Layer {
    /// Whether node `x` is one of these.
    pub fn holds(&self, x: usize) -> bool {
        x >= self.begin && x < self.begin + self.nodes.len()
    }
}

/// Cuts the nodes a [`NodeBlocks`] gives into runs of the same sampling point, front to back
/// (a plan's layers, for a plan whose nodes are in the order of their points, as the
/// planner writes them; the caller checks that order).
pub struct Layers<'s, S: ?Sized> {
    src: &'s mut S,
    nodes: Vec<PlanNode>,
    rows: Vec<u32>,
    at: usize,
    row_at: usize,
    index: usize,
    last: u32,
    width: usize,
}

impl<S: ?Sized> std::fmt::Debug for Layers<'_, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Layers")
            .field("index", &self.index)
            .finish_non_exhaustive()
    }
}

impl<'s, S: NodeBlocks + ?Sized> Layers<'s, S> {
    /// From the first node of `src`.
    pub fn new(src: &'s mut S) -> Self {
        let head = src.head();
        let (last, width) = (head.n() as u32, (2 * head.d + 1).max(1) as usize);
        Self {
            src,
            nodes: Vec::new(),
            rows: Vec::new(),
            at: 0,
            row_at: 0,
            index: 0,
            last,
            width,
        }
    }

    /// Index of the next node to be given.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Whether a node is left, reading the next block if needed.
    fn fill(&mut self) -> Result<bool, String> {
        while self.at >= self.nodes.len() {
            let got = self.src.read_nodes(&mut self.nodes, &mut self.rows)?;
            self.at = 0;
            self.row_at = 0;
            if got == 0 {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// The next run of nodes of one sampling point into `out`; `false` after the last.
    ///
    /// # Errors
    /// The source's.
    pub fn next_into(&mut self, out: &mut Layer) -> Result<bool, String> {
        out.nodes.clear();
        out.rows.clear();
        out.begin = self.index;
        let mut point = None;
        while self.fill()? {
            let nd = self.nodes[self.at];
            if point.is_some_and(|i| i != nd.i) {
                break;
            }
            point = Some(nd.i);
            out.nodes.push(nd);
            if nd.i < self.last {
                for e in 0..self.width {
                    let s = self.rows.get(self.row_at + e).copied();
                    out.rows.push(s.unwrap_or(NO_NODE));
                }
                self.row_at += self.width;
            } else {
                out.rows.extend(std::iter::repeat_n(NO_NODE, self.width));
            }
            self.at += 1;
            self.index += 1;
        }
        Ok(point.is_some())
    }
}
