//! Fitting an assembled mesh's vertices to the point cloud it was made from: faces kept,
//! vertices moved a little. Not in the paper.
//!
//! A model whose anchors land a few quantisation levels off gives faces of the right
//! connectivity in slightly wrong places. [`fit_to_cloud`] moves the vertices to lower the
//! distance between the mesh and the cloud. At each iteration:
//!
//! - every cloud point is matched to its closest point on the mesh (the faces triangulated
//!   once, with the positions they came with), and every vertex to its nearest cloud point;
//! - each match pulls along the *cloud point's normal* only (point to plane), so that sparse
//!   samples do not round off a corner: a corner is pulled onto the planes of the samples
//!   around it, not towards the samples themselves. A cloud point pulls the three vertices of
//!   its triangle by their barycentric weights; a vertex's own match pulls it with weight 1;
//! - matches farther apart than [`FitConfig::reject_distance`], and cloud points whose normal
//!   is more than 60° from their triangle's, are left out, so that a part the mesh lacks does
//!   not drag the faces beside it;
//! - every vertex moves by the weighted mean of its pulls, and never farther than
//!   [`FitConfig::max_move`] on any axis from where it started;
//! - no face may fold over or collapse: a face whose area, projected on its normal as it came,
//!   falls below a quarter of what it was takes its vertices back to where that iteration
//!   found them (and so on, until every face passes), so a thin part whose two sides are
//!   pulled onto one plane keeps its faces.
//!
//! Every step is a sum in a fixed order, so the result does not depend on the thread count.
//! The closest points come from a [`TriangleTree`] built at every iteration (exact: its
//! reference, [`closest_naive`](crate::closest::closest_naive), tests every triangle). Each
//! cloud point's search starts from its triangle of the pass before
//! ([`TriangleTree::closest_from`]): the same answer, with fewer boxes opened.

use nalgebra::{Point3, Vector3};
use ql_mesh::kdtree::KdTree;
use ql_mesh::{PolyMesh, newell_normal, triangulate_polygon};
use rayon::prelude::*;

use crate::AssemblyError;
use crate::closest::{Closest, TriangleTree, barycentric_point};

/// Configuration of [`fit_to_cloud`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitConfig {
    /// Iterations of match-and-move. Default 10.
    pub iterations: usize,
    /// The farthest a vertex may end from where it started, on each axis, in the mesh's units.
    /// Default 0.0625 (32 of the 1024 levels across [-1, 1]).
    pub max_move: f64,
    /// Matches farther apart than this are left out. Default 0.125.
    pub reject_distance: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self::within(0.0625)
    }
}

impl FitConfig {
    /// Ten iterations, each vertex within `max_move` per axis, matches up to twice that apart.
    pub fn within(max_move: f64) -> Self {
        Self { iterations: 10, max_move, reject_distance: 2.0 * max_move }
    }
}

/// What [`fit_to_cloud`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitReport {
    /// Mean distance from the cloud points to the mesh before the fit.
    pub mean_distance_before: f64,
    /// The same after it.
    pub mean_distance_after: f64,
    /// Mean distance the vertices moved.
    pub mean_move: f64,
    /// The largest distance a vertex moved.
    pub largest_move: f64,
    /// Vertex moves taken back, over all iterations, because a face would have folded over or
    /// collapsed.
    pub moves_undone: usize,
}

/// A cloud point's pull: its triangle, the barycentric weights of its closest point there,
/// and the pull (along the point's normal).
type Pull = (usize, [f64; 3], Vector3<f64>);

/// The least a face's area, projected on its first normal, may keep of that area.
const MIN_AREA_KEPT: f64 = 0.25;

/// Cloud points whose normal and triangle normal are farther apart than this (cosine) pull
/// nothing.
const MIN_NORMAL_COS: f64 = 0.5;

