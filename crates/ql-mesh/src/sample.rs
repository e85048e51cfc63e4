//! Surface sampling: area-weighted uniform points with normals, and farthest-point sampling.

use nalgebra::{Point3, Vector3};

use crate::geometry::newell_normal;
use crate::triangulate::triangulate_mesh;
use crate::{MeshError, PolyMesh, Rng};

/// Configuration of [`sample_surface`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleConfig {
    /// Number of points to draw.
    pub n_points: usize,
    /// Seed of the generator; the same seed gives the same points on every platform.
    pub seed: u64,
}

/// Points drawn on a mesh surface.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceSamples {
    /// The points.
    pub points: Vec<Point3<f64>>,
    /// The unit normal of the triangle each point lies on (the face's winding decides its sign).
    pub normals: Vec<Vector3<f64>>,
    /// The index of the source face (of the input mesh) each point lies on.
    pub faces: Vec<u32>,
}

/// Draws points uniformly by area on a mesh's surface.
///
/// Polygons are ear-clipped into triangles ([`triangulate_mesh`]); a triangle is chosen with
/// probability proportional to its area (binary search in the cumulative areas), then a point
/// uniformly inside it with the square-root barycentric rule
/// `p = (1 − √r₁)·a + √r₁(1 − r₂)·b + √r₁·r₂·c`. Each point uses three draws of the
/// [`Rng`], so the output depends only on the mesh and the seed.
///
/// # Errors
/// [`MeshError::Degenerate`] if the mesh has no faces or zero total area.
///
/// ```
/// use ql_mesh::{sample_surface, SampleConfig, generators::{box_mesh, BoxParams}};
///
/// let cube = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [2, 2, 2] })?;
/// let s = sample_surface(&cube, &SampleConfig { n_points: 1000, seed: 1 })?;
/// assert_eq!(s.points.len(), 1000);
/// // Every sample lies on a face of the cube [-1, 1]^3.
/// assert!(s.points.iter().all(|p| (p.coords.amax() - 1.0).abs() < 1e-12));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn sample_surface(mesh: &PolyMesh, config: &SampleConfig) -> Result<SurfaceSamples, MeshError> {
    if mesh.n_faces() == 0 {
        return Err(MeshError::Degenerate("cannot sample the surface of a mesh without faces".into()));
    }
    let (tri, source) = triangulate_mesh(mesh)?;
    let mut cumulative = Vec::with_capacity(tri.n_faces());
    let mut normals = Vec::with_capacity(tri.n_faces());
    let mut total = 0.0;
    for face in tri.faces() {
        let [a, b, c] = [face[0], face[1], face[2]].map(|v| tri.position(v));
        let n = newell_normal(&[a, b, c]);
        let len = n.norm();
        total += 0.5 * len;
        cumulative.push(total);
        normals.push(if len > 0.0 { n / len } else { Vector3::zeros() });
    }
    if total.is_nan() || total <= 0.0 {
        return Err(MeshError::Degenerate("the surface has zero area".into()));
    }
    let mut rng = Rng::seed_from_u64(config.seed);
    let mut out = SurfaceSamples {
        points: Vec::with_capacity(config.n_points),
        normals: Vec::with_capacity(config.n_points),
        faces: Vec::with_capacity(config.n_points),
    };
    for _ in 0..config.n_points {
        let target = rng.next_f64() * total;
        // The first triangle whose cumulative area exceeds the target; zero-area triangles are
        // never chosen because their cumulative value equals their predecessor's.
        let t = cumulative.partition_point(|&c| c <= target).min(cumulative.len() - 1);
        let face = tri.face(t);
        let [a, b, c] = [face[0], face[1], face[2]].map(|v| tri.position(v));
        let (r1, r2) = (rng.next_f64().sqrt(), rng.next_f64());
        let p = a.coords * (1.0 - r1) + b.coords * (r1 * (1.0 - r2)) + c.coords * (r1 * r2);
        out.points.push(Point3::from(p));
        out.normals.push(normals[t]);
        out.faces.push(source[t]);
    }
    Ok(out)
}

