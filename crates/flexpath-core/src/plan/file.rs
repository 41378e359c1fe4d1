//! Plan files: a versioned binary format, and the JSON export for third-party checking.
//!
//! Binary layout, version 1 (all integers and floats little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `FLEXPLAN` |
//! | 4 | format version, `u32` (1) |
//! | 4 | header length `h`, `u32` |
//! | h | header, UTF-8 JSON ([`PlanHeader`]: robot, grid, policy, limits, `d`, sizes, parameter samples) |
//! | 128 per point | `t, R (row-major 3x3), p, normal`: 16 `f64` |
//! | 72 per node | `i u32, k i32, j u32, branch u8, L i8, 2 bytes padding, q 7 f64` |
//! | 4 per entry | successor table, `u32` (`0xFFFFFFFF` = none) |
//! | 4 | CRC-32 (IEEE) of every byte before it |
//!
//! From numpy: read the header length at offset 12, then `np.frombuffer` with the dtypes
//! `('<f8', 16)`, `[('i','<u4'),('k','<i4'),('j','<u4'),('branch','u1'),('L','i1'),('pad','V2'),('q','<f8',7)]`
//! and `'<u4'` at the offsets the header's sizes give.

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use super::{EnforcedLimits, GridSpec, Plan, PlanCollision, PlanNode, PolicyRule, NO_NODE};
use crate::path::PathPoint;
use crate::pose::{pose_to_row_major, Pose};
use crate::robot::{RobotModel, RobotSpec};

/// First bytes of every plan file.
pub const MAGIC: &[u8; 8] = b"FLEXPLAN";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

const POINT_BYTES: usize = 16 * 8;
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

/// Why a plan file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanFileError {
    /// Not a plan file.
    #[error("not a flexpath plan file (the first bytes are not `FLEXPLAN`)")]
    NotAPlan,
    /// Written by another format version.
    #[error(
        "plan file format version {found}, but this flexpath reads version {FORMAT_VERSION}: \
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

fn corrupt(reason: impl Into<String>) -> PlanFileError {
    PlanFileError::Corrupt(reason.into())
}

impl Plan {
    fn header(&self) -> PlanHeader {
        PlanHeader {
            robot: self.robot.clone(),
            grid: self.grid.clone(),
            policy: self.policy,
            limits: self.limits,
            d: self.d,
            d_max: self.d_max,
            start: self.start,
            n_points: self.path.len() as u64,
            n_nodes: self.nodes.len() as u64,
            n_next: self.next.len() as u64,
            param_values_rad: self.param_values_rad.clone(),
            collision: self.collision.clone(),
        }
    }

    /// The plan in the binary format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.file_size_hint());
        // Writing into a Vec cannot fail.
        let _ = self.write_to(&mut out);
        out
    }

    fn file_size_hint(&self) -> usize {
        1024 + self.path.len() * POINT_BYTES + self.nodes.len() * NODE_BYTES + 4 * self.next.len()
    }

    /// Streams the plan in the binary format (no copy of the whole file in memory).
    ///
    /// # Errors
    /// The writer's I/O errors.
    pub fn write_to(&self, w: impl std::io::Write) -> std::io::Result<()> {
        let mut w = CrcWriter {
            inner: w,
            crc: crc32fast::Hasher::new(),
        };
        let header = serde_json::to_vec(&self.header()).map_err(std::io::Error::other)?;
        w.write_all(MAGIC)?;
        w.write_all(&FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(header.len() as u32).to_le_bytes())?;
        w.write_all(&header)?;
        let mut buf = Vec::with_capacity(64 * 1024);
        for p in &self.path {
            let m = pose_to_row_major(&p.base_from_target);
            let vals = [
                p.t_s, m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10], m[3], m[7], m[11],
                p.normal.x, p.normal.y, p.normal.z,
            ];
            for v in vals {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.flush_buf(&mut buf)?;
        }
        for nd in &self.nodes {
            buf.extend_from_slice(&nd.i.to_le_bytes());
            buf.extend_from_slice(&nd.k.to_le_bytes());
            buf.extend_from_slice(&nd.j.to_le_bytes());
            buf.push(nd.branch);
            buf.push(nd.l as u8);
            buf.extend_from_slice(&[0, 0]);
            for v in nd.q {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.flush_buf(&mut buf)?;
        }
        for s in &self.next {
            buf.extend_from_slice(&s.to_le_bytes());
            w.flush_buf(&mut buf)?;
        }
        w.write_all(&buf)?;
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
        if version != FORMAT_VERSION {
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
        let sizes = (header.n_points as usize)
            .checked_mul(POINT_BYTES)
            .zip((header.n_nodes as usize).checked_mul(NODE_BYTES))
            .zip((header.n_next as usize).checked_mul(4));
        let Some(((pb, nb), xb)) = sizes else {
            return Err(corrupt("sizes overflow"));
        };
        if r.at + pb + nb + xb != body.len() {
            return Err(corrupt("section sizes do not match the file length"));
        }
        let mut path = Vec::with_capacity(header.n_points as usize);
        for _ in 0..header.n_points {
            let v: Vec<f64> = (0..16).map(|_| r.f64()).collect::<Result<_, _>>()?;
            let rot = Matrix3::new(v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9]);
            path.push(PathPoint {
                t_s: v[0],
                base_from_target: Pose::from_parts(
                    Translation3::new(v[10], v[11], v[12]),
                    Rotation3::from_matrix_unchecked(rot),
                ),
                normal: Vector3::new(v[13], v[14], v[15]),
            });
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
        let plan = Self {
            robot: header.robot,
            grid: header.grid,
            policy: header.policy,
            limits: header.limits,
            path,
            param_values_rad: header.param_values_rad,
            d: header.d,
            d_max: header.d_max,
            start: header.start,
            nodes,
            next,
            collision: header.collision,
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

    /// The plan in the documented JSON exchange format.
    pub fn export(&self) -> PlanExport {
        let w = 2 * self.d + 1;
        let n = self.n();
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
            nodes: self
                .nodes
                .iter()
                .enumerate()
                .map(|(x, nd)| ExportNode {
                    i: i64::from(nd.i),
                    k: i64::from(nd.k),
                    j: i64::from(nd.j),
                    branch: i64::from(nd.branch),
                    q: nd.q,
                    l: i64::from(nd.l),
                    next: if (nd.i as usize) < n {
                        self.next[x * w as usize..(x + 1) * w as usize]
                            .iter()
                            .map(|&s| if s == NO_NODE { -1 } else { i64::from(s) })
                            .collect()
                    } else {
                        Vec::new()
                    },
                })
                .collect(),
            collision: self.collision.clone(),
            geometry: self.robot.geometry.clone(),
            tool_geometry: self.robot.tool_geometry.clone(),
        }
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

    /// Writes `buf` out once it holds 60 KiB, and empties it.
    fn flush_buf(&mut self, buf: &mut Vec<u8>) -> std::io::Result<()> {
        if buf.len() >= 60 * 1024 {
            self.write_all(buf)?;
            buf.clear();
        }
        Ok(())
    }
}
