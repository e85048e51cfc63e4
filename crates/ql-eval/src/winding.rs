//! The generalised winding number (Jacobson et al. 2013) of a triangle soup, evaluated
//! hierarchically (Barill et al. 2018, "Fast Winding Numbers for Soups and Clouds").
//!
//! `w(q) = Σ Ω_t(q) / 4π` over triangles, with `Ω_t` the signed solid angle of triangle `t`
//! seen from `q` (Van Oosterom–Strackee). It is 1 inside and 0 outside a closed, outward
//! oriented surface, and degrades gracefully (a smooth value in between) on open,
//! non-manifold and self-intersecting soups, which is why inside/outside is `w ≥ ½`.
//!
//! [`WindingNumber::eval`] walks the [`Bvh`]: a node whose centre is farther from `q` than
//! `beta` times its radius is replaced by its first-order (dipole) expansion
//! `(p̃ − q) · N / (4π |p̃ − q|³)`, with `p̃` the area-weighted centre and `N` the summed vector
//! area of its triangles; nearer nodes are opened, and leaves are summed exactly.
//! [`winding_number_naive`] is the O(T) exact sum, the reference.
//!
//! [`WindingNumber::eval_block`] answers a block of nearby points with one traversal: a node
//! is expanded by its dipole for every point when the whole block's bounding box is farther
//! than `beta` radii from its centre (so each point gets a far field at least as accurate as
//! its own traversal would give it), leaves near the block are summed exactly for every point.
//! The per-point work is then a tight loop, and the traversal is shared.

use std::f64::consts::PI;

use ql_mesh::nalgebra::Point3;

use crate::bvh::Bvh;

/// Signed solid angle of triangle `abc` seen from `q`, in `[-2π, 2π]`.
pub fn solid_angle(q: &Point3<f64>, [a, b, c]: &[Point3<f64>; 3]) -> f64 {
    let (a, b, c) = (a - q, b - q, c - q);
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let num = a.dot(&b.cross(&c));
    let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
    2.0 * num.atan2(den)
}

/// The exact generalised winding number: the sum over every triangle. O(T).
pub fn winding_number_naive(tris: &[[Point3<f64>; 3]], q: &Point3<f64>) -> f64 {
    tris.iter().map(|t| solid_angle(q, t)).sum::<f64>() / (4.0 * PI)
}

/// A triangle soup prepared for fast winding-number queries.
#[derive(Clone, Debug)]
pub struct WindingNumber {
    bvh: Bvh,
    /// The BVH nodes reduced to what the query reads (64 bytes each, in node order).
    nodes: Vec<Dipole>,
}

/// A node's far-field data: centre, vector area, squared acceptance radius, children or
/// triangle range (as in [`crate::bvh`]).
#[derive(Clone, Copy, Debug)]
struct Dipole {
    center: [f64; 3],
    vector_area: [f64; 3],
    /// `(beta · radius)²`.
    accept2: f64,
    start: u32,
    end: u32,
}

impl WindingNumber {
    /// Builds the hierarchy. `beta` is the far-field acceptance ratio (Barill et al. use 2;
    /// larger is more accurate and slower).
    pub fn new(tris: Vec<[Point3<f64>; 3]>, beta: f64) -> Self {
        let bvh = Bvh::build(tris);
        let nodes = bvh
            .nodes
            .iter()
            .map(|n| Dipole {
                center: [n.center.x, n.center.y, n.center.z],
                vector_area: [n.vector_area.x, n.vector_area.y, n.vector_area.z],
                accept2: (beta * n.radius).powi(2),
                start: n.start,
                end: n.end,
            })
            .collect();
        Self { bvh, nodes }
    }

    /// The triangles, in tree order.
    pub fn triangles(&self) -> &[[Point3<f64>; 3]] {
        &self.bvh.tris
    }

    /// The approximate winding numbers of `points` (a spatially compact block) into `out`.
    pub fn eval_block(&self, points: &[Point3<f64>], out: &mut [f64]) {
        out.iter_mut().for_each(|w| *w = 0.0);
        let tris = &self.bvh.tris;
        if tris.is_empty() || points.is_empty() {
            return;
        }
        let lo = points.iter().fold(points[0], |a, p| a.inf(p));
        let hi = points.iter().fold(points[0], |a, p| a.sup(p));
        let mut stack: Vec<u32> = vec![0];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            let c = &node.center;
            let mut d2 = 0.0;
            for k in 0..3 {
                let t = (lo[k] - c[k]).max(c[k] - hi[k]).max(0.0);
                d2 += t * t;
            }
            if d2 > node.accept2 {
                let nv = &node.vector_area;
                for (p, w) in points.iter().zip(out.iter_mut()) {
                    let d = [c[0] - p.x, c[1] - p.y, c[2] - p.z];
                    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    *w += (d[0] * nv[0] + d[1] * nv[1] + d[2] * nv[2]) / (r2 * r2.sqrt());
                }
            } else if node.end != u32::MAX {
                for t in &tris[node.start as usize..node.end as usize] {
                    for (p, w) in points.iter().zip(out.iter_mut()) {
                        *w += solid_angle(p, t);
                    }
                }
            } else {
                stack.push(node.start + 1);
                stack.push(node.start);
            }
        }
        out.iter_mut().for_each(|w| *w /= 4.0 * PI);
    }

    /// The approximate winding number at `q`.
    pub fn eval(&self, q: &Point3<f64>) -> f64 {
        let tris = &self.bvh.tris;
        if tris.is_empty() {
            return 0.0;
        }
        let mut sum = 0.0;
        let mut stack: [u32; 96] = [0; 96];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            let d = [
                node.center[0] - q.x,
                node.center[1] - q.y,
                node.center[2] - q.z,
            ];
            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            if r2 > node.accept2 {
                let n = &node.vector_area;
                sum += (d[0] * n[0] + d[1] * n[1] + d[2] * n[2]) / (r2 * r2.sqrt());
                continue;
            }
            if node.end != u32::MAX {
                for t in &tris[node.start as usize..node.end as usize] {
                    sum += solid_angle(q, t);
                }
            } else {
                stack[top] = node.start;
                stack[top + 1] = node.start + 1;
                top += 2;
            }
        }
        // Both kinds of term are solid angles: a far patch of vector area N at offset d
        // subtends N · d / |d|³.
        sum / (4.0 * PI)
    }
}
