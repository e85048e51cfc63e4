//! Per-face and per-edge geometry: Newell normal, centroid, area, interior angles, planarity,
//! convexity and dihedral angles.
//!
//! Functions take the positions of one polygon's corners in order. Angles are in radians.

use nalgebra::{Point3, Vector3};

use crate::{FaceId, HalfEdgeId, HalfEdgeMesh, PolyMesh};

/// Newell's normal of a polygon: the exact vector area times two, robust for non-planar and
/// concave polygons. Its length is twice the area of the polygon's projection on its best
/// plane; it is zero for degenerate polygons. Not normalised.
pub fn newell_normal(points: &[Point3<f64>]) -> Vector3<f64> {
    let mut n = Vector3::zeros();
    for (i, p) in points.iter().enumerate() {
        let q = points[(i + 1) % points.len()];
        n.x += (p.y - q.y) * (p.z + q.z);
        n.y += (p.z - q.z) * (p.x + q.x);
        n.z += (p.x - q.x) * (p.y + q.y);
    }
    n
}

/// The unit Newell normal, `None` for a degenerate polygon (zero vector area).
pub fn unit_normal(points: &[Point3<f64>]) -> Option<Vector3<f64>> {
    let n = newell_normal(points);
    let len = n.norm();
    (len > f64::MIN_POSITIVE).then(|| n / len)
}

/// The vector area of a polygon: half of [`newell_normal`]'s length. Exact for planar polygons
/// (convex or concave).
pub fn polygon_area(points: &[Point3<f64>]) -> f64 {
    0.5 * newell_normal(points).norm()
}

/// The vertex mean of a polygon: the face centroid the QuadLink paper uses (not the area
/// centroid).
///
/// # Panics
/// If `points` is empty.
pub fn vertex_centroid(points: &[Point3<f64>]) -> Point3<f64> {
    assert!(!points.is_empty(), "vertex_centroid of an empty polygon");
    let sum = points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords);
    Point3::from(sum / points.len() as f64)
}

/// Interior angles of a polygon, one per corner, in `[0, 2π)`, measured about its Newell
/// normal, so a reflex corner of a concave polygon gets an angle above π. For a degenerate
/// polygon (no normal) the unsigned angles in `[0, π]` are returned.
pub fn interior_angles(points: &[Point3<f64>]) -> Vec<f64> {
    let n = unit_normal(points);
    let len = points.len();
    (0..len)
        .map(|i| {
            let p = points[i];
            let to_prev = points[(i + len - 1) % len] - p;
            let to_next = points[(i + 1) % len] - p;
            let cross = to_next.cross(&to_prev);
            let dot = to_next.dot(&to_prev);
            match n {
                Some(n) => {
                    let a = cross.dot(&n).atan2(dot);
                    if a < 0.0 { a + std::f64::consts::TAU } else { a }
                }
                None => cross.norm().atan2(dot),
            }
        })
        .collect()
}

/// Largest distance of a corner from the plane through the vertex centroid with the Newell
/// normal: 0 for a planar polygon (always 0 for triangles up to rounding). Returns 0 for a
/// degenerate polygon.
pub fn planarity_deviation(points: &[Point3<f64>]) -> f64 {
    let Some(n) = unit_normal(points) else { return 0.0 };
    let c = vertex_centroid(points);
    points.iter().map(|p| (p - c).dot(&n).abs()).fold(0.0, f64::max)
}

/// Whether a polygon is strictly convex: every corner turns the same way about the Newell
/// normal, and the corners wind around it exactly once (which rejects self-intersecting
/// "bow-tie" and star polygons as well as concave ones). Collinear corners (zero turn) count
/// as not strictly convex.
pub fn is_convex(points: &[Point3<f64>]) -> bool {
    unit_normal(points).is_some_and(|n| is_convex_about(points, &n))
}

/// [`is_convex`] with the polygon's unit Newell normal already at hand.
pub(crate) fn is_convex_about(points: &[Point3<f64>], n: &Vector3<f64>) -> bool {
    // Turns are measured in the projection on the Newell plane, where the turning angles of a
    // closed polygon sum to exactly 2πk (k = 1 for a simple convex one), planar or not.
    let (u, v) = crate::triangulate::plane_basis(n);
    let project = |p: &Point3<f64>| (p.coords.dot(&u), p.coords.dot(&v));
    // Small polygons (every quad of the Tri-to-Quad prefilter) are projected without allocating.
    let mut small = [(0.0, 0.0); 8];
    let large: Vec<(f64, f64)>;
    let p2: &[(f64, f64)] = if points.len() <= small.len() {
        for (slot, p) in small.iter_mut().zip(points) {
            *slot = project(p);
        }
        &small[..points.len()]
    } else {
        large = points.iter().map(project).collect();
        &large
    };
    let len = p2.len();
    let mut total_turn = 0.0;
    for i in 0..len {
        let (a, b, c) = (p2[(i + len - 1) % len], p2[i], p2[(i + 1) % len]);
        let (e0, e1) = ((b.0 - a.0, b.1 - a.1), (c.0 - b.0, c.1 - b.1));
        let cross = e0.0 * e1.1 - e0.1 * e1.0;
        if cross <= 0.0 {
            return false;
        }
        if len > 4 {
            total_turn += cross.atan2(e0.0 * e1.0 + e0.1 * e1.1);
        }
    }
    // Every turn is in (0, π), so the total is in (0, len·π) and a multiple of 2π: for
    // triangles and quads it can only be 2π, and the sum need not be computed.
    len <= 4 || (total_turn - std::f64::consts::TAU).abs() < 1e-6
}

