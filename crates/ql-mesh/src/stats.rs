//! [`MeshStats`]: the counts `quadlink info` reports, in one O(C log C) pass.

use crate::edges::{EdgeTable, corner_faces, same_direction};
use crate::PolyMesh;

/// Summary counts of a mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshStats {
    /// Number of vertices (referenced by a face or not).
    pub vertices: usize,
    /// Number of faces.
    pub faces: usize,
    /// Faces with 3 corners.
    pub triangles: usize,
    /// Faces with 4 corners.
    pub quads: usize,
    /// Faces with 5 or more corners.
    pub ngons: usize,
    /// `quads / faces` (0 for a mesh without faces).
    pub quad_ratio: f64,
    /// Distinct undirected edges.
    pub edges: usize,
    /// Edges with exactly one face side.
    pub boundary_edges: usize,
    /// Edges with more than two face sides.
    pub nonmanifold_edges: usize,
    /// Edges with two face sides running the same way (inconsistent orientation).
    pub orientation_conflicts: usize,
    /// Connected components of faces (faces sharing a vertex are connected).
    pub components: usize,
    /// Vertices no face uses.
    pub isolated_vertices: usize,
    /// V − E + F over the vertices faces use.
    pub euler_characteristic: i64,
    /// Bounding box minimum, `None` without vertices.
    pub bbox_min: Option<[f64; 3]>,
    /// Bounding box maximum, `None` without vertices.
    pub bbox_max: Option<[f64; 3]>,
}

/// Computes [`MeshStats`].
///
/// ```
/// use ql_mesh::{mesh_stats, generators::{cylinder, CylinderParams}};
///
/// let c = cylinder(&CylinderParams { radius: 1.0, height: 2.0, radial: 8, rings: 3 })?;
/// let s = mesh_stats(&c);
/// assert_eq!((s.quads, s.triangles), (24, 16));
/// assert_eq!((s.boundary_edges, s.components, s.euler_characteristic), (0, 1, 2));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn mesh_stats(mesh: &PolyMesh) -> MeshStats {
    let (mut triangles, mut quads, mut ngons) = (0, 0, 0);
    for face in mesh.faces() {
        match face.len() {
            3 => triangles += 1,
            4 => quads += 1,
            _ => ngons += 1,
        }
    }
    let corner_to_face = corner_faces(mesh);
    let table = EdgeTable::build(mesh, &corner_to_face);
    let (mut boundary_edges, mut nonmanifold_edges, mut orientation_conflicts) = (0, 0, 0);
    for e in 0..table.n_edges() {
        let group = table.group(e);
        match group.len() {
            1 => boundary_edges += 1,
            2 => orientation_conflicts += usize::from(same_direction(mesh, &corner_to_face, &group[0], &group[1])),
            _ => nonmanifold_edges += 1,
        }
    }

    let n = mesh.n_vertices();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    let mut used = vec![false; n];
    for face in mesh.faces() {
        let mut root = find(&mut parent, face[0]);
        used[face[0] as usize] = true;
        for &v in &face[1..] {
            used[v as usize] = true;
            let r = find(&mut parent, v);
            if r != root {
                // Union towards the smaller index keeps the structure deterministic.
                let (lo, hi) = if r < root { (r, root) } else { (root, r) };
                parent[hi as usize] = lo;
                // The merged set's root; keeping the old one would let a later union overwrite
                // its parent link and split the face's vertices again.
                root = lo;
            }
        }
    }
    let n_used = used.iter().filter(|&&u| u).count();
    let components = (0..n as u32).filter(|&v| used[v as usize] && find(&mut parent, v) == v).count();
    let bbox = mesh.bounding_box();
    let faces = mesh.n_faces();
    MeshStats {
        vertices: n,
        faces,
        triangles,
        quads,
        ngons,
        quad_ratio: if faces == 0 { 0.0 } else { quads as f64 / faces as f64 },
        edges: table.n_edges(),
        boundary_edges,
        nonmanifold_edges,
        orientation_conflicts,
        components,
        isolated_vertices: n - n_used,
        euler_characteristic: n_used as i64 - table.n_edges() as i64 + faces as i64,
        bbox_min: bbox.map(|(lo, _)| [lo.x, lo.y, lo.z]),
        bbox_max: bbox.map(|(_, hi)| [hi.x, hi.y, hi.z]),
    }
}

/// Union-find root with path halving.
fn find(parent: &mut [u32], mut v: u32) -> u32 {
    while parent[v as usize] != v {
        let grand = parent[parent[v as usize] as usize];
        parent[v as usize] = grand;
        v = grand;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use proptest::prelude::*;

    fn soup(n: usize, faces: Vec<Vec<u32>>) -> PolyMesh {
        PolyMesh::new((0..n).map(|i| Point3::new(i as f64, (i * i) as f64, 0.5 * i as f64)).collect(), faces).unwrap()
    }

    /// Components by breadth-first search over faces that share a vertex (the reference).
    fn components_naive(mesh: &PolyMesh) -> usize {
        let faces: Vec<&[u32]> = mesh.faces().collect();
        let mut seen = vec![false; faces.len()];
        let mut count = 0;
        for start in 0..faces.len() {
            if seen[start] {
                continue;
            }
            count += 1;
            seen[start] = true;
            let mut stack = vec![start];
            while let Some(f) = stack.pop() {
                for (g, other) in faces.iter().enumerate() {
                    if !seen[g] && other.iter().any(|v| faces[f].contains(v)) {
                        seen[g] = true;
                        stack.push(g);
                    }
                }
            }
        }
        count
    }

    #[test]
    fn a_face_joining_two_lower_sets_is_one_component() {
        // Face 2 meets the set rooted at 3 and then vertices 1 and 0, both below that root: the
        // second union must not undo the first (it did, and reported two components).
        let m = soup(6, vec![vec![3, 4, 5], vec![5, 1, 0]]);
        let s = mesh_stats(&m);
        assert_eq!((s.components, s.isolated_vertices), (1, 1));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        #[test]
        fn components_match_a_search_over_faces(
            n in 3usize..24,
            raw in proptest::collection::vec((0u32..24, 0u32..24, 0u32..24), 1..16),
        ) {
            let faces: Vec<Vec<u32>> = raw
                .into_iter()
                .map(|(a, b, c)| vec![a % n as u32, b % n as u32, c % n as u32])
                .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
                .collect();
            prop_assume!(!faces.is_empty());
            let m = soup(n, faces);
            prop_assert_eq!(mesh_stats(&m).components, components_naive(&m));
        }
    }
}
