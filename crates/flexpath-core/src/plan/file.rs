//! Plan files: a versioned binary format, and the JSON export for third-party checking.
//!
//! Binary layout, version 2 (written since session 6; all integers and floats little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `FLEXPLAN` |
//! | 4 | format version, `u32` (2) |
//! | 4 | header length `h`, `u32` |
//! | h | header, UTF-8 JSON ([`PlanHeader`]: robot, grid, policy, limits, `d`, sizes, parameter samples) |
//! | blocks | the path in blocks of up to 65 536 points, then the nodes in blocks of up to 65 536 nodes |
//! | 4 | CRC-32 (IEEE) of every byte before it |
//!
//! A block is `raw length u32, compressed length u32`, then a zstd frame of that many bytes
//! (with its content checksum) that decompresses to exactly the raw length. A path block holds 16 `f64` per point
//! (`t, R (row-major 3x3), p, normal`). A node block of `c` nodes holds the columns
//! `i u32`, `k i8`, `j u32`, `branch u8`, `L i8` (`c` each), the joint angles byte-shuffled
//! (for each joint, for each of the 8 bytes of its `f64`, that byte of every node: `56 c`
//! bytes), and the successor rows (`2d + 1` entries `u32` each) of those of its nodes that are
//! before the last sampling point, each successor `s` of node `x` stored as `s - x` (0 for
//! none; successors always come later). Decoding gives back every value bit for bit. The
//! Python package reads these files (`flexpath.load_plan`, then `Plan.nodes()` as arrays).
//!
//! Version 1 files (uncompressed: 128 bytes per point, 72 per node, 4 per successor entry)
//! are still read.

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use super::{EnforcedLimits, GridSpec, Plan, PlanCollision, PlanNode, PolicyRule, NO_NODE};
use crate::path::PathPoint;
use crate::pose::{pose_to_row_major, Pose};
use crate::robot::{RobotModel, RobotSpec};

/// First bytes of every plan file.
pub const MAGIC: &[u8; 8] = b"FLEXPLAN";
/// The format version this build writes (it also reads version 1).
pub const FORMAT_VERSION: u32 = 2;

/// The oldest version this build reads.
pub(super) const OLDEST_VERSION: u32 = 1;

/// Points or nodes per compressed block.
pub(super) const BLOCK: usize = 1 << 16;

/// Compression level of the blocks (zstd's default: 0.5 s for H's 1.15 M nodes here).
const ZSTD_LEVEL: i32 = 3;

/// Bytes per node in a block besides its successor row.
pub(super) const NODE_COLUMN_BYTES: usize = 4 + 1 + 4 + 1 + 1 + 56;

pub(super) const POINT_BYTES: usize = 16 * 8;
const NODE_BYTES: usize = 72;

/// The JSON header of a plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanHeader {
    /// The robot planned for.
    pub robot: RobotSpec,
    /// The grid.
    pub grid: GridSpec,
    /// The successor rule.
    pub policy: PolicyRule,
    /// The limits the DP enforced.
    pub limits: EnforcedLimits,
    /// Guaranteed step bound.
    pub d: i32,
    /// Best step bound over all start nodes.
    pub d_max: i32,
    /// Start node index.
    pub start: u32,
    /// Number of path points.
    pub n_points: u64,
    /// Number of nodes.
    pub n_nodes: u64,
    /// Number of successor entries.
    pub n_next: u64,
    /// Samples of the redundancy parameter, rad (files written before it was generic call
    /// them `q7_values_rad`).
    #[serde(alias = "q7_values_rad")]
    pub param_values_rad: Vec<f64>,
    /// The collision checking the plan was made with (absent: joint limits only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision: Option<PlanCollision>,
}

impl PlanHeader {
    /// The plan's head: this header with its path.
    pub(super) fn into_head(self, path: Vec<PathPoint>) -> super::PlanHead {
        super::PlanHead {
            robot: self.robot,
            grid: self.grid,
            policy: self.policy,
            limits: self.limits,
            path,
            param_values_rad: self.param_values_rad,
            d: self.d,
            d_max: self.d_max,
            start: self.start,
            collision: self.collision,
        }
    }
}

