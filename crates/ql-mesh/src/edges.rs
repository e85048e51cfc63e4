//! The undirected edge table: every face side grouped by its undirected edge.
//!
//! The half-edge builder, [`MeshStats`](crate::MeshStats) and the metrics of `ql-eval` all
//! start from this table, so "boundary edge" (one side) and "non-manifold edge" (three or more
//! sides) mean the same thing everywhere.
//!
//! ```
//! use ql_mesh::edges::{EdgeTable, corner_faces, side_vertices};
//! use ql_mesh::generators::{grid, GridParams};
//!
//! let g = grid(&GridParams { size: [2.0, 1.0], segments: [2, 1] })?; // two quads
//! let corners = corner_faces(&g);
//! let table = EdgeTable::build(&g, &corners);
//! assert_eq!(table.n_edges(), 7);
//! let shared: Vec<_> = (0..table.n_edges()).filter(|&e| table.group(e).len() == 2).collect();
//! assert_eq!(shared.len(), 1);
//! let (a, b) = side_vertices(&g, &corners, table.group(shared[0])[0].corner_idx);
//! assert_ne!(a, b);
//! # Ok::<(), ql_mesh::MeshError>(())
//! ```

use crate::PolyMesh;

/// One side of a face: the directed edge from corner `corner` to the next corner of `face`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Side {
    /// Packed undirected key `(min << 32) | max`.
    pub key: u64,
    /// Index into the mesh's corner array (`face_offsets[face] + corner`).
    pub corner_idx: u32,
}

/// All face sides sorted by undirected edge, then by corner index (so the order is deterministic).
#[derive(Debug)]
pub struct EdgeTable {
    /// Every face side, sorted by `(key, corner_idx)`.
    pub sides: Vec<Side>,
    /// `groups[e]..groups[e + 1]` are the sides of undirected edge `e`.
    pub groups: Vec<u32>,
}

/// Packs an undirected edge: `(min << 32) | max`.
pub fn edge_key(a: u32, b: u32) -> u64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    (u64::from(lo) << 32) | u64::from(hi)
}

/// The directed edge `(from, to)` of the side at corner index `c`.
pub fn side_vertices(mesh: &PolyMesh, corner_to_face: &[u32], c: u32) -> (u32, u32) {
    let (offsets, indices) = mesh.face_layout();
    let face = corner_to_face[c as usize] as usize;
    let (start, end) = (offsets[face], offsets[face + 1]);
    let next = if c + 1 == end { start } else { c + 1 };
    (indices[c as usize], indices[next as usize])
}

/// Whether two sides of one edge run the same way (their faces are inconsistently oriented).
pub fn same_direction(mesh: &PolyMesh, corner_to_face: &[u32], a: &Side, b: &Side) -> bool {
    side_vertices(mesh, corner_to_face, a.corner_idx) == side_vertices(mesh, corner_to_face, b.corner_idx)
}

/// The face of each corner (indexed by corner index).
pub fn corner_faces(mesh: &PolyMesh) -> Vec<u32> {
    let (offsets, _) = mesh.face_layout();
    let mut out = Vec::with_capacity(mesh.n_corners());
    for (face, w) in offsets.windows(2).enumerate() {
        out.extend(std::iter::repeat_n(face as u32, (w[1] - w[0]) as usize));
    }
    out
}

