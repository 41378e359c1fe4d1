//! Triangle meshes in scenes (a patient's body from a 3D scan): reading STL (binary and
//! ASCII) and Wavefront OBJ, cleaning (duplicate vertices merged, degenerate and repeated
//! triangles dropped, closed meshes oriented outward), and the planner's exact distances
//! from a segment to the mesh through a bounding-volume hierarchy.
//!
//! A *closed* mesh (every edge shared by exactly two triangles, consistently oriented) is a
//! solid: a segment inside it is in collision, found by ray parity. Any other mesh is a
//! surface: the robot may not cross it (a certified edge cannot pass through a surface), but
//! nothing tells its two sides apart.
//!
//! The parsers are written here rather than taken from a crate so that every error names the
//! facet, the line or the vertex that is wrong. Queries do not allocate (the guard runs them
//! in the 1 kHz loop).

use std::collections::HashMap;

use nalgebra::Vector3;

use super::geometry::{point_segment_sq, segment_segment_sq};

type V3 = Vector3<f64>;

/// Most triangles a scene's mesh may have (a plan file carries its mesh).
pub const MAX_TRIANGLES: usize = 2_000_000;
/// Largest mesh file read, bytes.
pub const MAX_FILE_BYTES: u64 = 1 << 30;
/// Triangles per leaf of the hierarchy.
const LEAF: usize = 4;
/// Depth bound of the traversal stacks (median splits give about log2(n / LEAF)).
const STACK: usize = 96;

/// A mesh as read from a file: vertices (the file's units) and triangles (vertex indices).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RawMesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles, as indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

/// Reads an STL (binary or ASCII) or OBJ file's bytes; `name` (the file name) picks the format
/// by its extension. Errors say where the file is wrong.
///
/// # Errors
/// A message naming the facet, line or vertex.
pub fn read_mesh(bytes: &[u8], name: &str) -> Result<RawMesh, String> {
    let lower = name.to_ascii_lowercase();
    let mesh = if lower.ends_with(".stl") {
        read_stl(bytes)?
    } else if lower.ends_with(".obj") {
        read_obj(bytes)?
    } else {
        return Err("unknown mesh format (the file name must end in .stl or .obj)".into());
    };
    if mesh.triangles.is_empty() {
        return Err("the file has no triangles".into());
    }
    Ok(mesh)
}

fn read_stl(bytes: &[u8]) -> Result<RawMesh, String> {
    if bytes.len() >= 84 {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
        if bytes.len() as u64 == 84 + 50 * n {
            return read_binary_stl(bytes, n as usize);
        }
    }
    let head = bytes
        .iter()
        .take(512)
        .skip_while(|b| b.is_ascii_whitespace());
    let starts_solid = head.take(5).copied().eq(b"solid".iter().copied());
    if !starts_solid {
        return Err(match bytes.len() {
            0..=83 => format!(
                "not an STL file: {} bytes is shorter than a binary STL's 84-byte header, and it does not start with `solid` (ASCII STL)",
                bytes.len()
            ),
            len => {
                let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
                format!(
                    "not an STL file: a binary STL whose header says {n} facets has 84 + 50 x {n} = {} bytes, this file has {len} (truncated?), and it does not start with `solid` (ASCII STL)",
                    84 + 50 * n
                )
            }
        });
    }
    let text = std::str::from_utf8(bytes).map_err(|e| {
        format!("starts with `solid` but is neither a binary STL (its size does not match its facet count) nor UTF-8 text ({e})")
    })?;
    read_ascii_stl(text)
}

fn read_binary_stl(bytes: &[u8], n: usize) -> Result<RawMesh, String> {
    if n > MAX_TRIANGLES {
        return Err(format!(
            "{n} facets: at most {MAX_TRIANGLES} (decimate the scan first, e.g. quadric edge collapse in MeshLab or Blender)"
        ));
    }
    let mut mesh = RawMesh {
        vertices: Vec::with_capacity(3 * n),
        triangles: Vec::with_capacity(n),
    };
    for f in 0..n {
        let rec = &bytes[84 + 50 * f..84 + 50 * (f + 1)];
        for v in 0..3 {
            let mut p = [0.0; 3];
            for (c, x) in p.iter_mut().enumerate() {
                let o = 12 + 12 * v + 4 * c;
                *x = f64::from(f32::from_le_bytes([
                    rec[o],
                    rec[o + 1],
                    rec[o + 2],
                    rec[o + 3],
                ]));
            }
            if !p.iter().all(|x| x.is_finite()) {
                return Err(format!("facet {}: vertex {} is {p:?}", f + 1, v + 1));
            }
            mesh.vertices.push(p);
        }
        let b = (3 * f) as u32;
        mesh.triangles.push([b, b + 1, b + 2]);
    }
    Ok(mesh)
}

