//! A static 3-D k-d tree over points: exact nearest neighbour and radius queries.
//!
//! Built once by median splits on the widest axis of each node's bounding box (leaves of at
//! most [`LEAF_SIZE`] points); points are stored in tree order so a leaf scan reads contiguous
//! memory. Queries are exact: a node is skipped only when its box is provably farther than the
//! best distance found so far. The O(N·M) scans in the tests are the reference.
//!
//! ```
//! use ql_mesh::kdtree::KdTree;
//! use ql_mesh::nalgebra::Point3;
//!
//! let pts: Vec<_> = (0..10).map(|i| Point3::new(f64::from(i), 0.0, 0.0)).collect();
//! let tree = KdTree::build(&pts);
//! assert_eq!(tree.nearest(&Point3::new(3.2, 1.0, 0.0)).map(|(i, _)| i), Some(3));
//! let mut knn = Vec::new();
//! tree.nearest_k(&Point3::new(3.2, 0.0, 0.0), 3, &mut knn);
//! assert_eq!(knn.iter().map(|&(i, _)| i).collect::<Vec<_>>(), [3, 4, 2]);
//! ```

use nalgebra::Point3;

/// Largest number of points in a leaf.
pub const LEAF_SIZE: usize = 8;

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Range of `points` for a leaf; for an inner node `start` is the left child (the right
    /// child is `start + 1`) and `end` is `u32::MAX`.
    start: u32,
    end: u32,
}

/// A k-d tree over a fixed set of points.
#[derive(Clone, Debug)]
pub struct KdTree {
    points: Vec<[f64; 3]>,
    /// `index[i]` is the caller's index of `points[i]`.
    index: Vec<u32>,
    nodes: Vec<Node>,
}

fn box_dist2(lo: &[f64; 3], hi: &[f64; 3], q: &[f64; 3]) -> f64 {
    let mut d = 0.0;
    for k in 0..3 {
        let t = if q[k] < lo[k] {
            lo[k] - q[k]
        } else if q[k] > hi[k] {
            q[k] - hi[k]
        } else {
            0.0
        };
        d += t * t;
    }
    d
}

#[inline]
fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

impl KdTree {
    /// Builds the tree. O(N log N).
    pub fn build(points: &[Point3<f64>]) -> Self {
        Self::with_leaf_size(points, LEAF_SIZE)
    }

