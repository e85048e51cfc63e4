//! [`assemble`]: Algorithm 1 of the paper (appendix B.4) with a consistency pass.
//!
//! 1. **Retrieval.** Per centroid, the exact top-`K` vertices in the retrieval space
//!    ([`crate::retrieval`]).
//! 2. **Candidates.** [`Pcfs`] enumerates candidate sets arity by arity (quad first, then
//!    triangle, by default), pool by pool, best mean distance first.
//! 3. **Verification.** A candidate passes when the mean of its vertices lies within the
//!    arity's centroid tolerance of the predicted centroid and, put in cyclic order, it passes
//!    [`check_polygon`] (angles, convexity, diagonal folds of quads, planarity of larger
//!    polygons). The first passing candidate is the centroid's face. Centroids run in
//!    parallel; each depends only on its own inputs, so the result does not depend on the
//!    thread count.
//! 4. **Consistency** (beyond the paper). Faces are admitted best score first (mean retrieval
//!    distance, then centroid index). A face whose vertex set is already present, or that would
//!    give an edge a third face, is refused; its centroid continues down its own candidate list
//!    (from where it stopped) and its next passing face re-enters the queue. The output never
//!    holds a duplicate face or an edge with more than two faces. With
//!    [`AssemblyConfig::refuse_overlaps`] (off by default, as in the paper) a face that
//!    overlaps an admitted one is refused too, and its centroid makes no face: the two share
//!    three or more vertices, or two that are not an edge of both (a triangle inside a quad,
//!    two quads across each other's diagonal). Faces of a polygon mesh meet in an edge or a
//!    vertex, so true faces are never refused by it; a model that places two centroids on one
//!    face loses the second instead of making a face that overlaps the first.
//!
//! # Cyclic order and orientation
//!
//! A candidate's vertices are sorted by angle about their mean, in the plane through the mean
//! with the best-fit normal (the eigenvector of the smallest eigenvalue of their covariance);
//! ties by vertex index. The normal's sign is chosen to point away from the centre of all input
//! vertices, so faces of a closed, star-shaped object come out consistently outward.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, HashSet};
use std::time::Instant;

use nalgebra::{Matrix3, Point3, Vector3};
use ql_mesh::PolyMesh;
use ql_mesh::verify::{PolygonCheck, Rejection, check_polygon};
use rayon::prelude::*;

use crate::error::AssemblyError;
use crate::pcfs::{Candidate, Cursor, MAX_ARITY, Pcfs};
use crate::retrieval::{Neighbour, top_k_embeddings, top_k_positions};

/// The space the top-K vertices of a centroid are retrieved in.
#[derive(Clone, Copy, Debug)]
pub enum Retrieval<'a> {
    /// The positions themselves (the paper's Euclidean ablation); a k-d tree.
    Euclidean,
    /// Learned (or oracle) embeddings: `dim` floats per row, one row per vertex and one per
    /// centroid, row-major; blocked brute force.
    Embeddings {
        /// `n_vertices × dim` values.
        vertices: &'a [f32],
        /// `n_centroids × dim` values.
        centroids: &'a [f32],
        /// The embedding dimension.
        dim: usize,
    },
}

/// What [`assemble`] works on, in the normalised `[-1, 1]^3` frame of the model.
#[derive(Clone, Copy, Debug)]
pub struct AssemblyInput<'a> {
    /// Predicted vertices.
    pub vertices: &'a [Point3<f64>],
    /// Predicted face centroids.
    pub centroids: &'a [Point3<f64>],
    /// Retrieval space.
    pub retrieval: Retrieval<'a>,
}

/// Centroid tolerances per arity: the largest allowed distance between the mean of a
/// candidate's vertices and the predicted centroid (normalised units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentroidTolerance {
    /// Triangles. Paper: 5e-3.
    pub triangle: f64,
    /// Quads. Paper: 2e-3.
    pub quad: f64,
    /// Pentagons and larger (not in the paper): 2e-3, as quads. A mean of more vertices is
    /// at least as stable as a quad's, and a looser bound would admit the many wrong sets that
    /// larger pools offer.
    pub polygon: f64,
}

