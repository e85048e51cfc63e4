//! Edge Flow Ratio (EFR), appendix B.7 of the paper: how well the output mesh's edges follow
//! the ground truth's feature lines.
//!
//! 1. **Feature lines.** Hard edges of the ground truth are its boundary edges, its
//!    non-manifold edges (three or more faces: seams) and the edges whose dihedral angle
//!    exceeds [`EfrConfig::sharp_angle`]. They are cut into chains at every vertex where the
//!    hard-edge graph branches or ends, and where a chain turns by more than
//!    [`EfrConfig::corner_angle`] (a box edge ends at the box corner). Chains that close on
//!    themselves without such a vertex are *loops* (holes, cylinder rims); the rest are *long*
//!    polylines (creases, ridges).
//! 2. **Edge-chain matching.** Each feature line is resampled to `M` points by arc length with
//!    unit tangents. Output vertices within `δ` of the line (δ per kind) are *near*. From every
//!    near vertex a chain is traced forward (`s = +1`) and backward (`s = −1`) along output
//!    edges, each step to the near, unvisited neighbour whose edge direction deviates least
//!    from `s · t`, stopping when the least deviation reaches the angular threshold (per kind).
//!    The chain closest to the line (curve distance below) is kept.
//! 3. **Score.** Both curves are resampled to `N_s` points; `d` is the smaller of the mean
//!    pointwise distances in the same and in the opposite direction, and the score is
//!    `exp(−d / τ)`. EFR is the mean score over all feature lines (0 for a line with no chain
//!    of at least one edge).
//!
//! # Choices the paper leaves open (documented here, all config fields)
//!
//! - `τ = 0.02` (one hundredth of the `[-1, 1]` box): a chain that runs parallel to its line at
//!   0.02 scores `1/e`; at 0.05 (the long-feature search radius) `e^{-2.5} ≈ 0.08`.
//! - "Near" is measured to the feature polyline itself, not to its `M` samples: with the
//!   paper's `δ = 0.01` on loops, vertices lying exactly on a long loop between two samples
//!   would otherwise be missed.
//! - The tangent a step is compared with is taken at the sample nearest the *midpoint* of the
//!   candidate edge (the paper writes the sample nearest its end vertex `u`, where the tangent
//!   blends two segments, so on coarsely discretised curves an exact match would stop after
//!   one edge).
//! - For loops, the closed resample of the chain is rotated to start at the sample nearest the
//!   line's first sample before the two directions are compared (curve distance of closed
//!   curves is otherwise meaningless: it depends on where each resample starts).
//! - Features are extracted and matched over the whole mesh; the k-d tree over output vertices
//!   does the paper's per-component bounding-box prefiltering implicitly.

use std::collections::HashSet;

use ql_mesh::PolyMesh;
use ql_mesh::edges::{EdgeTable, corner_faces, same_direction, side_vertices};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::{FaceId, face_normal, normal_angle};

use crate::error::{EvalError, Which, check_finite};
use ql_mesh::kdtree::KdTree;

/// Configuration of [`edge_flow_ratio`]. Defaults are the paper's where it gives one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EfrConfig {
    /// Dihedral angle (radians between face normals) above which an edge is hard. Default
    /// 30° (0.5236), the common "auto smooth" angle of modelling tools (the paper does not
    /// state its value).
    pub sharp_angle: f64,
    /// Turning angle (radians) at which a chain of hard edges is cut into two features.
    /// Default 1.0 (57°): box corners cut, octagonal rims stay one loop.
    pub corner_angle: f64,
    /// Proximity threshold δ for long features. Paper: 0.05.
    pub delta_long: f64,
    /// Proximity threshold δ for loops. Paper: 0.01.
    pub delta_loop: f64,
    /// Angular threshold (radians) of the trace on long features. Paper: 0.12.
    pub angle_long: f64,
    /// Angular threshold (radians) of the trace on loops. Paper: 0.78.
    pub angle_loop: f64,
    /// Resamples `M` of a feature line for the tangent-guided search. Paper: 100.
    pub n_search: usize,
    /// Resamples `N_s` of both curves for the curve distance. Paper: 500.
    pub n_resample: usize,
    /// Score scale τ of `exp(−d/τ)`. Default 0.02 (not given in the paper).
    pub tau: f64,
}

