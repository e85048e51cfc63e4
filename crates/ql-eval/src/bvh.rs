//! A bounding-volume hierarchy over triangles: exact point-to-surface distance, and the
//! per-node dipoles of the fast winding number ([`crate::winding`]).
//!
//! Built top-down by median split of the triangle centroids on the widest axis (leaves of at
//! most [`LEAF_SIZE`] triangles). The distance query is branch-and-bound on box distances, so
//! it is exact; [`Bvh::distance_naive`] scans every triangle and is its reference.

use ql_mesh::nalgebra::{Point3, Vector3};

/// Largest number of triangles in a leaf.
pub const LEAF_SIZE: usize = 2;

/// One node: its box, its triangle range or children, and its far-field dipole.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Node {
    pub lo: Point3<f64>,
    pub hi: Point3<f64>,
    /// For a leaf, the range `start..end` of `tris`; for an inner node, `start` is the left
    /// child (right = `start + 1`) and `end == u32::MAX`.
    pub start: u32,
    pub end: u32,
    /// Area-weighted centre of the node's triangles.
    pub center: Point3<f64>,
    /// Sum of the triangles' vector areas `½ (b − a) × (c − a)`.
    pub vector_area: Vector3<f64>,
    /// Largest distance from `center` to a corner of the node's triangles.
    pub radius: f64,
}

impl Node {
    pub fn is_leaf(&self) -> bool {
        self.end != u32::MAX
    }
}

/// A BVH over a triangle soup.
#[derive(Clone, Debug)]
pub struct Bvh {
    /// Triangles in tree order.
    pub(crate) tris: Vec<[Point3<f64>; 3]>,
    pub(crate) nodes: Vec<Node>,
}

/// Squared distance from `p` to the triangle `abc` (Ericson, *Real-Time Collision Detection*,
/// 5.1.5: the closest point by Voronoi region of the triangle's features).
pub fn point_triangle_dist2(p: &Point3<f64>, [a, b, c]: &[Point3<f64>; 3]) -> f64 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.norm_squared();
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return bp.norm_squared();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (ap - ab * v).norm_squared();
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return cp.norm_squared();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (ap - ac * w).norm_squared();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (bp - (c - b) * w).norm_squared();
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // A degenerate (zero-area) triangle that reached the face region: fall back to its
        // edges, which then cover it.
        return [(a, b), (b, c), (c, a)]
            .iter()
            .map(|(s, t)| segment_dist2(p, s, t))
            .fold(f64::INFINITY, f64::min);
    }
    let v = vb / denom;
    let w = vc / denom;
    (ap - ab * v - ac * w).norm_squared()
}

/// Squared distance from `p` to the segment `ab`.
pub(crate) fn segment_dist2(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm_squared()
}

fn box_dist2(lo: &Point3<f64>, hi: &Point3<f64>, q: &Point3<f64>) -> f64 {
    let mut d = 0.0;
    for k in 0..3 {
        let t = (lo[k] - q[k]).max(q[k] - hi[k]).max(0.0);
        d += t * t;
    }
    d
}

impl Bvh {
    /// Builds the hierarchy over `tris`. O(T log T).
    pub fn build(tris: Vec<[Point3<f64>; 3]>) -> Self {
        let mut order: Vec<(Point3<f64>, u32)> = tris
            .iter()
            .enumerate()
            .map(|(i, t)| {
                (
                    Point3::from((t[0].coords + t[1].coords + t[2].coords) / 3.0),
                    i as u32,
                )
            })
            .collect();
        let mut nodes = vec![empty_node()];
        if !order.is_empty() {
            build_node(&tris, &mut order, 0, 0, &mut nodes);
        }
        let tris = order.iter().map(|&(_, i)| tris[i as usize]).collect();
        let mut bvh = Self { tris, nodes };
        if !bvh.tris.is_empty() {
            bvh.fill_dipoles(0);
        }
        bvh
    }

    /// Number of triangles.
    pub fn n_triangles(&self) -> usize {
        self.tris.len()
    }

    /// Distance from `q` to the nearest point of the surface (`inf` without triangles).
    pub fn distance(&self, q: &Point3<f64>) -> f64 {
        self.distance2_below(q, f64::INFINITY).sqrt()
    }