/// Why a plan file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanFileError {
    /// Not a plan file.
    #[error("not a flexpath plan file (the first bytes are not `FLEXPLAN`)")]
    NotAPlan,
    /// Written by another format version.
    #[error(
        "plan file format version {found}, but this flexpath reads versions {OLDEST_VERSION} to {FORMAT_VERSION}: \
         plan the path again with this version"
    )]
    Version {
        /// The file's version.
        found: u32,
    },
    /// Truncated, or the checksum does not match.
    #[error("corrupt plan file: {0}")]
    Corrupt(String),
    /// Made for another robot.
    #[error("the plan was made for robot `{planned}`, not for `{given}` (or with other limits): plan again for this robot")]
    WrongRobot {
        /// The plan's robot.
        planned: String,
        /// The robot given.
        given: String,
    },
}

pub(super) fn corrupt(reason: impl Into<String>) -> PlanFileError {
    PlanFileError::Corrupt(reason.into())
}

impl super::PlanHead {
    fn header(&self, n_nodes: u64, n_next: u64) -> PlanHeader {
        PlanHeader {
            robot: self.robot.clone(),
            grid: self.grid.clone(),
            policy: self.policy,
            limits: self.limits,
            d: self.d,
            d_max: self.d_max,
            start: self.start,
            n_points: self.path.len() as u64,
            n_nodes,
            n_next,
            param_values_rad: self.param_values_rad.clone(),
            collision: self.collision.clone(),
        }
    }

    /// Writes the file up to the node blocks: magic, version, header, the path's blocks.
    fn write_head<W: std::io::Write>(
        &self,
        w: &mut CrcWriter<W>,
        n_nodes: u64,
        n_next: u64,
    ) -> std::io::Result<()> {
        let header =
            serde_json::to_vec(&self.header(n_nodes, n_next)).map_err(std::io::Error::other)?;
        w.write_all(MAGIC)?;
        w.write_all(&FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(header.len() as u32).to_le_bytes())?;
        w.write_all(&header)?;
        let mut raw = Vec::new();
        for points in self.path.chunks(BLOCK) {
            raw.clear();
            for p in points {
                let m = pose_to_row_major(&p.base_from_target);
                let vals = [
                    p.t_s, m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10], m[3], m[7],
                    m[11], p.normal.x, p.normal.y, p.normal.z,
                ];
                for v in vals {
                    raw.extend_from_slice(&v.to_le_bytes());
                }
            }
            write_block(w, &raw)?;
        }
        Ok(())
    }
}

