//! Topology metrics of quad-dominant meshes: quad ratio (QR), opposite-edge parallelism (OEP)
//! and edge-flow continuity (EFC), as the paper's Tri-to-Quad ablation defines them.

use ql_mesh::PolyMesh;
use ql_mesh::edges::{EdgeTable, corner_faces};
use ql_mesh::nalgebra::Vector3;

/// Quad ratio: quads / faces. `None` for a mesh without faces.
///
/// ```
/// use ql_eval::quad_ratio;
/// use ql_mesh::generators::{cylinder, CylinderParams};
/// let c = cylinder(&CylinderParams { radius: 1.0, height: 2.0, radial: 8, rings: 3 })?;
/// assert_eq!(quad_ratio(&c), Some(24.0 / 40.0)); // 24 side quads, 16 cap triangles
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn quad_ratio(mesh: &PolyMesh) -> Option<f64> {
    let quads = mesh.faces().filter(|f| f.len() == 4).count();
    (mesh.n_faces() > 0).then(|| quads as f64 / mesh.n_faces() as f64)
}

/// Opposite-edge parallelism: per quad the mean of `|cos(e0, e2)|` and `|cos(e1, e3)|`,
/// averaged over quads (degenerate quads with a zero-length edge are skipped). `None` without
/// quads. The same function the Tri-to-Quad report uses.
pub fn opposite_edge_parallelism(mesh: &PolyMesh) -> Option<f64> {
    ql_mesh::opposite_edge_parallelism(mesh)
}

/// Edge-flow continuity of a mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeFlow {
    /// For every edge shared by exactly two quads, `|cos|` between the two quads' edges
    /// opposite the shared edge, averaged over such edges. 1 on a regular grid. `None` if no
    /// edge is shared by two quads.
    pub efc: Option<f64>,
    /// The crossing variant: at each endpoint `x` of such an edge, `|cos|` between the two
    /// quads' other edges at `x` (which continue each other across the shared edge when `x`
    /// is regular), averaged over endpoints. Drops at irregular vertices, where the two edges
    /// meet at an angle.
    pub efc_cross: Option<f64>,
    /// Edges that entered `efc`.
    pub n_quad_edges: usize,
}

/// `|cos|` of the angle between two vectors, `None` if either is zero.
pub(crate) fn abs_cos(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
    let d = a.norm() * b.norm();
    (d > 0.0).then(|| (a.dot(b) / d).abs().min(1.0))
}

/// Computes [`EdgeFlow`]. Orientation does not matter (only `|cos|` enters), so
/// inconsistently oriented neighbours are measured as well; non-manifold edges (three or more
/// faces) are not "shared by exactly two quads" and are skipped.
///
/// ```
/// use ql_eval::edge_flow_continuity;
/// use ql_mesh::generators::{grid, GridParams};
/// let g = grid(&GridParams { size: [3.0, 2.0], segments: [6, 4] })?;
/// let flow = edge_flow_continuity(&g);
/// assert_eq!((flow.efc, flow.efc_cross), (Some(1.0), Some(1.0)));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn edge_flow_continuity(mesh: &PolyMesh) -> EdgeFlow {
    let corners = corner_faces(mesh);
    let table = EdgeTable::build(mesh, &corners);
    let (offsets, indices) = mesh.face_layout();
    // The quad corners of a side: its face's four vertices rotated so the side is (q[0], q[1]).
    let quad_of = |c: u32| -> Option<[u32; 4]> {
        let f = corners[c as usize] as usize;
        let start = offsets[f] as usize;
        if offsets[f + 1] as usize - start != 4 {
            return None;
        }
        let i = c as usize - start;
        Some([0, 1, 2, 3].map(|k| indices[start + (i + k) % 4]))
    };
    let pos = |v: u32| mesh.position(v);
    let (mut sum, mut n) = (0.0, 0usize);
    let (mut sum_x, mut n_x) = (0.0, 0usize);
    for e in 0..table.n_edges() {
        let [s, t] = table.group(e) else { continue };
        let (Some(a), Some(b)) = (quad_of(s.corner_idx), quad_of(t.corner_idx)) else {
            continue;
        };
        // Opposite edges: (a2, a3) and (b2, b3).
        if let Some(c) = abs_cos(&(pos(a[3]) - pos(a[2])), &(pos(b[3]) - pos(b[2]))) {
            sum += c;
            n += 1;
        }
        // At each endpoint x, the other neighbour of x in each quad.
        for x in [a[0], a[1]] {
            let other = |q: &[u32; 4]| {
                let i = q.iter().position(|&v| v == x).unwrap_or(0);
                // q[0], q[1] is the shared edge; x's other neighbour is across from its partner.
                if i == 0 { q[3] } else { q[2] }
            };
            let (wa, wb) = (other(&a), other(&b));
            if let Some(c) = abs_cos(&(pos(wa) - pos(x)), &(pos(wb) - pos(x))) {
                sum_x += c;
                n_x += 1;
            }
        }
    }
    EdgeFlow {
        efc: (n > 0).then(|| sum / n as f64),
        efc_cross: (n_x > 0).then(|| sum_x / n_x as f64),
        n_quad_edges: n,
    }
}