fn parse_numbers<const N: usize>(
    words: &mut std::str::SplitWhitespace<'_>,
    line: usize,
    what: &str,
) -> Result<[f64; N], String> {
    let mut out = [0.0; N];
    for x in &mut out {
        let w = words
            .next()
            .ok_or_else(|| format!("line {line}: {what} needs {N} numbers"))?;
        *x = w
            .parse::<f64>()
            .map_err(|_| format!("line {line}: `{w}` is not a number"))?;
        if !x.is_finite() {
            return Err(format!("line {line}: {what} {w} is not finite"));
        }
    }
    Ok(out)
}

fn read_ascii_stl(text: &str) -> Result<RawMesh, String> {
    let mut mesh = RawMesh::default();
    let mut in_loop: Option<(usize, usize)> = None; // (line, vertices so far)
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let mut words = line.split_whitespace();
        match words.next() {
            Some("outer") => {
                if in_loop.is_some() {
                    return Err(format!("line {ln}: `outer loop` inside another loop"));
                }
                in_loop = Some((ln, 0));
            }
            Some("vertex") => {
                let Some((_, k)) = in_loop.as_mut() else {
                    return Err(format!("line {ln}: `vertex` outside `outer loop`"));
                };
                mesh.vertices
                    .push(parse_numbers::<3>(&mut words, ln, "a vertex")?);
                *k += 1;
            }
            Some("endloop") => {
                let Some((start, k)) = in_loop.take() else {
                    return Err(format!("line {ln}: `endloop` without `outer loop`"));
                };
                if k != 3 {
                    return Err(format!(
                        "line {start}: a facet with {k} vertices (STL facets are triangles)"
                    ));
                }
                let b = (mesh.vertices.len() - 3) as u32;
                mesh.triangles.push([b, b + 1, b + 2]);
                if mesh.triangles.len() > MAX_TRIANGLES {
                    return Err(format!("more than {MAX_TRIANGLES} facets (decimate the scan first, e.g. quadric edge collapse in MeshLab or Blender)"));
                }
            }
            _ => {}
        }
    }
    if let Some((start, _)) = in_loop {
        return Err(format!(
            "line {start}: `outer loop` never closed (truncated file?)"
        ));
    }
    Ok(mesh)
}

fn read_obj(bytes: &[u8]) -> Result<RawMesh, String> {
    let text = std::str::from_utf8(bytes).map_err(|e| format!("not UTF-8 text ({e})"))?;
    let mut mesh = RawMesh::default();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        let line = line.split('#').next().unwrap_or("");
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => mesh
                .vertices
                .push(parse_numbers::<3>(&mut words, ln, "a vertex")?),
            Some("f") => {
                let n = mesh.vertices.len() as i64;
                let mut refs = Vec::new();
                for w in words {
                    let head = w.split('/').next().unwrap_or("");
                    let k: i64 = head
                        .parse()
                        .map_err(|_| format!("line {ln}: `{w}` is not a vertex reference"))?;
                    let idx = if k > 0 { k - 1 } else { n + k };
                    if k == 0 || idx < 0 || idx >= n {
                        return Err(format!(
                            "line {ln}: the face refers to vertex {k}, but {n} vertices are defined before it"
                        ));
                    }
                    refs.push(idx as u32);
                }
                if refs.len() < 3 {
                    return Err(format!("line {ln}: a face needs at least 3 vertices"));
                }
                // Polygons become fans around their first vertex.
                for w in refs[1..].windows(2) {
                    mesh.triangles.push([refs[0], w[0], w[1]]);
                }
                if mesh.triangles.len() > MAX_TRIANGLES {
                    return Err(format!("more than {MAX_TRIANGLES} triangles (decimate the scan first, e.g. quadric edge collapse in MeshLab or Blender)"));
                }
            }
            _ => {}
        }
    }
    Ok(mesh)
}

/// How a cleaned mesh's triangles fit together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topology {
    /// Every edge is shared by exactly two triangles, consistently oriented: a solid.
    Closed,
    /// Some edges belong to one triangle only: a surface.
    Open {
        /// Edges of one triangle.
        boundary_edges: usize,
    },
    /// Some edges are shared by more than two triangles: a surface.
    NonManifold {
        /// Edges of more than two triangles.
        edges: usize,
    },
    /// Closed, but its triangles cannot be oriented consistently (a Klein bottle): a surface.
    NonOrientable,
}

/// A mesh after cleaning.
#[derive(Debug, Clone, PartialEq)]
pub struct CleanMesh {
    /// Vertices (duplicates merged).
    pub vertices: Vec<[f64; 3]>,
    /// Triangles (degenerate and repeated ones dropped; a closed mesh's oriented outward).
    pub triangles: Vec<[u32; 3]>,
    /// How the triangles fit together.
    pub topology: Topology,
    /// What cleaning changed or found, for the user (warnings).
    pub notes: Vec<String>,
}