impl Default for CentroidTolerance {
    fn default() -> Self {
        Self { triangle: 5e-3, quad: 2e-3, polygon: 2e-3 }
    }
}

impl CentroidTolerance {
    /// Every tolerance multiplied by `factor`: for anchors less precise than the paper's
    /// model predicts them (its tolerances are about one quantisation level, 2/1024).
    pub fn scaled(self, factor: f64) -> Self {
        Self { triangle: self.triangle * factor, quad: self.quad * factor, polygon: self.polygon * factor }
    }

    /// The tolerance of an arity.
    pub fn of(&self, arity: usize) -> f64 {
        match arity {
            3 => self.triangle,
            4 => self.quad,
            _ => self.polygon,
        }
    }
}

/// Configuration of [`assemble`]; the defaults are the paper's.
#[derive(Clone, Debug, PartialEq)]
pub struct AssemblyConfig {
    /// Vertices retrieved per centroid, `K`. Paper: 20.
    pub top_k: usize,
    /// Largest candidate pool, `m_max` (at most `top_k`). Paper: 20.
    pub pool_max: usize,
    /// Arities in the order they are tried. Paper: `[4, 3]` (quad first, then triangle);
    /// `[6, 5]` for Goldberg polyhedra. Each in `3..=8`.
    pub arities: Vec<usize>,
    /// Geometric verification thresholds (shared with the Tri-to-Quad prefilter).
    pub check: PolygonCheck,
    /// Apply the geometric verification (`false`: the paper's "w/o geometry" ablation).
    pub geometry: bool,
    /// Apply the centroid tolerance (`false`: the "w/o centroid" ablation).
    pub centroid: bool,
    /// Centroid tolerances.
    pub tolerance: CentroidTolerance,
    /// Refuse a face that overlaps an admitted one and leave its centroid without a face
    /// (module doc, step 4). Not in the paper, whose Algorithm 1 admits it (`false`).
    pub refuse_overlaps: bool,
}

impl Default for AssemblyConfig {
    fn default() -> Self {
        Self {
            top_k: 20,
            pool_max: 20,
            arities: vec![4, 3],
            check: PolygonCheck::default(),
            geometry: true,
            centroid: true,
            tolerance: CentroidTolerance::default(),
            refuse_overlaps: false,
        }
    }
}

impl AssemblyConfig {
    /// The Goldberg experiment's policy: hexagons first, then pentagons.
    pub fn goldberg() -> Self {
        Self { arities: vec![6, 5], ..Self::default() }
    }
}

/// Why a centroid made no face.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoFace {
    /// Fewer retrieved vertices than the smallest arity.
    TooFewVertices,
    /// Every candidate failed verification.
    Exhausted,
    /// Its faces were all refused by the consistency pass (or failed after it).
    Conflict,
}

/// Candidates that failed each rule, per centroid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    /// Mean of the vertices too far from the centroid.
    pub centroid: u32,
    /// Degenerate polygon (coincident or collinear corners).
    pub degenerate: u32,
    /// A corner angle outside the range.
    pub angle: u32,
    /// Concave or self-intersecting.
    pub convexity: u32,
    /// A quad folded too much across a diagonal.
    pub dihedral: u32,
    /// A larger polygon too far from planar.
    pub planarity: u32,
}

impl Rejections {
    fn add(&mut self, r: &Rejection) {
        match r {
            Rejection::Degenerate => self.degenerate += 1,
            Rejection::Angle { .. } => self.angle += 1,
            Rejection::NotConvex => self.convexity += 1,
            Rejection::Dihedral { .. } => self.dihedral += 1,
            Rejection::NonPlanar { .. } => self.planarity += 1,
        }
    }

