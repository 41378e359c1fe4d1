//! Exact distances between a segment (the axis of a capsule) and the shapes of a scene, the
//! planner's closed forms (COLLISION.md section 4).
//!
//! Every function returns the exact Euclidean distance (up to rounding) between the segment
//! and the solid shape, `0` when they touch or overlap. A capsule's distance is the segment's
//! minus its radius. Nothing allocates.

use nalgebra::Vector3;

type V3 = Vector3<f64>;

/// Squared distance from `x` to the segment `a`-`b`.
#[inline]
pub fn point_segment_sq(x: &V3, a: &V3, b: &V3) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((x - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - x).norm_squared()
}

/// Squared distance between the segments `p0`-`p1` and `q0`-`q1` (closest points of the
/// two lines, clamped to both segments; parallel and degenerate segments included).
#[inline]
pub fn segment_segment_sq(p0: &V3, p1: &V3, q0: &V3, q1: &V3) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    const EPS: f64 = 1e-300;
    if a <= EPS && e <= EPS {
        return r.norm_squared();
    }
    if a <= EPS {
        return point_segment_sq(p0, q0, q1);
    }
    if e <= EPS {
        return point_segment_sq(q0, p0, p1);
    }
    let c = d1.dot(&r);
    let b = d1.dot(&d2);
    let denom = a * e - b * b;
    // Near-parallel segments: any s gives a closest pair after clamping t; the end-point
    // distances below cover the parallel case exactly.
    let mut s = if denom > 1e-14 * a * e {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    let best = (p0 + d1 * s - (q0 + d2 * t)).norm_squared();
    if denom > 1e-14 * a * e {
        best
    } else {
        // Parallel: the minimum is attained at an end point of one of the segments.
        best.min(point_segment_sq(p0, q0, q1))
            .min(point_segment_sq(p1, q0, q1))
            .min(point_segment_sq(q0, p0, p1))
            .min(point_segment_sq(q1, p0, p1))
    }
}

/// A bounded convex polytope: the hull of a point set, as outward face planes (for the
/// inside test and cheap lower bounds), its edges and its triangulated faces.
#[derive(Debug, Clone, PartialEq)]
pub struct Polytope {
    /// Outward unit normals `n` and offsets `h`: the solid is `n . x <= h` for every plane.
    pub planes: Vec<(V3, f64)>,
    /// Segments covering every edge of the hull (face diagonals may be among them).
    pub edges: Vec<(V3, V3)>,
    /// Triangles covering every face, with the face's outward normal.
    pub triangles: Vec<([V3; 3], V3)>,
    /// The hull's vertices.
    pub vertices: Vec<V3>,
    /// Per face plane (same order as `planes`), its polygon counter-clockwise about the
    /// normal.
    pub faces: Vec<Vec<V3>>,
}

/// Why a point set has no solid hull.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum HullError {
    /// Fewer than 4 points, or more than [`MAX_HULL_POINTS`].
    #[error("{0} points: a convex piece needs 4 to {MAX_HULL_POINTS} points")]
    Count(usize),
    /// The points do not span a volume (all on a plane or a line).
    #[error("the points are coplanar (the hull has no volume)")]
    Flat,
}

/// Most points a convex piece may have (its hull is found by a brute-force facet search,
/// `O(n^4)` once when the scene is loaded).
pub const MAX_HULL_POINTS: usize = 64;