/// Farthest-point sampling: `k` indices into `points`, starting at `start`, each next point the
/// one farthest (Euclidean) from all chosen so far; ties go to the lowest index.
/// Returns all indices (in FPS order) when `k ≥ points.len()`.
///
/// The points are kept in buckets of 64 nearby ones, and a new point updates only the buckets
/// it can bring nearer to the chosen set (their box is nearer to it than their farthest point
/// is to the set): the first points touch all of them, later ones a few, so thinning a million
/// points to 2,048 does a small part of the naive `O(N·k)` updates. The result is
/// [`farthest_point_sampling_naive`]'s, bit for bit.
///
/// # Errors
/// [`MeshError::InvalidParameter`] if `start` is out of range for a non-empty set.
///
/// ```
/// use nalgebra::Point3;
/// use ql_mesh::farthest_point_sampling;
///
/// let line: Vec<_> = (0..5).map(|i| Point3::new(f64::from(i), 0.0, 0.0)).collect();
/// assert_eq!(farthest_point_sampling(&line, 3, 0)?, vec![0, 4, 2]);
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn farthest_point_sampling(points: &[Point3<f64>], k: usize, start: usize) -> Result<Vec<usize>, MeshError> {
    let Some(k) = fps_count(points, k, start)? else { return Ok(Vec::new()) };
    let mut buckets = FpsBuckets::new(points);
    let mut chosen = Vec::with_capacity(k);
    let mut current = start;
    for _ in 0..k {
        chosen.push(current);
        current = buckets.add_center(&points[current]);
    }
    Ok(chosen)
}

/// [`farthest_point_sampling`] as its definition reads: every point's distance to the chosen
/// set updated for every new point, `O(n·k)`. The reference the bucketed version is tested
/// against; the same result, bit for bit, ties included.
///
/// # Errors
/// As [`farthest_point_sampling`].
pub fn farthest_point_sampling_naive(points: &[Point3<f64>], k: usize, start: usize) -> Result<Vec<usize>, MeshError> {
    let Some(k) = fps_count(points, k, start)? else { return Ok(Vec::new()) };
    let mut chosen = Vec::with_capacity(k);
    let mut dist = vec![f64::INFINITY; points.len()];
    let mut current = start;
    for _ in 0..k {
        chosen.push(current);
        let c = points[current];
        let mut best = (0, f64::NEG_INFINITY);
        for (i, p) in points.iter().enumerate() {
            let d = (p - c).norm_squared();
            if d < dist[i] {
                dist[i] = d;
            }
            if dist[i] > best.1 {
                best = (i, dist[i]);
            }
        }
        current = best.0;
    }
    Ok(chosen)
}

/// How many points farthest-point sampling returns (`None`: none), or the error for a `start`
/// out of range.
fn fps_count(points: &[Point3<f64>], k: usize, start: usize) -> Result<Option<usize>, MeshError> {
    if points.is_empty() || k == 0 {
        return Ok(None);
    }
    if start >= points.len() {
        return Err(MeshError::invalid("start", format!("index {start} out of range for {} points", points.len())));
    }
    Ok(Some(k.min(points.len())))
}

/// Points per bucket of [`FpsBuckets`].
const FPS_BUCKET: usize = 64;

/// The points in buckets of nearby points (the leaves of a [`KdTree`](crate::kdtree::KdTree)),
/// each with its bounding box and the largest distance to the chosen set among its points. A
/// new center updates only the buckets whose box is nearer to it than their largest distance:
/// no other point can come closer to the set. Later centers touch few buckets.
struct FpsBuckets {
    /// The points in bucket order, with their index in the input and distance to the set.
    points: Vec<Point3<f64>>,
    index: Vec<usize>,
    dist: Vec<f64>,
    /// Each bucket: its range in `points`, box, and farthest point (distance, input index; the
    /// lowest index among equals, as the naive scan keeps the first).
    ranges: Vec<(usize, usize)>,
    boxes: Vec<(Point3<f64>, Point3<f64>)>,
    farthest: Vec<(f64, usize)>,
}