/// One node block's raw bytes: the columns of `nodes` (the first of them node `first`), then
/// the successor rows of those before the last sampling point `last`, which `rows` holds in
/// order from the block's first node (`width` entries each, absolute indices).
fn encode_node_block(
    nodes: &[PlanNode],
    first: usize,
    rows: &[u32],
    last: u32,
    width: usize,
    raw: &mut Vec<u8>,
) {
    raw.clear();
    raw.extend(nodes.iter().flat_map(|nd| nd.i.to_le_bytes()));
    raw.extend(nodes.iter().map(|nd| nd.k as i8 as u8));
    raw.extend(nodes.iter().flat_map(|nd| nd.j.to_le_bytes()));
    raw.extend(nodes.iter().map(|nd| nd.branch));
    raw.extend(nodes.iter().map(|nd| nd.l as u8));
    for joint in 0..7 {
        for byte in 0..8 {
            raw.extend(nodes.iter().map(|nd| nd.q[joint].to_le_bytes()[byte]));
        }
    }
    for (dx, nd) in nodes.iter().enumerate() {
        if nd.i >= last {
            continue;
        }
        let x = first + dx;
        for &s in rows.get(dx * width..(dx + 1) * width).unwrap_or(&[]) {
            let v = if s == NO_NODE {
                0
            } else {
                (s as usize).wrapping_sub(x) as u32
            };
            raw.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// Writes a plan's node blocks as the planner finishes them, to an anonymous temporary file,
/// and then the whole plan file: the same bytes as [`Plan::write_to`] of the plan held in
/// memory, with only a block of nodes (and the layer being built) in memory at a time.
pub(super) struct BlockSink {
    tmp: std::io::BufWriter<std::fs::File>,
    raw: Vec<u8>,
    /// `2d + 1` (the forward pass sets it once it has chosen the start, whose `L` is `d`).
    pub(super) width: usize,
    last: u32,
    /// Nodes written so far (the global index of the first node still held).
    pub(super) written: usize,
    next_written: u64,
}

impl BlockSink {
    pub(super) fn new(last: u32) -> std::io::Result<Self> {
        Ok(Self {
            tmp: std::io::BufWriter::with_capacity(1 << 20, tempfile::tempfile()?),
            raw: Vec::new(),
            width: 1,
            last,
            written: 0,
            next_written: 0,
        })
    }

    /// Writes every whole block of `nodes` (node `self.written` first) below node `done`,
    /// whose successor rows `next` holds (from the same first node), and drops them from both;
    /// with `finish`, the rest too.
    pub(super) fn flush(
        &mut self,
        nodes: &mut Vec<PlanNode>,
        next: &mut Vec<u32>,
        done: usize,
        finish: bool,
    ) -> std::io::Result<()> {
        let mut at = 0;
        loop {
            let c = (nodes.len() - at).min(BLOCK);
            let whole = c == BLOCK && self.written + at + BLOCK <= done;
            if c == 0 || !(whole || finish) {
                break;
            }
            let chunk = &nodes[at..at + c];
            let rows_at = at * self.width;
            let with_rows = chunk.iter().filter(|nd| nd.i < self.last).count();
            let rows = next
                .get(rows_at..rows_at + with_rows * self.width)
                .unwrap_or(&[]);
            encode_node_block(
                chunk,
                self.written + at,
                rows,
                self.last,
                self.width,
                &mut self.raw,
            );
            write_raw_block(&mut self.tmp, &self.raw)?;
            self.next_written += (with_rows * self.width) as u64;
            at += c;
        }
        if at > 0 {
            nodes.drain(..at);
            let rows = (at * self.width).min(next.len());
            next.drain(..rows);
            self.written += at;
        }
        Ok(())
    }

    /// The whole file into `out` (after the last [`BlockSink::flush`] with `finish`); returns
    /// the number of nodes and of successor entries.
    pub(super) fn finish(
        mut self,
        head: &super::PlanHead,
        out: impl std::io::Write,
    ) -> std::io::Result<(u64, u64)> {
        use std::io::Write as _;
        use std::io::{Read, Seek};
        self.tmp.flush()?;
        let mut tmp = self.tmp.into_inner().map_err(|e| e.into_error())?;
        tmp.seek(std::io::SeekFrom::Start(0))?;
        let mut w = CrcWriter {
            inner: out,
            crc: crc32fast::Hasher::new(),
        };
        let (n_nodes, n_next) = (self.written as u64, self.next_written);
        head.write_head(&mut w, n_nodes, n_next)?;
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let got = tmp.read(&mut buf)?;
            if got == 0 {
                break;
            }
            w.write_all(&buf[..got])?;
        }
        let crc = w.crc.clone().finalize();
        w.inner.write_all(&crc.to_le_bytes())?;
        w.inner.flush()?;
        Ok((n_nodes, n_next))
    }
}

impl Plan {
    /// The plan in the binary format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.file_size_hint());
        // Writing into a Vec cannot fail.
        let _ = self.write_to(&mut out);
        out
    }

    fn file_size_hint(&self) -> usize {
        1024 + (self.path.len() * POINT_BYTES + self.nodes.len() * NODE_BYTES) / 2 + self.next.len()
    }

    /// Streams the plan in the binary format (version 2: compressed blocks, so memory beyond
    /// the plan stays at one block's).
    ///
    /// # Errors
    /// The writer's I/O errors.
    pub fn write_to(&self, w: impl std::io::Write) -> std::io::Result<()> {
        let mut w = CrcWriter {
            inner: w,
            crc: crc32fast::Hasher::new(),
        };
        self.head
            .write_head(&mut w, self.nodes.len() as u64, self.next.len() as u64)?;
        let last = self.path.len().saturating_sub(1) as u32;
        let width = (2 * self.d + 1).max(1) as usize;
        let mut raw = Vec::new();
        for (c, nodes) in self.nodes.chunks(BLOCK).enumerate() {
            let first = c * BLOCK;
            let rows = self.next.get(first * width..).unwrap_or(&[]);
            encode_node_block(nodes, first, rows, last, width, &mut raw);
            write_block(&mut w, &raw)?;
        }
        let crc = w.crc.clone().finalize();
        w.inner.write_all(&crc.to_le_bytes())?;
        w.inner.flush()
    }

    /// Reads a plan from the binary format, checking magic, version, checksum and structure.
    ///
    /// # Errors
    /// [`PlanFileError`] saying what is wrong.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PlanFileError> {
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(PlanFileError::NotAPlan);
        }
        let mut r = Reader { bytes, at: 8 };
        let version = r.u32()?;
        if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(PlanFileError::Version { found: version });
        }
        if bytes.len() < 20 {
            return Err(corrupt("truncated"));
        }
        let body = &bytes[..bytes.len() - 4];
        let stored = u32::from_le_bytes([
            bytes[bytes.len() - 4],
            bytes[bytes.len() - 3],
            bytes[bytes.len() - 2],
            bytes[bytes.len() - 1],
        ]);
        if crc32fast::hash(body) != stored {
            return Err(corrupt(
                "checksum mismatch (the file was modified or truncated)",
            ));
        }
        let mut r = Reader {
            bytes: body,
            at: 12,
        };
        let h_len = r.u32()? as usize;
        let header: PlanHeader =
            serde_json::from_slice(r.take(h_len)?).map_err(|e| corrupt(format!("header: {e}")))?;
        RobotModel::new(header.robot.clone()).map_err(|e| corrupt(format!("header robot: {e}")))?;
        let (path, nodes, next) = if version == 1 {
            read_v1(&mut r, &header)?
        } else {
            read_v2(&mut r, &header)?
        };
        if r.at != body.len() {
            return Err(corrupt("bytes after the last section"));
        }
        let plan = Self {
            head: header.into_head(path),
            nodes,
            next,
        };
        if let Some(c) = &plan.collision {
            c.setup()
                .map_err(|e| corrupt(format!("its scene does not validate: {e}")))?;
        }
        plan.check_structure()?;
        Ok(plan)
    }

    /// Structural consistency that every user of a plan relies on (indices in range, layers
    /// in order, table sizes); the verifier checks the kinematics.
    fn check_structure(&self) -> Result<(), PlanFileError> {
        let n = self
            .path
            .len()
            .checked_sub(1)
            .ok_or_else(|| corrupt("empty path"))?;
        if self.d < 0 || self.d > 2 * self.o() {
            return Err(corrupt(format!("d = {} out of range", self.d)));
        }
        if self.nodes.is_empty() || self.start as usize >= self.nodes.len() {
            return Err(corrupt("start node out of range"));
        }
        let mut prev_i = 0;
        let mut before_last = 0usize;
        for (x, nd) in self.nodes.iter().enumerate() {
            if (nd.i as usize) > n || nd.i < prev_i || nd.k.abs() > self.o() || nd.branch >= 8 {
                return Err(corrupt(format!("node {x} has invalid indices")));
            }
            if nd.j as usize >= self.param_values_rad.len() {
                return Err(corrupt(format!(
                    "node {x}: q7 sample {} out of range",
                    nd.j
                )));
            }
            prev_i = nd.i;
            if (nd.i as usize) < n {
                before_last += 1;
            }
        }
        if self.next.len() != before_last * (2 * self.d as usize + 1) {
            return Err(corrupt("successor table size does not match the nodes"));
        }
        if let Some(bad) = self
            .next
            .iter()
            .find(|&&s| s != NO_NODE && s as usize >= self.nodes.len())
        {
            return Err(corrupt(format!("successor index {bad} out of range")));
        }
        Ok(())
    }

    /// The plan in the documented JSON exchange format (held whole: [`write_export`] writes
    /// it a block of nodes at a time).
    pub fn export(&self) -> PlanExport {
        let w = 2 * self.d as usize + 1;
        let n = self.n();
        let mut e = self.head.export_head();
        e.nodes = self
            .nodes
            .iter()
            .enumerate()
            .map(|(x, nd)| {
                let row = if (nd.i as usize) < n {
                    &self.next[x * w..(x + 1) * w]
                } else {
                    &[]
                };
                export_node(nd, row)
            })
            .collect();
        e
    }
}