/// The mesh with its vertices fitted to `points` (with their `normals`, of either sign), and
/// what changed; see the [module documentation](self). A mesh without faces or an empty cloud
/// comes back as it is.
///
/// ```
/// use ql_assembly::fit::{fit_to_cloud, FitConfig};
/// use ql_mesh::nalgebra::{Point3, Vector3};
/// use ql_mesh::PolyMesh;
///
/// // A square 0.02 above the plane z = 0 its points were sampled on.
/// let square = PolyMesh::new(
///     vec![Point3::new(-1.0, -1.0, 0.02), Point3::new(1.0, -1.0, 0.02), Point3::new(1.0, 1.0, 0.02), Point3::new(-1.0, 1.0, 0.02)],
///     vec![vec![0, 1, 2, 3]],
/// )?;
/// let points: Vec<_> = (0..100).map(|i| Point3::new(-0.9 + 0.18 * (i % 10) as f64, -0.9 + 0.18 * (i / 10) as f64, 0.0)).collect();
/// let normals = vec![Vector3::z(); points.len()];
/// let (fitted, report) = fit_to_cloud(&square, &points, &normals, &FitConfig::default())?;
/// assert!(fitted.positions().iter().all(|p| p.z.abs() < 1e-9));
/// assert!(report.mean_distance_after < 1e-9 && (report.mean_distance_before - 0.02).abs() < 1e-9);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn fit_to_cloud(mesh: &PolyMesh, points: &[Point3<f64>], normals: &[Vector3<f64>], config: &FitConfig) -> Result<(PolyMesh, FitReport), AssemblyError> {
    check(points, normals, config)?;
    let start = mesh.positions().to_vec();
    let triangles = triangles_of(mesh);
    let mut positions = start.clone();
    // Each cloud point's closest triangle in the pass before, where each pass starts its search.
    let (before, mut hints) = mean_distance(&positions, &triangles, points, &vec![None; points.len()]);
    if triangles.is_empty() || points.is_empty() {
        let report = FitReport { mean_distance_before: before, mean_distance_after: before, mean_move: 0.0, largest_move: 0.0, moves_undone: 0 };
        return Ok((mesh.clone(), report));
    }
    let tree = KdTree::build(points);
    let normals: Vec<Vector3<f64>> = normals.iter().map(|n| n.normalize()).collect();
    // Each face's normal as it came (its length twice its area, for a planar face).
    let normals0: Vec<Vector3<f64>> = (0..mesh.n_faces()).map(|f| newell_normal(&mesh.face_positions(f))).collect();
    let mut moves_undone = 0;
    let reject2 = config.reject_distance * config.reject_distance;
    for _ in 0..config.iterations {
        let search = tree_of(&positions, &triangles);
        // Each cloud point's match, computed in parallel and summed in point order.
        // With each its triangle, the next pass's hint.
        let matches: Vec<(Option<usize>, Option<Pull>)> = points
            .par_iter()
            .zip(&normals)
            .zip(&hints)
            .map(|((p, n), hint)| {
                let Some(c) = closest(&search, p, *hint) else { return (None, None) };
                let abc = corners(&positions, &triangles[c.triangle]);
                let q = barycentric_point(&abc, &c.barycentric);
                let face_normal = (abc[1] - abc[0]).cross(&(abc[2] - abc[0]));
                let aligned = face_normal.norm() > 0.0 && (face_normal.normalize().dot(n)).abs() >= MIN_NORMAL_COS;
                (Some(c.triangle), (c.distance2 <= reject2 && aligned).then(|| (c.triangle, c.barycentric, n * (p - q).dot(n))))
            })
            .collect();
        hints = matches.iter().map(|m| m.0).collect();
        let mut pull = vec![Vector3::zeros(); positions.len()];
        let mut weight = vec![0.0; positions.len()];
        for (t, bary, r) in matches.into_iter().filter_map(|m| m.1) {
            for (k, &v) in triangles[t].iter().enumerate() {
                pull[v as usize] += r * bary[k];
                weight[v as usize] += bary[k];
            }
        }
        for (v, p) in positions.iter().enumerate() {
            if let Some((i, d2)) = tree.nearest(p)
                && d2 <= reject2
            {
                let n = normals[i as usize];
                pull[v] += n * (points[i as usize] - p).dot(&n);
                weight[v] += 1.0;
            }
        }
        let previous = positions.clone();
        for (v, p) in positions.iter_mut().enumerate() {
            if weight[v] > 0.0 {
                let moved = *p + pull[v] / weight[v];
                *p = Point3::from(moved.coords.zip_map(&start[v].coords, |x, s| x.clamp(s - config.max_move, s + config.max_move)));
            }
        }
        moves_undone += undo_folds(mesh, &normals0, &previous, &mut positions);
    }
    let (after, _) = mean_distance(&positions, &triangles, points, &hints);
    let moves: Vec<f64> = positions.iter().zip(&start).map(|(p, s)| (p - s).norm()).collect();
    let report = FitReport {
        mean_distance_before: before,
        mean_distance_after: after,
        mean_move: moves.iter().sum::<f64>() / moves.len().max(1) as f64,
        largest_move: moves.iter().copied().fold(0.0, f64::max),
        moves_undone,
    };
    let faces = mesh.faces().map(<[u32]>::to_vec).collect();
    let fitted = PolyMesh::new(positions, faces)?;
    Ok((fitted, report))
}