/// The Goldberg experiment's verdict on a generated mesh: its face arities and whether it is a
/// closed, manifold polyhedron of sphere topology, which together decide whether it is a valid
/// Goldberg polyhedron of index `T` (12 pentagons, `10T − 10` hexagons, nothing else).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GoldbergCheck {
    /// Five-sided faces.
    pub pentagons: usize,
    /// Six-sided faces.
    pub hexagons: usize,
    /// Faces of any other arity.
    pub other_faces: usize,
    /// Edges with one face side (or two running the same way: an orientation conflict).
    pub boundary_edges: usize,
    /// Edges with more than two face sides, plus vertices whose faces form more than one fan.
    pub nonmanifold: usize,
    /// Connected components (of faces).
    pub components: usize,
    /// `V − E + F` over the vertices that faces use.
    pub euler_characteristic: i64,
}

impl GoldbergCheck {
    /// Closed (no boundary or conflicting edge), manifold, one component, Euler characteristic 2.
    pub fn is_closed_sphere(&self) -> bool {
        self.boundary_edges == 0 && self.nonmanifold == 0 && self.components == 1 && self.euler_characteristic == 2
    }

    /// A valid Goldberg polyhedron of index `t`: a closed sphere of exactly 12 pentagons and
    /// `10t − 10` hexagons.
    pub fn is_goldberg(&self, t: u32) -> bool {
        self.is_closed_sphere() && self.pentagons == 12 && self.other_faces == 0 && self.hexagons as u64 + 10 == 10 * u64::from(t)
    }
}

/// Counts what [`GoldbergCheck`] needs. Unused vertices do not count (a generated mesh may keep
/// anchors no face took).
///
/// ```
/// use ql_eval::goldberg_check;
/// use ql_mesh::generators::{goldberg, GoldbergParams};
/// let gp = goldberg(&GoldbergParams { m: 2, n: 1 })?; // T = 7
/// let check = goldberg_check(&gp);
/// assert!(check.is_goldberg(7));
/// assert!(!check.is_goldberg(9));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn goldberg_check(mesh: &PolyMesh) -> GoldbergCheck {
    let (mut pentagons, mut hexagons) = (0, 0);
    for face in mesh.faces() {
        match face.len() {
            5 => pentagons += 1,
            6 => hexagons += 1,
            _ => {}
        }
    }
    let stats = ql_mesh::mesh_stats(mesh);
    let he = ql_mesh::HalfEdgeMesh::build(mesh);
    GoldbergCheck {
        pentagons,
        hexagons,
        other_faces: mesh.n_faces() - pentagons - hexagons,
        boundary_edges: stats.boundary_edges + stats.orientation_conflicts,
        nonmanifold: stats.nonmanifold_edges + he.nonmanifold_vertices().len(),
        components: stats.components,
        euler_characteristic: stats.euler_characteristic,
    }
}