/// A node of the export, with its successor row (empty at the last point).
fn export_node(nd: &super::PlanNode, row: &[u32]) -> ExportNode {
    ExportNode {
        i: i64::from(nd.i),
        k: i64::from(nd.k),
        j: i64::from(nd.j),
        branch: i64::from(nd.branch),
        q: nd.q,
        l: i64::from(nd.l),
        next: row
            .iter()
            .map(|&s| if s == NO_NODE { -1 } else { i64::from(s) })
            .collect(),
    }
}

/// Writes the JSON export of the plan whose nodes `blocks` reads ([`Plan::export`], the same
/// bytes as `serde_json::to_writer` of it), a block of nodes at a time: a plan file's export
/// without the plan in memory ([`super::PlanBlocks`]).
///
/// # Errors
/// Why the nodes could not be read or the export written, in words.
pub fn write_export(
    blocks: &mut dyn super::NodeBlocks,
    out: &mut dyn std::io::Write,
) -> Result<(), String> {
    let head = blocks.head();
    let (w, n) = (2 * head.d as usize + 1, head.n());
    // The fields around the nodes, as serde writes them: the nodes go between the halves.
    let fields = serde_json::to_string(&head.export_head()).map_err(|e| e.to_string())?;
    let marker = ",\"nodes\":[]";
    let at = fields.find(marker).ok_or("the export has no node list")? + marker.len() - 1;
    let written = |e: std::io::Error| format!("cannot write the export: {e}");
    out.write_all(&fields.as_bytes()[..at]).map_err(written)?;
    let (mut nodes, mut next) = (Vec::new(), Vec::new());
    let mut first = true;
    while blocks.read_nodes(&mut nodes, &mut next)? > 0 {
        let mut r = 0;
        for nd in &nodes {
            let row = if (nd.i as usize) < n {
                r += w;
                next.get(r - w..r)
                    .ok_or("a block's successor rows are fewer than its nodes")?
            } else {
                &[]
            };
            if !first {
                out.write_all(b",").map_err(written)?;
            }
            first = false;
            serde_json::to_writer(&mut *out, &export_node(nd, row)).map_err(|e| e.to_string())?;
        }
    }
    out.write_all(&fields.as_bytes()[at..]).map_err(written)?;
    Ok(())
}