/// The angle between two unit normals: 0 where the faces are coplanar and consistently
/// oriented, π where they fold back onto each other.
pub fn normal_angle(n0: &Vector3<f64>, n1: &Vector3<f64>) -> f64 {
    // atan2 of |cross| and dot is accurate near 0 and π, unlike acos.
    n0.cross(n1).norm().atan2(n0.dot(n1))
}

/// The dihedral angle at edge `h` as the angle between its two faces' unit Newell normals (0
/// for a flat edge); `None` on the boundary or next to a degenerate face.
pub fn edge_dihedral(mesh: &PolyMesh, he: &HalfEdgeMesh, h: HalfEdgeId) -> Option<f64> {
    let f0 = he.face(h)?;
    let f1 = he.face(he.twin(h))?;
    let n0 = face_normal(mesh, f0)?;
    let n1 = face_normal(mesh, f1)?;
    Some(normal_angle(&n0, &n1))
}

/// Unit Newell normal of a face of `mesh`.
pub fn face_normal(mesh: &PolyMesh, f: FaceId) -> Option<Vector3<f64>> {
    unit_normal(&mesh.face_positions(f.idx()))
}

/// Opposite-edge parallelism of the quads of a mesh: per quad, the mean of `|cos(e0, e2)|` and
/// `|cos(e1, e3)|` for its edges `e0..e3` in order, averaged over quads; 1 for parallelograms.
/// `None` if the mesh has no quad (or only degenerate ones).
///
/// ```
/// use ql_mesh::{opposite_edge_parallelism, generators::{grid, GridParams}};
/// let g = grid(&GridParams { size: [3.0, 1.0], segments: [6, 2] })?;
/// assert_eq!(opposite_edge_parallelism(&g), Some(1.0));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn opposite_edge_parallelism(mesh: &PolyMesh) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for face in mesh.faces().filter(|f| f.len() == 4) {
        let p = [face[0], face[1], face[2], face[3]].map(|v| mesh.position(v));
        let e: Vec<Vector3<f64>> = (0..4).map(|i| p[(i + 1) % 4] - p[i]).collect();
        let cos = |a: &Vector3<f64>, b: &Vector3<f64>| {
            let d = a.norm() * b.norm();
            (d > 0.0).then(|| (a.dot(b) / d).abs())
        };
        if let (Some(c0), Some(c1)) = (cos(&e[0], &e[2]), cos(&e[1], &e[3])) {
            sum += 0.5 * (c0 + c1);
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn pts(xy: &[(f64, f64)]) -> Vec<Point3<f64>> {
        xy.iter().map(|&(x, y)| Point3::new(x, y, 0.0)).collect()
    }

    #[test]
    fn square_geometry() {
        let sq = pts(&[(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]);
        assert_eq!(newell_normal(&sq), Vector3::new(0.0, 0.0, 8.0));
        assert_eq!(polygon_area(&sq), 4.0);
        assert_eq!(vertex_centroid(&sq), Point3::new(1.0, 1.0, 0.0));
        for a in interior_angles(&sq) {
            assert!((a - FRAC_PI_2).abs() < 1e-12);
        }
        assert!(is_convex(&sq));
        assert_eq!(planarity_deviation(&sq), 0.0);
    }

    #[test]
    fn concave_l_shape() {
        let l = pts(&[(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]);
        assert!((polygon_area(&l) - 3.0).abs() < 1e-12);
        let angles = interior_angles(&l);
        assert!((angles[3] - 1.5 * PI).abs() < 1e-12, "reflex corner: {}", angles[3]);
        // The interior angles of a simple hexagon sum to 4π.
        assert!((angles.iter().sum::<f64>() - 4.0 * PI).abs() < 1e-9);
        assert!(!is_convex(&l));
    }

    #[test]
    fn bow_tie_is_not_convex() {
        let bow = pts(&[(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)]);
        assert!(!is_convex(&bow));
        // A pentagram turns the same way at every corner but winds twice.
        let star: Vec<_> = (0..5)
            .map(|k| {
                let t = f64::from(k * 2) * std::f64::consts::TAU / 5.0;
                (t.cos(), t.sin())
            })
            .collect();
        assert!(!is_convex(&pts(&star)));
    }

    #[test]
    fn skew_quad_planarity() {
        let q = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.2),
            Point3::new(0.0, 1.0, 0.0),
        ];
        assert!((planarity_deviation(&q) - 0.05).abs() < 1e-3);
    }

    #[test]
    fn normal_angle_extremes() {
        let z = Vector3::z();
        assert_eq!(normal_angle(&z, &z), 0.0);
        assert!((normal_angle(&z, &-z) - PI).abs() < 1e-15);
        assert!((normal_angle(&z, &Vector3::x()) - FRAC_PI_2).abs() < 1e-15);
    }
}
