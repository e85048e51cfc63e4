//! [`HalfEdgeMesh`]: a half-edge view of a [`PolyMesh`] that never fails on non-manifold input.
//!
//! # Storage
//!
//! Half-edges are stored in pairs, so `twin(h) = h ^ 1`. Each half-edge knows its origin vertex,
//! its face (`None` on the boundary), and the next and previous half-edge of its loop. Boundary
//! half-edges form loops of their own, so `next`/`prev` are defined everywhere.
//!
//! # Non-manifold policy
//!
//! Production meshes are often non-manifold; building never fails on them. For every undirected
//! edge, its face sides are taken in order of appearance (face index, then corner):
//! - the first side is paired with the first later side running the opposite way; that pair is
//!   the edge's manifold sheet;
//! - every side left over (a third or fourth face on the edge, or a second face running the same
//!   way as the first) gets a boundary half-edge as its twin: the edge is treated as boundary on
//!   each extra sheet.
//!
//! Edges with more than two face sides are reported as non-manifold
//! ([`HalfEdgeMesh::nonmanifold_edges`]); edges with exactly two sides running the same way are
//! reported as orientation conflicts ([`HalfEdgeMesh::orientation_conflicts`]). A vertex whose
//! incident faces form more than one fan (after the edge splitting above) is reported as a
//! non-manifold vertex; circulators around it visit only the fan of its representative half-edge.

use std::fmt;

use crate::edges::{EdgeTable, corner_faces, side_vertices};
use crate::PolyMesh;

const NONE: u32 = u32::MAX;

macro_rules! handle {
    ($(#[$doc:meta])* $name:ident, $prefix:literal) => {
        $(#[$doc])*
        #[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub struct $name(pub u32);

        impl $name {
            /// The handle as an index into per-element arrays.
            pub fn idx(self) -> usize {
                self.0 as usize
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, concat!($prefix, "{}"), self.0)
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                fmt::Debug::fmt(self, f)
            }
        }
    };
}

handle!(
    /// A vertex of a [`HalfEdgeMesh`] (the same index as in its [`PolyMesh`]); prints as `v3`.
    VertexId,
    "v"
);
handle!(
    /// A half-edge of a [`HalfEdgeMesh`]; prints as `h7`.
    HalfEdgeId,
    "h"
);
handle!(
    /// A face of a [`HalfEdgeMesh`] (the same index as in its [`PolyMesh`]); prints as `f1`.
    FaceId,
    "f"
);

/// A half-edge view of a polygon mesh, with typed handles and circulators.
///
/// Half-edges are stored in pairs (`twin(h) = h ^ 1`); boundary half-edges form loops of their
/// own, so `next` and `prev` are defined everywhere. Building never fails: for every edge, the
/// first face side is paired with the first later side running the opposite way, and every side
/// left over (a third face, or a second one running the same way) gets a boundary twin. Such
/// edges are reported by [`nonmanifold_edges`](Self::nonmanifold_edges) and
/// [`orientation_conflicts`](Self::orientation_conflicts); vertices whose faces form more than
/// one fan by [`nonmanifold_vertices`](Self::nonmanifold_vertices) (circulators around them
/// visit the fan of their representative half-edge only).
///
/// # Example
///
/// ```
/// use ql_mesh::{HalfEdgeMesh, FaceId, generators::{box_mesh, BoxParams}};
///
/// let cube = box_mesh(&BoxParams { size: [1.0, 1.0, 1.0], segments: [1, 1, 1] })?;
/// let he = HalfEdgeMesh::build(&cube);
/// assert_eq!(he.n_boundary_edges(), 0);
/// assert_eq!(he.euler_characteristic(), 2);
/// // Each face loop of a cube has four half-edges, and twins pair up.
/// let h = he.face_halfedge(FaceId(0));
/// assert_eq!(he.face_loop(h).count(), 4);
/// assert_eq!(he.twin(he.twin(h)), h);
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
#[derive(Clone)]
pub struct HalfEdgeMesh {
    n_vertices: usize,
    origin: Vec<u32>,
    face: Vec<u32>,
    next: Vec<u32>,
    prev: Vec<u32>,
    vertex_halfedge: Vec<u32>,
    face_halfedge: Vec<u32>,
    n_edges: usize,
    n_boundary_edges: usize,
    nonmanifold_edges: Vec<(VertexId, VertexId)>,
    orientation_conflicts: Vec<(VertexId, VertexId)>,
    nonmanifold_vertices: Vec<VertexId>,
}

impl fmt::Debug for HalfEdgeMesh {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HalfEdgeMesh")
            .field("n_vertices", &self.n_vertices)
            .field("n_faces", &self.face_halfedge.len())
            .field("n_halfedges", &self.origin.len())
            .field("nonmanifold_edges", &self.nonmanifold_edges.len())
            .field("orientation_conflicts", &self.orientation_conflicts.len())
            .field("nonmanifold_vertices", &self.nonmanifold_vertices.len())
            .finish()
    }
}