    /// Sum of every field.
    pub fn total(&self) -> u32 {
        self.centroid + self.degenerate + self.angle + self.convexity + self.dihedral + self.planarity
    }
}

/// The result for one centroid.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The face it made (index into the output mesh), or why none.
    pub face: Result<u32, NoFace>,
    /// Arity of the face (0 without one).
    pub arity: usize,
    /// Mean retrieval distance of the face's vertices (`inf` without one).
    pub score: f64,
    /// Candidates tested (the consistency pass included).
    pub tested: u32,
    /// Candidates rejected, per rule.
    pub rejections: Rejections,
}

/// What the consistency pass did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Conflicts {
    /// Faces refused because the same vertex set was already admitted.
    pub duplicate_faces: usize,
    /// Faces refused because an edge already had two faces.
    pub overused_edges: usize,
    /// Faces refused because they overlap an admitted face
    /// ([`AssemblyConfig::refuse_overlaps`]).
    pub overlapping_faces: usize,
    /// Refused centroids that then found another face.
    pub resolved: usize,
    /// Refused centroids left without a face.
    pub dropped: usize,
}

impl Conflicts {
    /// Refusals of every kind.
    pub fn total(&self) -> usize {
        self.duplicate_faces + self.overused_edges + self.overlapping_faces
    }
}

/// The result of [`assemble`].
#[derive(Clone, Debug)]
pub struct Assembly {
    /// The faces over the given vertices (in centroid order).
    pub mesh: PolyMesh,
    /// One outcome per centroid.
    pub outcomes: Vec<Outcome>,
    /// Centroids that made a face / centroids; `None` without centroids.
    pub recon_rate: Option<f64>,
    /// What the consistency pass refused and settled.
    pub conflicts: Conflicts,
    /// Wall time of the whole assembly, seconds.
    pub seconds: f64,
}

fn check_config(c: &AssemblyConfig) -> Result<(), AssemblyError> {
    let bad = |field, message: String| Err(AssemblyError::InvalidConfig { field, message });
    if c.top_k == 0 || c.top_k > 255 {
        return bad("top_k", format!("{} is outside 1..=255", c.top_k));
    }
    if c.pool_max > c.top_k {
        return bad("pool_max", format!("{} exceeds top_k = {}", c.pool_max, c.top_k));
    }
    if c.arities.is_empty() {
        return bad("arities", "the list is empty".into());
    }
    if let Some(&k) = c.arities.iter().find(|&&k| !(3..=MAX_ARITY).contains(&k)) {
        return bad("arities", format!("{k} is outside 3..={MAX_ARITY}"));
    }
    for (field, t) in [("tolerance.triangle", c.tolerance.triangle), ("tolerance.quad", c.tolerance.quad), ("tolerance.polygon", c.tolerance.polygon)] {
        if !(t >= 0.0 && t.is_finite()) {
            return bad(field, format!("{t} is not a finite non-negative number"));
        }
    }
    Ok(())
}

fn check_input(input: &AssemblyInput<'_>) -> Result<(), AssemblyError> {
    let finite = |p: &Point3<f64>| p.coords.iter().all(|c| c.is_finite());
    if let Some(index) = input.vertices.iter().position(|p| !finite(p)) {
        return Err(AssemblyError::NonFinite { what: "vertex", index });
    }
    if let Some(index) = input.centroids.iter().position(|p| !finite(p)) {
        return Err(AssemblyError::NonFinite { what: "centroid", index });
    }
    if let Retrieval::Embeddings { vertices, centroids, dim } = input.retrieval {
        if dim == 0 {
            return Err(AssemblyError::InvalidConfig { field: "dim", message: "the embedding dimension is 0".into() });
        }
        for (what, row, data, rows) in [
            ("vertex embeddings", "vertex embedding", vertices, input.vertices.len()),
            ("centroid embeddings", "centroid embedding", centroids, input.centroids.len()),
        ] {
            if data.len() != rows * dim {
                return Err(AssemblyError::EmbeddingShape { what, rows, dim, expected: rows * dim, got: data.len() });
            }
            if let Some(i) = data.iter().position(|x| !x.is_finite()) {
                return Err(AssemblyError::NonFinite { what: row, index: i / dim });
            }
        }
    }
    Ok(())
}

