//! [`tri_to_quad`]: the operator.

use std::time::Instant;

use ql_mesh::nalgebra::Vector3;
use ql_mesh::edges::VertexFaces;
use ql_mesh::verify::{PolygonCheck, QuadCheck, Rejection};
use ql_mesh::{PolyMesh, newell_normal};
use rayon::prelude::*;

use crate::matching::{Graph, greedy_matching, max_weight_matching, verify_optimal};
use crate::weights::{NormalMoments, principal_direction, principal_direction_of_moments, q_align, q_angle_of};
use crate::Tri2QuadError;

/// Weights are rounded to this grid before matching: `w_int = 2 · round(w · 2^20)` (even, so the
/// blossom algorithm's duals stay integers). The matching is exactly optimal for the rounded
/// weights; against the real-valued weights it is within `2^-21` per merged quad.
pub const WEIGHT_SCALE: f64 = (1u64 << 20) as f64;

/// How the merges are chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Strategy {
    /// The exact maximum-weight matching (the paper's global formulation).
    #[default]
    Global,
    /// Heaviest candidate first (the paper's greedy ablation).
    Greedy,
}

/// Configuration of [`tri_to_quad`]; the defaults are the paper's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tri2QuadConfig {
    /// Prefilter thresholds (corner angles in [30°, 140°], diagonal folds ≤ 45°).
    pub check: PolygonCheck,
    /// Weight of `Q_angle`. Paper: 0.8.
    pub alpha_angle: f64,
    /// Weight of `Q_align`. Paper: 0.2.
    pub alpha_align: f64,
    /// Global (exact) or greedy matching.
    pub strategy: Strategy,
    /// Check the global matching's optimality certificate (cheap; on by default).
    pub certify: bool,
}

impl Default for Tri2QuadConfig {
    fn default() -> Self {
        Self { check: PolygonCheck::default(), alpha_angle: 0.8, alpha_align: 0.2, strategy: Strategy::Global, certify: true }
    }
}

/// Candidate counts by the rule that rejected them (the first rule broken, in check order).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// The two triangles' normals have a non-positive dot product.
    pub normals: usize,
    /// Degenerate quad (coincident corners, zero area).
    pub degenerate: usize,
    /// A corner angle outside the range.
    pub angle: usize,
    /// Concave or self-intersecting.
    pub convexity: usize,
    /// A diagonal fold above the threshold.
    pub dihedral: usize,
}

/// Seconds spent in each phase.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// The vertex-face table and candidate enumeration.
    pub candidates: f64,
    /// Prefilter and weights (including the one-ring PCA).
    pub weights: f64,
    /// The matching (and its certificate).
    pub matching: f64,
    /// Building the output mesh.
    pub output: f64,
    /// All phases.
    pub total: f64,
}

/// What the operator did.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// Triangles in the input.
    pub input_triangles: usize,
    /// Input faces that are not triangles (passed through unchanged).
    pub other_faces: usize,
    /// Interior edges between exactly two triangles.
    pub candidates: usize,
    /// Candidates rejected, per rule.
    pub rejected: Rejections,
    /// Candidates that passed the prefilter (the matching graph's edges).
    pub valid: usize,
    /// Quads made.
    pub merged: usize,
    /// Input triangles left as triangles.
    pub triangles_kept: usize,
    /// Merged quads whose corner order was reversed to agree with their triangles' normals.
    pub flipped: usize,
    /// Sum of the real-valued weights of the merged candidates.
    pub objective: f64,
    /// The same on the integer grid of [`WEIGHT_SCALE`].
    pub objective_int: i64,
    /// The certificate's verdict for [`Strategy::Global`] with `certify`; `None` otherwise.
    pub optimal: Option<bool>,
    /// Time per phase.
    pub seconds: Timings,
}

/// The output mesh and the report.
#[derive(Clone, Debug)]
pub struct Tri2Quad {
    /// Same vertices (indices and positions), merged faces.
    pub mesh: PolyMesh,
    /// What happened.
    pub report: Report,
    /// The matching graph that was solved: one vertex per input face, one edge per valid
    /// candidate, integer weights on the [`WEIGHT_SCALE`] grid (for reference solvers).
    pub graph: Graph,
}