/// Takes the vertices of every face that folded over or collapsed (its area projected on
/// `normals0` below [`MIN_AREA_KEPT`] of `|normals0|`) back to `previous`, until every face
/// passes; the count of vertices taken back. Ends: every round takes back at least one moved
/// vertex, and with all of them back every face is as the iteration found it, which passed.
fn undo_folds(mesh: &PolyMesh, normals0: &[Vector3<f64>], previous: &[Point3<f64>], positions: &mut [Point3<f64>]) -> usize {
    let mut undone = 0;
    let mut corners = Vec::new();
    loop {
        let mut changed = false;
        for (f, n0) in normals0.iter().enumerate() {
            let face = mesh.face(f);
            corners.clear();
            corners.extend(face.iter().map(|&v| positions[v as usize]));
            if newell_normal(&corners).dot(n0) >= MIN_AREA_KEPT * n0.norm_squared() {
                continue;
            }
            for &v in face {
                if positions[v as usize] != previous[v as usize] {
                    positions[v as usize] = previous[v as usize];
                    undone += 1;
                    changed = true;
                }
            }
        }
        if !changed {
            return undone;
        }
    }
}

fn check(points: &[Point3<f64>], normals: &[Vector3<f64>], config: &FitConfig) -> Result<(), AssemblyError> {
    let invalid = |field, message: String| Err(AssemblyError::InvalidConfig { field, message });
    if normals.len() != points.len() {
        return invalid("normals", format!("{} normals for {} points", normals.len(), points.len()));
    }
    if let Some(i) = points.iter().position(|p| !p.coords.iter().all(|x| x.is_finite())) {
        return Err(AssemblyError::NonFinite { what: "cloud point", index: i });
    }
    if let Some(i) = normals.iter().position(|n| !(n.iter().all(|x| x.is_finite()) && n.norm() > 0.0)) {
        return invalid("normals", format!("normal {i} is zero or not finite"));
    }
    if !(config.max_move >= 0.0 && config.max_move.is_finite()) {
        return invalid("max_move", format!("must be a finite number ≥ 0, not {}", config.max_move));
    }
    if !(config.reject_distance >= 0.0 && config.reject_distance.is_finite()) {
        return invalid("reject_distance", format!("must be a finite number ≥ 0, not {}", config.reject_distance));
    }
    Ok(())
}

/// The faces as triangles of vertex indices (each face triangulated with its own positions);
/// triangles of zero area are left out. What the fit searches.
pub fn triangles_of(mesh: &PolyMesh) -> Vec<[u32; 3]> {
    let mut out = Vec::new();
    for f in 0..mesh.n_faces() {
        let face = mesh.face(f);
        for t in triangulate_polygon(&mesh.face_positions(f)) {
            let tri = t.map(|k| face[k]);
            let abc = corners(mesh.positions(), &tri);
            if (abc[1] - abc[0]).cross(&(abc[2] - abc[0])).norm() > 0.0 {
                out.push(tri);
            }
        }
    }
    out
}

fn corners(positions: &[Point3<f64>], t: &[u32; 3]) -> [Point3<f64>; 3] {
    t.map(|v| positions[v as usize])
}

/// The closest-point search over `triangles` at `positions`.
fn tree_of(positions: &[Point3<f64>], triangles: &[[u32; 3]]) -> TriangleTree {
    TriangleTree::new(triangles.iter().map(|t| corners(positions, t)).collect())
}