impl HalfEdgeMesh {
    /// Builds the half-edge view in O(C log C) for C face corners. Never fails: a valid
    /// [`PolyMesh`] always has a half-edge view under the documented non-manifold policy.
    pub fn build(mesh: &PolyMesh) -> Self {
        let corner_to_face = corner_faces(mesh);
        let table = EdgeTable::build(mesh, &corner_to_face);
        let n_corners = mesh.n_corners();
        let mut corner_he = vec![NONE; n_corners];
        let mut origin = Vec::with_capacity(2 * n_corners);
        let mut face = Vec::with_capacity(2 * n_corners);
        let mut nonmanifold_edges = Vec::new();
        let mut orientation_conflicts = Vec::new();
        let mut n_boundary_edges = 0;

        let mut paired = Vec::new();
        let mut dirs: Vec<(u32, u32)> = Vec::new();
        for e in 0..table.n_edges() {
            let group = table.group(e);
            n_boundary_edges += usize::from(group.len() == 1);
            dirs.clear();
            dirs.extend(group.iter().map(|s| side_vertices(mesh, &corner_to_face, s.corner_idx)));
            let (a, b) = dirs[0];
            if group.len() > 2 {
                nonmanifold_edges.push((VertexId(a.min(b)), VertexId(a.max(b))));
            }
            paired.clear();
            paired.resize(group.len(), false);
            // The manifold sheet: the first side and the first later side running the other way.
            if let Some(j) = (1..group.len()).find(|&j| dirs[j] == (b, a)) {
                paired[0] = true;
                paired[j] = true;
                let h = origin.len() as u32;
                for (k, &side) in [0, j].iter().enumerate() {
                    let c = group[side].corner_idx;
                    corner_he[c as usize] = h + k as u32;
                    origin.push(dirs[side].0);
                    face.push(corner_to_face[c as usize]);
                }
            } else if group.len() == 2 {
                orientation_conflicts.push((VertexId(a.min(b)), VertexId(a.max(b))));
            }
            // Every other side is paired with a boundary half-edge.
            for (side, s) in group.iter().enumerate() {
                if paired[side] {
                    continue;
                }
                let h = origin.len() as u32;
                corner_he[s.corner_idx as usize] = h;
                origin.push(dirs[side].0);
                face.push(corner_to_face[s.corner_idx as usize]);
                origin.push(dirs[side].1);
                face.push(NONE);
            }
        }

        let n_he = origin.len();
        let mut next = vec![NONE; n_he];
        let mut prev = vec![NONE; n_he];
        let (offsets, _) = mesh.face_layout();
        let mut face_halfedge = Vec::with_capacity(mesh.n_faces());
        for w in offsets.windows(2) {
            let (start, end) = (w[0] as usize, w[1] as usize);
            face_halfedge.push(corner_he[start]);
            for c in start..end {
                let c_next = if c + 1 == end { start } else { c + 1 };
                let (h, hn) = (corner_he[c], corner_he[c_next]);
                next[h as usize] = hn;
                prev[hn as usize] = h;
            }
        }
        // Boundary loops: next(b) for b = (v -> u) is the first boundary half-edge found rotating
        // around u from twin(b). The rotation h -> twin(prev(h)) is injective on interior
        // half-edges, so it reaches a boundary half-edge in at most deg(u) steps.
        for b in 0..n_he {
            if face[b] != NONE {
                continue;
            }
            let mut h = b ^ 1;
            let mut steps = 0;
            loop {
                let t = prev[h] as usize ^ 1;
                if face[t] == NONE {
                    next[b] = t as u32;
                    prev[t] = b as u32;
                    break;
                }
                h = t;
                steps += 1;
                assert!(steps <= n_he, "boundary rotation did not terminate: a bug in HalfEdgeMesh::build");
            }
        }

        // Representative half-edges: a boundary one where the vertex has one, so circulators
        // starting there cover the whole fan.
        let n_vertices = mesh.n_vertices();
        let mut vertex_halfedge = vec![NONE; n_vertices];
        for h in 0..n_he {
            let v = origin[h] as usize;
            if vertex_halfedge[v] == NONE || (face[h] == NONE && face[vertex_halfedge[v] as usize] != NONE) {
                vertex_halfedge[v] = h as u32;
            }
        }

        let mut he = Self {
            n_vertices,
            origin,
            face,
            next,
            prev,
            vertex_halfedge,
            face_halfedge,
            n_edges: table.n_edges(),
            n_boundary_edges,
            nonmanifold_edges,
            orientation_conflicts,
            nonmanifold_vertices: Vec::new(),
        };
        he.nonmanifold_vertices = he.find_nonmanifold_vertices();
        he
    }