/// Everything verification needs, shared by all centroids.
struct Context<'a> {
    vertices: &'a [Point3<f64>],
    /// Centre of all input vertices (orientation reference).
    center: Point3<f64>,
    config: &'a AssemblyConfig,
}

/// A verified face of one centroid: its vertices in cyclic order and its score.
#[derive(Clone, Debug)]
struct Found {
    cycle: Vec<u32>,
    score: f64,
}

impl Context<'_> {
    /// Puts a vertex set in cyclic order (module doc).
    fn cyclic_order(&self, set: &[u32]) -> Vec<u32> {
        let pts: Vec<Point3<f64>> = set.iter().map(|&v| self.vertices[v as usize]).collect();
        let n = pts.len() as f64;
        let mean = Point3::from(pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
        let mut cov = Matrix3::zeros();
        for p in &pts {
            let d = p - mean;
            cov += d * d.transpose();
        }
        let eig = cov.symmetric_eigen();
        let smallest = (0..3).min_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b])).unwrap_or(0);
        let mut normal: Vector3<f64> = eig.eigenvectors.column(smallest).into_owned();
        if normal.dot(&(mean - self.center)) < 0.0 {
            normal = -normal;
        }
        let (u, w) = ql_mesh::plane_basis(&normal);
        let mut keyed: Vec<(f64, u32)> = set
            .iter()
            .zip(&pts)
            .map(|(&v, p)| {
                let d = p - mean;
                (d.dot(&w).atan2(d.dot(&u)), v)
            })
            .collect();
        keyed.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        keyed.into_iter().map(|(_, v)| v).collect()
    }

    /// Runs the enumeration from `cursor` to the first passing candidate.
    fn search(
        &self,
        centroid: &Point3<f64>,
        retrieved: &[Neighbour],
        distances: &[f64],
        cursor: Cursor,
        outcome: &mut Outcome,
    ) -> (Option<Found>, Cursor) {
        let cfg = self.config;
        let mut pcfs = Pcfs::new(distances, &cfg.arities, cfg.pool_max, cursor);
        let mut set = [0u32; MAX_ARITY];
        while let Some(Candidate { positions, len, score }) = pcfs.next() {
            outcome.tested += 1;
            for i in 0..len {
                set[i] = retrieved[usize::from(positions[i])].vertex;
            }
            let set = &set[..len];
            if cfg.centroid {
                let mean = set.iter().map(|&v| self.vertices[v as usize].coords).sum::<Vector3<f64>>() / len as f64;
                if (mean - centroid.coords).norm() > cfg.tolerance.of(len) {
                    outcome.rejections.centroid += 1;
                    continue;
                }
            }
            let cycle = self.cyclic_order(set);
            if cfg.geometry {
                let pts: Vec<Point3<f64>> = cycle.iter().map(|&v| self.vertices[v as usize]).collect();
                if let Err(r) = check_polygon(&pts, &cfg.check) {
                    outcome.rejections.add(&r);
                    continue;
                }
            }
            return (Some(Found { cycle, score }), pcfs.cursor());
        }
        (None, pcfs.cursor())
    }
}

/// Total order on scores for the admission queue.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Score(f64);

impl Eq for Score {}

