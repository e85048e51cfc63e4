//! Cleaning artist meshes for a dataset: weld coincident vertices, drop faces that are
//! degenerate or duplicated, drop unused vertices — each counted in a [`CleanReport`], never
//! silently.
//!
//! 1. **Weld.** Vertices closer than `weld_tolerance × bounding-box diagonal` merge into the
//!    lowest-indexed vertex of their cluster, greedily in index order: vertex `i` joins the
//!    first earlier representative within the tolerance, else represents itself. A uniform
//!    grid of cell size = tolerance finds the candidates ([`weld_map`]); [`weld_map_naive`]
//!    compares every pair and is the reference the tests hold it to.
//! 2. **Faces.** After welding, cyclically repeated corners (`a b b c` → `a b c`) collapse.
//!    A face is then dropped when it has fewer than 3 corners, still names a vertex twice (a
//!    pinched polygon), or has zero area (Newell normal shorter than `1e-12 × diagonal²`).
//! 3. **Duplicates.** A face with the same vertex set as an earlier one (either orientation;
//!    artists double faces to make them two-sided) is dropped; the first is kept.
//! 4. **Unused vertices** are removed and the rest renumbered in their original order; normals
//!    follow their vertices.

use std::collections::HashMap;

use nalgebra::Point3;

use crate::{PolyMesh, newell_normal};

/// Configuration of [`clean`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CleanConfig {
    /// Welding distance as a fraction of the bounding-box diagonal (0 welds only identical
    /// positions).
    pub weld_tolerance: f64,
}

impl Default for CleanConfig {
    fn default() -> Self {
        Self { weld_tolerance: 1e-6 }
    }
}

/// What [`clean`] changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CleanReport {
    /// Vertices merged into another.
    pub welded_vertices: usize,
    /// Corners removed because welding made them repeat their neighbour.
    pub collapsed_corners: usize,
    /// Faces dropped with fewer than 3 corners, a repeated vertex, or zero area.
    pub degenerate_faces: usize,
    /// Faces dropped as duplicates of an earlier face.
    pub duplicate_faces: usize,
    /// Vertices removed because no face uses them.
    pub unused_vertices: usize,
}

impl CleanReport {
    /// Whether nothing changed.
    pub fn is_clean(&self) -> bool {
        *self == Self::default()
    }
}

/// Cleans `mesh` (see the module docs).
pub fn clean(mesh: &PolyMesh, config: &CleanConfig) -> (PolyMesh, CleanReport) {
    let mut report = CleanReport::default();
    let diagonal = mesh.bounding_box().map_or(0.0, |(lo, hi)| (hi - lo).norm());
    let map = weld_map(mesh.positions(), config.weld_tolerance * diagonal);
    report.welded_vertices = map.iter().enumerate().filter(|&(i, &r)| r as usize != i).count();
    let area_eps = 1e-12 * diagonal * diagonal;
    let mut seen: HashMap<Vec<u32>, usize> = HashMap::new();
    let mut faces: Vec<Vec<u32>> = Vec::with_capacity(mesh.n_faces());
    // Per-face buffers, reused.
    let (mut mapped, mut points): (Vec<u32>, Vec<Point3<f64>>) = (Vec::new(), Vec::new());
    for face in mesh.faces() {
        mapped.clear();
        mapped.extend(face.iter().map(|&v| map[v as usize]));
        let mut corners: Vec<u32> = Vec::with_capacity(mapped.len());
        for (k, &v) in mapped.iter().enumerate() {
            if v != mapped[(k + 1) % mapped.len()] {
                corners.push(v);
            }
        }
        // A face whose corners all weld to one vertex keeps nothing.
        report.collapsed_corners += mapped.len() - corners.len();
        let distinct = corners.iter().enumerate().all(|(i, v)| !corners[..i].contains(v));
        points.clear();
        points.extend(corners.iter().map(|&v| mesh.position(v)));
        if corners.len() < 3 || !distinct || newell_normal(&points).norm() <= area_eps {
            report.degenerate_faces += 1;
            continue;
        }
        let mut key = corners.clone();
        key.sort_unstable();
        if seen.insert(key, faces.len()).is_some() {
            report.duplicate_faces += 1;
            continue;
        }
        faces.push(corners);
    }
    // Renumber the used vertices in order.
    let mut used = vec![false; mesh.n_vertices()];
    for face in &faces {
        for &v in face {
            used[v as usize] = true;
        }
    }
    let mut new_index = vec![u32::MAX; mesh.n_vertices()];
    let mut positions = Vec::new();
    let mut normals = mesh.normals().map(|_| Vec::new());
    for (v, _) in used.iter().enumerate().filter(|&(_, &u)| u) {
        new_index[v] = positions.len() as u32;
        positions.push(mesh.position(v as u32));
        if let (Some(out), Some(all)) = (normals.as_mut(), mesh.normals()) {
            out.push(all[v]);
        }
    }
    report.unused_vertices = mesh.n_vertices() - positions.len() - report.welded_vertices;
    for face in &mut faces {
        for v in face.iter_mut() {
            *v = new_index[*v as usize];
        }
    }
    let cleaned = PolyMesh::new(positions, faces).expect("renumbered faces of distinct, existing vertices");
    let cleaned = match normals {
        Some(n) => cleaned.with_normals(n).expect("one finite normal per kept vertex"),
        None => cleaned,
    };
    (cleaned, report)
}