/// Cleans a mesh: checks indices and values, merges vertices at identical positions, drops
/// triangles with a repeated vertex, zero area, or the same vertices as an earlier one,
/// finds the topology, and orients each closed part outward. Idempotent.
///
/// # Errors
/// A message naming the triangle or vertex.
pub fn clean(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<CleanMesh, String> {
    if triangles.len() > MAX_TRIANGLES {
        return Err(format!(
            "{} triangles: at most {MAX_TRIANGLES} (decimate the scan first)",
            triangles.len()
        ));
    }
    if let Some(i) = vertices
        .iter()
        .position(|v| !v.iter().all(|x| x.is_finite()))
    {
        return Err(format!("vertex {} is {:?}", i + 1, vertices[i]));
    }
    let n = vertices.len();
    if let Some((t, i)) = triangles
        .iter()
        .enumerate()
        .find_map(|(t, tri)| tri.iter().find(|&&i| i as usize >= n).map(|&i| (t, i)))
    {
        return Err(format!(
            "triangle {} refers to vertex {} of {n}",
            t + 1,
            u64::from(i) + 1
        ));
    }
    let mut notes = Vec::new();
    // Merge vertices at bit-identical positions (-0 and 0 alike).
    let key = |v: &[f64; 3]| v.map(|x| (x + 0.0).to_bits());
    let mut index: HashMap<[u64; 3], u32> = HashMap::with_capacity(n);
    let mut remap = Vec::with_capacity(n);
    let mut verts: Vec<[f64; 3]> = Vec::with_capacity(n);
    for v in vertices {
        let id = *index.entry(key(v)).or_insert_with(|| {
            verts.push(*v);
            (verts.len() - 1) as u32
        });
        remap.push(id);
    }
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(triangles.len());
    let mut seen: HashMap<[u32; 3], ()> = HashMap::with_capacity(triangles.len());
    let (mut degenerate, mut repeated) = (0usize, 0usize);
    for t in triangles {
        let t = t.map(|i| remap[i as usize]);
        let [p, q, r] = t.map(|i| V3::from(verts[i as usize]));
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || (q - p).cross(&(r - p)) == V3::zeros() {
            degenerate += 1;
            continue;
        }
        let mut sorted = t;
        sorted.sort_unstable();
        if seen.insert(sorted, ()).is_some() {
            repeated += 1;
            continue;
        }
        tris.push(t);
    }
    if degenerate > 0 {
        notes.push(format!(
            "{degenerate} degenerate triangles (zero area) dropped"
        ));
    }
    if repeated > 0 {
        notes.push(format!(
            "{repeated} triangles repeating an earlier one's vertices dropped"
        ));
    }
    if tris.is_empty() {
        return Err("no triangle with a non-zero area".into());
    }
    // Unused vertices are dropped too, the rest keep their order (so that cleaning is
    // idempotent and compact).
    let mut used = vec![u32::MAX; verts.len()];
    for t in &tris {
        for &i in t {
            used[i as usize] = 0;
        }
    }
    let mut compact = Vec::with_capacity(verts.len());
    for (i, u) in used.iter_mut().enumerate() {
        if *u == 0 {
            *u = compact.len() as u32;
            compact.push(verts[i]);
        }
    }
    for t in &mut tris {
        for i in t.iter_mut() {
            *i = used[*i as usize];
        }
    }
    let verts = compact;
    // Edges: the triangles using each (undirected) edge.
    let mut edges: HashMap<(u32, u32), arrayvec::ArrayVec<u32, 2>> =
        HashMap::with_capacity(tris.len() * 3 / 2 + 1);
    // Edges used by more than two triangles (each counted once).
    let mut over = std::collections::HashSet::new();
    for (ti, t) in tris.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            let key = (a.min(b), a.max(b));
            if edges.entry(key).or_default().try_push(ti as u32).is_err() {
                over.insert(key);
            }
        }
    }
    let boundary = edges.values().filter(|u| u.len() == 1).count();
    let topology = if !over.is_empty() {
        Topology::NonManifold { edges: over.len() }
    } else if boundary > 0 {
        Topology::Open {
            boundary_edges: boundary,
        }
    } else {
        orient(&verts, &mut tris, &edges, &mut notes)
    };
    match topology {
        Topology::Closed => {}
        Topology::Open { boundary_edges } => notes.push(format!(
            "open surface ({boundary_edges} edges belong to one triangle only): the robot may not cross it, but it is not a solid (a closed mesh is)"
        )),
        Topology::NonManifold { edges } => notes.push(format!(
            "non-manifold ({edges} edges are shared by more than two triangles): planned against as a surface, not a solid"
        )),
        Topology::NonOrientable => notes.push(
            "closed but not orientable: planned against as a surface, not a solid".into(),
        ),
    }
    let (lo, hi) = bounds(&verts);
    let extent = (hi - lo).norm();
    if extent > 20.0 {
        notes.push(format!(
            "{extent:.0} m across: is the file in millimetres? (scale = 0.001)"
        ));
    }
    Ok(CleanMesh {
        vertices: verts,
        triangles: tris,
        topology,
        notes,
    })
}