impl super::PlanHead {
    /// The export's fields but its nodes (none).
    fn export_head(&self) -> PlanExport {
        let param = self.parameter().name;
        PlanExport {
            format: "flexpath-plan-export".into(),
            version: 1,
            d: self.d,
            offsets_m: self.grid.offsets_m(),
            param: param.into(),
            param_values_rad: self.param_values_rad.clone(),
            q7_values_rad: (param == "q7").then(|| self.param_values_rad.clone()),
            times_s: self.path.iter().map(|p| p.t_s).collect(),
            poses: self
                .path
                .iter()
                .map(|p| pose_to_row_major(&p.base_from_target))
                .collect(),
            normals: self.path.iter().map(|p| p.normal.into()).collect(),
            q_min: self.limits.q_min_rad,
            q_max: self.limits.q_max_rad,
            qd_max: self.limits.qd_max_rad_s,
            start: i64::from(self.start),
            nodes: Vec::new(),
            collision: self.collision.clone(),
            geometry: self.robot.geometry.clone(),
            tool_geometry: self.robot.tool_geometry.clone(),
        }
    }
}

impl super::PlanHead {
    /// Refuses a plan made for another robot description.
    ///
    /// # Errors
    /// [`PlanFileError::WrongRobot`].
    pub fn check_robot(&self, model: &RobotModel) -> Result<(), PlanFileError> {
        if &self.robot != model.spec() {
            return Err(PlanFileError::WrongRobot {
                planned: self.robot.name.clone(),
                given: model.name().to_string(),
            });
        }
        Ok(())
    }
}