impl Polytope {
    /// The convex hull of `points`.
    ///
    /// # Errors
    /// [`HullError`] for too few or too many points, or a hull without volume.
    pub fn hull(points: &[V3]) -> Result<Self, HullError> {
        let n = points.len();
        if !(4..=MAX_HULL_POINTS).contains(&n) {
            return Err(HullError::Count(n));
        }
        let scale = points
            .iter()
            .flat_map(|p| points.iter().map(move |q| (p - q).norm()))
            .fold(0.0f64, f64::max);
        let tol = 1e-9 * scale.max(1e-3);
        // Every supporting plane through three of the points is a face plane; the face is
        // the 2D convex hull of the points on it (fan-triangulated, its boundary the edges).
        let mut planes: Vec<(V3, f64)> = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                for k in j + 1..n {
                    let nrm = (points[j] - points[i]).cross(&(points[k] - points[i]));
                    let len = nrm.norm();
                    if len <= 1e-12 * scale * scale {
                        continue;
                    }
                    let mut nrm = nrm / len;
                    let mut h = nrm.dot(&points[i]);
                    let (mut above, mut below) = (false, false);
                    for p in points {
                        let s = nrm.dot(p) - h;
                        above |= s > tol;
                        below |= s < -tol;
                    }
                    if above && below {
                        continue;
                    }
                    if !below && !above {
                        return Err(HullError::Flat);
                    }
                    if above {
                        nrm = -nrm;
                        h = -h;
                    }
                    if !planes
                        .iter()
                        .any(|(m, g)| (m - nrm).norm() < 1e-7 && (g - h).abs() < 1e3 * tol)
                    {
                        planes.push((nrm, h));
                    }
                }
            }
        }
        if planes.len() < 4 {
            return Err(HullError::Flat);
        }
        let mut triangles = Vec::new();
        let mut edges: Vec<(V3, V3)> = Vec::new();
        let mut vertices: Vec<V3> = Vec::new();
        let mut faces = Vec::with_capacity(planes.len());
        for (nrm, h) in &planes {
            let on: Vec<V3> = points
                .iter()
                .filter(|p| (nrm.dot(p) - h).abs() <= 1e3 * tol)
                .copied()
                .collect();
            let poly = face_polygon(&on, nrm);
            for w in 0..poly.len() {
                let (a, b) = (poly[w], poly[(w + 1) % poly.len()]);
                if !edges.iter().any(|(p, q)| {
                    ((p - a).norm() < tol && (q - b).norm() < tol)
                        || ((p - b).norm() < tol && (q - a).norm() < tol)
                }) {
                    edges.push((a, b));
                }
                if !vertices.iter().any(|v| (v - a).norm() < tol) {
                    vertices.push(a);
                }
            }
            for w in 1..poly.len().saturating_sub(1) {
                triangles.push(([poly[0], poly[w], poly[w + 1]], *nrm));
            }
            faces.push(poly);
        }
        Ok(Self {
            planes,
            edges,
            triangles,
            vertices,
            faces,
        })
    }

    /// A lower bound of the distance from `x` to the polytope: the largest signed distance
    /// to a face plane (exact when the closest feature is a face; `<= 0` inside).
    #[inline]
    pub fn plane_bound(&self, x: &V3) -> f64 {
        self.planes
            .iter()
            .map(|(n, h)| n.dot(x) - h)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Whether the projection of `x` onto face `f`'s plane lies inside that face.
    #[inline]
    pub fn projects_into_face(&self, f: usize, x: &V3) -> bool {
        let n = &self.planes[f].0;
        let poly = &self.faces[f];
        (0..poly.len()).all(|e| {
            let (p, q) = (poly[e], poly[(e + 1) % poly.len()]);
            (q - p).cross(&(x - p)).dot(n) >= 0.0
        })
    }

    /// Whether the segment `a`-`b` meets the solid (Cyrus-Beck clipping against every face).
    pub fn segment_meets(&self, a: &V3, b: &V3) -> bool {
        let d = b - a;
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (n, h) in &self.planes {
            let num = h - n.dot(a);
            let den = n.dot(&d);
            if den.abs() < 1e-300 {
                if num < 0.0 {
                    return false;
                }
                continue;
            }
            let t = num / den;
            if den > 0.0 {
                t1 = t1.min(t);
            } else {
                t0 = t0.max(t);
            }
            if t0 > t1 {
                return false;
            }
        }
        true
    }

    /// Exact distance from the segment `a`-`b` to the solid polytope (0 if they meet).
    pub fn segment_distance(&self, a: &V3, b: &V3) -> f64 {
        if self.segment_meets(a, b) {
            return 0.0;
        }
        // Disjoint convex sets: the closest pair is an edge-edge pair (segment against a hull
        // edge, which covers the hull's vertices too) or an end point against a face.
        let mut best = f64::INFINITY;
        for (p, q) in &self.edges {
            best = best.min(segment_segment_sq(a, b, p, q));
        }
        for (tri, n) in &self.triangles {
            for x in [a, b] {
                let s = n.dot(&(x - tri[0]));
                if s > 0.0 && s * s < best && inside_triangle(x, tri, n) {
                    best = s * s;
                }
            }
        }
        best.sqrt()
    }
}

/// The convex polygon (counter-clockwise about `n`) of coplanar points: Andrew's monotone
/// chain in a basis of the plane.
fn face_polygon(points: &[V3], n: &V3) -> Vec<V3> {
    let helper = if n.x.abs() < 0.9 { V3::x() } else { V3::y() };
    let u = n.cross(&helper).normalize();
    let w = n.cross(&u);
    let mut pts: Vec<(f64, f64, V3)> = points.iter().map(|p| (p.dot(&u), p.dot(&w), *p)).collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: &(f64, f64, V3), a: &(f64, f64, V3), b: &(f64, f64, V3)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64, V3)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64, V3)>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 1e-15
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull.into_iter().map(|p| p.2).collect()
}

