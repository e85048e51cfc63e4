//! A 3-D convex hull by incremental insertion.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};

use crate::MeshError;

#[derive(Clone, Debug)]
struct HullFace {
    v: [u32; 3],
    normal: Vector3<f64>,
    offset: f64,
    alive: bool,
}

impl HullFace {
    fn new(points: &[Point3<f64>], v: [u32; 3]) -> Self {
        let [a, b, c] = v.map(|i| points[i as usize]);
        let normal = (b - a).cross(&(c - a)).normalize();
        Self { v, normal, offset: normal.dot(&a.coords), alive: true }
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// The convex hull of a point set as outward-wound triangles (indices into `points`).
///
/// Incremental insertion: each point outside the current hull removes the faces it sees and
/// is joined to their horizon. A point counts as outside a face only when it lies more than
/// `1e-12 ×` the set's extent above the face's plane, so (nearly) coplanar points do not create
/// slivers. O(N·F): meant for the thousands of points of the generators, not for big data.
/// Points inside the hull, or on it within the tolerance, are not hull vertices.
///
/// # Errors
/// [`MeshError::Degenerate`] for fewer than 4 points or a (nearly) coplanar set.
pub fn convex_hull(points: &[Point3<f64>]) -> Result<Vec<[u32; 3]>, MeshError> {
    if points.len() < 4 {
        return Err(MeshError::Degenerate(format!("a 3-D hull needs 4 points, got {}", points.len())));
    }
    let extent = {
        let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        (hi - lo).max()
    };
    let eps = 1e-12 * extent.max(f64::MIN_POSITIVE);
    let seed = initial_simplex(points, eps)?;
    let interior = Point3::from(seed.iter().map(|&i| points[i as usize].coords).sum::<Vector3<f64>>() / 4.0);
    let mut faces = Vec::new();
    for k in 0..4 {
        let mut v = [seed[k], seed[(k + 1) % 4], seed[(k + 2) % 4]];
        if HullFace::new(points, v).distance(&interior) > 0.0 {
            v.swap(1, 2);
        }
        faces.push(HullFace::new(points, v));
    }
    // Directed edge (a, b) -> the face that holds it.
    let mut edge_face: HashMap<(u32, u32), usize> = HashMap::new();
    for (fi, f) in faces.iter().enumerate() {
        for k in 0..3 {
            edge_face.insert((f.v[k], f.v[(k + 1) % 3]), fi);
        }
    }
    let mut visible = Vec::new();
    let mut horizon = Vec::new();
    for (pi, p) in points.iter().enumerate() {
        let pi = pi as u32;
        if seed.contains(&pi) {
            continue;
        }
        visible.clear();
        visible.extend((0..faces.len()).filter(|&fi| faces[fi].alive && faces[fi].distance(p) > eps));
        if visible.is_empty() {
            continue;
        }
        for &fi in &visible {
            faces[fi].alive = false;
        }
        // The horizon: edges of visible faces whose neighbour stays. Found before any edge is
        // forgotten, since neighbouring visible faces look each other's edges up.
        horizon.clear();
        for &fi in &visible {
            let v = faces[fi].v;
            for k in 0..3 {
                let (a, b) = (v[k], v[(k + 1) % 3]);
                if faces[edge_face[&(b, a)]].alive {
                    horizon.push((a, b));
                }
            }
        }
        for &fi in &visible {
            let v = faces[fi].v;
            for k in 0..3 {
                edge_face.remove(&(v[k], v[(k + 1) % 3]));
            }
        }
        for &(a, b) in &horizon {
            let fi = faces.len();
            faces.push(HullFace::new(points, [a, b, pi]));
            for e in [(a, b), (b, pi), (pi, a)] {
                edge_face.insert(e, fi);
            }
        }
    }
    Ok(faces.into_iter().filter(|f| f.alive).map(|f| f.v).collect())
}

fn initial_simplex(points: &[Point3<f64>], eps: f64) -> Result<[u32; 4], MeshError> {
    let coplanar = || MeshError::Degenerate("the points are (nearly) coplanar".into());
    let argmax = |f: &dyn Fn(&Point3<f64>) -> f64| {
        (0..points.len()).max_by(|&i, &j| f(&points[i]).total_cmp(&f(&points[j]))).unwrap_or(0)
    };
    let a = 0;
    let b = argmax(&|p| (p - points[a]).norm_squared());
    let ab = points[b] - points[a];
    let c = argmax(&|p| ab.cross(&(p - points[a])).norm_squared());
    let n = ab.cross(&(points[c] - points[a]));
    if n.norm() <= eps * ab.norm() {
        return Err(coplanar());
    }
    let n = n.normalize();
    let d = argmax(&|p| n.dot(&(p - points[a])).abs());
    if n.dot(&(points[d] - points[a])).abs() <= eps {
        return Err(coplanar());
    }
    Ok([a as u32, b as u32, c as u32, d as u32])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_corners() {
        let pts: Vec<_> = (0..8).map(|i| Point3::new(f64::from(i & 1), f64::from((i >> 1) & 1), f64::from(i >> 2))).collect();
        let hull = convex_hull(&pts).unwrap();
        // 6 squares, each split in two (coplanar corners are kept on the hull).
        assert_eq!(hull.len(), 12);
        let centre = Point3::new(0.5, 0.5, 0.5);
        for t in &hull {
            let f = HullFace::new(&pts, *t);
            assert!(f.distance(&centre) < 0.0, "inward face {t:?}");
        }
    }

    #[test]
    fn coplanar_is_an_error() {
        let pts: Vec<_> = (0..5).map(|i| Point3::new(f64::from(i), f64::from(i * i), 0.0)).collect();
        assert!(convex_hull(&pts).is_err());
    }
}