/// The JSON export (`flexpath plan --export-json`), exactly the schema of the planner issue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanExport {
    /// `"flexpath-plan-export"`.
    pub format: String,
    /// 1.
    pub version: u32,
    /// Guaranteed step bound, offset indices.
    pub d: i32,
    /// `2o + 1` offsets, index 0 is `k = -o`, metres.
    pub offsets_m: Vec<f64>,
    /// The redundancy parameter, `"q7"` (Franka) or `"psi"` (SRS arms).
    pub param: String,
    /// `m` samples of the parameter, rad.
    pub param_values_rad: Vec<f64>,
    /// The same samples under their old name, for q7 plans only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q7_values_rad: Option<Vec<f64>>,
    /// `n + 1` times, seconds.
    pub times_s: Vec<f64>,
    /// Nominal target poses, row-major 4x4.
    pub poses: Vec<[f64; 16]>,
    /// Normals.
    pub normals: Vec<[f64; 3]>,
    /// Enforced lower position limits.
    pub q_min: [f64; 7],
    /// Enforced upper position limits.
    pub q_max: [f64; 7],
    /// Enforced velocity limits.
    pub qd_max: [f64; 7],
    /// Start node index.
    pub start: i64,
    /// The reachable nodes.
    pub nodes: Vec<ExportNode>,
    /// The collision checking the plan was made with: clearance, self-collision, tube, and
    /// the scene's objects (absent: joint limits only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision: Option<PlanCollision>,
    /// The robot's capsules and the tool's (absent for robots without collision geometry).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<crate::collision::ArmGeometry>,
    /// The tool's collision geometry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_geometry: Option<crate::collision::ToolGeometry>,
}

/// One node of the JSON export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportNode {
    /// Sampling point.
    pub i: i64,
    /// Offset index.
    pub k: i64,
    /// Parameter sample.
    pub j: i64,
    /// Branch id.
    pub branch: i64,
    /// Joint angles.
    pub q: [f64; 7],
    /// `L`.
    #[serde(rename = "L")]
    pub l: i64,
    /// `2d + 1` successor indices for `k' = k - d ..= k + d`, `-1` outside `-o..=o`; empty at
    /// the last point.
    pub next: Vec<i64>,
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], PlanFileError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| corrupt("truncated"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, PlanFileError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f64(&mut self) -> Result<f64, PlanFileError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }
}

/// One point from its 16 values (`t, R row-major, p, normal`).
pub(super) fn point_from(v: &[f64]) -> PathPoint {
    let rot = Matrix3::new(v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9]);
    PathPoint {
        t_s: v[0],
        base_from_target: Pose::from_parts(
            Translation3::new(v[10], v[11], v[12]),
            Rotation3::from_matrix_unchecked(rot),
        ),
        normal: Vector3::new(v[13], v[14], v[15]),
    }
}

type Sections = (Vec<PathPoint>, Vec<PlanNode>, Vec<u32>);

/// The sections of a version 1 file (uncompressed).
fn read_v1(r: &mut Reader<'_>, header: &PlanHeader) -> Result<Sections, PlanFileError> {
    let sizes = (header.n_points as usize)
        .checked_mul(POINT_BYTES)
        .zip((header.n_nodes as usize).checked_mul(NODE_BYTES))
        .zip((header.n_next as usize).checked_mul(4));
    let Some(((pb, nb), xb)) = sizes else {
        return Err(corrupt("sizes overflow"));
    };
    if r.at + pb + nb + xb != r.bytes.len() {
        return Err(corrupt("section sizes do not match the file length"));
    }
    let mut path = Vec::with_capacity(header.n_points as usize);
    for _ in 0..header.n_points {
        let v: Vec<f64> = (0..16).map(|_| r.f64()).collect::<Result<_, _>>()?;
        path.push(point_from(&v));
    }
    let mut nodes = Vec::with_capacity(header.n_nodes as usize);
    for _ in 0..header.n_nodes {
        let i = r.u32()?;
        let k = r.u32()? as i32;
        let j = r.u32()?;
        let tail = r.take(4)?;
        let (branch, l) = (tail[0], tail[1] as i8);
        let mut q = [0.0; 7];
        for v in &mut q {
            *v = r.f64()?;
        }
        nodes.push(PlanNode {
            i,
            k,
            j,
            branch,
            l,
            q,
        });
    }
    let next: Vec<u32> = (0..header.n_next)
        .map(|_| r.u32())
        .collect::<Result<_, _>>()?;
    Ok((path, nodes, next))
}

