//! Chamfer (CD) and Hausdorff (HD) distances between two surfaces.
//!
//! Both meshes are sampled ([`ql_mesh::sample_surface`], area-weighted, the same seed on both
//! sides so identical meshes score exactly 0), then every sample is matched to the other
//! side, either to the nearest *sample* there ([`Estimator::PointToPoint`], what the mesh
//! generation papers compute) or to the nearest point of the other *surface*
//! ([`Estimator::PointToSurface`], exact through a triangle BVH: it has no sampling error on
//! the far side, which matters most for HD, a maximum).
//!
//! # Conventions
//!
//! Papers and libraries do not agree on "the" Chamfer distance, so [`SurfaceDistance`] carries
//! the pieces: `cd` is the mean of the two directions' mean L2 distances,
//! `½ (mean_a |a − NN_b(a)| + mean_b |b − NN_a(b)|)`; `cd_squared` is the sum of the two
//! directions' mean *squared* distances, the default of PyTorch3D's `chamfer_distance` and of
//! Kaolin's `chamfer_distance`. `hd` is the symmetric Hausdorff distance, the larger of the two
//! directional maxima. Check which convention a peer used before comparing numbers.

use ql_mesh::nalgebra::Point3;
use ql_mesh::{PolyMesh, SampleConfig, sample_surface};
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::error::{EvalError, Which, check_finite, check_finite_points};
use ql_mesh::kdtree::KdTree;
use crate::triangles;

/// How a sample is matched to the other surface.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Estimator {
    /// To the nearest sample of the other mesh (k-d tree). The papers' estimator.
    #[default]
    PointToPoint,
    /// To the nearest point of the other mesh's triangles (BVH), exact.
    PointToSurface,
}

/// Configuration of [`chamfer_hausdorff`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChamferConfig {
    /// Samples per mesh. Default 100,000 (the papers' figure).
    pub n_samples: usize,
    /// Seed of the sampler, used for both meshes. Default 0.
    pub seed: u64,
    /// Nearest-sample or exact point-to-surface matching. Default point-to-point.
    pub estimator: Estimator,
}

impl Default for ChamferConfig {
    fn default() -> Self {
        Self {
            n_samples: 100_000,
            seed: 0,
            estimator: Estimator::PointToPoint,
        }
    }
}

/// Distances from one point set to the other side.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Directional {
    /// Mean L2 distance.
    pub mean: f64,
    /// Mean squared distance.
    pub mean_squared: f64,
    /// Largest distance.
    pub max: f64,
}

/// Chamfer and Hausdorff distances, with both directions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceDistance {
    /// `½ (a_to_b.mean + b_to_a.mean)`.
    pub cd: f64,
    /// `a_to_b.mean_squared + b_to_a.mean_squared` (PyTorch3D / Kaolin).
    pub cd_squared: f64,
    /// `max(a_to_b.max, b_to_a.max)`.
    pub hd: f64,
    /// From the first set (the prediction) to the second.
    pub a_to_b: Directional,
    /// From the second set (the ground truth) to the first.
    pub b_to_a: Directional,
}

impl SurfaceDistance {
    fn from_directions(a_to_b: Directional, b_to_a: Directional) -> Self {
        Self {
            cd: 0.5 * (a_to_b.mean + b_to_a.mean),
            cd_squared: a_to_b.mean_squared + b_to_a.mean_squared,
            hd: a_to_b.max.max(b_to_a.max),
            a_to_b,
            b_to_a,
        }
    }
}

/// Summarises squared distances in input order (so the sums do not depend on threads).
fn summarise(d2: &[f64]) -> Directional {
    let n = d2.len() as f64;
    let (mut sum, mut sum2, mut max) = (0.0, 0.0, 0.0f64);
    for &d in d2 {
        sum += d.sqrt();
        sum2 += d;
        max = max.max(d);
    }
    Directional {
        mean: sum / n,
        mean_squared: sum2 / n,
        max: max.sqrt(),
    }
}

/// CD and HD between two point sets by nearest neighbours (k-d tree, parallel queries).
///
/// # Errors
/// [`EvalError::Degenerate`] if either set is empty or has a non-finite coordinate.
pub fn point_cloud_distance(
    a: &[Point3<f64>],
    b: &[Point3<f64>],
) -> Result<SurfaceDistance, EvalError> {
    check_points(a, Which::Pred)?;
    check_points(b, Which::Gt)?;
    let (ta, tb) = rayon::join(|| KdTree::build(a), || KdTree::build(b));
    let (ab, ba) = rayon::join(|| nearest_distances(&tb, b, a, &ta), || nearest_distances(&ta, a, b, &tb));
    Ok(SurfaceDistance::from_directions(
        summarise(&ab),
        summarise(&ba),
    ))
}

/// Queries a thread takes at a time in [`nearest_distances`]; each run starts afresh, so the
/// answers do not depend on how the runs fall on threads.
const QUERY_RUN: usize = 1024;