/// Orients a closed manifold mesh: each connected part consistently (flipping triangles to
/// match their neighbours across shared edges), then outward (positive enclosed volume).
fn orient(
    verts: &[[f64; 3]],
    tris: &mut [[u32; 3]],
    edges: &HashMap<(u32, u32), arrayvec::ArrayVec<u32, 2>>,
    notes: &mut Vec<String>,
) -> Topology {
    let n = tris.len();
    let mut part = vec![u32::MAX; n];
    let mut flips = 0usize;
    let mut outward_flips = 0usize;
    let mut queue = Vec::new();
    let mut parts = 0u32;
    for seed in 0..n {
        if part[seed] != u32::MAX {
            continue;
        }
        part[seed] = parts;
        queue.clear();
        queue.push(seed as u32);
        let mut members = Vec::new();
        while let Some(t) = queue.pop() {
            members.push(t);
            let tri = tris[t as usize];
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                let users = &edges[&(a.min(b), a.max(b))];
                let Some(&o) = users.iter().find(|&&u| u != t) else {
                    continue;
                };
                // Consistent when the neighbour runs the edge b -> a.
                let other = tris[o as usize];
                let same_way = (0..3).any(|f| other[f] == a && other[(f + 1) % 3] == b);
                if part[o as usize] == u32::MAX {
                    if same_way {
                        tris[o as usize].swap(1, 2);
                        flips += 1;
                    }
                    part[o as usize] = parts;
                    queue.push(o);
                } else if same_way {
                    return Topology::NonOrientable;
                }
            }
        }
        // Outward: the signed volume of the part is positive.
        let volume: f64 = members
            .iter()
            .map(|&t| {
                let [p, q, r] = tris[t as usize].map(|i| V3::from(verts[i as usize]));
                p.dot(&q.cross(&r))
            })
            .sum();
        if volume < 0.0 {
            for &t in &members {
                tris[t as usize].swap(1, 2);
            }
            outward_flips += members.len();
        }
        parts += 1;
    }
    if flips > 0 {
        notes.push(format!(
            "{flips} triangles turned to match their neighbours' orientation"
        ));
    }
    if outward_flips > 0 {
        notes.push(format!(
            "{outward_flips} triangles turned so that the normals point outward"
        ));
    }
    Topology::Closed
}