/// An interior edge `u → v` of triangle `f0` (third corner `w`) whose twin `v → u` runs in
/// triangle `f1` (third corner `x`): the quad `u, x, v, w` keeps both triangles' winding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct CandidatePair {
    f0: u32,
    f1: u32,
    u: u32,
    v: u32,
    w: u32,
    x: u32,
}

/// Every edge with exactly two face sides, running opposite ways, both in triangles (boundary,
/// non-manifold and orientation-conflicting edges never merge), in edge order (by lower, then
/// upper vertex); `u → v` is the side of the lower corner index. The same pairs, in the same
/// order, as the interior half-edge pairs of [`ql_mesh::HalfEdgeMesh`] (the tests compare the
/// two), without building the rest of the half-edge structure: each vertex gathers the sides
/// to its higher neighbours from its faces, so the vertices are independent and run in
/// parallel, in fixed blocks whose results are concatenated in order.
fn candidate_pairs(mesh: &PolyMesh, vertex_faces: &VertexFaces) -> Vec<CandidatePair> {
    const BLOCK: u32 = 4096;
    let (offsets, indices) = mesh.face_layout();
    let n = mesh.n_vertices() as u32;
    let third = |f: u32, u: u32, v: u32| mesh.face(f as usize).iter().copied().find(|&i| i != u && i != v);
    let blocks: Vec<Vec<CandidatePair>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|block| {
            let mut out = Vec::new();
            // (higher end, corner index of the side, whether the side leaves `a`, face)
            let mut sides: Vec<(u32, u32, bool, u32)> = Vec::new();
            for a in block * BLOCK..((block + 1) * BLOCK).min(n) {
                sides.clear();
                for &f in vertex_faces.faces(a) {
                    let (start, end) = (offsets[f as usize], offsets[f as usize + 1]);
                    let face = &indices[start as usize..end as usize];
                    let len = face.len();
                    for (i, &x) in face.iter().enumerate() {
                        if x != a {
                            continue;
                        }
                        let (next, prev) = (face[(i + 1) % len], face[(i + len - 1) % len]);
                        if next > a {
                            sides.push((next, start + i as u32, true, f));
                        }
                        if prev > a {
                            sides.push((prev, start + ((i + len - 1) % len) as u32, false, f));
                        }
                    }
                }
                // Corner indices are unique, so the order is total.
                sides.sort_unstable();
                for group in sides.chunk_by(|p, q| p.0 == q.0) {
                    let &[(b, _, leaves0, f0), (_, _, leaves1, f1)] = group else { continue };
                    if leaves0 == leaves1 || f0 == f1 || mesh.face_arity(f0 as usize) != 3 || mesh.face_arity(f1 as usize) != 3 {
                        continue;
                    }
                    let (u, v) = if leaves0 { (a, b) } else { (b, a) };
                    if let (Some(w), Some(x)) = (third(f0, u, v), third(f1, u, v)) {
                        out.push(CandidatePair { f0, f1, u, v, w, x });
                    }
                }
            }
            out
        })
        .collect();
    blocks.concat()
}

/// A candidate that passed the prefilter: its index in the candidate pairs, and its weight.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    pair: u32,
    weight: f64,
}

impl CandidatePair {
    /// The merged quad: u→v runs in triangle (u, v, w), v→u in (v, u, x), so u, x, v, w keeps
    /// both triangles' winding.
    fn quad(&self) -> [u32; 4] {
        [self.u, self.x, self.v, self.w]
    }
}

/// A face's unit Newell normal (zero if degenerate) and area, read together.
#[derive(Clone, Copy, Debug)]
struct FaceFrame {
    normal: Vector3<f64>,
    area: f64,
}

/// A vertex's one-ring: the [`NormalMoments`] of its faces, and whether they are all
/// triangles (only then is an edge's ring its endpoints' rings less the edge's two triangles).
#[derive(Clone, Copy, Debug)]
struct VertexRing {
    moments: NormalMoments,
    triangles_only: bool,
}