/// The squared distance from each of `queries` to its nearest point of `points` (indexed by
/// `tree`), in `queries`' order. The queries are made in the order of their own tree,
/// `by`, each from the previous one's answer ([`KdTree::nearest_from`]): near queries come one
/// after another, so a search starts with a close bound. The distances are exact, so they are
/// the same bits as one [`KdTree::nearest`] per query in any order.
fn nearest_distances(tree: &KdTree, points: &[Point3<f64>], queries: &[Point3<f64>], by: &KdTree) -> Vec<f64> {
    let order: Vec<u32> = by.tree_order().collect();
    let found: Vec<f64> = order
        .par_chunks(QUERY_RUN)
        .flat_map_iter(|run| {
            let mut prev: Option<u32> = None;
            run.iter().map(move |&i| {
                let q = &queries[i as usize];
                let hit = match prev {
                    Some(h) => tree.nearest_from(q, (h, &points[h as usize])),
                    None => tree.nearest(q),
                };
                prev = hit.map(|(j, _)| j);
                hit.map_or(f64::INFINITY, |(_, d)| d)
            })
        })
        .collect();
    let mut out = vec![f64::INFINITY; queries.len()];
    for (&i, d) in order.iter().zip(found) {
        out[i as usize] = d;
    }
    out
}

/// The reference for [`point_cloud_distance`]: every pair, O(|a|·|b|).
///
/// # Errors
/// As [`point_cloud_distance`].
pub fn point_cloud_distance_naive(
    a: &[Point3<f64>],
    b: &[Point3<f64>],
) -> Result<SurfaceDistance, EvalError> {
    check_points(a, Which::Pred)?;
    check_points(b, Which::Gt)?;
    let nn = |from: &[Point3<f64>], to: &[Point3<f64>]| -> Vec<f64> {
        from.iter()
            .map(|p| {
                to.iter()
                    .map(|q| (p - q).norm_squared())
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    };
    Ok(SurfaceDistance::from_directions(
        summarise(&nn(a, b)),
        summarise(&nn(b, a)),
    ))
}

/// CD and HD from each sample set to the other *surface*, exactly (BVH, parallel queries).
/// `a` are samples of the surface `tris_a`, `b` of `tris_b`.
pub fn point_surface_distance(
    a: &[Point3<f64>],
    tris_a: Vec<[Point3<f64>; 3]>,
    b: &[Point3<f64>],
    tris_b: Vec<[Point3<f64>; 3]>,
) -> Result<SurfaceDistance, EvalError> {
    check_points(a, Which::Pred)?;
    check_points(b, Which::Gt)?;
    let (bvh_a, bvh_b) = rayon::join(|| Bvh::build(tris_a), || Bvh::build(tris_b));
    let dist = |bvh: &Bvh, q: &[Point3<f64>]| -> Vec<f64> {
        q.par_iter()
            .with_min_len(256)
            .map(|p| bvh.distance(p).powi(2))
            .collect()
    };
    let (ab, ba) = rayon::join(|| dist(&bvh_b, a), || dist(&bvh_a, b));
    Ok(SurfaceDistance::from_directions(
        summarise(&ab),
        summarise(&ba),
    ))
}

fn check_points(p: &[Point3<f64>], which: Which) -> Result<(), EvalError> {
    if p.is_empty() {
        return Err(EvalError::Degenerate { which, message: "no sample points".into() });
    }
    check_finite_points(p, which, "sample")
}

/// Chamfer and Hausdorff distances between two meshes, in the frame they are given in (see
/// [`crate::evaluate`] for the normalisation the paper uses).
///
/// # Errors
/// [`EvalError::Degenerate`] for a mesh without faces, with zero area or with a non-finite
/// coordinate; [`EvalError::InvalidConfig`] for `n_samples == 0`.
///
/// ```
/// use ql_eval::{chamfer_hausdorff, ChamferConfig};
/// use ql_mesh::generators::{box_mesh, BoxParams};
///
/// let a = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [1, 1, 1] })?;
/// let d = chamfer_hausdorff(&a, &a, &ChamferConfig { n_samples: 1000, ..Default::default() })?;
/// assert_eq!((d.cd, d.hd), (0.0, 0.0));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn chamfer_hausdorff(
    pred: &PolyMesh,
    gt: &PolyMesh,
    config: &ChamferConfig,
) -> Result<SurfaceDistance, EvalError> {
    if config.n_samples == 0 {
        return Err(EvalError::config("n_samples", "must be at least 1"));
    }
    check_finite(pred, Which::Pred)?;
    check_finite(gt, Which::Gt)?;
    let sample_cfg = SampleConfig {
        n_points: config.n_samples,
        seed: config.seed,
    };
    let sample = |m: &PolyMesh, which| {
        sample_surface(m, &sample_cfg).map_err(|source| EvalError::Mesh { which, source })
    };
    let (sa, sb) = rayon::join(|| sample(pred, Which::Pred), || sample(gt, Which::Gt));
    let (sa, sb) = (sa?, sb?);
    match config.estimator {
        Estimator::PointToPoint => point_cloud_distance(&sa.points, &sb.points),
        Estimator::PointToSurface => point_surface_distance(
            &sa.points,
            triangles(pred, Which::Pred)?,
            &sb.points,
            triangles(gt, Which::Gt)?,
        ),
    }
}
