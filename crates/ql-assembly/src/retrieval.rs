//! Exact top-K retrieval: for every centroid, the `K` nearest vertices in the retrieval space,
//! nearest first, ties by vertex index.
//!
//! Positions (3-D) use the [`KdTree`]; embeddings (any dimension) are scanned by brute force
//! in blocks of [`BLOCK`] centroids, so each vertex row is read once per block, with distances
//! accumulated in eight independent lanes (which the compiler vectorises). [`top_k_naive`]
//! computes every distance in `f64` and sorts, the reference.

use ql_mesh::kdtree::KdTree;
use ql_mesh::nalgebra::Point3;
use rayon::prelude::*;

/// Centroids per block of the embedding scan.
pub const BLOCK: usize = 8;

/// One retrieved vertex: its index and its (not squared) distance to the centroid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Vertex index.
    pub vertex: u32,
    /// Distance in the retrieval space.
    pub distance: f64,
}

/// Top-K by Euclidean distance of positions.
pub fn top_k_positions(vertices: &[Point3<f64>], centroids: &[Point3<f64>], k: usize) -> Vec<Vec<Neighbour>> {
    let tree = KdTree::build(vertices);
    centroids
        .par_iter()
        .with_min_len(64)
        .map_init(Vec::new, |buf, c| {
            tree.nearest_k(c, k, buf);
            buf.iter().map(|&(vertex, d2)| Neighbour { vertex, distance: d2.sqrt() }).collect()
        })
        .collect()
}

/// Squared distance of two embedding rows, in eight lanes.
#[inline]
fn dist2(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    let mut tail = 0f32;
    for (x, y) in ra.iter().zip(rb) {
        tail += (x - y) * (x - y);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Inserts `(d, v)` into `best` (sorted by distance, at most `k` long). Vertices arrive in
/// increasing index order, so "strictly nearer" keeps ties in index order.
#[inline]
fn offer(best: &mut Vec<(f32, u32)>, k: usize, d: f32, v: u32) {
    if best.len() == k && d >= best[k - 1].0 {
        return;
    }
    let at = best.partition_point(|&(e, _)| e <= d);
    best.insert(at, (d, v));
    best.truncate(k);
}

/// Top-K by Euclidean distance of embeddings (`dim` floats per row, row-major).
///
/// # Preconditions
/// `vertices.len()` and `centroids.len()` are multiples of `dim` (checked by the caller).
pub fn top_k_embeddings(vertices: &[f32], centroids: &[f32], dim: usize, k: usize) -> Vec<Vec<Neighbour>> {
    let n_vertices = vertices.len() / dim;
    let k = k.min(n_vertices);
    let blocks: Vec<&[f32]> = centroids.chunks(dim * BLOCK).collect();
    blocks
        .par_iter()
        .flat_map_iter(|block| {
            let rows: Vec<&[f32]> = block.chunks_exact(dim).collect();
            let mut best: Vec<Vec<(f32, u32)>> = vec![Vec::with_capacity(k + 1); rows.len()];
            if k > 0 {
                for (v, vrow) in vertices.chunks_exact(dim).enumerate() {
                    for (b, crow) in best.iter_mut().zip(&rows) {
                        offer(b, k, dist2(crow, vrow), v as u32);
                    }
                }
            }
            best.into_iter()
                .map(|b| b.into_iter().map(|(d, vertex)| Neighbour { vertex, distance: f64::from(d).sqrt() }).collect())
        })
        .collect()
}

/// The reference: every distance in `f64`, sorted by `(distance, index)`, the first `k` kept.
pub fn top_k_naive(vertices: &[f32], centroids: &[f32], dim: usize, k: usize) -> Vec<Vec<Neighbour>> {
    centroids
        .chunks_exact(dim)
        .map(|c| {
            let mut all: Vec<Neighbour> = vertices
                .chunks_exact(dim)
                .enumerate()
                .map(|(v, row)| {
                    let d2: f64 = c.iter().zip(row).map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2)).sum();
                    Neighbour { vertex: v as u32, distance: d2.sqrt() }
                })
                .collect();
            all.sort_by(|a, b| a.distance.total_cmp(&b.distance).then(a.vertex.cmp(&b.vertex)));
            all.truncate(k);
            all
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ql_mesh::Rng;

    #[test]
    fn blocked_scan_matches_naive() {
        let mut rng = Rng::seed_from_u64(11);
        for dim in [3, 8, 13, 64] {
            let vertices: Vec<f32> = (0..300 * dim).map(|_| rng.next_f64() as f32).collect();
            let centroids: Vec<f32> = (0..37 * dim).map(|_| rng.next_f64() as f32).collect();
            let fast = top_k_embeddings(&vertices, &centroids, dim, 20);
            let naive = top_k_naive(&vertices, &centroids, dim, 20);
            assert_eq!(fast.len(), 37);
            for (f, n) in fast.iter().zip(&naive) {
                let fi: Vec<u32> = f.iter().map(|x| x.vertex).collect();
                let ni: Vec<u32> = n.iter().map(|x| x.vertex).collect();
                assert_eq!(fi, ni, "dim {dim}");
                for (a, b) in f.iter().zip(n) {
                    assert!((a.distance - b.distance).abs() < 1e-5 * (1.0 + b.distance));
                }
            }
        }
    }

    #[test]
    fn positions_match_embeddings_of_positions() {
        let mut rng = Rng::seed_from_u64(12);
        let v: Vec<Point3<f64>> = (0..200).map(|_| Point3::new(rng.next_f64(), rng.next_f64(), rng.next_f64())).collect();
        let c: Vec<Point3<f64>> = (0..20).map(|_| Point3::new(rng.next_f64(), rng.next_f64(), rng.next_f64())).collect();
        let flat = |p: &[Point3<f64>]| p.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect::<Vec<_>>();
        let a = top_k_positions(&v, &c, 10);
        let b = top_k_naive(&flat(&v), &flat(&c), 3, 10);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.iter().map(|n| n.vertex).collect::<Vec<_>>(), y.iter().map(|n| n.vertex).collect::<Vec<_>>());
        }
    }
}