/// Writes one block: raw length, compressed length, the zstd frame.
fn write_block<W: std::io::Write>(w: &mut CrcWriter<W>, raw: &[u8]) -> std::io::Result<()> {
    write_raw_block(w, raw)
}

/// [`write_block`] to any writer.
fn write_raw_block(w: &mut impl std::io::Write, raw: &[u8]) -> std::io::Result<()> {
    let mut z = zstd::bulk::Compressor::new(ZSTD_LEVEL)?;
    // Each frame carries its own checksum of the raw data too: a block changed under a
    // recomputed file checksum is still refused.
    z.set_parameter(zstd::zstd_safe::CParameter::ChecksumFlag(true))?;
    let packed = z.compress(raw)?;
    w.write_all(&(raw.len() as u32).to_le_bytes())?;
    w.write_all(&(packed.len() as u32).to_le_bytes())?;
    w.write_all(&packed)
}

/// Reads one block that must decompress to `raw_len` bytes exactly (the decoder's output is
/// cut at that length: a block never makes more memory than its own size says).
fn read_block(r: &mut Reader<'_>, raw_len: usize, what: &str) -> Result<Vec<u8>, PlanFileError> {
    let stored = r.u32()? as usize;
    let comp_len = r.u32()? as usize;
    if stored != raw_len {
        return Err(corrupt(format!(
            "{what}: block of {stored} bytes where {raw_len} were expected"
        )));
    }
    let packed = r.take(comp_len)?;
    let mut out = Vec::with_capacity(raw_len.min(64 * comp_len + 1024));
    unpack(packed, raw_len, what, &mut out)?;
    Ok(out)
}

/// Decompresses one block's zstd frame into `out` (cleared first), which must come to exactly
/// `raw_len` bytes.
pub(super) fn unpack(
    packed: &[u8],
    raw_len: usize,
    what: &str,
    out: &mut Vec<u8>,
) -> Result<(), PlanFileError> {
    use std::io::Read;
    out.clear();
    zstd::stream::read::Decoder::with_buffer(packed)
        .map_err(|e| corrupt(format!("{what}: {e}")))?
        .take(raw_len as u64 + 1)
        .read_to_end(out)
        .map_err(|e| corrupt(format!("{what}: {e}")))?;
    if out.len() != raw_len {
        return Err(corrupt(format!(
            "{what}: decompressed to {} bytes, not {raw_len}",
            out.len()
        )));
    }
    Ok(())
}

pub(super) fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// The sections of a version 2 file (compressed blocks).
fn read_v2(r: &mut Reader<'_>, header: &PlanHeader) -> Result<Sections, PlanFileError> {
    let n_points = usize::try_from(header.n_points).map_err(|_| corrupt("sizes overflow"))?;
    let n_nodes = usize::try_from(header.n_nodes).map_err(|_| corrupt("sizes overflow"))?;
    let n_next = usize::try_from(header.n_next).map_err(|_| corrupt("sizes overflow"))?;
    if header.d < 0 || header.d > 2 * header.grid.offset_steps as i32 {
        return Err(corrupt(format!("d = {} out of range", header.d)));
    }
    let width = (2 * header.d + 1) as usize;
    // What the header claims must be plausible for a file of this length (zstd packs these
    // sections 2-3x; a claim of more than 64x is a forged header, not a plan).
    let claimed = n_points
        .checked_mul(POINT_BYTES)
        .zip(n_nodes.checked_mul(NODE_COLUMN_BYTES))
        .zip(n_next.checked_mul(4))
        .and_then(|((a, b), c)| a.checked_add(b)?.checked_add(c));
    match claimed {
        Some(c) if c <= 64 * r.bytes.len() + (1 << 20) => {}
        _ => {
            return Err(corrupt(
                "the header's sizes are not plausible for a file of this length",
            ))
        }
    }
    let last = n_points.saturating_sub(1) as u32;
    let mut path = Vec::with_capacity(n_points);
    let mut done = 0;
    while done < n_points {
        let c = (n_points - done).min(BLOCK);
        let raw = read_block(r, c * POINT_BYTES, "path block")?;
        let mut v = [0.0; 16];
        for p in raw.chunks_exact(POINT_BYTES) {
            for (k, b) in p.chunks_exact(8).enumerate() {
                v[k] = f64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
            }
            path.push(point_from(&v));
        }
        done += c;
    }
    let mut nodes = Vec::with_capacity(n_nodes);
    let mut next = Vec::with_capacity(n_next);
    while nodes.len() < n_nodes {
        let first = nodes.len();
        let c = (n_nodes - first).min(BLOCK);
        // The block's length depends on how many of its nodes have successor rows, which
        // its own `i` column says: read the raw length first.
        let save = r.at;
        let stored = r.u32()? as usize;
        r.at = save;
        let rows_bytes = node_rows_bytes(stored, first, c, width)?;
        let raw = read_block(r, c * NODE_COLUMN_BYTES + rows_bytes, "node block")?;
        decode_node_block(&raw, first, c, last, width, &mut nodes, &mut next)?;
    }
    if next.len() != n_next {
        return Err(corrupt("successor table size does not match the header"));
    }
    Ok((path, nodes, next))
}