impl PartialOrd for Score {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Score {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

fn edge(a: u32, b: u32) -> (u32, u32) {
    (a.min(b), a.max(b))
}

/// Whether `a` and `b` follow each other in `cycle` (either way round).
fn consecutive(cycle: &[u32], a: u32, b: u32) -> bool {
    let n = cycle.len();
    (0..n).any(|i| edge(cycle[i], cycle[(i + 1) % n]) == edge(a, b))
}

/// Whether two faces overlap: they share three or more vertices, or two that are not an edge of
/// both. (Faces of a polygon mesh share an edge, a vertex or nothing.)
fn overlap(f: &[u32], g: &[u32]) -> bool {
    let shared: Vec<u32> = f.iter().copied().filter(|v| g.contains(v)).collect();
    match shared[..] {
        [] | [_] => false,
        [a, b] => !(consecutive(f, a, b) && consecutive(g, a, b)),
        _ => true,
    }
}

/// Assembles polygon faces from predicted vertices and centroids (module doc).
///
/// # Errors
/// [`AssemblyError::NonFinite`] for a NaN or infinite coordinate or embedding value,
/// [`AssemblyError::EmbeddingShape`] for embedding matrices of the wrong size,
/// [`AssemblyError::InvalidConfig`] for a configuration out of range. Inputs that merely make
/// no face (no centroids, all points equal, nothing passes) give an empty or partial mesh and
/// per-centroid reasons, never an error.
///
/// ```
/// use ql_assembly::{assemble, AssemblyConfig, AssemblyInput, Retrieval};
/// use ql_mesh::generators::{grid, GridParams};
/// use ql_mesh::vertex_centroid;
///
/// let g = grid(&GridParams { size: [1.0, 0.5], segments: [8, 4] })?;
/// let centroids: Vec<_> = (0..g.n_faces()).map(|f| vertex_centroid(&g.face_positions(f))).collect();
/// let input = AssemblyInput { vertices: g.positions(), centroids: &centroids, retrieval: Retrieval::Euclidean };
/// let out = assemble(&input, &AssemblyConfig::default())?;
/// assert_eq!(out.recon_rate, Some(1.0));
/// assert_eq!(out.mesh.n_faces(), 32);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn assemble(input: &AssemblyInput<'_>, config: &AssemblyConfig) -> Result<Assembly, AssemblyError> {
    let clock = Instant::now();
    check_config(config)?;
    check_input(input)?;
    let n_c = input.centroids.len();
    let n_v = input.vertices.len();

    // 1. Retrieval.
    let retrieved: Vec<Vec<Neighbour>> = if n_v == 0 {
        vec![Vec::new(); n_c]
    } else {
        match input.retrieval {
            Retrieval::Euclidean => top_k_positions(input.vertices, input.centroids, config.top_k),
            Retrieval::Embeddings { vertices, centroids, dim } => top_k_embeddings(vertices, centroids, dim, config.top_k),
        }
    };
    let center = if n_v == 0 {
        Point3::origin()
    } else {
        Point3::from(input.vertices.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n_v as f64)
    };
    let ctx = Context { vertices: input.vertices, center, config };
    let min_arity = config.arities.iter().copied().min().unwrap_or(3);

    // 2–3. Per centroid, in parallel: the first passing candidate.
    let first: Vec<(Option<Found>, Cursor, Outcome)> = (0..n_c)
        .into_par_iter()
        .with_min_len(16)
        .map(|c| {
            let mut outcome = Outcome { face: Err(NoFace::Exhausted), arity: 0, score: f64::INFINITY, tested: 0, rejections: Rejections::default() };
            let r = &retrieved[c];
            if r.len().min(config.pool_max) < min_arity {
                outcome.face = Err(NoFace::TooFewVertices);
                return (None, Cursor::default(), outcome);
            }
            let distances: Vec<f64> = r.iter().map(|n| n.distance).collect();
            let (found, cursor) = ctx.search(&input.centroids[c], r, &distances, Cursor::default(), &mut outcome);
            (found, cursor, outcome)
        })
        .collect();