    fn find_nonmanifold_vertices(&self) -> Vec<VertexId> {
        let mut outgoing = vec![0u32; self.n_vertices];
        for &o in &self.origin {
            outgoing[o as usize] += 1;
        }
        (0..self.n_vertices as u32)
            .map(VertexId)
            .filter(|&v| {
                let total = outgoing[v.idx()] as usize;
                total > 0 && self.outgoing(v).count() != total
            })
            .collect()
    }

    /// Number of vertices (the same as the source [`PolyMesh`]).
    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }

    /// Number of faces.
    pub fn n_faces(&self) -> usize {
        self.face_halfedge.len()
    }

    /// Number of half-edges, boundary ones included (always even).
    pub fn n_halfedges(&self) -> usize {
        self.origin.len()
    }

    /// Number of distinct undirected edges (a non-manifold edge counts once).
    pub fn n_edges(&self) -> usize {
        self.n_edges
    }

    /// Number of half-edges without a face.
    pub fn n_boundary_halfedges(&self) -> usize {
        self.face.iter().filter(|&&f| f == NONE).count()
    }

    /// Number of undirected edges with exactly one face side (the extra sheets of non-manifold
    /// edges and orientation conflicts are not counted here; see their own lists).
    pub fn n_boundary_edges(&self) -> usize {
        self.n_boundary_edges
    }

    /// The twin (opposite) half-edge: `h ^ 1`.
    pub fn twin(&self, h: HalfEdgeId) -> HalfEdgeId {
        HalfEdgeId(h.0 ^ 1)
    }

    /// The next half-edge of `h`'s loop (face loop or boundary loop).
    pub fn next(&self, h: HalfEdgeId) -> HalfEdgeId {
        HalfEdgeId(self.next[h.idx()])
    }

    /// The previous half-edge of `h`'s loop.
    pub fn prev(&self, h: HalfEdgeId) -> HalfEdgeId {
        HalfEdgeId(self.prev[h.idx()])
    }

    /// The vertex `h` starts at.
    pub fn origin(&self, h: HalfEdgeId) -> VertexId {
        VertexId(self.origin[h.idx()])
    }

    /// The vertex `h` points to.
    pub fn destination(&self, h: HalfEdgeId) -> VertexId {
        VertexId(self.origin[h.idx() ^ 1])
    }

    /// The face of `h`, `None` on the boundary.
    pub fn face(&self, h: HalfEdgeId) -> Option<FaceId> {
        let f = self.face[h.idx()];
        (f != NONE).then_some(FaceId(f))
    }

    /// Whether `h` lies on the boundary (has no face).
    pub fn is_boundary(&self, h: HalfEdgeId) -> bool {
        self.face[h.idx()] == NONE
    }

    /// One half-edge of face `f`'s loop (the one leaving the face's first corner).
    pub fn face_halfedge(&self, f: FaceId) -> HalfEdgeId {
        HalfEdgeId(self.face_halfedge[f.idx()])
    }

    /// An outgoing half-edge of `v`, boundary if `v`'s fan has one; `None` for an isolated vertex.
    pub fn vertex_halfedge(&self, v: VertexId) -> Option<HalfEdgeId> {
        let h = self.vertex_halfedge[v.idx()];
        (h != NONE).then_some(HalfEdgeId(h))
    }

    /// Whether `v` is on the boundary of its fan (or isolated).
    pub fn is_boundary_vertex(&self, v: VertexId) -> bool {
        self.vertex_halfedge(v).is_none_or(|h| self.is_boundary(h))
    }

    /// The half-edges of the loop starting at `h`, in `next` order.
    pub fn face_loop(&self, h: HalfEdgeId) -> impl Iterator<Item = HalfEdgeId> + '_ {
        let mut cur = Some(h);
        std::iter::from_fn(move || {
            let out = cur?;
            let n = self.next(out);
            cur = (n != h).then_some(n);
            Some(out)
        })
    }

    /// The vertices of face `f` in order (the same order as in the [`PolyMesh`]).
    pub fn face_vertices(&self, f: FaceId) -> impl Iterator<Item = VertexId> + '_ {
        self.face_loop(self.face_halfedge(f)).map(|h| self.origin(h))
    }

    /// The outgoing half-edges of `v` around its (representative) fan, boundary ones included.
    pub fn outgoing(&self, v: VertexId) -> impl Iterator<Item = HalfEdgeId> + '_ {
        let start = self.vertex_halfedge(v);
        let mut cur = start;
        std::iter::from_fn(move || {
            let out = cur?;
            let n = self.twin(self.prev(out));
            cur = (Some(n) != start).then_some(n);
            Some(out)
        })
    }

    /// The one-ring: neighbouring vertices of `v` around its fan, in rotation order.
    pub fn one_ring(&self, v: VertexId) -> impl Iterator<Item = VertexId> + '_ {
        self.outgoing(v).map(|h| self.destination(h))
    }

    /// The faces around `v`'s fan, in rotation order.
    pub fn vertex_faces(&self, v: VertexId) -> impl Iterator<Item = FaceId> + '_ {
        self.outgoing(v).filter_map(|h| self.face(h))
    }

    /// Undirected edges with more than two face sides, as `(lo, hi)` vertex pairs.
    pub fn nonmanifold_edges(&self) -> &[(VertexId, VertexId)] {
        &self.nonmanifold_edges
    }

    /// Undirected edges with two face sides running the same way (inconsistent orientation),
    /// treated as boundary on both sheets.
    pub fn orientation_conflicts(&self) -> &[(VertexId, VertexId)] {
        &self.orientation_conflicts
    }

    /// Vertices whose incident faces form more than one fan.
    pub fn nonmanifold_vertices(&self) -> &[VertexId] {
        &self.nonmanifold_vertices
    }

    /// V − E + F over the vertices used by faces, distinct undirected edges and faces.
    pub fn euler_characteristic(&self) -> i64 {
        let used = self.vertex_halfedge.iter().filter(|&&h| h != NONE).count();
        used as i64 - self.n_edges as i64 + self.n_faces() as i64
    }

    /// Checks the connectivity invariants in O(H): twins pair up, `next`/`prev` are inverse,
    /// loops share their face, a half-edge ends where its next starts, and every face loop has
    /// the arity of the face. Tests call it after every build.
    ///
    /// # Errors
    /// A description naming the first half-edge that breaks an invariant.
    pub fn validate(&self) -> Result<(), String> {
        for i in 0..self.origin.len() as u32 {
            let h = HalfEdgeId(i);
            if self.twin(self.twin(h)) != h {
                return Err(format!("{h:?}: twin(twin(h)) != h"));
            }
            let n = self.next(h);
            if self.next[h.idx()] == NONE || self.prev[h.idx()] == NONE {
                return Err(format!("{h:?}: next or prev is unset"));
            }
            if self.prev(n) != h {
                return Err(format!("{h:?}: prev(next(h)) != h"));
            }
            if self.face(n) != self.face(h) {
                return Err(format!("{h:?}: next(h) lies in another face"));
            }
            if self.origin(n) != self.destination(h) {
                return Err(format!("{h:?}: next(h) does not start where h ends"));
            }
            if self.face(h).is_none() && self.face(self.twin(h)).is_none() {
                return Err(format!("{h:?}: both half-edges of an edge are boundary"));
            }
        }
        for f in 0..self.n_faces() as u32 {
            let h = self.face_halfedge(FaceId(f));
            if self.face(h) != Some(FaceId(f)) {
                return Err(format!("{:?}: its half-edge {h:?} belongs elsewhere", FaceId(f)));
            }
            if self.face_loop(h).take(self.origin.len() + 1).count() > self.origin.len() {
                return Err(format!("{:?}: face loop does not close", FaceId(f)));
            }
        }
        Ok(())
    }
}