/// The bytes of a node block's successor rows, from its raw length (`stored`) and its node
/// count `c`.
pub(super) fn node_rows_bytes(
    stored: usize,
    first: usize,
    c: usize,
    width: usize,
) -> Result<usize, PlanFileError> {
    stored
        .checked_sub(c * NODE_COLUMN_BYTES)
        .filter(|b| b % (4 * width) == 0 && b / (4 * width) <= c)
        .ok_or_else(|| corrupt(format!("node block at node {first}: wrong length")))
}

/// Decodes a node block of `c` nodes, the first of them node `first`, appending its nodes
/// and its successor rows (absolute indices, [`NO_NODE`] for none) to `nodes` and `next`.
/// `last` is the last sampling point's index (its nodes have no row), `width` is `2d + 1`.
pub(super) fn decode_node_block(
    raw: &[u8],
    first: usize,
    c: usize,
    last: u32,
    width: usize,
    nodes: &mut Vec<PlanNode>,
    next: &mut Vec<u32>,
) -> Result<(), PlanFileError> {
    let start = nodes.len();
    let (i_col, rest) = raw.split_at(4 * c);
    let (k_col, rest) = rest.split_at(c);
    let (j_col, rest) = rest.split_at(4 * c);
    let (b_col, rest) = rest.split_at(c);
    let (l_col, rest) = rest.split_at(c);
    let (q_cols, rows) = rest.split_at(56 * c);
    let mut with_rows = 0;
    for x in 0..c {
        let mut q = [0.0; 7];
        for (joint, v) in q.iter_mut().enumerate() {
            let mut b = [0u8; 8];
            for (byte, out) in b.iter_mut().enumerate() {
                *out = q_cols[(joint * 8 + byte) * c + x];
            }
            *v = f64::from_le_bytes(b);
        }
        let i = le_u32(&i_col[4 * x..]);
        with_rows += usize::from(i < last);
        nodes.push(PlanNode {
            i,
            k: i32::from(k_col[x] as i8),
            j: le_u32(&j_col[4 * x..]),
            branch: b_col[x],
            l: l_col[x] as i8,
            q,
        });
    }
    if with_rows * width * 4 != rows.len() {
        return Err(corrupt(format!(
            "node block at node {first}: successor rows do not match its nodes"
        )));
    }
    let mut at = 0;
    for dx in 0..c {
        if nodes[start + dx].i >= last {
            continue;
        }
        let x = first + dx;
        for _ in 0..width {
            let v = le_u32(&rows[at..]) as usize;
            at += 4;
            next.push(if v == 0 {
                NO_NODE
            } else {
                x.checked_add(v)
                    .and_then(|s| u32::try_from(s).ok())
                    .filter(|&s| s != NO_NODE)
                    .ok_or_else(|| corrupt(format!("node {x}: successor out of range")))?
            });
        }
    }
    Ok(())
}

/// Forwards writes and keeps a running CRC-32 of them.
struct CrcWriter<W: std::io::Write> {
    inner: W,
    crc: crc32fast::Hasher,
}

impl<W: std::io::Write> CrcWriter<W> {
    fn write_all(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.crc.update(b);
        self.inner.write_all(b)
    }
}

impl<W: std::io::Write> std::io::Write for CrcWriter<W> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(b)?;
        self.crc.update(&b[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}