    // 4. Consistency: admit best first; refused centroids resume their own search.
    let mut outcomes: Vec<Outcome> = Vec::with_capacity(n_c);
    let mut cursors: Vec<Cursor> = Vec::with_capacity(n_c);
    let mut heap: BinaryHeap<Reverse<(Score, usize)>> = BinaryHeap::new();
    let mut pending: Vec<Option<Found>> = Vec::with_capacity(n_c);
    for (c, (found, cursor, outcome)) in first.into_iter().enumerate() {
        if let Some(f) = &found {
            heap.push(Reverse((Score(f.score), c)));
        }
        pending.push(found);
        cursors.push(cursor);
        outcomes.push(outcome);
    }
    let mut admitted: Vec<Option<Vec<u32>>> = vec![None; n_c];
    let mut sets: HashSet<Vec<u32>> = HashSet::new();
    let mut edge_faces: HashMap<(u32, u32), u8> = HashMap::new();
    // Admitted faces by vertex (centroid indices), for the overlap rule.
    let mut vertex_faces: HashMap<u32, Vec<usize>> = HashMap::new();
    let mut conflicts = Conflicts::default();
    let mut refused = vec![false; n_c];
    while let Some(Reverse((_, c))) = heap.pop() {
        let Some(found) = pending[c].take() else { continue };
        let mut key = found.cycle.clone();
        key.sort_unstable();
        let n = found.cycle.len();
        let edges: Vec<(u32, u32)> = (0..n).map(|i| edge(found.cycle[i], found.cycle[(i + 1) % n])).collect();
        let duplicate = sets.contains(&key);
        let overused = !duplicate && edges.iter().any(|e| edge_faces.get(e).copied().unwrap_or(0) >= 2);
        // Admitted faces sharing a vertex with this one (a face sharing several is tested
        // once per shared vertex; the test is cheap and the lists are short).
        let overlapping = !duplicate
            && !overused
            && config.refuse_overlaps
            && found.cycle.iter().filter_map(|v| vertex_faces.get(v)).flatten().any(|&g| admitted[g].as_deref().is_some_and(|g| overlap(&found.cycle, g)));
        if overlapping {
            // The face it overlaps already covers its place: the centroid makes no face.
            // (Looking further down its list was tried: it finds faces that overlap the same
            // ones through other vertices; docs/RESULTS.md.)
            conflicts.overlapping_faces += 1;
            refused[c] = true;
            continue;
        }
        if duplicate || overused {
            if duplicate {
                conflicts.duplicate_faces += 1;
            } else {
                conflicts.overused_edges += 1;
            }
            refused[c] = true;
            let r = &retrieved[c];
            let distances: Vec<f64> = r.iter().map(|n| n.distance).collect();
            let (next, cursor) = ctx.search(&input.centroids[c], r, &distances, cursors[c], &mut outcomes[c]);
            cursors[c] = cursor;
            if let Some(f) = next {
                heap.push(Reverse((Score(f.score), c)));
                pending[c] = Some(f);
            }
            continue;
        }
        sets.insert(key);
        for e in edges {
            *edge_faces.entry(e).or_insert(0) += 1;
        }
        if config.refuse_overlaps {
            for &v in &found.cycle {
                vertex_faces.entry(v).or_default().push(c);
            }
        }
        outcomes[c].arity = n;
        outcomes[c].score = found.score;
        admitted[c] = Some(found.cycle);
    }

    // The output, in centroid order.
    let mut faces = Vec::new();
    for c in 0..n_c {
        match admitted[c].take() {
            Some(cycle) => {
                outcomes[c].face = Ok(faces.len() as u32);
                faces.push(cycle);
                conflicts.resolved += usize::from(refused[c]);
            }
            None => {
                if refused[c] {
                    outcomes[c].face = Err(NoFace::Conflict);
                    conflicts.dropped += 1;
                }
            }
        }
    }
    let made = faces.len();
    let mesh = PolyMesh::new(input.vertices.to_vec(), faces)?;
    Ok(Assembly {
        mesh,
        outcomes,
        recon_rate: (n_c > 0).then(|| made as f64 / n_c as f64),
        conflicts,
        seconds: clock.elapsed().as_secs_f64(),
    })
}