/// Whether the projection of `x` along `n` lies inside the triangle.
#[inline]
fn inside_triangle(x: &V3, t: &[V3; 3], n: &V3) -> bool {
    (0..3).all(|e| {
        let (p, q) = (t[e], t[(e + 1) % 3]);
        (q - p).cross(&(x - p)).dot(n) >= 0.0
    }) || (0..3).all(|e| {
        let (p, q) = (t[e], t[(e + 1) % 3]);
        (q - p).cross(&(x - p)).dot(n) <= 0.0
    })
}

/// The corners of a box with `half_extents` placed by `rotation` (columns: the box axes)
/// at `center`.
pub fn box_corners(center: &V3, rotation: &nalgebra::Matrix3<f64>, half: &V3) -> Vec<V3> {
    let mut out = Vec::with_capacity(8);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                out.push(center + rotation * V3::new(sx * half.x, sy * half.y, sz * half.z));
            }
        }
    }
    out
}

/// Sides of the prism that stands in for a cylinder.
pub const CYLINDER_SIDES: usize = 16;

/// The vertices of a prism with [`CYLINDER_SIDES`] sides circumscribed about a cylinder: it
/// contains the cylinder, so distances to it are lower bounds (at most `r (1 / cos(pi / 16)
/// - 1) = 0.0196 r` below the exact ones).
pub fn cylinder_prism(center: &V3, axis: &V3, half_length: f64, radius: f64) -> Vec<V3> {
    let z = axis.normalize();
    let helper = if z.x.abs() < 0.9 { V3::x() } else { V3::y() };
    let x = z.cross(&helper).normalize();
    let y = z.cross(&x);
    let r = radius / (std::f64::consts::PI / CYLINDER_SIDES as f64).cos();
    let mut out = Vec::with_capacity(2 * CYLINDER_SIDES);
    for i in 0..CYLINDER_SIDES {
        let a = 2.0 * std::f64::consts::PI * i as f64 / CYLINDER_SIDES as f64;
        let rim = (x * a.cos() + y * a.sin()) * r;
        out.push(center + rim + z * half_length);
        out.push(center + rim - z * half_length);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn v(rng: &mut rand::rngs::StdRng, s: f64) -> V3 {
        V3::new(
            rng.random_range(-s..s),
            rng.random_range(-s..s),
            rng.random_range(-s..s),
        )
    }

    /// Brute force: the minimum over a dense grid of both segments, refined by golden-section
    /// search in each parameter around the best grid pair (the squared distance is convex in
    /// both parameters together).
    fn brute_segment_segment(p0: &V3, p1: &V3, q0: &V3, q1: &V3) -> f64 {
        let at = |s: f64, t: f64| ((p0 + (p1 - p0) * s) - (q0 + (q1 - q0) * t)).norm();
        let n = 200;
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for i in 0..=n {
            for j in 0..=n {
                let (s, t) = (i as f64 / n as f64, j as f64 / n as f64);
                let d = at(s, t);
                if d < best.0 {
                    best = (d, s, t);
                }
            }
        }
        // Coordinate descent with shrinking steps.
        let (mut s, mut t, mut h) = (best.1, best.2, 1.0 / n as f64);
        let mut d = best.0;
        while h > 1e-13 {
            let mut moved = false;
            for (ds, dt) in [
                (h, 0.0),
                (-h, 0.0),
                (0.0, h),
                (0.0, -h),
                (h, h),
                (-h, -h),
                (h, -h),
                (-h, h),
            ] {
                let (s2, t2) = ((s + ds).clamp(0.0, 1.0), (t + dt).clamp(0.0, 1.0));
                let d2 = at(s2, t2);
                if d2 < d {
                    (s, t, d) = (s2, t2, d2);
                    moved = true;
                }
            }
            if !moved {
                h *= 0.5;
            }
        }
        d
    }

    #[test]
    fn segment_segment_matches_brute_force_on_random_pairs() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for case in 0..400 {
            let (p0, q0) = (v(&mut rng, 0.5), v(&mut rng, 0.5));
            let mut p1 = v(&mut rng, 0.5);
            let mut q1 = v(&mut rng, 0.5);
            // Parallel, degenerate and touching cases among them.
            match case % 8 {
                1 => q1 = q0 + (p1 - p0) * 0.7,
                2 => p1 = p0,
                3 => {
                    p1 = p0;
                    q1 = q0;
                }
                4 => q1 = q0 + (p1 - p0) * -1.3,
                _ => {}
            }
            let exact = segment_segment_sq(&p0, &p1, &q0, &q1).sqrt();
            let brute = brute_segment_segment(&p0, &p1, &q0, &q1);
            assert!(
                (exact - brute).abs() < 1e-9,
                "case {case}: closed form {exact}, brute force {brute}"
            );
        }
    }

    /// Exact distance from a point to a box (clamping in the box frame).
    fn point_box(x: &V3, c: &V3, rot: &nalgebra::Matrix3<f64>, h: &V3) -> f64 {
        let l = rot.transpose() * (x - c);
        let out = V3::new(
            (l.x.abs() - h.x).max(0.0),
            (l.y.abs() - h.y).max(0.0),
            (l.z.abs() - h.z).max(0.0),
        );
        out.norm()
    }

    #[test]
    fn polytope_distance_to_boxes_matches_a_golden_section_reference() {
        // The distance from a point moving along a segment to a convex set is convex in the
        // segment parameter: golden-section search with the exact point-box distance.
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for case in 0..2000 {
            let c = v(&mut rng, 0.3);
            let rot = nalgebra::Rotation3::from_euler_angles(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            )
            .into_inner();
            let h = V3::new(
                rng.random_range(0.01..0.3),
                rng.random_range(0.01..0.3),
                rng.random_range(0.01..0.3),
            );
            let poly = Polytope::hull(&box_corners(&c, &rot, &h)).unwrap();
            let (a, b) = (v(&mut rng, 0.6), v(&mut rng, 0.6));
            let g = |t: f64| point_box(&(a + (b - a) * t), &c, &rot, &h);
            let (mut lo, mut hi) = (0.0f64, 1.0f64);
            for _ in 0..200 {
                let m1 = lo + (hi - lo) * 0.381966;
                let m2 = hi - (hi - lo) * 0.381966;
                if g(m1) < g(m2) {
                    hi = m2;
                } else {
                    lo = m1;
                }
            }
            let reference = g(0.5 * (lo + hi)).min(g(0.0)).min(g(1.0));
            let exact = poly.segment_distance(&a, &b);
            assert!(
                (exact - reference).abs() < 1e-9,
                "case {case}: polytope {exact}, reference {reference}"
            );
            // The plane bound is a lower bound.
            assert!(poly.plane_bound(&a) <= point_box(&a, &c, &rot, &h) + 1e-12);
        }
    }

    #[test]
    fn polytope_distance_of_random_hulls_lies_between_a_dual_and_a_primal_bound() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for case in 0..200 {
            let pts: Vec<V3> = (0..5 + case % 12).map(|_| v(&mut rng, 0.2)).collect();
            let poly = Polytope::hull(&pts).unwrap();
            let (a, b) = (v(&mut rng, 0.5), v(&mut rng, 0.5));
            let exact = poly.segment_distance(&a, &b);
            // Primal: the closest pair of sampled segment points and input points.
            let mut upper = f64::INFINITY;
            for i in 0..=1000 {
                let x = a + (b - a) * (i as f64 / 1000.0);
                for p in &pts {
                    upper = upper.min((x - p).norm());
                }
            }
            // Dual: any direction u separates by min_p u.p - max(u.a, u.b).
            let mut lower = 0.0f64;
            for _ in 0..20_000 {
                let u = v(&mut rng, 1.0).normalize();
                let sep = pts.iter().map(|p| u.dot(p)).fold(f64::INFINITY, f64::min)
                    - u.dot(&a).max(u.dot(&b));
                lower = lower.max(sep);
            }
            assert!(
                exact <= upper + 1e-12,
                "case {case}: {exact} > primal {upper}"
            );
            assert!(
                exact >= lower - 1e-12,
                "case {case}: {exact} < dual {lower}"
            );
            if exact > 0.0 {
                assert!(!poly.segment_meets(&a, &b));
            }
        }
    }

    #[test]
    fn hull_rejects_flat_and_tiny_sets() {
        let flat: Vec<V3> = (0..5)
            .map(|i| V3::new(i as f64, (i * i) as f64, 0.0))
            .collect();
        assert_eq!(Polytope::hull(&flat), Err(HullError::Flat));
        assert_eq!(Polytope::hull(&flat[..3]), Err(HullError::Count(3)));
    }

    #[test]
    fn box_hull_distances_are_the_closed_form_ones() {
        let c = V3::new(0.1, -0.2, 0.3);
        let poly = Polytope::hull(&box_corners(
            &c,
            &nalgebra::Matrix3::identity(),
            &V3::new(0.1, 0.2, 0.3),
        ))
        .unwrap();
        assert_eq!(poly.planes.len(), 6);
        // Above the top face, beside an edge, at a corner, inside.
        let top = poly.segment_distance(&V3::new(0.1, -0.2, 0.7), &V3::new(0.15, -0.1, 0.8));
        assert!((top - 0.1).abs() < 1e-12, "{top}");
        let corner = poly.segment_distance(&V3::new(0.3, 0.1, 0.7), &V3::new(0.3, 0.1, 0.7));
        assert!((corner - (0.1f64 * 0.1 + 0.1 * 0.1 + 0.1 * 0.1).sqrt()).abs() < 1e-12);
        assert_eq!(poly.segment_distance(&c, &V3::new(2.0, 0.0, 0.0)), 0.0);
    }
}