impl Default for EfrConfig {
    fn default() -> Self {
        Self {
            sharp_angle: 30f64.to_radians(),
            corner_angle: 1.0,
            delta_long: 0.05,
            delta_loop: 0.01,
            angle_long: 0.12,
            angle_loop: 0.78,
            n_search: 100,
            n_resample: 500,
            tau: 0.02,
        }
    }
}

/// Open polyline or closed loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FeatureKind {
    /// An open chain of hard edges (crease, ridge, open boundary).
    Long,
    /// A closed chain of hard edges without corners (hole, rim).
    Loop,
}

/// One feature line of the ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureLine {
    /// Open or closed.
    pub kind: FeatureKind,
    /// Ground-truth vertex indices in order (a loop does not repeat its first vertex).
    pub vertices: Vec<u32>,
}

/// The score of one feature line.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureScore {
    /// Open or closed.
    pub kind: FeatureKind,
    /// Arc length of the line.
    pub length: f64,
    /// Curve distance to the best chain (`None` if no chain was found).
    pub distance: Option<f64>,
    /// `exp(−d/τ)`, 0 without a chain.
    pub score: f64,
    /// Output vertices of the best chain.
    pub chain: Vec<u32>,
}

/// The Edge Flow Ratio of an output mesh against a ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct Efr {
    /// Mean score; `None` if the ground truth has no feature line.
    pub efr: Option<f64>,
    /// Long features.
    pub n_long: usize,
    /// Loop features.
    pub n_loop: usize,
    /// Every feature line's score, in extraction order.
    pub features: Vec<FeatureScore>,
}

fn check_config(c: &EfrConfig) -> Result<(), EvalError> {
    for (field, v) in [
        ("sharp_angle", c.sharp_angle),
        ("corner_angle", c.corner_angle),
        ("delta_long", c.delta_long),
        ("delta_loop", c.delta_loop),
        ("angle_long", c.angle_long),
        ("angle_loop", c.angle_loop),
        ("tau", c.tau),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(EvalError::config(
                field,
                format!("{v} is not a positive finite number"),
            ));
        }
    }
    if c.n_search < 2 || c.n_resample < 2 {
        return Err(EvalError::config(
            "n_search/n_resample",
            "need at least 2 samples",
        ));
    }
    Ok(())
}

/// Hard edges of a mesh, as `(a, b)` vertex pairs with `a < b`, sorted.
pub fn hard_edges(mesh: &PolyMesh, sharp_angle: f64) -> Vec<(u32, u32)> {
    let corners = corner_faces(mesh);
    let table = EdgeTable::build(mesh, &corners);
    let normals: Vec<Option<Vector3<f64>>> = (0..mesh.n_faces())
        .map(|f| face_normal(mesh, FaceId(f as u32)))
        .collect();
    let mut out = Vec::new();
    for e in 0..table.n_edges() {
        let group = table.group(e);
        let hard = match group {
            [_] => true,
            [s, t] => {
                let (fs, ft) = (
                    corners[s.corner_idx as usize],
                    corners[t.corner_idx as usize],
                );
                match (normals[fs as usize], normals[ft as usize]) {
                    (Some(ns), Some(nt)) => {
                        // Sides running the same way belong to inconsistently oriented faces:
                        // compare with one normal flipped.
                        let nt = if same_direction(mesh, &corners, s, t) { -nt } else { nt };
                        normal_angle(&ns, &nt) > sharp_angle
                    }
                    _ => false,
                }
            }
            _ => true,
        };
        if hard {
            let (a, b) = side_vertices(mesh, &corners, group[0].corner_idx);
            out.push((a.min(b), a.max(b)));
        }
    }
    out.sort_unstable();
    out
}