    /// Squared distance from `q` to the surface, or `bound` if the surface is not nearer.
    fn distance2_below(&self, q: &Point3<f64>, bound: f64) -> f64 {
        if self.tris.is_empty() {
            return bound;
        }
        let mut best = bound;
        let mut stack: [u32; 96] = [0; 96];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if box_dist2(&node.lo, &node.hi, q) >= best {
                continue;
            }
            if node.is_leaf() {
                for t in &self.tris[node.start as usize..node.end as usize] {
                    best = best.min(point_triangle_dist2(q, t));
                }
                continue;
            }
            let (l, r) = (node.start as usize, node.start as usize + 1);
            let dl = box_dist2(&self.nodes[l].lo, &self.nodes[l].hi, q);
            let dr = box_dist2(&self.nodes[r].lo, &self.nodes[r].hi, q);
            let (near, far) = if dl <= dr { (l, r) } else { (r, l) };
            stack[top] = far as u32;
            stack[top + 1] = near as u32;
            top += 2;
        }
        best
    }

    /// The reference for [`Bvh::distance`]: the minimum over every triangle. O(T).
    pub fn distance_naive(&self, q: &Point3<f64>) -> f64 {
        self.tris
            .iter()
            .map(|t| point_triangle_dist2(q, t))
            .fold(f64::INFINITY, f64::min)
            .sqrt()
    }

    /// Computes the dipole of node `n` and its subtree; returns (area, area-weighted centre
    /// sum, triangle range).
    fn fill_dipoles(&mut self, n: usize) -> (f64, Vector3<f64>, (usize, usize)) {
        let node = self.nodes[n];
        let (area, weighted, vector_area, range) = if node.is_leaf() {
            let mut area = 0.0;
            let mut weighted = Vector3::zeros();
            let mut vector_area = Vector3::zeros();
            for t in &self.tris[node.start as usize..node.end as usize] {
                let va = (t[1] - t[0]).cross(&(t[2] - t[0])) * 0.5;
                let a = va.norm();
                area += a;
                weighted += (t[0].coords + t[1].coords + t[2].coords) * (a / 3.0);
                vector_area += va;
            }
            (
                area,
                weighted,
                vector_area,
                (node.start as usize, node.end as usize),
            )
        } else {
            let (al, wl, rl) = self.fill_dipoles(node.start as usize);
            let (ar, wr, rr) = self.fill_dipoles(node.start as usize + 1);
            let va = self.nodes[node.start as usize].vector_area
                + self.nodes[node.start as usize + 1].vector_area;
            (al + ar, wl + wr, va, (rl.0, rr.1))
        };
        let center = if area > 0.0 {
            Point3::from(weighted / area)
        } else {
            nalgebra_center(&node.lo, &node.hi)
        };
        // The radius is the farthest triangle corner below this node (O(T log T) in total:
        // each level scans every triangle once).
        let radius = self.tris[range.0..range.1]
            .iter()
            .flat_map(|t| t.iter())
            .map(|p| (p - center).norm_squared())
            .fold(0.0, f64::max)
            .sqrt();
        let node = &mut self.nodes[n];
        node.center = center;
        node.vector_area = vector_area;
        node.radius = radius;
        (area, weighted, range)
    }
}

fn nalgebra_center(lo: &Point3<f64>, hi: &Point3<f64>) -> Point3<f64> {
    Point3::from((lo.coords + hi.coords) * 0.5)
}

fn empty_node() -> Node {
    Node {
        lo: Point3::origin(),
        hi: Point3::origin(),
        start: 0,
        end: 0,
        center: Point3::origin(),
        vector_area: Vector3::zeros(),
        radius: 0.0,
    }
}

fn build_node(
    tris: &[[Point3<f64>; 3]],
    items: &mut [(Point3<f64>, u32)],
    offset: usize,
    n: usize,
    nodes: &mut Vec<Node>,
) {
    let mut lo = Point3::from([f64::INFINITY; 3]);
    let mut hi = Point3::from([f64::NEG_INFINITY; 3]);
    let mut clo = lo;
    let mut chi = hi;
    for (c, i) in items.iter() {
        for p in &tris[*i as usize] {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        clo = clo.inf(c);
        chi = chi.sup(c);
    }
    if items.len() <= LEAF_SIZE {
        nodes[n] = Node {
            lo,
            hi,
            start: offset as u32,
            end: (offset + items.len()) as u32,
            ..empty_node()
        };
        return;
    }
    let ext = chi - clo;
    let axis = (0..3)
        .max_by(|&a, &b| ext[a].total_cmp(&ext[b]))
        .unwrap_or(0);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| {
        a.0[axis].total_cmp(&b.0[axis]).then(a.1.cmp(&b.1))
    });
    let left = nodes.len();
    nodes.push(empty_node());
    nodes.push(empty_node());
    nodes[n] = Node {
        lo,
        hi,
        start: left as u32,
        end: u32::MAX,
        ..empty_node()
    };
    let (a, b) = items.split_at_mut(mid);
    build_node(tris, a, offset, left, nodes);
    build_node(tris, b, offset + mid, left + 1, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ql_mesh::Rng;

    #[test]
    fn triangle_distance_regions() {
        let t = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        let check = |p: [f64; 3], want: f64| {
            let d = point_triangle_dist2(&Point3::from(p), &t).sqrt();
            assert!((d - want).abs() < 1e-15, "{p:?}: {d} != {want}");
        };
        check([0.2, 0.2, 3.0], 3.0); // face
        check([-1.0, -1.0, 0.0], 2f64.sqrt()); // vertex a
        check([2.0, 0.0, 0.0], 1.0); // vertex b
        check([0.5, -2.0, 0.0], 2.0); // edge ab
        check([1.0, 1.0, 0.0], 0.5f64.sqrt()); // edge bc
        // A degenerate (collinear) triangle behaves like its longest segment.
        let flat = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
        ];
        assert!((point_triangle_dist2(&Point3::new(1.5, 1.0, 0.0), &flat) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn bvh_distance_matches_naive() {
        let mut rng = Rng::seed_from_u64(7);
        let mut r = || rng.next_f64() * 2.0 - 1.0;
        let tris: Vec<_> = (0..500)
            .map(|_| {
                let c = Point3::new(r(), r(), r());
                [
                    c,
                    c + Vector3::new(r(), r(), r()) * 0.1,
                    c + Vector3::new(r(), r(), r()) * 0.1,
                ]
            })
            .collect();
        let bvh = Bvh::build(tris);
        for _ in 0..500 {
            let q = Point3::new(r() * 1.5, r() * 1.5, r() * 1.5);
            assert_eq!(bvh.distance(&q), bvh.distance_naive(&q));
        }
    }
}
