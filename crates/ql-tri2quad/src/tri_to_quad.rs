//! [`tri_to_quad`]: the operator.

use std::collections::HashSet;
use std::time::Instant;

use ql_mesh::nalgebra::Vector3;
use ql_mesh::edges::VertexFaces;
use ql_mesh::verify::{PolygonCheck, QuadCheck, Rejection};
use ql_mesh::{FaceId, HalfEdgeId, HalfEdgeMesh, PolyMesh, VertexId, newell_normal};
use rayon::prelude::*;

use crate::matching::{Graph, greedy_matching, max_weight_matching, verify_optimal};
use crate::weights::{principal_direction, q_align, q_angle_of};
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
    /// Half-edge construction and candidate enumeration.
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

struct Candidate {
    t0: u32,
    t1: u32,
    quad: [u32; 4],
    weight: f64,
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
    let he = HalfEdgeMesh::build(mesh);
    let nonmanifold: HashSet<(VertexId, VertexId)> = he.nonmanifold_edges().iter().copied().collect();
    let is_tri = |f: FaceId| mesh.face_arity(f.idx()) == 3;
    let mut pairs = Vec::new();
    for h in (0..he.n_halfedges() as u32).step_by(2).map(HalfEdgeId) {
        let (Some(f0), Some(f1)) = (he.face(h), he.face(he.twin(h))) else { continue };
        if !is_tri(f0) || !is_tri(f1) || f0 == f1 {
            continue;
        }
        let (u, v) = (he.origin(h), he.destination(h));
        if !nonmanifold.is_empty() && nonmanifold.contains(&(u.min(v), u.max(v))) {
            continue;
        }
        pairs.push(h);
    }
    let t_candidates = t_start.elapsed().as_secs_f64();

    let t_weights_start = Instant::now();
    let vertex_faces = VertexFaces::build(mesh);
    let quad_check = QuadCheck::new(&config.check);
    // Unit normal and area of every face, from one Newell normal each.
    let (face_normals, face_areas): (Vec<Vector3<f64>>, Vec<f64>) = (0..mesh.n_faces())
        .into_par_iter()
        .map(|f| {
            let face = mesh.face(f);
            let n = if let &[a, b, c] = face {
                newell_normal(&[a, b, c].map(|i| mesh.position(i)))
            } else {
                newell_normal(&mesh.face_positions(f))
            };
            let len = n.norm();
            (if len > f64::MIN_POSITIVE { n / len } else { Vector3::zeros() }, 0.5 * len)
        })
        .unzip();
    // Each candidate is independent: prefiltered and weighted in parallel, collected in
    // half-edge order (so the result does not depend on the thread count).
    enum Verdict {
        Keep(Candidate),
        Normals,
        Degenerate,
        Angle,
        Convexity,
        Dihedral,
    }
    let verdicts: Vec<Verdict> = pairs
        .par_iter()
        .with_min_len(1024)
        .map_init(
            || (Vec::new(), Vec::new()),
            |(ring_normals, ring_areas), &h| {
                let (f0, f1) = (he.face(h).expect("interior"), he.face(he.twin(h)).expect("interior"));
                let (n0, n1) = (face_normals[f0.idx()], face_normals[f1.idx()]);
                if n0.dot(&n1) <= 0.0 {
                    return Verdict::Normals;
                }
                // h = u→v in triangle (u, v, w); its twin v→u in triangle (v, u, x). The quad
                // u, x, v, w keeps both triangles' winding.
                let (u, v) = (he.origin(h), he.destination(h));
                let w = he.destination(he.next(h));
                let x = he.destination(he.next(he.twin(h)));
                let quad = [u.0, x.0, v.0, w.0];
                let pts = quad.map(|i| mesh.position(i));
                let angles = match quad_check.check(&pts) {
                    Ok(angles) => angles,
                    Err(Rejection::Degenerate) => return Verdict::Degenerate,
                    Err(Rejection::Angle { .. }) => return Verdict::Angle,
                    Err(Rejection::NotConvex) => return Verdict::Convexity,
                    Err(Rejection::Dihedral { .. } | Rejection::NonPlanar { .. }) => return Verdict::Dihedral,
                };
                let edge_normal = (n0 + n1).normalize();
                ring_normals.clear();
                ring_areas.clear();
                // The faces around u or v: a merge of the two ascending lists, each face once.
                let (mut a, mut b) = (vertex_faces.faces(u.0), vertex_faces.faces(v.0));
                loop {
                    let f = match (a.first(), b.first()) {
                        (Some(&x), Some(&y)) if x == y => {
                            (a, b) = (&a[1..], &b[1..]);
                            x
                        }
                        (Some(&x), Some(&y)) if x < y => {
                            a = &a[1..];
                            x
                        }
                        (_, Some(&y)) => {
                            b = &b[1..];
                            y
                        }
                        (Some(&x), None) => {
                            a = &a[1..];
                            x
                        }
                        (None, None) => break,
                    } as usize;
                    ring_normals.push(face_normals[f]);
                    ring_areas.push(face_areas[f]);
                }
                let principal = principal_direction(&edge_normal, ring_normals, ring_areas);
                let dir = (mesh.position(v.0) - mesh.position(u.0)).normalize();
                let weight = config.alpha_angle * q_angle_of(&angles) + config.alpha_align * q_align(&dir, principal);
                Verdict::Keep(Candidate { t0: f0.0, t1: f1.0, quad, weight })
            },
        )
        .collect();
    let mut rejected = Rejections::default();
    let mut candidates = Vec::with_capacity(pairs.len());
    for v in verdicts {
        match v {
            Verdict::Keep(c) => candidates.push(c),
            Verdict::Normals => rejected.normals += 1,
            Verdict::Degenerate => rejected.degenerate += 1,
            Verdict::Angle => rejected.angle += 1,
            Verdict::Convexity => rejected.convexity += 1,
            Verdict::Dihedral => rejected.dihedral += 1,
        }
    }
    let t_weights = t_weights_start.elapsed().as_secs_f64();

    let t_matching_start = Instant::now();
    let to_int = |w: f64| 2 * (w * WEIGHT_SCALE).round() as i64;
    let graph = Graph::new(mesh.n_faces(), candidates.iter().map(|c| (c.t0, c.t1, to_int(c.weight))).collect())?;
    let (matching, optimal) = match config.strategy {
        Strategy::Global => {
            if std::env::var_os("QL_STATS").is_some() { eprintln!("graph {:.4}", t_matching_start.elapsed().as_secs_f64()); }
            let (m, duals) = max_weight_matching(&graph);
            if std::env::var_os("QL_STATS").is_some() { eprintln!("mwm {:.4}", t_matching_start.elapsed().as_secs_f64()); }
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
        if matching.mate[c.t0 as usize] == Some(c.t1) {
            let lo = c.t0.min(c.t1) as usize;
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
                let mut quad = c.quad;
                let pts = quad.map(|i| mesh.position(i));
                if newell_normal(&pts).dot(&(face_normals[c.t0 as usize] + face_normals[c.t1 as usize])) < 0.0 {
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