fn bounds(v: &[[f64; 3]]) -> (V3, V3) {
    let mut lo = V3::repeat(f64::INFINITY);
    let mut hi = V3::repeat(f64::NEG_INFINITY);
    for p in v {
        let p = V3::from(*p);
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    (lo, hi)
}

#[derive(Debug, Clone, PartialEq)]
struct Tri {
    v: [V3; 3],
    /// Unit normal (zero for a sliver too thin to have one: its edges are its distance).
    n: V3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Node {
    lo: V3,
    hi: V3,
    /// Leaf: first triangle; inner node: the right child (the left one follows the node).
    a: u32,
    /// Leaf: number of triangles; 0 for an inner node.
    count: u32,
}

/// A cleaned mesh prepared for distance queries: its triangles in a bounding-box hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshShape {
    tris: Vec<Tri>,
    nodes: Vec<Node>,
    solid: bool,
}

impl MeshShape {
    /// Builds the hierarchy (median splits along the longest axis of the centroids' box).
    pub fn new(mesh: &CleanMesh) -> Self {
        let mut tris: Vec<Tri> = mesh
            .triangles
            .iter()
            .map(|t| {
                let v = t.map(|i| V3::from(mesh.vertices[i as usize]));
                let c = (v[1] - v[0]).cross(&(v[2] - v[0]));
                let len = c.norm();
                let n = if len > 1e-14 { c / len } else { V3::zeros() };
                Tri { v, n }
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * tris.len() / LEAF + 1);
        build(&mut tris, 0, &mut nodes);
        Self {
            tris,
            nodes,
            solid: mesh.topology == Topology::Closed,
        }
    }

    /// Whether the mesh is a solid (closed and oriented).
    pub fn solid(&self) -> bool {
        self.solid
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// Whether there are no triangles (never, for a mesh built from a [`CleanMesh`]).
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// The box around the mesh (low and high corners).
    pub fn aabb(&self) -> (V3, V3) {
        (self.nodes[0].lo, self.nodes[0].hi)
    }

    /// A lower bound of the distance from the segment `a`-`b` to the mesh's surface, exact
    /// when it is at most `exact_below` (0 when they meet).
    pub fn surface_distance(&self, a: &V3, b: &V3, exact_below: f64) -> f64 {
        let mut stack = [(0u32, 0.0f64); STACK];
        let mut top = 1;
        let mut best2 = f64::INFINITY;
        let mut floor = f64::INFINITY;
        let seg = Seg {
            a: *a,
            b: *b,
            lo: a.inf(b),
            hi: a.sup(b),
            mid: (a + b) * 0.5,
            half: (b - a).norm() * 0.5,
        };
        let lb = |n: &Node| box_bound(n, &seg);
        stack[0] = (0, lb(&self.nodes[0]));
        while top > 0 {
            top -= 1;
            let (x, l) = stack[top];
            if l * l >= best2 {
                continue;
            }
            if l > exact_below {
                floor = floor.min(l);
                continue;
            }
            let node = &self.nodes[x as usize];
            if node.count > 0 {
                let s = node.a as usize;
                for t in &self.tris[s..s + node.count as usize] {
                    best2 = best2.min(segment_triangle_sq(a, b, t, best2));
                    if best2 == 0.0 {
                        return 0.0;
                    }
                }
            } else {
                let (l_, r_) = (x + 1, node.a);
                let (dl, dr) = (lb(&self.nodes[l_ as usize]), lb(&self.nodes[r_ as usize]));
                // Nearer child on top. The stack cannot overflow: its depth is the tree's.
                let (near, far) = if dl <= dr {
                    ((l_, dl), (r_, dr))
                } else {
                    ((r_, dr), (l_, dl))
                };
                if top + 2 <= STACK {
                    stack[top] = far;
                    stack[top + 1] = near;
                    top += 2;
                } else {
                    floor = floor.min(dl.min(dr));
                }
            }
        }
        best2.sqrt().min(floor)
    }

    /// Whether `x` lies inside the solid (always `false` for a surface mesh). Ray parity
    /// along fixed oblique directions; a ray that grazes an edge or a vertex is retried along
    /// the next one, and a point no ray settles counts as inside.
    pub fn contains(&self, x: &V3) -> bool {
        if !self.solid {
            return false;
        }
        let (lo, hi) = self.aabb();
        if (0..3).any(|c| x[c] < lo[c] || x[c] > hi[c]) {
            return false;
        }
        const DIRS: [[f64; 3]; 4] = [
            [0.3077, 0.7643, 0.5667],
            [-0.6812, 0.2291, 0.6953],
            [0.4470, -0.6108, -0.6535],
            [-0.2204, -0.8815, 0.4176],
        ];
        for d in DIRS {
            if let Some(c) = self.crossings(x, &V3::from(d).normalize()) {
                return c % 2 == 1;
            }
        }
        true
    }

    fn crossings(&self, x: &V3, d: &V3) -> Option<usize> {
        let inv = d.map(|c| 1.0 / c);
        let mut stack = [0u32; STACK];
        let mut top = 1;
        let mut count = 0;
        while top > 0 {
            top -= 1;
            let x_node = stack[top];
            let node = &self.nodes[x_node as usize];
            // Slab test of the half-line x + t d, t >= 0.
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for c in 0..3 {
                let (p, q) = ((node.lo[c] - x[c]) * inv[c], (node.hi[c] - x[c]) * inv[c]);
                t0 = t0.max(p.min(q));
                t1 = t1.min(p.max(q));
            }
            if t0 > t1 {
                continue;
            }
            if node.count > 0 {
                let s = node.a as usize;
                for t in &self.tris[s..s + node.count as usize] {
                    match ray_triangle(x, d, t) {
                        RayHit::Miss => {}
                        RayHit::Hit => count += 1,
                        RayHit::Unsure => return None,
                    }
                }
            } else if top + 2 <= STACK {
                stack[top] = node.a;
                stack[top + 1] = x_node + 1;
                top += 2;
            } else {
                return None;
            }
        }
        Some(count)
    }
}

fn build(tris: &mut [Tri], first: usize, nodes: &mut Vec<Node>) {
    let mut lo = V3::repeat(f64::INFINITY);
    let mut hi = V3::repeat(f64::NEG_INFINITY);
    let mut clo = lo;
    let mut chi = hi;
    for t in tris.iter() {
        for v in &t.v {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        let c = (t.v[0] + t.v[1] + t.v[2]) / 3.0;
        clo = clo.inf(&c);
        chi = chi.sup(&c);
    }
    let me = nodes.len();
    nodes.push(Node {
        lo,
        hi,
        a: first as u32,
        count: tris.len() as u32,
    });
    if tris.len() <= LEAF {
        return;
    }
    let ext = chi - clo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let m = tris.len() / 2;
    let key = |t: &Tri| t.v[0][axis] + t.v[1][axis] + t.v[2][axis];
    tris.select_nth_unstable_by(m, |p, q| key(p).total_cmp(&key(q)));
    let (left, right) = tris.split_at_mut(m);
    build(left, first, nodes);
    let r = nodes.len() as u32;
    build(right, first + m, nodes);
    nodes[me].a = r;
    nodes[me].count = 0;
}

/// A lower bound of the distance from the segment `a`-`b` to a box: the largest of the gap
/// between the segment's box and it, the midpoint's distance less the half length, and the
/// distance of the box's centre from the segment less its half diagonal (tight for the small
/// boxes near the leaves).
#[inline]
fn box_bound(n: &Node, seg: &Seg) -> f64 {
    let mut g2 = 0.0;
    let mut m2 = 0.0;
    for c in 0..3 {
        let g = (n.lo[c] - seg.hi[c]).max(seg.lo[c] - n.hi[c]).max(0.0);
        g2 += g * g;
        let m = (n.lo[c] - seg.mid[c]).max(seg.mid[c] - n.hi[c]).max(0.0);
        m2 += m * m;
    }
    let centre = (n.lo + n.hi) * 0.5;
    let ball = point_segment_sq(&centre, &seg.a, &seg.b).sqrt() - (n.hi - n.lo).norm() * 0.5;
    g2.sqrt().max(m2.sqrt() - seg.half).max(ball)
}

/// A query segment with its box, midpoint and half length.
struct Seg {
    a: V3,
    b: V3,
    lo: V3,
    hi: V3,
    mid: V3,
    half: f64,
}

/// Squared distance from the segment `a`-`b` to a triangle (0 when they meet); the face
/// tests are skipped when `best2` already beats them.
#[inline]
fn segment_triangle_sq(a: &V3, b: &V3, t: &Tri, best2: f64) -> f64 {
    let [p, q, r] = &t.v;
    let mut best = f64::INFINITY;
    if t.n != V3::zeros() {
        let (da, db) = (t.n.dot(&(a - p)), t.n.dot(&(b - p)));
        if da.min(db) * da.max(db) <= 0.0 && da != db {
            // The segment meets the plane: where?
            let x = a + (b - a) * (da / (da - db));
            if inside(&x, t) {
                return 0.0;
            }
        }
        for (x, s) in [(a, da), (b, db)] {
            if s * s < best.min(best2) && inside(x, t) {
                best = s * s;
            }
        }
    }
    for (u, v) in [(p, q), (q, r), (r, p)] {
        best = best.min(segment_segment_sq(a, b, u, v));
    }
    best
}

/// Whether the projection of `x` onto the triangle's plane lies in the triangle.
#[inline]
fn inside(x: &V3, t: &Tri) -> bool {
    (0..3).all(|e| {
        let (p, q) = (&t.v[e], &t.v[(e + 1) % 3]);
        (q - p).cross(&(x - p)).dot(&t.n) >= 0.0
    })
}

enum RayHit {
    Miss,
    Hit,
    Unsure,
}

/// Moller-Trumbore, with the grazing cases (near an edge, a vertex or the plane) unsure.
#[inline]
fn ray_triangle(x: &V3, d: &V3, t: &Tri) -> RayHit {
    let e1 = t.v[1] - t.v[0];
    let e2 = t.v[2] - t.v[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    let scale = e1.norm() * e2.norm();
    let s = x - t.v[0];
    if det.abs() <= 1e-12 * scale {
        // Parallel: unsure only when the ray runs in the triangle's plane.
        let n = e1.cross(&e2);
        return if n.dot(&s).abs() <= 1e-12 * scale * s.norm().max(1.0) {
            RayHit::Unsure
        } else {
            RayHit::Miss
        };
    }
    let inv = 1.0 / det;
    let u = s.dot(&p) * inv;
    let qv = s.cross(&e1);
    let v = d.dot(&qv) * inv;
    let w = 1.0 - u - v;
    let tt = e2.dot(&qv) * inv;
    let eps = 1e-9;
    if u < -eps || v < -eps || w < -eps || tt < -eps {
        return RayHit::Miss;
    }
    if u < eps || v < eps || w < eps || tt < eps {
        return RayHit::Unsure;
    }
    RayHit::Hit
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A closed, outward-oriented UV sphere (poles shared).
    pub(crate) fn sphere(c: [f64; 3], r: f64, rings: usize, segs: usize) -> RawMesh {
        let mut m = RawMesh::default();
        m.vertices.push([c[0], c[1], c[2] + r]);
        for i in 1..rings {
            let th = std::f64::consts::PI * i as f64 / rings as f64;
            for j in 0..segs {
                let ph = 2.0 * std::f64::consts::PI * j as f64 / segs as f64;
                m.vertices.push([
                    c[0] + r * th.sin() * ph.cos(),
                    c[1] + r * th.sin() * ph.sin(),
                    c[2] + r * th.cos(),
                ]);
            }
        }
        m.vertices.push([c[0], c[1], c[2] - r]);
        let last = (m.vertices.len() - 1) as u32;
        let at = |i: usize, j: usize| (1 + (i - 1) * segs + j % segs) as u32;
        for j in 0..segs {
            m.triangles.push([0, at(1, j), at(1, j + 1)]);
            m.triangles
                .push([last, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segs {
                m.triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                m.triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        m
    }

    /// Samples of the segment against samples of every triangle (an upper bound within the
    /// samples' spacing; nothing shared with the closed form above).
    fn brute(a: &V3, b: &V3, m: &CleanMesh) -> f64 {
        let mut best = f64::INFINITY;
        for t in &m.triangles {
            let [p, q, r] = t.map(|i| V3::from(m.vertices[i as usize]));
            for k in 0..=100 {
                let x = a + (b - a) * (k as f64 / 100.0);
                best = best.min(point_triangle(&x, &p, &q, &r));
            }
        }
        best
    }

    /// Point-triangle distance by minimising over a fine barycentric grid (slow, plain).
    fn point_triangle(x: &V3, p: &V3, q: &V3, r: &V3) -> f64 {
        let mut best = f64::INFINITY;
        let n = 24;
        for i in 0..=n {
            for j in 0..=n - i {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                let y = p + (q - p) * u + (r - p) * v;
                best = best.min((x - y).norm());
            }
        }
        best
    }

    #[test]
    fn distances_match_brute_force_and_never_exceed_it() {
        let raw = sphere([0.0, 0.0, 0.0], 0.2, 8, 12);
        let clean = clean(&raw.vertices, &raw.triangles).unwrap();
        assert_eq!(clean.topology, Topology::Closed);
        let shape = MeshShape::new(&clean);
        // parry (an implementation nobody here wrote) as the exact reference.
        let pm = parry3d_f64::shape::TriMesh::new(
            clean
                .vertices
                .iter()
                .map(|v| parry3d_f64::math::Vector::new(v[0], v[1], v[2]))
                .collect(),
            clean.triangles.clone(),
        )
        .unwrap();
        let pose = parry3d_f64::math::Pose::IDENTITY;
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for k in 0..400 {
            let a = V3::from_fn(|_, _| rng.random_range(-0.4..0.4));
            let b = a + V3::from_fn(|_, _| rng.random_range(-0.2..0.2));
            let exact = shape.surface_distance(&a, &b, f64::INFINITY);
            let v = |x: &V3| parry3d_f64::math::Vector::new(x.x, x.y, x.z);
            let seg = parry3d_f64::shape::Segment::new(v(&a), v(&b));
            let reference = parry3d_f64::query::distance(&pose, &pm, &pose, &seg)
                .unwrap()
                .distance;
            assert!(
                (exact - reference).abs() < 1e-9,
                "{exact} vs parry {reference}"
            );
            if k < 20 {
                // Plain sampling: an upper bound within its spacing.
                let sampled = brute(&a, &b, &clean);
                assert!(exact <= sampled + 1e-12, "{exact} > {sampled}");
                assert!(sampled - exact < 8e-3, "{exact} vs {sampled}");
            }
            // Cheap bounds never exceed the exact value, and are exact below the threshold.
            let lb = shape.surface_distance(&a, &b, 0.02);
            assert!(lb <= exact + 1e-15);
            if exact <= 0.02 {
                assert_eq!(lb, exact);
            }
        }
    }

    #[test]
    fn the_solid_tells_inside_from_outside() {
        let raw = sphere([0.1, -0.2, 0.3], 0.25, 10, 16);
        let clean = clean(&raw.vertices, &raw.triangles).unwrap();
        let shape = MeshShape::new(&clean);
        let c = V3::new(0.1, -0.2, 0.3);
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        for _ in 0..500 {
            let x = c + V3::from_fn(|_, _| rng.random_range(-0.4..0.4));
            let r = (x - c).norm();
            // The inscribed polyhedron lies between radius 0.25 cos(pi/10) and 0.25.
            if r < 0.23 {
                assert!(shape.contains(&x), "{x:?} at {r}");
            } else if r > 0.25 {
                assert!(!shape.contains(&x), "{x:?} at {r}");
            }
        }
        // Exactly at the centre, rays pass near vertices of a symmetric mesh: still inside.
        assert!(shape.contains(&c));
    }

    #[test]
    fn cleaning_merges_orients_and_reports() {
        // An STL-like soup: three vertices per triangle, every other one turned inward.
        let raw = sphere([0.0, 0.0, 0.0], 1.0, 6, 8);
        let mut soup = RawMesh::default();
        for (k, t) in raw.triangles.iter().enumerate() {
            let mut t = *t;
            if k % 2 == 1 {
                t.swap(1, 2);
            }
            for i in t {
                soup.vertices.push(raw.vertices[i as usize]);
            }
            let b = (soup.vertices.len() - 3) as u32;
            soup.triangles.push([b, b + 1, b + 2]);
        }
        soup.triangles.push(soup.triangles[0]); // repeated
        soup.vertices.push([0.0, 0.0, 0.0]);
        let z = (soup.vertices.len() - 1) as u32;
        soup.triangles.push([z, z, 0]); // degenerate
        let c = clean(&soup.vertices, &soup.triangles).unwrap();
        assert_eq!(c.topology, Topology::Closed);
        assert_eq!(c.vertices.len(), raw.vertices.len());
        assert_eq!(c.triangles.len(), raw.triangles.len());
        let text = c.notes.join("; ");
        assert!(text.contains("1 degenerate"), "{text}");
        assert!(text.contains("1 triangles repeating"), "{text}");
        assert!(text.contains("turned"), "{text}");
        // Idempotent, and outward: positive volume.
        let again = clean(&c.vertices, &c.triangles).unwrap();
        assert_eq!(again.triangles, c.triangles);
        assert!(again.notes.is_empty(), "{:?}", again.notes);
        // Dropping one triangle opens it.
        let open = clean(&c.vertices, &c.triangles[1..]).unwrap();
        assert_eq!(open.topology, Topology::Open { boundary_edges: 3 });
        assert!(!MeshShape::new(&open).solid());
        // A fin on an edge makes it non-manifold.
        let mut fin = c.clone();
        let [a, b, _] = fin.triangles[0];
        fin.vertices.push([5.0, 5.0, 5.0]);
        fin.triangles.push([a, b, (fin.vertices.len() - 1) as u32]);
        let nm = clean(&fin.vertices, &fin.triangles).unwrap();
        assert_eq!(nm.topology, Topology::NonManifold { edges: 1 });
    }

    fn binary_stl(m: &RawMesh) -> Vec<u8> {
        let mut out = vec![0u8; 80];
        out.extend((m.triangles.len() as u32).to_le_bytes());
        for t in &m.triangles {
            out.extend([0u8; 12]);
            for i in t {
                for x in m.vertices[*i as usize] {
                    out.extend((x as f32).to_le_bytes());
                }
            }
            out.extend([0u8; 2]);
        }
        out
    }

    #[test]
    fn stl_and_obj_read_the_same_mesh() {
        let raw = sphere([0.0, 0.0, 0.0], 0.5, 4, 6);
        let bin = read_mesh(&binary_stl(&raw), "x.STL").unwrap();
        let mut ascii = String::from("solid test\n");
        let mut obj = String::from("# a sphere\n");
        for v in &raw.vertices {
            obj.push_str(&format!("v {} {} {}\n", v[0], v[1], v[2]));
        }
        for t in &raw.triangles {
            ascii.push_str("facet normal 0 0 0\n outer loop\n");
            for i in t {
                let v = raw.vertices[*i as usize];
                ascii.push_str(&format!(
                    "  vertex {} {} {}\n",
                    v[0] as f32, v[1] as f32, v[2] as f32
                ));
            }
            ascii.push_str(" endloop\nendfacet\n");
            obj.push_str(&format!(
                "f {}/1/1 {} -{}\n",
                t[0] + 1,
                t[1] + 1,
                raw.vertices.len() as u32 - t[2]
            ));
        }
        ascii.push_str("endsolid test\n");
        let asc = read_mesh(ascii.as_bytes(), "x.stl").unwrap();
        let o = read_mesh(obj.as_bytes(), "x.obj").unwrap();
        let cb = clean(&bin.vertices, &bin.triangles).unwrap();
        let ca = clean(&asc.vertices, &asc.triangles).unwrap();
        let co = clean(&o.vertices, &o.triangles).unwrap();
        // The ASCII file has the binary's f32 values as decimals.
        assert_eq!(cb.triangles, ca.triangles);
        for (p, q) in cb.vertices.iter().zip(&ca.vertices) {
            assert!((0..3).all(|c| (p[c] - q[c]).abs() < 1e-7), "{p:?} {q:?}");
        }
        assert_eq!(co.triangles.len(), cb.triangles.len());
        assert_eq!(co.topology, Topology::Closed);
        // A binary STL whose header starts with "solid" is still binary.
        let mut tricky = binary_stl(&raw);
        tricky[..5].copy_from_slice(b"solid");
        assert_eq!(read_mesh(&tricky, "t.stl").unwrap(), bin);
        // Quads become two triangles.
        let quad = read_mesh(b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", "q.obj").unwrap();
        assert_eq!(quad.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn bad_files_say_where() {
        let raw = sphere([0.0, 0.0, 0.0], 0.5, 4, 6);
        let mut cut = binary_stl(&raw);
        cut.truncate(cut.len() - 7);
        let cases: Vec<(Vec<u8>, &str, &str)> = vec![
            (cut, "a.stl", "truncated"),
            (Vec::new(), "a.stl", "shorter than"),
            (
                b"solid x\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\n".to_vec(),
                "a.stl",
                "line 2: a facet with 2 vertices",
            ),
            (
                b"solid x\nouter loop\nvertex 0 nan 0\n".to_vec(),
                "a.stl",
                "line 3",
            ),
            (
                b"solid x\nouter loop\nvertex 0 0 0\n".to_vec(),
                "a.stl",
                "never closed",
            ),
            (b"solid x\nendsolid\n".to_vec(), "a.stl", "no triangles"),
            (
                b"v 0 0 0\nv 1 0 0\nf 1 2 3\n".to_vec(),
                "a.obj",
                "line 3: the face refers to vertex 3",
            ),
            (
                b"v 0 0 zero\n".to_vec(),
                "a.obj",
                "line 1: `zero` is not a number",
            ),
            (b"v 0 0 0\nv 1 0 0\nf 1 2\n".to_vec(), "a.obj", "at least 3"),
            (b"v 0 0 0\n".to_vec(), "a.ply", "unknown mesh format"),
        ];
        for (bytes, name, want) in cases {
            let e = read_mesh(&bytes, name).unwrap_err();
            assert!(e.contains(want), "{name}: {e} (wanted {want})");
        }
        let e = clean(&[[0.0; 3], [1.0, 0.0, 0.0]], &[[0, 1, 2]]).unwrap_err();
        assert!(e.contains("triangle 1 refers to vertex 3 of 2"), "{e}");
        let e = clean(&[[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], &[[0, 1, 2]]).unwrap_err();
        assert!(e.contains("non-zero area"), "{e}");
        let mm = sphere([0.0, 0.0, 0.0], 500.0, 4, 6);
        let c = clean(&mm.vertices, &mm.triangles).unwrap();
        assert!(
            c.notes.iter().any(|n| n.contains("millimetres")),
            "{:?}",
            c.notes
        );
    }
}
