//! The closest point on a set of triangles: which triangle is nearest a point, where on it
//! (as barycentric weights) and how far. What [`fit`](crate::fit) asks of every cloud point
//! at every iteration.
//!
//! [`TriangleTree`] is a bounding-volume hierarchy (median splits of the triangle centroids on
//! the widest axis) searched branch and bound. Its answer is exact: the same triangle, weights
//! and distance as [`closest_naive`], which tests every triangle and is its reference. Of
//! triangles equally near, both give the first. A box is skipped only when it is farther than
//! the best triangle so far by more than the rounding of either distance can account for, so
//! a triangle whose computed distance ties with or undercuts the best is never skipped because
//! its box's computed distance came out a few ulps high. [`TriangleTree::closest_from`] starts
//! the search from a given triangle's distance instead of from infinity: since the answer is
//! defined by distance and then index, not by the order triangles are met in, it is the same
//! answer, and a good start skips more boxes.
//!
//! ```
//! use ql_assembly::closest::{TriangleTree, closest_naive};
//! use nalgebra::Point3;
//!
//! let floor = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
//! let wall = [Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0), Point3::new(0.0, 0.0, 1.0)];
//! let tree = TriangleTree::new(vec![floor, wall]);
//! let p = Point3::new(0.25, 0.25, 0.5);
//! let c = tree.closest(&p).unwrap();
//! assert_eq!(c.triangle, 1); // the wall, 0.25 away; the floor is 0.5 away
//! assert!((c.distance2 - 0.0625).abs() < 1e-12);
//! assert_eq!(Some(c), closest_naive(&[floor, wall], &p));
//! ```

use nalgebra::{Point3, Vector3};

/// Largest number of triangles in a leaf.
const LEAF_SIZE: usize = 4;

/// Deepest a tree gets: the median split halves a node, so a tree of fewer than 2^64
/// triangles is fewer than 64 levels deep.
const MAX_DEPTH: usize = 64;

/// The triangle nearest a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Its index in the triangles the search was given.
    pub triangle: usize,
    /// The closest point as barycentric weights of the triangle's corners.
    pub barycentric: [f64; 3],
    /// The squared distance from the point to it.
    pub distance2: f64,
}

/// The closest point of triangle `abc` to `p`, as barycentric weights of `a`, `b`, `c`
/// (Ericson, *Real-Time Collision Detection*, 5.1.5: by the Voronoi regions of the corners and
/// edges). A triangle of zero area may reach the interior case and give non-finite weights;
/// leave such triangles out.
pub fn closest_on_triangle(p: &Point3<f64>, [a, b, c]: &[Point3<f64>; 3]) -> [f64; 3] {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [1.0 - v - w, v, w]
}

/// The point of `abc` with barycentric weights `w`.
pub fn barycentric_point(abc: &[Point3<f64>; 3], w: &[f64; 3]) -> Point3<f64> {
    Point3::from(abc[0].coords * w[0] + abc[1].coords * w[1] + abc[2].coords * w[2])
}

fn closest_on(p: &Point3<f64>, abc: &[Point3<f64>; 3], triangle: usize) -> Closest {
    let barycentric = closest_on_triangle(p, abc);
    Closest { triangle, barycentric, distance2: (barycentric_point(abc, &barycentric) - p).norm_squared() }
}

/// Whether `c` is nearer than `best`, or as near and earlier.
fn better(c: &Closest, best: Option<&Closest>) -> bool {
    best.is_none_or(|b| c.distance2 < b.distance2 || (c.distance2 == b.distance2 && c.triangle < b.triangle))
}

/// [`TriangleTree::closest`] by testing every triangle in order: the reference.
pub fn closest_naive(triangles: &[[Point3<f64>; 3]], p: &Point3<f64>) -> Option<Closest> {
    let mut best: Option<Closest> = None;
    for (t, abc) in triangles.iter().enumerate() {
        let c = closest_on(p, abc, t);
        if better(&c, best.as_ref()) {
            best = Some(c);
        }
    }
    best
}

/// A node's box and either its triangles (a leaf: `len` of them from `start`) or its children
/// (an inner node, `len` 0: the first at `start`, the second after it).
#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Point3<f64>,
    hi: Point3<f64>,
    start: usize,
    len: usize,
}

impl Node {
    fn distance2(&self, p: &Point3<f64>) -> f64 {
        (self.lo - p).sup(&Vector3::zeros()).sup(&(p - self.hi)).norm_squared()
    }
}

