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
        let root = find(&mut parent, face[0]);
        used[face[0] as usize] = true;
        for &v in &face[1..] {
            used[v as usize] = true;
            let r = find(&mut parent, v);
            if r != root {
                // Union towards the smaller index keeps the structure deterministic.
                let (lo, hi) = if r < root { (r, root) } else { (root, r) };
                parent[hi as usize] = lo;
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