/// Extracts the feature lines of a mesh (step 1 of the module doc). Deterministic: lines are
/// emitted from break vertices in index order, then loops from their lowest vertex.
pub fn feature_lines(mesh: &PolyMesh, config: &EfrConfig) -> Vec<FeatureLine> {
    let edges = hard_edges(mesh, config.sharp_angle);
    let n = mesh.n_vertices();
    // CSR adjacency of the hard-edge graph, neighbours sorted; `used` per directed slot.
    let mut degree = vec![0u32; n + 1];
    for &(a, b) in &edges {
        degree[a as usize] += 1;
        degree[b as usize] += 1;
    }
    let mut start = vec![0usize; n + 1];
    for v in 0..n {
        start[v + 1] = start[v] + degree[v] as usize;
    }
    let mut fill = start.clone();
    let mut adj = vec![0u32; start[n]];
    for &(a, b) in &edges {
        adj[fill[a as usize]] = b;
        fill[a as usize] += 1;
        adj[fill[b as usize]] = a;
        fill[b as usize] += 1;
    }
    for v in 0..n {
        adj[start[v]..start[v + 1]].sort_unstable();
    }
    let pos = |v: u32| mesh.position(v);
    let turn = |prev: u32, v: u32, next: u32| {
        let (d0, d1) = (pos(v) - pos(prev), pos(next) - pos(v));
        d0.cross(&d1).norm().atan2(d0.dot(&d1))
    };
    let is_break = |v: u32| -> bool {
        let nb = &adj[start[v as usize]..start[v as usize + 1]];
        nb.len() != 2 || turn(nb[0], v, nb[1]) > config.corner_angle
    };
    let mut used: HashSet<(u32, u32)> = HashSet::new();
    let mut lines = Vec::new();
    let walk = |from: u32, to: u32, used: &mut HashSet<(u32, u32)>| -> Vec<u32> {
        let mut chain = vec![from];
        let (mut prev, mut cur) = (from, to);
        used.insert((from.min(to), from.max(to)));
        loop {
            chain.push(cur);
            if is_break(cur) {
                break;
            }
            let nb = &adj[start[cur as usize]..start[cur as usize + 1]];
            let next = if nb[0] == prev { nb[1] } else { nb[0] };
            if !used.insert((cur.min(next), cur.max(next))) {
                break; // Back at the start of a loop.
            }
            (prev, cur) = (cur, next);
        }
        chain
    };
    for v in 0..n as u32 {
        if degree[v as usize] == 0 || !is_break(v) {
            continue;
        }
        for &w in &adj[start[v as usize]..start[v as usize + 1]] {
            if !used.contains(&(v.min(w), v.max(w))) {
                lines.push(FeatureLine {
                    kind: FeatureKind::Long,
                    vertices: walk(v, w, &mut used),
                });
            }
        }
    }
    for v in 0..n as u32 {
        for &w in &adj[start[v as usize]..start[v as usize + 1]] {
            if !used.contains(&(v.min(w), v.max(w))) {
                let mut chain = walk(v, w, &mut used);
                if chain.last() == chain.first() {
                    chain.pop();
                }
                lines.push(FeatureLine {
                    kind: FeatureKind::Loop,
                    vertices: chain,
                });
            }
        }
    }
    lines
}