/// The triangle of `search` closest to `p`, the search started from `hint` when there is one:
/// the same answer as [`TriangleTree::closest`] whatever the hint.
fn closest(search: &TriangleTree, p: &Point3<f64>, hint: Option<usize>) -> Option<Closest> {
    match hint {
        Some(t) => search.closest_from(p, t),
        None => search.closest(p),
    }
}

/// Mean distance from the points to the triangles (0 for no points; infinite for no triangles),
/// and each point's closest triangle, each search started from the point's hint.
fn mean_distance(positions: &[Point3<f64>], triangles: &[[u32; 3]], points: &[Point3<f64>], hints: &[Option<usize>]) -> (f64, Vec<Option<usize>>) {
    if points.is_empty() {
        return (0.0, Vec::new());
    }
    let search = tree_of(positions, triangles);
    let found: Vec<(f64, Option<usize>)> = points
        .par_iter()
        .zip(hints)
        .map(|(p, hint)| closest(&search, p, *hint).map_or((f64::INFINITY, None), |c| (c.distance2.sqrt(), Some(c.triangle))))
        .collect();
    // Summed in point order: the same sum on any thread count.
    let sum: f64 = found.iter().map(|f| f.0).sum();
    (sum / points.len() as f64, found.into_iter().map(|f| f.1).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closest::closest_naive;
    use ql_mesh::generators::{BoxParams, ConeParams, box_mesh, cone};
    use ql_mesh::{Rng, SampleConfig, sample_surface};

    fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * rng.next_f64()
    }

    /// What the fit asks of the tree, on a jittered cone: its vertices, points on the surface
    /// it came from and points off it. The tree gives the naive search's answer every time.
    #[test]
    fn the_tree_finds_what_testing_every_triangle_finds_on_a_fitted_mesh() {
        let truth = cone(&ConeParams { radius: 0.7, height: 1.5, radial: 9, rings: 3 }).unwrap();
        let mut rng = Rng::seed_from_u64(9);
        let moved = truth.positions().iter().map(|p| p + Vector3::new(uniform(&mut rng, -0.03, 0.03), uniform(&mut rng, -0.03, 0.03), uniform(&mut rng, -0.03, 0.03))).collect();
        let jittered = PolyMesh::new(moved, truth.faces().map(<[u32]>::to_vec).collect()).unwrap();
        let triangles: Vec<[Point3<f64>; 3]> = triangles_of(&jittered).iter().map(|t| corners(jittered.positions(), t)).collect();
        let tree = TriangleTree::new(triangles.clone());
        let s = sample_surface(&truth, &SampleConfig { n_points: 4000, seed: 1 }).unwrap();
        let off_surface = s.points.iter().map(|p| p + Vector3::new(uniform(&mut rng, -0.05, 0.05), uniform(&mut rng, -0.05, 0.05), uniform(&mut rng, -0.05, 0.05)));
        let queries: Vec<Point3<f64>> = jittered.positions().iter().copied().chain(s.points.iter().copied()).chain(off_surface).collect();
        for p in &queries {
            assert_eq!(tree.closest(p), closest_naive(&triangles, p), "at {p:?}");
        }
    }

    /// A box whose vertices were moved up to 0.03 off comes back onto the box its points were
    /// sampled on.
    #[test]
    fn a_jittered_box_is_fitted_back_to_its_surface() {
        let truth = box_mesh(&BoxParams { size: [2.0, 1.2, 0.8], segments: [4, 3, 2] }).unwrap();
        let s = sample_surface(&truth, &SampleConfig { n_points: 2048, seed: 1 }).unwrap();
        let mut rng = Rng::seed_from_u64(5);
        let moved = truth.positions().iter().map(|p| p + Vector3::new(uniform(&mut rng, -0.03, 0.03), uniform(&mut rng, -0.03, 0.03), uniform(&mut rng, -0.03, 0.03))).collect();
        let jittered = PolyMesh::new(moved, truth.faces().map(<[u32]>::to_vec).collect()).unwrap();
        let (fitted, report) = fit_to_cloud(&jittered, &s.points, &s.normals, &FitConfig::default()).unwrap();
        assert!(report.mean_distance_after < 0.3 * report.mean_distance_before, "{report:?}");
        assert!(report.largest_move <= FitConfig::default().max_move * 3f64.sqrt() + 1e-12);
        // The vertices come back onto the box's surface (they may slide along it: the pulls
        // are along the normals).
        let tris: Vec<[Point3<f64>; 3]> = triangles_of(&truth).iter().map(|t| corners(truth.positions(), t)).collect();
        let off = |m: &PolyMesh| m.positions().iter().map(|p| closest_naive(&tris, p).unwrap().distance2.sqrt()).sum::<f64>() / m.n_vertices() as f64;
        let (after, before) = (off(&fitted), off(&jittered));
        assert!(after < 0.3 * before, "vertices {after} from the box's surface, {before} before");
        assert_eq!(fitted.faces().collect::<Vec<_>>(), jittered.faces().collect::<Vec<_>>());
    }

    #[test]
    fn no_vertex_moves_farther_than_allowed_and_threads_do_not_change_the_result() {
        let truth = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [2, 2, 2] }).unwrap();
        let s = sample_surface(&truth, &SampleConfig { n_points: 1000, seed: 2 }).unwrap();
        // Too small by 0.1 on every side: the fit may close only 0.01 of it.
        let small = truth.map_positions(|p| Point3::from(p.coords * 0.9)).unwrap();
        let config = FitConfig { max_move: 0.01, ..FitConfig::default() };
        let (fitted, _) = fit_to_cloud(&small, &s.points, &s.normals, &config).unwrap();
        for (p, q) in fitted.positions().iter().zip(small.positions()) {
            assert!((p - q).amax() <= 0.01 + 1e-12);
        }
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let (alone, _) = one.install(|| fit_to_cloud(&small, &s.points, &s.normals, &config)).unwrap();
        assert_eq!(alone.positions(), fitted.positions());
    }

    /// A thin box (0.02 thick) fitted to points of its top face only, whose normals pull every
    /// vertex (the bottom ones too) up onto the top plane: its side faces would collapse, so
    /// those moves are taken back and every face keeps its area.
    #[test]
    fn no_face_collapses_when_both_sides_of_a_thin_part_are_pulled_onto_one_plane() {
        let slab = box_mesh(&BoxParams { size: [2.0, 2.0, 0.02], segments: [1, 1, 1] }).unwrap();
        let points: Vec<_> = (0..400).map(|i| Point3::new(-0.95 + 0.1 * (i % 20) as f64, -0.95 + 0.1 * (i / 20) as f64, 0.01)).collect();
        let normals = vec![Vector3::z(); points.len()];
        let (fitted, report) = fit_to_cloud(&slab, &points, &normals, &FitConfig::default()).unwrap();
        assert!(report.moves_undone > 0, "{report:?}");
        for f in 0..slab.n_faces() {
            let (before, after) = (newell_normal(&slab.face_positions(f)), newell_normal(&fitted.face_positions(f)));
            assert!(after.dot(&before) >= MIN_AREA_KEPT * before.norm_squared(), "face {f}: {before:?} → {after:?}");
        }
    }

    #[test]
    fn mismatched_or_broken_clouds_are_refused() {
        let mesh = box_mesh(&BoxParams { size: [1.0, 1.0, 1.0], segments: [1, 1, 1] }).unwrap();
        let p = vec![Point3::origin(); 3];
        let e = fit_to_cloud(&mesh, &p, &[Vector3::z(); 2], &FitConfig::default()).unwrap_err();
        assert!(e.to_string().contains("2 normals for 3 points"), "{e}");
        let e = fit_to_cloud(&mesh, &p, &[Vector3::z(), Vector3::zeros(), Vector3::z()], &FitConfig::default()).unwrap_err();
        assert!(e.to_string().contains("normal 1"), "{e}");
        let mut bad = p.clone();
        bad[2].x = f64::NAN;
        let e = fit_to_cloud(&mesh, &bad, &[Vector3::z(); 3], &FitConfig::default()).unwrap_err();
        assert!(e.to_string().contains("cloud point 2"), "{e}");
        let e = fit_to_cloud(&mesh, &p, &[Vector3::z(); 3], &FitConfig { max_move: -1.0, ..FitConfig::default() }).unwrap_err();
        assert!(e.to_string().contains("max_move"), "{e}");
    }
}