/// For every vertex, the vertex it welds into (itself when it represents its cluster), with
/// a grid of cell size `tolerance` (absolute). Same result as [`weld_map_naive`].
pub fn weld_map(positions: &[Point3<f64>], tolerance: f64) -> Vec<u32> {
    if tolerance.is_nan() || tolerance <= 0.0 {
        // Exact duplicates only.
        let mut first: HashMap<[u64; 3], u32> = HashMap::new();
        return positions
            .iter()
            .enumerate()
            .map(|(i, p)| *first.entry([p.x, p.y, p.z].map(|c| (c + 0.0).to_bits())).or_insert(i as u32))
            .collect();
    }
    let cell = |p: &Point3<f64>| [p.x, p.y, p.z].map(|c| (c / tolerance).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let mut map = Vec::with_capacity(positions.len());
    for (i, p) in positions.iter().enumerate() {
        let c = cell(p);
        let mut best: Option<u32> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(reps) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &r in reps {
                            if (positions[r as usize] - p).norm() <= tolerance && best.is_none_or(|b| r < b) {
                                best = Some(r);
                            }
                        }
                    }
                }
            }
        }
        match best {
            Some(r) => map.push(r),
            None => {
                grid.entry(c).or_default().push(i as u32);
                map.push(i as u32);
            }
        }
    }
    map
}

/// [`weld_map`] by comparing every vertex with every earlier representative: O(n²), the
/// reference.
pub fn weld_map_naive(positions: &[Point3<f64>], tolerance: f64) -> Vec<u32> {
    let mut reps: Vec<u32> = Vec::new();
    let mut map = Vec::with_capacity(positions.len());
    for (i, p) in positions.iter().enumerate() {
        let hit = if tolerance > 0.0 {
            reps.iter().copied().find(|&r| (positions[r as usize] - p).norm() <= tolerance)
        } else {
            reps.iter().copied().find(|&r| positions[r as usize] == *p)
        };
        match hit {
            Some(r) => map.push(r),
            None => {
                reps.push(i as u32);
                map.push(i as u32);
            }
        }
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;

    #[test]
    fn grid_welding_matches_the_naive_reference() {
        let mut rng = Rng::seed_from_u64(5);
        for round in 0..20 {
            // Clustered points: many pairs fall near the tolerance.
            let n = 50 + 20 * round;
            let positions: Vec<Point3<f64>> =
                (0..n).map(|_| Point3::new(rng.below(6) as f64 * 0.01 + rng.next_f64() * 0.02, rng.next_f64() * 0.03, 0.0)).collect();
            for tol in [0.0, 0.001, 0.005, 0.02] {
                assert_eq!(weld_map(&positions, tol), weld_map_naive(&positions, tol), "round {round}, tolerance {tol}");
            }
        }
    }

    #[test]
    fn cleans_welds_degenerates_duplicates_and_unused_vertices() {
        // Two triangles of a square built from separate vertex copies, one copy off by 1e-9;
        // a doubled (reversed) triangle; a sliver that welds to a segment; an unused vertex.
        let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
        let positions = vec![p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 0.0), p(1.0, 1.0 + 1e-9), p(0.0, 1.0), p(5.0, 5.0), p(1.0, 0.0 + 1e-10)];
        let faces = vec![vec![0, 1, 2], vec![3, 4, 5], vec![2, 1, 0], vec![0, 1, 7]];
        let mesh = PolyMesh::new(positions, faces).unwrap();
        let (out, report) = clean(&mesh, &CleanConfig::default());
        assert_eq!(
            report,
            CleanReport { welded_vertices: 3, collapsed_corners: 1, degenerate_faces: 1, duplicate_faces: 1, unused_vertices: 1 }
        );
        assert_eq!(out.n_vertices(), 4);
        let faces: Vec<Vec<u32>> = out.faces().map(<[u32]>::to_vec).collect();
        assert_eq!(faces, vec![vec![0, 1, 2], vec![0, 2, 3]]);
        // Cleaning is idempotent.
        let (again, second) = clean(&out, &CleanConfig::default());
        assert!(second.is_clean(), "{second:?}");
        assert_eq!(again, out);
    }

    #[test]
    fn zero_tolerance_welds_exact_copies_only() {
        let positions = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(-0.0, 0.0, 0.0), Point3::new(1e-300, 0.0, 0.0)];
        assert_eq!(weld_map(&positions, 0.0), vec![0, 0, 2]);
        assert_eq!(weld_map_naive(&positions, 0.0), vec![0, 0, 2]);
    }
}