    /// Builds the tree with leaves of at most `leaf_size` points (at least 1).
    pub(crate) fn with_leaf_size(points: &[Point3<f64>], leaf_size: usize) -> Self {
        let leaf_size = leaf_size.max(1);
        let mut items: Vec<([f64; 3], u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| ([p.x, p.y, p.z], i as u32))
            .collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / leaf_size + 2);
        nodes.push(Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            start: 0,
            end: 0,
        });
        if !items.is_empty() {
            build_node(&mut items, 0, 0, leaf_size, &mut nodes);
        }
        let (points, index) = items.into_iter().unzip();
        Self {
            points,
            index,
            nodes,
        }
    }

    /// The points in tree order, each with the caller's index.
    pub(crate) fn ordered(&self) -> impl Iterator<Item = (Point3<f64>, usize)> + '_ {
        self.points.iter().zip(&self.index).map(|(p, &i)| (Point3::from(*p), i as usize))
    }

    /// The leaves: each one's range in tree order and its bounding box.
    pub(crate) fn leaves(&self) -> impl Iterator<Item = ((usize, usize), Point3<f64>, Point3<f64>)> + '_ {
        self.nodes.iter().filter(|n| n.end != u32::MAX && !self.points.is_empty()).map(|n| ((n.start as usize, n.end as usize), Point3::from(n.lo), Point3::from(n.hi)))
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the tree holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest point to `q`: its caller index and squared distance. Ties go to whichever
    /// point is met first (the distance is the same). `None` on an empty tree.
    pub fn nearest(&self, q: &Point3<f64>) -> Option<(u32, f64)> {
        if self.points.is_empty() {
            return None;
        }
        Some(self.search([q.x, q.y, q.z], (u32::MAX, f64::INFINITY)))
    }

    /// [`KdTree::nearest`] for a query near a point of the tree already known, `hint` (its
    /// caller index and position, as given to [`KdTree::build`]; e.g. the answer to the query
    /// before, in [`KdTree::tree_order`]): the search starts with its distance as the bound,
    /// so it skips every node farther than that. The same squared distance as
    /// [`KdTree::nearest`], to the bit; on a tie the answer may be the hint. `None` on an
    /// empty tree.
    pub fn nearest_from(&self, q: &Point3<f64>, hint: (u32, &Point3<f64>)) -> Option<(u32, f64)> {
        if self.points.is_empty() {
            return None;
        }
        let q = [q.x, q.y, q.z];
        let h = hint.1;
        Some(self.search(q, (hint.0, dist2(&[h.x, h.y, h.z], &q))))
    }

    /// Caller indices in tree order: points that follow each other here are near each other, so
    /// queries made in this order meet the same nodes one after another, and each can start
    /// from the answer to the one before ([`KdTree::nearest_from`]).
    pub fn tree_order(&self) -> impl ExactSizeIterator<Item = u32> + '_ {
        self.index.iter().copied()
    }

    /// The nearest point to `q` better than `best` (caller index, squared distance), or `best`.
    fn search(&self, q: [f64; 3], mut best: (u32, f64)) -> (u32, f64) {
        let mut stack: [u32; 64] = [0; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if box_dist2(&node.lo, &node.hi, &q) >= best.1 {
                continue;
            }
            if node.end != u32::MAX {
                for i in node.start as usize..node.end as usize {
                    let d = dist2(&self.points[i], &q);
                    if d < best.1 {
                        best = (self.index[i], d);
                    }
                }
                continue;
            }
            let (l, r) = (node.start, node.start + 1);
            let dl = box_dist2(&self.nodes[l as usize].lo, &self.nodes[l as usize].hi, &q);
            let dr = box_dist2(&self.nodes[r as usize].lo, &self.nodes[r as usize].hi, &q);
            // The nearer child is popped first.
            let (near, far) = if dl <= dr { (l, r) } else { (r, l) };
            stack[top] = far;
            stack[top + 1] = near;
            top += 2;
        }
        best
    }

    /// The `k` nearest points to `q` as `(caller index, squared distance)`, nearest first;
    /// equal distances are ordered by caller index, so the answer is exactly the first `k` of
    /// the full list sorted by `(distance, index)`. Fewer when the tree holds fewer points.
    pub fn nearest_k(&self, q: &Point3<f64>, k: usize, out: &mut Vec<(u32, f64)>) {
        out.clear();
        if self.points.is_empty() || k == 0 {
            return;
        }
        let q = [q.x, q.y, q.z];
        // `out` is kept sorted by (distance, index); its last entry bounds the search once full.
        let mut stack: Vec<u32> = vec![0];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            let bound = if out.len() == k { out[k - 1].1 } else { f64::INFINITY };
            if box_dist2(&node.lo, &node.hi, &q) > bound {
                continue;
            }
            if node.end != u32::MAX {
                for i in node.start as usize..node.end as usize {
                    let d = dist2(&self.points[i], &q);
                    let item = (self.index[i], d);
                    let full = out.len() == k;
                    if full && (d, item.0) >= (out[k - 1].1, out[k - 1].0) {
                        continue;
                    }
                    let at = out.partition_point(|&(j, e)| (e, j) < (d, item.0));
                    out.insert(at, item);
                    if out.len() > k {
                        out.pop();
                    }
                }
                continue;
            }
            let (l, r) = (node.start, node.start + 1);
            let dl = box_dist2(&self.nodes[l as usize].lo, &self.nodes[l as usize].hi, &q);
            let dr = box_dist2(&self.nodes[r as usize].lo, &self.nodes[r as usize].hi, &q);
            if dl <= dr {
                stack.push(r);
                stack.push(l);
            } else {
                stack.push(l);
                stack.push(r);
            }
        }
    }

    /// Appends to `out` the caller indices of every point within distance `radius` of `q`
    /// (inclusive), in tree order.
    pub fn within(&self, q: &Point3<f64>, radius: f64, out: &mut Vec<u32>) {
        if self.points.is_empty() {
            return;
        }
        let q = [q.x, q.y, q.z];
        let r2 = radius * radius;
        let mut stack: Vec<u32> = vec![0];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if box_dist2(&node.lo, &node.hi, &q) > r2 {
                continue;
            }
            if node.end != u32::MAX {
                for i in node.start as usize..node.end as usize {
                    if dist2(&self.points[i], &q) <= r2 {
                        out.push(self.index[i]);
                    }
                }
            } else {
                stack.push(node.start + 1);
                stack.push(node.start);
            }
        }
    }
}