/// `n` points at equal arc length along a polyline (closed: around the loop, the first point
/// not repeated). A curve of zero length gives `n` copies of its first point.
fn resample(points: &[Point3<f64>], closed: bool, n: usize) -> Vec<Point3<f64>> {
    let mut pts: Vec<Point3<f64>> = points.to_vec();
    if closed {
        pts.push(points[0]);
    }
    let mut cum = vec![0.0];
    for w in pts.windows(2) {
        cum.push(cum.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
    }
    let total = cum.last().copied().unwrap_or(0.0);
    if total <= 0.0 || pts.len() < 2 {
        return vec![points[0]; n];
    }
    let denom = if closed { n as f64 } else { (n - 1) as f64 };
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    for i in 0..n {
        let s = total * i as f64 / denom;
        while seg + 2 < cum.len() && cum[seg + 1] < s {
            seg += 1;
        }
        let len = cum[seg + 1] - cum[seg];
        let t = if len > 0.0 {
            ((s - cum[seg]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(pts[seg] + (pts[seg + 1] - pts[seg]) * t);
    }
    out
}

fn arc_length(points: &[Point3<f64>], closed: bool) -> f64 {
    let open: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    match (closed, points.first(), points.last()) {
        (true, Some(a), Some(b)) => open + (a - b).norm(),
        _ => open,
    }
}

/// Unit tangents of a resampled curve by central differences (one-sided at open ends).
fn tangents(samples: &[Point3<f64>], closed: bool) -> Vec<Vector3<f64>> {
    let n = samples.len();
    (0..n)
        .map(|i| {
            let (a, b) = if closed {
                ((i + n - 1) % n, (i + 1) % n)
            } else {
                (i.saturating_sub(1), (i + 1).min(n - 1))
            };
            let d = samples[b] - samples[a];
            let len = d.norm();
            if len > 0.0 { d / len } else { Vector3::zeros() }
        })
        .collect()
}

fn point_segment_dist(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    crate::bvh::segment_dist2(p, a, b).sqrt()
}

/// Curve distance of the module doc between a feature line and a chain.
fn curve_distance(
    p: &[Point3<f64>],
    q: &[Point3<f64>],
    q_closed: bool,
    closed: bool,
    n: usize,
) -> f64 {
    let pt = resample(p, closed, n);
    let mut qt = resample(q, q_closed, n);
    if closed && q_closed {
        let first = pt[0];
        let shift = (0..n)
            .min_by(|&i, &j| (qt[i] - first).norm().total_cmp(&(qt[j] - first).norm()))
            .unwrap_or(0);
        qt.rotate_left(shift);
    }
    let forward: f64 = pt.iter().zip(&qt).map(|(a, b)| (a - b).norm()).sum::<f64>() / n as f64;
    let backward: f64 = if closed && q_closed {
        // The same start, the other way round.
        (0..n)
            .map(|i| (pt[i] - qt[(n - i) % n]).norm())
            .sum::<f64>()
            / n as f64
    } else {
        (0..n).map(|i| (pt[i] - qt[n - 1 - i]).norm()).sum::<f64>() / n as f64
    };
    forward.min(backward)
}

/// The output mesh's vertex adjacency (CSR, neighbours sorted).
struct Adjacency {
    start: Vec<usize>,
    adj: Vec<u32>,
}

impl Adjacency {
    fn build(mesh: &PolyMesh) -> Self {
        let corners = corner_faces(mesh);
        let table = EdgeTable::build(mesh, &corners);
        let n = mesh.n_vertices();
        let mut pairs = Vec::with_capacity(2 * table.n_edges());
        for e in 0..table.n_edges() {
            let (a, b) = side_vertices(mesh, &corners, table.group(e)[0].corner_idx);
            pairs.push((a, b));
            pairs.push((b, a));
        }
        pairs.sort_unstable();
        let mut start = vec![0usize; n + 1];
        for &(a, _) in &pairs {
            start[a as usize + 1] += 1;
        }
        for v in 0..n {
            start[v + 1] += start[v];
        }
        Self {
            start,
            adj: pairs.into_iter().map(|(_, b)| b).collect(),
        }
    }

    fn neighbours(&self, v: u32) -> &[u32] {
        &self.adj[self.start[v as usize]..self.start[v as usize + 1]]
    }

    fn adjacent(&self, a: u32, b: u32) -> bool {
        self.neighbours(a).binary_search(&b).is_ok()
    }
}

/// Everything the matching of one feature line needs about the output mesh.
struct Output<'a> {
    mesh: &'a PolyMesh,
    tree: KdTree,
    adjacency: Adjacency,
}

/// Matches one feature line (step 2 and 3 of the module doc).
fn score_line(
    line: &[Point3<f64>],
    kind: FeatureKind,
    out: &Output<'_>,
    config: &EfrConfig,
) -> FeatureScore {
    let closed = kind == FeatureKind::Loop;
    let (delta, max_angle) = match kind {
        FeatureKind::Long => (config.delta_long, config.angle_long),
        FeatureKind::Loop => (config.delta_loop, config.angle_loop),
    };
    let length = arc_length(line, closed);
    let samples = resample(line, closed, config.n_search);
    let tangent = tangents(&samples, closed);

    // Near vertices: within δ of a segment of the line (candidates from a ball around each
    // segment's midpoint).
    let mut segments: Vec<(Point3<f64>, Point3<f64>)> =
        line.windows(2).map(|w| (w[0], w[1])).collect();
    if closed && line.len() > 1 {
        segments.push((line[line.len() - 1], line[0]));
    }
    if segments.is_empty() {
        segments.push((line[0], line[0]));
    }
    let mut candidates = Vec::new();
    for (a, b) in &segments {
        let mid = Point3::from((a.coords + b.coords) * 0.5);
        out.tree
            .within(&mid, 0.5 * (b - a).norm() + delta, &mut candidates);
    }
    candidates.sort_unstable();
    candidates.dedup();
    let near: Vec<u32> = candidates
        .into_iter()
        .filter(|&v| {
            let p = out.mesh.position(v);
            segments
                .iter()
                .any(|(a, b)| point_segment_dist(&p, a, b) < delta)
        })
        .collect();
    let is_near = |v: u32| near.binary_search(&v).is_ok();
    let sample_tree = KdTree::build(&samples);
    let nearest_sample = |p: &Point3<f64>| sample_tree.nearest(p).map_or(0, |(i, _)| i as usize);

    let mut best: Option<(f64, Vec<u32>)> = None;
    let mut visited: Vec<u32> = Vec::new();
    for &start in &near {
        visited.clear();
        visited.push(start);
        let mut halves: [Vec<u32>; 2] = [Vec::new(), Vec::new()];
        for (half, s) in halves.iter_mut().zip([1.0, -1.0]) {
            let mut cur = start;
            loop {
                let pc = out.mesh.position(cur);
                let mut step: Option<(f64, u32)> = None;
                for &u in out.adjacency.neighbours(cur) {
                    if !is_near(u) || visited.contains(&u) {
                        continue;
                    }
                    let pu = out.mesh.position(u);
                    let d = pu - pc;
                    let len = d.norm();
                    if len == 0.0 {
                        continue;
                    }
                    let t =
                        tangent[nearest_sample(&Point3::from((pc.coords + pu.coords) * 0.5))] * s;
                    let angle = (d.dot(&t) / len).clamp(-1.0, 1.0).acos();
                    if step.is_none_or(|(a, _)| angle < a) {
                        step = Some((angle, u));
                    }
                }
                match step {
                    Some((angle, u)) if angle < max_angle => {
                        visited.push(u);
                        half.push(u);
                        cur = u;
                    }
                    _ => break,
                }
            }
        }
        let [forward, backward] = halves;
        if forward.is_empty() && backward.is_empty() {
            continue;
        }
        let chain: Vec<u32> = backward
            .iter()
            .rev()
            .copied()
            .chain(std::iter::once(start))
            .chain(forward)
            .collect();
        let q_closed =
            closed && chain.len() > 2 && out.adjacency.adjacent(chain[0], chain[chain.len() - 1]);
        let q: Vec<Point3<f64>> = chain.iter().map(|&v| out.mesh.position(v)).collect();
        let d = curve_distance(line, &q, q_closed, closed, config.n_resample);
        if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
            best = Some((d, chain));
        }
    }
    match best {
        Some((d, chain)) => FeatureScore {
            kind,
            length,
            distance: Some(d),
            score: (-d / config.tau).exp(),
            chain,
        },
        None => FeatureScore {
            kind,
            length,
            distance: None,
            score: 0.0,
            chain: Vec::new(),
        },
    }
}

/// The Edge Flow Ratio of `pred` against the feature lines of `gt`, both in the same frame
/// (the paper's `[-1, 1]^3`, where the default thresholds are meant).
///
/// # Errors
/// [`EvalError::Degenerate`] for a non-finite coordinate; [`EvalError::InvalidConfig`] for a
/// non-positive threshold or fewer than 2 samples.
///
/// ```
/// use ql_eval::{edge_flow_ratio, EfrConfig};
/// use ql_mesh::generators::{box_mesh, BoxParams};
///
/// let b = box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [4, 2, 2] })?;
/// let efr = edge_flow_ratio(&b, &b, &EfrConfig::default())?;
/// assert_eq!(efr.n_long, 12); // the box's 12 edges
/// assert!((efr.efr.unwrap() - 1.0).abs() < 1e-12);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn edge_flow_ratio(
    pred: &PolyMesh,
    gt: &PolyMesh,
    config: &EfrConfig,
) -> Result<Efr, EvalError> {
    check_config(config)?;
    check_finite(pred, Which::Pred)?;
    check_finite(gt, Which::Gt)?;
    let lines = feature_lines(gt, config);
    let out = Output {
        mesh: pred,
        tree: KdTree::build(pred.positions()),
        adjacency: Adjacency::build(pred),
    };
    use rayon::prelude::*;
    let features: Vec<FeatureScore> = lines
        .par_iter()
        .map(|l| {
            let pts: Vec<Point3<f64>> = l.vertices.iter().map(|&v| gt.position(v)).collect();
            score_line(&pts, l.kind, &out, config)
        })
        .collect();
    let n_loop = features
        .iter()
        .filter(|f| f.kind == FeatureKind::Loop)
        .count();
    let efr = (!features.is_empty())
        .then(|| features.iter().map(|f| f.score).sum::<f64>() / features.len() as f64);
    Ok(Efr {
        efr,
        n_long: features.len() - n_loop,
        n_loop,
        features,
    })
}