impl FpsBuckets {
    fn new(points: &[Point3<f64>]) -> Self {
        // The k-d tree's leaves, built with buckets' size, are the buckets; its points are
        // stored in leaf order.
        let tree = crate::kdtree::KdTree::with_leaf_size(points, FPS_BUCKET);
        let (points, index): (Vec<_>, Vec<_>) = tree.ordered().unzip();
        let (mut ranges, mut boxes, mut farthest) = (Vec::new(), Vec::new(), Vec::new());
        for ((lo, hi), min, max) in tree.leaves() {
            ranges.push((lo, hi));
            boxes.push((min, max));
            farthest.push((f64::INFINITY, index[lo..hi].iter().copied().min().expect("leaves are not empty")));
        }
        FpsBuckets { dist: vec![f64::INFINITY; points.len()], points, index, ranges, boxes, farthest }
    }

    /// Adds `c` to the chosen set and returns the input index of the point now farthest from
    /// it (the lowest index among equals).
    fn add_center(&mut self, c: &Point3<f64>) -> usize {
        for (b, &(lo, hi)) in self.ranges.iter().enumerate() {
            let (min, max) = &self.boxes[b];
            // The box's nearest point to `c`, axis by axis: no point of the box is nearer, and
            // rounding keeps that order (each difference and the sum are monotonic), so a
            // bucket whose box is as far as its farthest point has nothing to update.
            let gap = Vector3::from_fn(|a, _| if c[a] < min[a] { min[a] - c[a] } else if c[a] > max[a] { c[a] - max[a] } else { 0.0 });
            if gap.norm_squared() >= self.farthest[b].0 {
                continue;
            }
            let mut far = (f64::NEG_INFINITY, usize::MAX);
            for j in lo..hi {
                let d = (self.points[j] - c).norm_squared();
                if d < self.dist[j] {
                    self.dist[j] = d;
                }
                let (d, i) = (self.dist[j], self.index[j]);
                if d > far.0 || (d == far.0 && i < far.1) {
                    far = (d, i);
                }
            }
            self.farthest[b] = far;
        }
        let mut best = (f64::NEG_INFINITY, usize::MAX);
        for &(d, i) in &self.farthest {
            if d > best.0 || (d == best.0 && i < best.1) {
                best = (d, i);
            }
        }
        best.1
    }
}

/// Unit normals of a point cloud by principal component analysis: at each point, the direction
/// of least variance of its `k` nearest points (itself included), turned to point away from the
/// cloud's centroid.
///
/// The orientation rule suits closed, roughly star-shaped objects (the shapes a generator is
/// asked for); on deep concavities it can point inwards. A point whose neighbourhood has no
/// least-variance direction (all neighbours coincide) gets the direction from the centroid.
///
/// ```
/// use ql_mesh::{estimate_normals, sample_surface, SampleConfig, generators::{box_mesh, BoxParams}};
///
/// let b = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [2, 2, 2] })?;
/// let s = sample_surface(&b, &SampleConfig { n_points: 2000, seed: 1 })?;
/// let est = estimate_normals(&s.points, 12);
/// let agree = est.iter().zip(&s.normals).filter(|(a, b)| a.dot(b) > 0.9).count();
/// assert!(agree > 1700, "{agree}"); // points near the box's edges see two faces
/// assert!(est.iter().zip(&s.normals).all(|(a, b)| a.dot(b) > 0.0)); // all outward
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn estimate_normals(points: &[Point3<f64>], k: usize) -> Vec<Vector3<f64>> {
    let all: Vec<usize> = (0..points.len()).collect();
    estimate_normals_at(points, &all, k)
}