/// How the one-ring PCA of `Q_align` gathers its faces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RingPca {
    /// The endpoints' moments, less the edge's two triangles: two vertex reads per candidate
    /// instead of a dozen faces (the operator's path). Face by face where a ring holds a polygon.
    Moments,
    /// Face by face, as the definition reads: the reference the tests compare with.
    #[cfg_attr(not(test), allow(dead_code))]
    Faces,
}

/// The verdict of the prefilter on one candidate: its weight, or the rule it broke.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Verdict {
    Keep(f64),
    Normals,
    Degenerate,
    Angle,
    Convexity,
    Dihedral,
}

/// Prefilters and weighs every candidate (steps 2 and 3), in parallel, collected in candidate
/// order (so the result does not depend on the thread count). Returns the face frames too.
fn weigh(mesh: &PolyMesh, vertex_faces: &VertexFaces, pairs: &[CandidatePair], config: &Tri2QuadConfig, pca: RingPca) -> (Vec<FaceFrame>, Vec<Verdict>) {
    let quad_check = QuadCheck::new(&config.check);
    let faces: Vec<FaceFrame> = (0..mesh.n_faces())
        .into_par_iter()
        .with_min_len(4096)
        .map(|f| {
            let face = mesh.face(f);
            let n = if let &[a, b, c] = face {
                newell_normal(&[a, b, c].map(|i| mesh.position(i)))
            } else {
                newell_normal(&mesh.face_positions(f))
            };
            let len = n.norm();
            FaceFrame { normal: if len > f64::MIN_POSITIVE { n / len } else { Vector3::zeros() }, area: 0.5 * len }
        })
        .collect();
    // Each vertex's faces are summed in ascending order, so the moments are deterministic.
    let rings: Vec<VertexRing> = match pca {
        RingPca::Faces => Vec::new(),
        RingPca::Moments => (0..mesh.n_vertices() as u32)
            .into_par_iter()
            .with_min_len(4096)
            .map(|v| {
                let mut ring = VertexRing { moments: NormalMoments::default(), triangles_only: true };
                for &f in vertex_faces.faces(v) {
                    let face = &faces[f as usize];
                    ring.moments.add_scaled(&NormalMoments::of_face(&face.normal, face.area), 1.0);
                    ring.triangles_only &= mesh.face_arity(f as usize) == 3;
                }
                ring
            })
            .collect(),
    };
    let verdicts = pairs
        .par_iter()
        .with_min_len(1024)
        .map_init(
            || (Vec::new(), Vec::new()),
            |(ring_normals, ring_areas), pair| {
                let &CandidatePair { f0, f1, u, v, .. } = pair;
                let (t0, t1) = (faces[f0 as usize], faces[f1 as usize]);
                if t0.normal.dot(&t1.normal) <= 0.0 {
                    return Verdict::Normals;
                }
                let pts = pair.quad().map(|i| mesh.position(i));
                let angles = match quad_check.check(&pts) {
                    Ok(angles) => angles,
                    Err(Rejection::Degenerate) => return Verdict::Degenerate,
                    Err(Rejection::Angle { .. }) => return Verdict::Angle,
                    Err(Rejection::NotConvex) => return Verdict::Convexity,
                    Err(Rejection::Dihedral { .. } | Rejection::NonPlanar { .. }) => return Verdict::Dihedral,
                };
                let edge_normal = (t0.normal + t1.normal).normalize();
                let principal = match (pca, rings.get(u as usize), rings.get(v as usize)) {
                    (RingPca::Moments, Some(ru), Some(rv)) if ru.triangles_only && rv.triangles_only => {
                        // Faces with corners at both u and v are, in triangle rings, exactly the
                        // edge's two triangles: counted twice in the sum, once in the ring.
                        let mut m = ru.moments;
                        m.add_scaled(&rv.moments, 1.0);
                        m.add_scaled(&NormalMoments::of_face(&t0.normal, t0.area), -1.0);
                        m.add_scaled(&NormalMoments::of_face(&t1.normal, t1.area), -1.0);
                        principal_direction_of_moments(&edge_normal, &m)
                    }
                    _ => {
                        ring_normals.clear();
                        ring_areas.clear();
                        for f in vertex_faces.faces_of_either(u, v) {
                            ring_normals.push(faces[f as usize].normal);
                            ring_areas.push(faces[f as usize].area);
                        }
                        principal_direction(&edge_normal, ring_normals, ring_areas)
                    }
                };
                let dir = (mesh.position(v) - mesh.position(u)).normalize();
                let weight = config.alpha_angle * q_angle_of(&angles) + config.alpha_align * q_align(&dir, principal);
                Verdict::Keep(weight)
            },
        )
        .collect();
    (faces, verdicts)
}