/// Fills node `n` with the points `items` (which start at `offset` in the final order).
fn build_node(items: &mut [([f64; 3], u32)], offset: usize, n: usize, leaf_size: usize, nodes: &mut Vec<Node>) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if items.len() <= leaf_size {
        nodes[n] = Node {
            lo,
            hi,
            start: offset as u32,
            end: (offset + items.len()) as u32,
        };
        return;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = items.len() / 2;
    // Ties on the coordinate are broken by the caller index, so the tree does not depend on
    // the selection algorithm's internal order.
    items.select_nth_unstable_by(mid, |a, b| {
        a.0[axis].total_cmp(&b.0[axis]).then(a.1.cmp(&b.1))
    });
    let left = nodes.len();
    nodes.push(Node {
        lo: [0.0; 3],
        hi: [0.0; 3],
        start: 0,
        end: 0,
    });
    nodes.push(Node {
        lo: [0.0; 3],
        hi: [0.0; 3],
        start: 0,
        end: 0,
    });
    nodes[n] = Node {
        lo,
        hi,
        start: left as u32,
        end: u32::MAX,
    };
    let (a, b) = items.split_at_mut(mid);
    build_node(a, offset, left, leaf_size, nodes);
    build_node(b, offset + mid, left + 1, leaf_size, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;

    fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Point3::new(rng.next_f64(), rng.next_f64() * 0.1, rng.next_f64() * 3.0))
            .collect()
    }

    #[test]
    fn nearest_and_radius_match_brute_force() {
        let pts = cloud(2000, 1);
        let tree = KdTree::build(&pts);
        for q in cloud(300, 2) {
            let (_, d) = tree.nearest(&q).unwrap();
            let brute = pts
                .iter()
                .map(|p| (p - q).norm_squared())
                .fold(f64::INFINITY, f64::min);
            assert_eq!(d, brute);
            let mut got = Vec::new();
            tree.within(&q, 0.2, &mut got);
            got.sort_unstable();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| (pts[i as usize] - q).norm_squared() <= 0.04)
                .collect();
            assert_eq!(got, want);
        }
    }

    #[test]
    fn nearest_from_a_hint_finds_the_same_distance_to_the_bit() {
        let mut pts = cloud(2000, 6);
        // Exact duplicates and a query on a point: ties between the hint and others.
        pts.extend_from_within(..40);
        let tree = KdTree::build(&pts);
        let mut queries = cloud(500, 7);
        queries.extend_from_slice(&pts[..20]);
        let order = KdTree::build(&queries);
        assert_eq!(order.tree_order().len(), queries.len());
        let mut seen = vec![false; queries.len()];
        let mut prev: Option<u32> = None;
        let mut rng = Rng::seed_from_u64(8);
        for i in order.tree_order() {
            assert!(!std::mem::replace(&mut seen[i as usize], true), "each query once");
            let q = &queries[i as usize];
            let (_, want) = tree.nearest(q).unwrap();
            // From the previous answer (the warm start), and from an arbitrary point of the tree.
            let far = rng.below(pts.len() as u64) as u32;
            for hint in prev.into_iter().chain([far]) {
                let (j, d) = tree.nearest_from(q, (hint, &pts[hint as usize])).unwrap();
                assert_eq!(d.to_bits(), want.to_bits(), "query {i} from {hint}");
                assert_eq!((pts[j as usize] - q).norm_squared().to_bits(), d.to_bits());
            }
            prev = tree.nearest(q).map(|(j, _)| j);
        }
        assert!(seen.iter().all(|&s| s));
        assert!(KdTree::build(&[]).nearest_from(&Point3::origin(), (0, &Point3::origin())).is_none());
    }

    #[test]
    fn k_nearest_matches_sorted_brute_force() {
        let mut pts = cloud(1500, 4);
        // Exact duplicates exercise the tie rule.
        pts.extend_from_within(..50);
        let tree = KdTree::build(&pts);
        let mut got = Vec::new();
        for q in cloud(200, 5) {
            for k in [1, 7, 20] {
                tree.nearest_k(&q, k, &mut got);
                let mut want: Vec<(u32, f64)> =
                    (0..pts.len() as u32).map(|i| (i, (pts[i as usize] - q).norm_squared())).collect();
                want.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                want.truncate(k);
                assert_eq!(got, want);
            }
        }
        tree.nearest_k(&Point3::origin(), 5000, &mut got);
        assert_eq!(got.len(), pts.len());
    }

    #[test]
    fn duplicates_and_empty() {
        let pts = vec![Point3::new(1.0, 1.0, 1.0); 100];
        let tree = KdTree::build(&pts);
        assert_eq!(tree.nearest(&Point3::origin()).unwrap().1, 3.0);
        assert!(KdTree::build(&[]).nearest(&Point3::origin()).is_none());
    }
}