/// [`estimate_normals`] at some of the points only: the normal of each `points[i]`, `i` in
/// `at`, from its neighbours in the whole cloud and turned away from the whole cloud's
/// centroid, so the same vectors as `estimate_normals(points, k)` gives them. For a cloud that
/// is thinned first (`quadlink generate` keeps 2,048 of a million points) this is the work of
/// the kept points alone, and the tree.
///
/// # Panics
/// If an index in `at` is out of range.
pub fn estimate_normals_at(points: &[Point3<f64>], at: &[usize], k: usize) -> Vec<Vector3<f64>> {
    if points.is_empty() || at.is_empty() {
        return Vec::new();
    }
    let centroid = points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / points.len() as f64;
    let tree = crate::kdtree::KdTree::build(points);
    let mut near = Vec::new();
    at.iter()
        .map(|&i| {
            let p = &points[i];
            tree.nearest_k(p, k.max(3), &mut near);
            let mean = near.iter().fold(Vector3::zeros(), |acc, &(i, _)| acc + points[i as usize].coords) / near.len().max(1) as f64;
            let mut cov = nalgebra::Matrix3::zeros();
            for &(i, _) in &near {
                let d = points[i as usize].coords - mean;
                cov += d * d.transpose();
            }
            let outward = p.coords - centroid;
            let eig = nalgebra::SymmetricEigen::new(cov);
            let (smallest, _) = eig.eigenvalues.iter().enumerate().fold((0, f64::INFINITY), |b, (i, &v)| if v < b.1 { (i, v) } else { b });
            let n: Vector3<f64> = eig.eigenvectors.column(smallest).into_owned();
            let n = if n.norm() > 0.0 && eig.eigenvalues.iter().any(|&v| v > 0.0) { n.normalize() } else { outward.try_normalize(0.0).unwrap_or(Vector3::z()) };
            if n.dot(&outward) < 0.0 { -n } else { n }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generators::{BoxParams, box_mesh};

    #[test]
    fn same_seed_same_points_other_seed_other_points() {
        let cube = box_mesh(&BoxParams { size: [1.0, 2.0, 3.0], segments: [1, 2, 3] }).unwrap();
        let a = sample_surface(&cube, &SampleConfig { n_points: 100, seed: 5 }).unwrap();
        let b = sample_surface(&cube, &SampleConfig { n_points: 100, seed: 5 }).unwrap();
        let c = sample_surface(&cube, &SampleConfig { n_points: 100, seed: 6 }).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.points, c.points);
    }

    #[test]
    fn samples_are_area_weighted() {
        // A 1 × 1 × 9 box: the four long sides hold 36 of its 38 area units.
        let b = box_mesh(&BoxParams { size: [1.0, 1.0, 9.0], segments: [1, 1, 1] }).unwrap();
        let s = sample_surface(&b, &SampleConfig { n_points: 20_000, seed: 3 }).unwrap();
        let on_caps = s.points.iter().filter(|p| (p.z.abs() - 4.5).abs() < 1e-12).count();
        let share = on_caps as f64 / 20_000.0;
        // Binomial standard deviation at p = 2/38 and n = 20000 is 0.0016; allow 5 sigma.
        assert!((share - 2.0 / 38.0).abs() < 0.008, "cap share {share}");
        // Normals point outward on a box centred at the origin.
        assert!(s.points.iter().zip(&s.normals).all(|(p, n)| p.coords.dot(n) > 0.0));
    }

    #[test]
    fn fps_spreads_out() {
        let pts: Vec<_> = (0..100).map(|i| Point3::new(f64::from(i % 10), f64::from(i / 10), 0.0)).collect();
        let idx = farthest_point_sampling(&pts, 4, 0).unwrap();
        let mut corners: Vec<_> = idx.iter().map(|&i| (pts[i].x as i32, pts[i].y as i32)).collect();
        corners.sort();
        assert_eq!(corners, vec![(0, 0), (0, 9), (9, 0), (9, 9)]);
        assert!(farthest_point_sampling(&pts, 1, 100).is_err());
    }

    /// Clouds that exercise the buckets: random ones across bucket-size boundaries, a grid
    /// with many equal distances, every point twice, one point many times, a line.
    fn fps_clouds() -> Vec<Vec<Point3<f64>>> {
        let mut rng = Rng::seed_from_u64(7);
        let mut clouds: Vec<Vec<Point3<f64>>> = [1, 2, 63, 64, 65, 129, 1000, 5000]
            .iter()
            .map(|&n| (0..n).map(|_| Point3::new(rng.next_f64(), 3.0 * rng.next_f64(), 0.1 * rng.next_f64())).collect())
            .collect();
        clouds.push((0..1000).map(|i| Point3::new(f64::from(i % 10), f64::from(i / 10 % 10), f64::from(i / 100))).collect());
        let twice: Vec<_> = clouds[6].iter().chain(&clouds[6]).copied().collect();
        clouds.push(twice);
        clouds.push(vec![Point3::new(1.0, 2.0, 3.0); 300]);
        clouds.push((0..700).map(|i| Point3::new(f64::from(i) * 0.5, 0.0, 0.0)).collect());
        clouds
    }

    #[test]
    fn bucketed_fps_is_the_naive_one() {
        for (c, cloud) in fps_clouds().iter().enumerate() {
            for k in [1, 2, 17, 500, cloud.len(), cloud.len() + 3] {
                for start in [0, cloud.len() / 2, cloud.len() - 1] {
                    let fast = farthest_point_sampling(cloud, k, start).unwrap();
                    assert_eq!(fast, farthest_point_sampling_naive(cloud, k, start).unwrap(), "cloud {c} ({} points), k {k}, start {start}", cloud.len());
                    assert_eq!(fast.len(), k.min(cloud.len()));
                }
            }
        }
        assert!(farthest_point_sampling_naive(&[Point3::origin()], 1, 1).is_err());
    }

    proptest::proptest! {
        /// Small integer coordinates: many ties, which both break towards the lowest index.
        #[test]
        fn bucketed_fps_matches_the_naive_one_on_coarse_clouds(
            coords in proptest::collection::vec((0u8..6, 0u8..6, 0u8..3), 1..400),
            k in 1usize..200,
            start in 0usize..400,
        ) {
            let cloud: Vec<_> = coords.iter().map(|&(x, y, z)| Point3::new(f64::from(x), f64::from(y), f64::from(z))).collect();
            let start = start % cloud.len();
            proptest::prop_assert_eq!(farthest_point_sampling(&cloud, k, start).unwrap(), farthest_point_sampling_naive(&cloud, k, start).unwrap());
        }
    }

    #[test]
    fn normals_at_some_points_are_those_of_the_whole_cloud() {
        let b = box_mesh(&BoxParams { size: [2.0, 1.0, 3.0], segments: [2, 2, 2] }).unwrap();
        let s = sample_surface(&b, &SampleConfig { n_points: 3000, seed: 2 }).unwrap();
        let all = estimate_normals(&s.points, 16);
        let at = farthest_point_sampling(&s.points, 200, 0).unwrap();
        let some = estimate_normals_at(&s.points, &at, 16);
        assert_eq!(some, at.iter().map(|&i| all[i]).collect::<Vec<_>>());
        assert!(estimate_normals_at(&s.points, &[], 16).is_empty());
    }

    #[test]
    fn faceless_mesh_is_an_error() {
        let m = PolyMesh::new(vec![Point3::origin()], vec![]).unwrap();
        assert!(matches!(sample_surface(&m, &SampleConfig { n_points: 1, seed: 0 }), Err(MeshError::Degenerate(_))));
    }
}