/// A bounding-volume hierarchy over triangles for exact closest-point queries. Built in
/// O(T log T); a query visits the nodes whose boxes may hold a triangle no farther than the
/// best one so far, the nearer child first.
#[derive(Clone, Debug)]
pub struct TriangleTree {
    /// The triangles in tree order, each with its index in the input.
    triangles: Vec<([Point3<f64>; 3], usize)>,
    /// Each input index's place in `triangles`.
    slot: Vec<usize>,
    nodes: Vec<Node>,
    /// The largest coordinate magnitude of any corner: the scale of the rounding in the
    /// distances the search compares.
    scale: f64,
}

impl TriangleTree {
    /// The tree over `triangles` (their indices are what [`Closest::triangle`] reports).
    pub fn new(triangles: Vec<[Point3<f64>; 3]>) -> Self {
        let scale = triangles.iter().flatten().map(|p| p.coords.amax()).fold(0.0, f64::max);
        let mut items: Vec<([Point3<f64>; 3], usize)> = triangles.into_iter().zip(0..).collect();
        let mut nodes = Vec::with_capacity(2 * items.len().div_ceil(LEAF_SIZE));
        if !items.is_empty() {
            nodes.push(Node { lo: Point3::origin(), hi: Point3::origin(), start: 0, len: 0 });
            build(&mut items, 0, 0, &mut nodes);
        }
        let mut slot = vec![0; items.len()];
        for (k, (_, t)) in items.iter().enumerate() {
            slot[*t] = k;
        }
        Self { triangles: items, slot, nodes, scale }
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether it holds no triangle.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The triangle nearest `p` (the first of equals), where on it and how far; `None` for no
    /// triangles. The same as [`closest_naive`] on the triangles the tree was built from.
    pub fn closest(&self, p: &Point3<f64>) -> Option<Closest> {
        self.search(p, None)
    }

    /// [`TriangleTree::closest`], starting from triangle `hint` (an input index; one that is
    /// not a triangle of the tree is ignored): its distance bounds the search from the first
    /// box on. The answer is the same whatever the hint, since the nearest triangle and the
    /// first of equals do not depend on the order triangles are met in; a hint near the answer
    /// (a cloud point's triangle in the previous round of a fit) skips more boxes.
    pub fn closest_from(&self, p: &Point3<f64>, hint: usize) -> Option<Closest> {
        let start = self.slot.get(hint).map(|&k| {
            let (abc, t) = &self.triangles[k];
            closest_on(p, abc, *t)
        });
        self.search(p, start)
    }

    /// The branch and bound search, from `start` as the best so far.
    fn search(&self, p: &Point3<f64>, start: Option<Closest>) -> Option<Closest> {
        // How far a triangle's computed distance may sit below its box's computed distance by
        // rounding alone: the closest point's coordinates are rounded weighted sums of corners,
        // each off by about ten ulps of the largest coordinate at most; this is several times
        // that (the test of the shared diagonals fails without it).
        let slack = 64.0 * f64::EPSILON * self.scale.max(p.coords.amax());
        let bound = |c: &Closest| {
            let d = c.distance2.sqrt() * (1.0 + 16.0 * f64::EPSILON) + slack;
            d * d
        };
        // Boxes with a squared distance above `limit` are skipped.
        let mut limit = start.as_ref().map_or(f64::INFINITY, bound);
        let mut best = start;
        // Depth first: a node's far child waits under its near one, so at most one node a level.
        // Each entry carries its box's squared distance, computed once when its parent is split.
        let mut stack = [(0usize, 0.0f64); MAX_DEPTH + 1];
        let mut top = 0;
        if let Some(root) = self.nodes.first() {
            stack[0] = (0, root.distance2(p));
            top = 1;
        }
        while top > 0 {
            top -= 1;
            let (index, box2) = stack[top];
            if box2 > limit {
                continue;
            }
            let node = &self.nodes[index];
            if node.len > 0 {
                for (abc, t) in &self.triangles[node.start..node.start + node.len] {
                    let c = closest_on(p, abc, *t);
                    if better(&c, best.as_ref()) {
                        limit = bound(&c);
                        best = Some(c);
                    }
                }
                continue;
            }
            let (l, r) = (node.start, node.start + 1);
            let (dl, dr) = (self.nodes[l].distance2(p), self.nodes[r].distance2(p));
            let (near, far) = if dl <= dr { ((l, dl), (r, dr)) } else { ((r, dr), (l, dl)) };
            stack[top] = far;
            stack[top + 1] = near;
            top += 2;
        }
        best
    }
}

/// Fills node `n` with the box of `items` (the tree's triangles from `offset` on) and splits
/// it at the median centroid of its widest axis until leaves hold at most [`LEAF_SIZE`].
fn build(items: &mut [([Point3<f64>; 3], usize)], offset: usize, n: usize, nodes: &mut Vec<Node>) {
    let (mut lo, mut hi) = (Point3::from([f64::INFINITY; 3]), Point3::from([f64::NEG_INFINITY; 3]));
    for p in items.iter().flat_map(|(abc, _)| abc) {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if items.len() <= LEAF_SIZE {
        nodes[n] = Node { lo, hi, start: offset, len: items.len() };
        return;
    }
    let extent = hi - lo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z { 0 } else if extent.y >= extent.z { 1 } else { 2 };
    let centroid = |abc: &[Point3<f64>; 3]| abc[0][axis] + abc[1][axis] + abc[2][axis];
    let mid = items.len() / 2;
    // Ties broken by input index, so the tree does not depend on the selection's internals.
    items.select_nth_unstable_by(mid, |a, b| centroid(&a.0).total_cmp(&centroid(&b.0)).then(a.1.cmp(&b.1)));
    let left = nodes.len();
    nodes[n] = Node { lo, hi, start: left, len: 0 };
    nodes.extend([nodes[n]; 2]);
    let (a, b) = items.split_at_mut(mid);
    build(a, offset, left, nodes);
    build(b, offset + mid, left + 1, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use ql_mesh::Rng;

    fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * rng.next_f64()
    }

    fn random_point(rng: &mut Rng, r: f64) -> Point3<f64> {
        Point3::new(uniform(rng, -r, r), uniform(rng, -r, r), uniform(rng, -r, r))
    }

    #[test]
    fn the_tree_gives_what_testing_every_triangle_gives() {
        let mut rng = Rng::seed_from_u64(11);
        for n in [1, 2, 5, 17, 300] {
            // Small random triangles, and every tenth one a copy of an earlier one: ties.
            let mut tris: Vec<[Point3<f64>; 3]> = Vec::new();
            for i in 0..n {
                if i % 10 == 9 {
                    tris.push(tris[i / 2]);
                    continue;
                }
                let c = random_point(&mut rng, 1.0);
                tris.push([c, c + random_point(&mut rng, 0.2).coords, c + random_point(&mut rng, 0.2).coords]);
            }
            let tree = TriangleTree::new(tris.clone());
            assert_eq!(tree.len(), n);
            for _ in 0..500 {
                let p = random_point(&mut rng, 1.5);
                let naive = closest_naive(&tris, &p);
                assert_eq!(tree.closest(&p), naive, "{n} triangles, at {p:?}");
                // From any hint: one at random, the answer itself, and one past the end.
                let hint = (rng.next_f64() * n as f64) as usize;
                for hint in [hint, naive.unwrap().triangle, n] {
                    assert_eq!(tree.closest_from(&p, hint), naive, "{n} triangles, at {p:?}, from {hint}");
                }
            }
            // On a copied triangle's corner: distance 0, and the first of the copies.
            let corner = tris[n - 1][0];
            let c = tree.closest(&corner).unwrap();
            assert_eq!(c.distance2, 0.0);
            assert_eq!(Some(c), closest_naive(&tris, &corner));
            // From the later copy, which is as near: still the first.
            assert_eq!(tree.closest_from(&corner, n - 1), Some(c));
        }
        assert_eq!(TriangleTree::new(Vec::new()).closest_from(&Point3::origin(), 0), None);
        assert!(TriangleTree::new(Vec::new()).is_empty());
        assert_eq!(TriangleTree::new(Vec::new()).closest(&Point3::origin()), None);
        assert_eq!(closest_naive(&[], &Point3::origin()), None);
    }

    #[test]
    fn a_grid_of_equal_distances_gives_the_first_triangle_of_each_tie() {
        // A flat 12 x 12 grid of squares, each cut in two: a point above a shared edge or corner
        // is equally near every triangle that touches it, and both searches give the first.
        let mut tris = Vec::new();
        for (i, j) in (0..12).flat_map(|i| (0..12).map(move |j| (i, j))) {
            let at = |di: i32, dj: i32| Point3::new(f64::from(i + di) * 0.1, f64::from(j + dj) * 0.1, 0.0);
            tris.push([at(0, 0), at(1, 0), at(1, 1)]);
            tris.push([at(0, 0), at(1, 1), at(0, 1)]);
        }
        let tree = TriangleTree::new(tris.clone());
        for (i, j) in (0..=24).flat_map(|i| (0..=24).map(move |j| (i, j))) {
            let p = Point3::new(f64::from(i) * 0.05, f64::from(j) * 0.05, 0.3);
            let (fast, naive) = (tree.closest(&p).unwrap(), closest_naive(&tris, &p).unwrap());
            assert_eq!(fast, naive, "at {p:?}");
            // From every triangle, the tied ones among them: the first of the tie all the same.
            for hint in 0..tris.len() {
                assert_eq!(tree.closest_from(&p, hint), Some(naive), "at {p:?}, from {hint}");
            }
        }
    }

    #[test]
    fn a_point_above_a_shared_diagonal_gets_the_first_of_its_two_triangles() {
        // Grids of squares, each cut along its diagonal, at random heights and offsets, and
        // points above the diagonals: both triangles of a square are as near (to the last bit,
        // most of the time), and the box of the earlier one often comes out a few ulps farther
        // than the later triangle itself. A search that skipped every box farther than the best
        // so far would then keep the later triangle.
        let mut rng = Rng::seed_from_u64(1);
        for _ in 0..200 {
            let (z, x0, y0) = (uniform(&mut rng, -1.0, 1.0), uniform(&mut rng, -0.5, 0.5), uniform(&mut rng, -0.5, 0.5));
            let h = uniform(&mut rng, 0.013, 0.113);
            let mut tris = Vec::new();
            for (i, j) in (0..6).flat_map(|i| (0..6).map(move |j| (i, j))) {
                let at = |di: i32, dj: i32| Point3::new(x0 + f64::from(i + di) * h, y0 + f64::from(j + dj) * h * 0.7, z);
                tris.push([at(0, 0), at(1, 0), at(1, 1)]);
                tris.push([at(1, 1), at(0, 1), at(0, 0)]);
            }
            let tree = TriangleTree::new(tris.clone());
            for _ in 0..100 {
                let t = uniform(&mut rng, 0.0, 6.0);
                let p = Point3::new(x0 + t * h, y0 + t * h * 0.7, z + uniform(&mut rng, -0.1, 0.1));
                let naive = closest_naive(&tris, &p);
                assert_eq!(tree.closest(&p), naive, "at {p:?}");
                // From the other triangle of the nearest square, the later of a tie.
                let other = naive.unwrap().triangle ^ 1;
                assert_eq!(tree.closest_from(&p, other), naive, "at {p:?}, from {other}");
            }
        }
    }

    /// A corner or query coordinate on a coarse grid, so that many distances tie exactly.
    fn on_grid() -> impl Strategy<Value = f64> {
        (-16i32..=16).prop_map(|k| f64::from(k) / 8.0)
    }

    fn grid_point() -> impl Strategy<Value = Point3<f64>> {
        (on_grid(), on_grid(), on_grid()).prop_map(|(x, y, z)| Point3::new(x, y, z))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Triangles and points on a grid (shared corners, coplanar neighbours, exact ties):
        /// the tree gives what testing every triangle gives, from the root or from any hint.
        #[test]
        fn the_tree_agrees_with_the_naive_search_on_grid_triangles(
            corners in prop::collection::vec((grid_point(), grid_point(), grid_point()), 1..80),
            queries in prop::collection::vec((grid_point(), any::<prop::sample::Index>()), 1..40),
        ) {
            let tris: Vec<[Point3<f64>; 3]> = corners
                .into_iter()
                .map(|(a, b, c)| [a, b, c])
                .filter(|[a, b, c]| (b - a).cross(&(c - a)).norm() > 0.0)
                .collect();
            let tree = TriangleTree::new(tris.clone());
            for (p, hint) in &queries {
                let naive = closest_naive(&tris, p);
                prop_assert_eq!(tree.closest(p), naive);
                if !tris.is_empty() {
                    prop_assert_eq!(tree.closest_from(p, hint.index(tris.len())), naive);
                }
            }
        }
    }

    #[test]
    fn the_closest_point_on_a_triangle_is_closer_than_any_other_point_of_it() {
        let abc = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.2, 0.0), Point3::new(0.3, 1.0, 0.4)];
        let mut rng = Rng::seed_from_u64(3);
        for _ in 0..500 {
            let p = Point3::new(uniform(&mut rng, -1.0, 2.0), uniform(&mut rng, -1.0, 2.0), uniform(&mut rng, -1.0, 1.0));
            let w = closest_on_triangle(&p, &abc);
            assert!(w.iter().all(|&b| (-1e-12..=1.0 + 1e-12).contains(&b)) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let d = (barycentric_point(&abc, &w) - p).norm();
            for _ in 0..50 {
                let (u, v) = (uniform(&mut rng, 0.0, 1.0), uniform(&mut rng, 0.0, 1.0));
                let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
                let other = barycentric_point(&abc, &[1.0 - u - v, u, v]);
                assert!(d <= (other - p).norm() + 1e-12);
            }
        }
    }
}