impl EdgeTable {
    /// Builds the table; `corner_to_face` is [`corner_faces`] of the same mesh. O(C + V): the
    /// sides are bucketed by their lower vertex (a counting sort, stable in corner order), and
    /// each bucket (about one vertex's valence of sides) is sorted on its own. The result is
    /// exactly that of [`EdgeTable::build_reference`], the plain comparison sort.
    pub fn build(mesh: &PolyMesh, corner_to_face: &[u32]) -> Self {
        let n_corners = mesh.n_corners();
        let ends: Vec<(u32, u32)> = (0..n_corners as u32).map(|c| side_vertices(mesh, corner_to_face, c)).collect();
        let n_vertices = mesh.n_vertices();
        let mut start = vec![0u32; n_vertices + 1];
        for &(a, b) in &ends {
            start[a.min(b) as usize + 1] += 1;
        }
        for v in 0..n_vertices {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut sides = vec![Side { key: 0, corner_idx: 0 }; n_corners];
        for (c, &(a, b)) in ends.iter().enumerate() {
            let slot = &mut fill[a.min(b) as usize];
            sides[*slot as usize] = Side { key: edge_key(a, b), corner_idx: c as u32 };
            *slot += 1;
        }
        for v in 0..n_vertices {
            let bucket = &mut sides[start[v] as usize..start[v + 1] as usize];
            if bucket.len() > 1 {
                bucket.sort_unstable_by_key(|s| (s.key, s.corner_idx));
            }
        }
        Self::from_sorted(sides)
    }

    /// The same table by one comparison sort of all sides, O(C log C): the reference that tests
    /// compare [`EdgeTable::build`] with.
    pub fn build_reference(mesh: &PolyMesh, corner_to_face: &[u32]) -> Self {
        let mut sides: Vec<Side> = (0..mesh.n_corners() as u32)
            .map(|c| {
                let (a, b) = side_vertices(mesh, corner_to_face, c);
                Side { key: edge_key(a, b), corner_idx: c }
            })
            .collect();
        // Keys and corner indices are unique pairs, so an unstable sort is deterministic.
        sides.sort_unstable_by_key(|s| (s.key, s.corner_idx));
        Self::from_sorted(sides)
    }

    fn from_sorted(sides: Vec<Side>) -> Self {
        let mut groups = Vec::with_capacity(sides.len() / 2 + 2);
        for (i, s) in sides.iter().enumerate() {
            if i == 0 || sides[i - 1].key != s.key {
                groups.push(i as u32);
            }
        }
        groups.push(sides.len() as u32);
        Self { sides, groups }
    }

    /// Number of distinct undirected edges.
    pub fn n_edges(&self) -> usize {
        self.groups.len() - 1
    }

    /// The sides of undirected edge `e`, in corner order.
    pub fn group(&self, e: usize) -> &[Side] {
        &self.sides[self.groups[e] as usize..self.groups[e + 1] as usize]
    }
}

/// The faces around every vertex: `faces(v)` lists each face with a corner at `v` once, in
/// ascending order (every fan of a non-manifold vertex included). Built in O(V + C) by a
/// counting sort of the corners.
///
/// ```
/// use ql_mesh::edges::VertexFaces;
/// use ql_mesh::generators::{grid, GridParams};
///
/// let g = grid(&GridParams { size: [2.0, 1.0], segments: [2, 1] })?; // two quads
/// let vf = VertexFaces::build(&g);
/// let shared: Vec<u32> = (0..g.n_vertices() as u32).filter(|&v| vf.faces(v).len() == 2).collect();
/// assert_eq!(shared.len(), 2); // the middle edge's two ends
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
#[derive(Clone, Debug)]
pub struct VertexFaces {
    start: Vec<u32>,
    faces: Vec<u32>,
}

impl VertexFaces {
    /// Builds the table.
    pub fn build(mesh: &PolyMesh) -> Self {
        let (offsets, indices) = mesh.face_layout();
        let mut start = vec![0u32; mesh.n_vertices() + 1];
        for &v in indices {
            start[v as usize + 1] += 1;
        }
        for v in 0..mesh.n_vertices() {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut faces = vec![0u32; indices.len()];
        for (f, w) in offsets.windows(2).enumerate() {
            for &v in &indices[w[0] as usize..w[1] as usize] {
                faces[fill[v as usize] as usize] = f as u32;
                fill[v as usize] += 1;
            }
        }
        Self { start, faces }
    }

    /// The faces with a corner at vertex `v`, ascending.
    pub fn faces(&self, v: u32) -> &[u32] {
        &self.faces[self.start[v as usize] as usize..self.start[v as usize + 1] as usize]
    }

    /// The faces with a corner at `u` or at `v`, each once, ascending (a merge of the two
    /// lists, without allocating).
    pub fn faces_of_either(&self, u: u32, v: u32) -> impl Iterator<Item = u32> + '_ {
        let (mut a, mut b) = (self.faces(u), self.faces(v));
        std::iter::from_fn(move || {
            let (next, rest_a, rest_b) = match (a.split_first(), b.split_first()) {
                (Some((&x, ra)), Some((&y, rb))) if x == y => (x, ra, rb),
                (Some((&x, ra)), Some((&y, _))) if x < y => (x, ra, b),
                (_, Some((&y, rb))) => (y, a, rb),
                (Some((&x, ra)), None) => (x, ra, b),
                (None, None) => return None,
            };
            (a, b) = (rest_a, rest_b);
            Some(next)
        })
    }
}
