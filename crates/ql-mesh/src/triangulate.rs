//! Triangulation of polygons by ear clipping, correct on concave faces.

use nalgebra::{Point2, Point3, Vector3};

use crate::geometry::unit_normal;
use crate::{MeshError, PolyMesh};

/// Triangulates one polygon given its corners in order; returns `n − 2` triangles as corner
/// indices, wound like the polygon.
///
/// The polygon is projected on the plane of its Newell normal and ears are clipped there, so
/// concave polygons are triangulated inside their outline. Each step clips the valid ear with
/// the largest minimum angle, which avoids slivers on regular polygons. Where no valid ear exists
/// (a self-intersecting or degenerate polygon), the most convex corner is clipped, so the result
/// always has `n − 2` triangles.
///
/// ```
/// use nalgebra::Point3;
/// use ql_mesh::triangulate_polygon;
///
/// // An L-shaped hexagon: the reflex corner 3 must not be the tip of an ear.
/// let l = [(0., 0.), (2., 0.), (2., 1.), (1., 1.), (1., 2.), (0., 2.)]
///     .map(|(x, y)| Point3::new(x, y, 0.0));
/// let tris = triangulate_polygon(&l);
/// assert_eq!(tris.len(), 4);
/// let area: f64 = tris.iter().map(|t| ql_mesh::polygon_area(&[l[t[0]], l[t[1]], l[t[2]]])).sum();
/// assert!((area - 3.0).abs() < 1e-12);
/// ```
pub fn triangulate_polygon(points: &[Point3<f64>]) -> Vec<[usize; 3]> {
    let n = points.len();
    if n < 3 {
        return Vec::new();
    }
    if n == 3 {
        return vec![[0, 1, 2]];
    }
    let Some(normal) = unit_normal(points) else {
        return (1..n - 1).map(|i| [0, i, i + 1]).collect();
    };
    let (u, v) = plane_basis(&normal);
    let p2: Vec<Point2<f64>> = points.iter().map(|p| Point2::new(p.coords.dot(&u), p.coords.dot(&v))).collect();

    let mut ring: Vec<usize> = (0..n).collect();
    let mut out = Vec::with_capacity(n - 2);
    while ring.len() > 3 {
        let m = ring.len();
        let mut best: Option<(usize, f64)> = None;
        let mut most_convex: (usize, f64) = (0, f64::NEG_INFINITY);
        for k in 0..m {
            let (a, b, c) = (ring[(k + m - 1) % m], ring[k], ring[(k + 1) % m]);
            let turn = cross2(p2[a], p2[b], p2[c]);
            if turn > most_convex.1 {
                most_convex = (k, turn);
            }
            if turn <= 0.0 {
                continue;
            }
            let blocked = ring.iter().any(|&q| {
                q != a && q != b && q != c && p2[q] != p2[a] && p2[q] != p2[b] && p2[q] != p2[c]
                    && in_triangle(p2[q], p2[a], p2[b], p2[c])
            });
            if blocked {
                continue;
            }
            let quality = min_angle(p2[a], p2[b], p2[c]);
            if best.is_none_or(|(_, q)| quality > q) {
                best = Some((k, quality));
            }
        }
        let k = best.map_or(most_convex.0, |(k, _)| k);
        out.push([ring[(k + m - 1) % m], ring[k], ring[(k + 1) % m]]);
        ring.remove(k);
    }
    out.push([ring[0], ring[1], ring[2]]);
    out
}

/// Triangulates every face of a mesh; returns the triangle mesh (same vertices, normals kept)
/// and, per triangle, the index of the face it came from.
///
/// # Errors
/// Only if the triangle count exceeds 32-bit indexing.
pub fn triangulate_mesh(mesh: &PolyMesh) -> Result<(PolyMesh, Vec<u32>), MeshError> {
    let mut triangles = Vec::with_capacity(mesh.n_corners());
    let mut source = Vec::with_capacity(mesh.n_corners());
    for (f, face) in mesh.faces().enumerate() {
        if face.len() == 3 {
            triangles.push([face[0], face[1], face[2]]);
            source.push(f as u32);
            continue;
        }
        let pts: Vec<_> = face.iter().map(|&v| mesh.position(v)).collect();
        for t in triangulate_polygon(&pts) {
            triangles.push([face[t[0]], face[t[1]], face[t[2]]]);
            source.push(f as u32);
        }
    }
    let tri = PolyMesh::from_triangles(mesh.positions().to_vec(), &triangles)?;
    let tri = match mesh.normals() {
        Some(n) => tri.with_normals(n.to_vec())?,
        None => tri,
    };
    Ok((tri, source))
}

/// An orthonormal basis `(u, v)` of the plane with unit normal `n`, with `u × v = n`.
pub fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let u = helper.cross(n).normalize();
    let v = n.cross(&u);
    (u, v)
}

fn cross2(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    (b.x - a.x) * (c.y - b.y) - (b.y - a.y) * (c.x - b.x)
}

fn in_triangle(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> bool {
    // Closed test: a point on an edge blocks the ear (it would make a zero-area split).
    cross2(a, b, p) >= 0.0 && cross2(b, c, p) >= 0.0 && cross2(c, a, p) >= 0.0
}

fn min_angle(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    let angle = |p: Point2<f64>, q: Point2<f64>, r: Point2<f64>| {
        let (e0, e1) = (q - p, r - p);
        (e0.x * e1.y - e0.y * e1.x).abs().atan2(e0.dot(&e1))
    };
    angle(a, b, c).min(angle(b, c, a)).min(angle(c, a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{newell_normal, polygon_area};

    fn check(points: &[Point3<f64>]) {
        let tris = triangulate_polygon(points);
        assert_eq!(tris.len(), points.len() - 2);
        let n = newell_normal(points);
        let mut area = 0.0;
        for t in &tris {
            let tri = [points[t[0]], points[t[1]], points[t[2]]];
            // Every triangle is wound like the polygon.
            assert!(newell_normal(&tri).dot(&n) > 0.0, "flipped triangle {t:?}");
            area += polygon_area(&tri);
        }
        assert!((area - polygon_area(points)).abs() < 1e-9 * area.max(1.0));
    }

    #[test]
    fn concave_polygons() {
        let p = |xy: &[(f64, f64)]| xy.iter().map(|&(x, y)| Point3::new(x, 0.3 * x, y)).collect::<Vec<_>>();
        check(&p(&[(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]));
        // A comb with three teeth.
        check(&p(&[(0., 0.), (5., 0.), (5., 3.), (4., 3.), (4., 1.), (3., 1.), (3., 3.), (2., 3.), (2., 1.), (1., 1.), (1., 3.), (0., 3.)]));
        // A star (concave, simple).
        let star: Vec<_> = (0..10)
            .map(|k| {
                let r = if k % 2 == 0 { 1.0 } else { 0.4 };
                let t = f64::from(k) * std::f64::consts::TAU / 10.0;
                (r * t.cos(), r * t.sin())
            })
            .collect();
        check(&p(&star));
    }

    #[test]
    fn regular_polygon_has_no_slivers() {
        let hex: Vec<_> = (0..6)
            .map(|k| {
                let t = f64::from(k) * std::f64::consts::TAU / 6.0;
                Point3::new(t.cos(), t.sin(), 0.0)
            })
            .collect();
        check(&hex);
    }
}