/// Merges pairs of adjacent triangles into quads (the paper's Tri-to-Quad operator).
///
/// 1. Candidates: every edge shared by exactly two triangles, consistently oriented (boundary,
///    non-manifold and orientation-conflicting edges are never merged; non-triangle faces pass
///    through unchanged, in their original order of corners).
/// 2. Prefilter: the triangles' normals agree (positive dot product) and the quad passes
///    [`QuadCheck`] (corner angles, convexity, both diagonal folds).
/// 3. Weights `w = α₁·Q_angle + α₂·Q_align` (see [`weights`](crate::weights)).
/// 4. Matching: the exact maximum-weight matching on the triangle dual graph (each triangle in
///    at most one quad), or greedy.
/// 5. Normal consistency: each quad's corners follow its triangles' winding; if its Newell
///    normal disagrees with the triangles' summed normal, the order is reversed.
///
/// The output keeps every vertex (same index, same position) and every face it did not merge;
/// a merged quad takes the place of its lower-indexed triangle.
///
/// # Errors
/// [`Tri2QuadError::Config`] for weights that are negative or not finite;
/// [`Tri2QuadError::NotOptimal`] if the certificate fails (a bug, never expected).
///
/// ```
/// use ql_mesh::{PolyMesh, nalgebra::Point3};
/// use ql_tri2quad::{tri_to_quad, Tri2QuadConfig};
///
/// // A unit square split along its diagonal comes back as one quad.
/// let p = [(0., 0.), (1., 0.), (1., 1.), (0., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
/// let tris = PolyMesh::from_triangles(p.to_vec(), &[[0, 1, 2], [0, 2, 3]])?;
/// let out = tri_to_quad(&tris, &Tri2QuadConfig::default())?;
/// assert_eq!(out.mesh.n_faces(), 1);
/// assert_eq!(out.mesh.face(0).len(), 4);
/// assert_eq!(out.report.optimal, Some(true));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn tri_to_quad(mesh: &PolyMesh, config: &Tri2QuadConfig) -> Result<Tri2Quad, Tri2QuadError> {
    for (name, a) in [("alpha_angle", config.alpha_angle), ("alpha_align", config.alpha_align)] {
        if !(a.is_finite() && a >= 0.0) {
            return Err(Tri2QuadError::Config { name, reason: format!("{a} must be a finite, non-negative weight") });
        }
    }
    let t_start = Instant::now();
    let vertex_faces = VertexFaces::build(mesh);
    let pairs = candidate_pairs(mesh, &vertex_faces);
    let t_candidates = t_start.elapsed().as_secs_f64();

    let t_weights_start = Instant::now();
    let (faces, verdicts) = weigh(mesh, &vertex_faces, &pairs, config, RingPca::Moments);
    let to_int = |w: f64| 2 * (w * WEIGHT_SCALE).round() as i64;
    let mut rejected = Rejections::default();
    let mut candidates = Vec::with_capacity(pairs.len());
    let mut edges = Vec::with_capacity(pairs.len());
    for (k, (v, pair)) in verdicts.into_iter().zip(&pairs).enumerate() {
        match v {
            Verdict::Keep(weight) => {
                candidates.push(Candidate { pair: k as u32, weight });
                edges.push((pair.f0, pair.f1, to_int(weight)));
            }
            Verdict::Normals => rejected.normals += 1,
            Verdict::Degenerate => rejected.degenerate += 1,
            Verdict::Angle => rejected.angle += 1,
            Verdict::Convexity => rejected.convexity += 1,
            Verdict::Dihedral => rejected.dihedral += 1,
        }
    }
    let t_weights = t_weights_start.elapsed().as_secs_f64();

    let t_matching_start = Instant::now();
    let graph = Graph::new(mesh.n_faces(), edges)?;
    let (matching, optimal) = match config.strategy {
        Strategy::Global => {
            let (m, duals) = max_weight_matching(&graph);
            let optimal = if config.certify {
                verify_optimal(&graph, &m, &duals)?;
                Some(true)
            } else {
                None
            };
            (m, optimal)
        }
        Strategy::Greedy => (greedy_matching(&graph), None),
    };
    let t_matching = t_matching_start.elapsed().as_secs_f64();

    let t_output_start = Instant::now();
    // For each matched pair, its best candidate (two triangles can share two edges).
    let mut chosen: Vec<Option<usize>> = vec![None; mesh.n_faces()];
    for (k, c) in candidates.iter().enumerate() {
        let CandidatePair { f0, f1, .. } = pairs[c.pair as usize];
        if matching.mate[f0 as usize] == Some(f1) {
            let lo = f0.min(f1) as usize;
            let better = chosen[lo].is_none_or(|j| to_int(c.weight) > to_int(candidates[j].weight));
            if better {
                chosen[lo] = Some(k);
            }
        }
    }
    // The output in the compact layout (no allocation per face).
    let mut offsets: Vec<u32> = Vec::with_capacity(mesh.n_faces() + 1);
    let mut indices: Vec<u32> = Vec::with_capacity(mesh.n_corners());
    offsets.push(0);
    let (mut merged, mut flipped, mut objective, mut objective_int) = (0, 0, 0.0, 0);
    for (f, &pick) in chosen.iter().enumerate() {
        match (pick, matching.mate[f]) {
            (Some(k), _) => {
                let c = &candidates[k];
                let pair = &pairs[c.pair as usize];
                let mut quad = pair.quad();
                let pts = quad.map(|i| mesh.position(i));
                if newell_normal(&pts).dot(&(faces[pair.f0 as usize].normal + faces[pair.f1 as usize].normal)) < 0.0 {
                    quad.reverse();
                    flipped += 1;
                }
                indices.extend_from_slice(&quad);
                merged += 1;
                objective += c.weight;
                objective_int += to_int(c.weight);
            }
            (None, Some(partner)) if (partner as usize) < f => continue,
            _ => indices.extend_from_slice(mesh.face(f)),
        }
        offsets.push(indices.len() as u32);
    }
    let out = PolyMesh::from_flat(mesh.positions().to_vec(), offsets, indices, mesh.normals().map(<[_]>::to_vec))?;
    let input_triangles = mesh.faces().filter(|f| f.len() == 3).count();
    let t_output = t_output_start.elapsed().as_secs_f64();
    let report = Report {
        input_triangles,
        other_faces: mesh.n_faces() - input_triangles,
        candidates: pairs.len(),
        rejected,
        valid: candidates.len(),
        merged,
        triangles_kept: input_triangles - 2 * merged,
        flipped,
        objective,
        objective_int,
        optimal,
        seconds: Timings {
            candidates: t_candidates,
            weights: t_weights,
            matching: t_matching,
            output: t_output,
            total: t_start.elapsed().as_secs_f64(),
        },
    };
    Ok(Tri2Quad { mesh: out, report, graph })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ql_mesh::{HalfEdgeId, HalfEdgeMesh};

    /// The candidates as the interior half-edge pairs of the half-edge structure (the reference).
    fn candidate_pairs_by_halfedges(mesh: &PolyMesh) -> Vec<CandidatePair> {
        let he = HalfEdgeMesh::build(mesh);
        let nonmanifold: std::collections::HashSet<_> = he.nonmanifold_edges().iter().copied().collect();
        let mut out = Vec::new();
        for h in (0..he.n_halfedges() as u32).step_by(2).map(HalfEdgeId) {
            let (Some(f0), Some(f1)) = (he.face(h), he.face(he.twin(h))) else { continue };
            let (u, v) = (he.origin(h), he.destination(h));
            if mesh.face_arity(f0.idx()) != 3 || mesh.face_arity(f1.idx()) != 3 || f0 == f1 || nonmanifold.contains(&(u.min(v), u.max(v))) {
                continue;
            }
            let (w, x) = (he.destination(he.next(h)), he.destination(he.next(he.twin(h))));
            out.push(CandidatePair { f0: f0.0, f1: f1.0, u: u.0, v: v.0, w: w.0, x: x.0 });
        }
        out
    }

    /// The one-ring PCA from vertex moments (the operator's path) against the face-by-face
    /// definition: the same verdicts and weights within 1e-12, on triangle meshes (isotropic,
    /// anisotropic, rotated to arbitrary floats) and on a mesh whose rings hold quads (where the
    /// fast path falls back to the faces).
    #[test]
    fn moment_pca_matches_the_face_by_face_reference() {
        use ql_mesh::generators::{CylinderParams, TorusParams, cylinder, geodesic_sphere, split_quads, torus};
        let torus = torus(&TorusParams { major_radius: 2.0, minor_radius: 0.5, major_segments: 48, minor_segments: 12 }).unwrap();
        let cylinder = cylinder(&CylinderParams { radius: 1.0, height: 3.0, radial: 16, rings: 6 }).unwrap();
        let meshes = [
            ("geodesic sphere", geodesic_sphere(12).unwrap()),
            ("split torus", split_quads(&torus, 3).unwrap()),
            ("rotated split torus", ql_mesh::rotate_randomly(&split_quads(&torus, 4).unwrap(), 9).unwrap()),
            ("cylinder with quad sides and fan caps", cylinder),
        ];
        let mut compared = 0;
        for (name, mesh) in &meshes {
            let vertex_faces = VertexFaces::build(mesh);
            let pairs = candidate_pairs(mesh, &vertex_faces);
            let config = Tri2QuadConfig::default();
            let (_, fast) = weigh(mesh, &vertex_faces, &pairs, &config, RingPca::Moments);
            let (_, reference) = weigh(mesh, &vertex_faces, &pairs, &config, RingPca::Faces);
            assert_eq!(fast.len(), reference.len(), "{name}");
            for (k, (a, b)) in fast.iter().zip(&reference).enumerate() {
                match (a, b) {
                    (Verdict::Keep(a), Verdict::Keep(b)) => {
                        assert!((a - b).abs() < 1e-12, "{name}: candidate {k}: {a} against {b}");
                        compared += 1;
                    }
                    (a, b) => assert_eq!(a, b, "{name}: candidate {k}"),
                }
            }
        }
        assert!(compared > 3000, "{compared} weights compared");
    }

    proptest::proptest! {
        /// Random soups of triangles and quads (boundaries, non-manifold and inconsistently
        /// oriented edges all occur): the same candidates in the same order.
        #[test]
        fn candidates_match_the_halfedge_reference(
            faces in proptest::collection::vec(proptest::collection::vec(0u32..10, 3..5), 0..30),
        ) {
            let positions = (0..10).map(|i| ql_mesh::nalgebra::Point3::new(f64::from(i), f64::from(i * i % 7), f64::from(i % 3))).collect();
            let faces: Vec<Vec<u32>> = faces
                .into_iter()
                .map(|f| f.into_iter().fold(Vec::new(), |mut acc, v| { if !acc.contains(&v) { acc.push(v) } acc }))
                .filter(|f| f.len() >= 3)
                .collect();
            let mesh = PolyMesh::new(positions, faces).unwrap();
            proptest::prop_assert_eq!(candidate_pairs(&mesh, &VertexFaces::build(&mesh)), candidate_pairs_by_halfedges(&mesh));
        }
    }
}
