//! The triplet margin loss with adaptive top-K hard-negative mining (Sec. 3.2 and appendix B.3
//! of the paper), and the separation check the tests use.
//!
//! For every face `i` and every vertex `P` of it, the anchor `A` is the face's centroid.
//! Candidate negatives are vertices of other faces, drawn by farthest-point sampling: one FPS
//! order of the mesh's vertices is computed per mesh, and each face takes the first `C` vertices
//! of that order that are not its own (3,000 at paper scale). With `d(u, v) = ‖f(u) − f(v)‖²`,
//! each candidate's violation is `d(A, P) − d(A, N)`; the `K` largest are kept and
//!
//! ```text
//! L = 1/M Σ_pairs 1/K Σ_{N in top-K} max(0, d(A, P) − d(A, N) + m)
//! ```
//!
//! `K` grows with the epoch, `k(t) = min(k_max, k_min + ⌊α t⌋)` (20 → 50), and the margin follows
//! a cosine warm-up from 0.2 to 0.3 ([`TripletSchedule`]).

use burn::config::Config;
use burn::tensor::{Int, Tensor, TensorData};

/// Which anchors form the pairs and which vertices are their candidate negatives, for one mesh
/// whose anchors are its vertices followed by its face centroids.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkPairs {
    /// Anchor index of each pair's centroid.
    pub centroid: Vec<i64>,
    /// Anchor index of each pair's vertex.
    pub vertex: Vec<i64>,
    /// `candidates` vertex indices per pair, row-major.
    pub negatives: Vec<i64>,
    /// Candidates per pair.
    pub candidates: usize,
}

impl LinkPairs {
    /// Pairs of the faces `faces` (vertex indices; the centroid of face `i` is anchor
    /// `n_vertices + i`), with the first `max_candidates` vertices of `fps_order` that are not
    /// in the face as its negatives (fewer if the mesh is small: every face gets the same count,
    /// `min(max_candidates, n_vertices − largest face)`).
    pub fn new(n_vertices: usize, faces: &[Vec<u32>], fps_order: &[usize], max_candidates: usize) -> Self {
        let largest = faces.iter().map(Vec::len).max().unwrap_or(0);
        let candidates = max_candidates.min(n_vertices.saturating_sub(largest));
        let mut pairs = LinkPairs { centroid: Vec::new(), vertex: Vec::new(), negatives: Vec::new(), candidates };
        for (i, face) in faces.iter().enumerate() {
            let mut row = Vec::with_capacity(candidates);
            for &v in fps_order {
                if row.len() == candidates {
                    break;
                }
                if !face.contains(&(v as u32)) {
                    row.push(v as i64);
                }
            }
            for &v in face {
                pairs.centroid.push((n_vertices + i) as i64);
                pairs.vertex.push(i64::from(v));
                pairs.negatives.extend_from_slice(&row);
            }
        }
        pairs
    }

    /// Number of (centroid, vertex) pairs, M.
    pub fn len(&self) -> usize {
        self.centroid.len()
    }

    /// Whether there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.centroid.is_empty()
    }
}

/// The hard-negative loss of one mesh's embeddings `[anchors, d]`, keeping the `k` hardest of
/// each pair's candidates with margin `margin`.
///
/// # Panics
/// If there are no pairs or no candidates.
pub fn triplet_loss(embeddings: Tensor<2>, pairs: &LinkPairs, k: usize, margin: f64) -> Tensor<1> {
    assert!(!pairs.is_empty() && pairs.candidates > 0, "a triplet loss needs pairs and candidates");
    let device = embeddings.device();
    let (m, c) = (pairs.len(), pairs.candidates);
    let d = embeddings.dims()[1];
    let index = |v: &[i64]| Tensor::<1, Int>::from_data(TensorData::new(v.to_vec(), [v.len()]), &device);
    let a = embeddings.clone().select(0, index(&pairs.centroid));
    let p = embeddings.clone().select(0, index(&pairs.vertex));
    let n = embeddings.select(0, index(&pairs.negatives)).reshape([m, c, d]);
    let d_pos = (a.clone() - p).powf_scalar(2.0).sum_dim(1); // [m, 1]
    let d_neg = (a.unsqueeze_dim::<3>(1) - n).powf_scalar(2.0).sum_dim(2).reshape([m, c]);
    let violation = d_pos - d_neg; // [m, c]
    let k = k.min(c);
    // The ranking needs no gradient; the loss is gathered from the differentiable violations.
    let (_, hardest) = violation.clone().detach().topk_with_indices(k, 1);
    let hard = violation.gather(1, hardest);
    (hard + margin).clamp_min(0.0).mean()
}

/// The schedules of the hard-negative count and the margin.
#[derive(Config, Debug)]
pub struct TripletSchedule {
    /// K at epoch 0.
    #[config(default = 20)]
    pub k_min: usize,
    /// Largest K.
    #[config(default = 50)]
    pub k_max: usize,
    /// K grows by α per epoch.
    #[config(default = 1.0)]
    pub alpha: f64,
    /// Margin at epoch 0.
    #[config(default = 0.2)]
    pub margin_start: f64,
    /// Margin after the warm-up.
    #[config(default = 0.3)]
    pub margin_end: f64,
    /// Epochs of the margin's cosine warm-up.
    #[config(default = 30)]
    pub margin_warmup: usize,
    /// FPS candidates per face.
    #[config(default = 3000)]
    pub candidates: usize,
}

impl TripletSchedule {
    /// `k(t) = min(k_max, k_min + ⌊α t⌋)`.
    pub fn k(&self, epoch: usize) -> usize {
        self.k_max.min(self.k_min + (self.alpha * epoch as f64).floor() as usize)
    }

    /// `m(t) = m₀ + (m₁ − m₀)·(1 − cos(π·min(t / T_w, 1)))/2`.
    pub fn margin(&self, epoch: usize) -> f64 {
        let x = if self.margin_warmup == 0 { 1.0 } else { (epoch as f64 / self.margin_warmup as f64).min(1.0) };
        self.margin_start + (self.margin_end - self.margin_start) * (1.0 - (std::f64::consts::PI * x).cos()) / 2.0
    }
}

/// How well embeddings separate faces: the fraction of (centroid, own vertex) pairs whose
/// distance is below the distance from that centroid to every vertex outside the face (the
/// hardest negative of all, not only the FPS candidates). `embeddings` is row-major
/// `[anchors, d]` with the vertices first.
pub fn separation(embeddings: &[f32], d: usize, n_vertices: usize, faces: &[Vec<u32>]) -> f64 {
    let row = |i: usize| &embeddings[i * d..(i + 1) * d];
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>();
    let (mut ok, mut total) = (0usize, 0usize);
    for (i, face) in faces.iter().enumerate() {
        let c = row(n_vertices + i);
        let hardest = (0..n_vertices)
            .filter(|v| !face.contains(&(*v as u32)))
            .map(|v| dist(c, row(v)))
            .fold(f64::INFINITY, f64::min);
        for &v in face {
            total += 1;
            ok += usize::from(dist(c, row(v as usize)) < hardest);
        }
    }
    if total == 0 { 1.0 } else { ok as f64 / total as f64 }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor, TensorData};

    use super::*;

    fn device() -> Device {
        crate::Backend::enabled()[0].device().expect("an enabled backend")
    }

    /// Two square faces sharing no vertex: vertices 0..4 and 4..8, centroids anchors 8 and 9.
    fn two_faces() -> (Vec<Vec<u32>>, Vec<usize>) {
        (vec![vec![0, 1, 2, 3], vec![4, 5, 6, 7]], (0..8).collect())
    }

    #[test]
    fn pairs_take_fps_vertices_outside_the_face() {
        let (faces, order) = two_faces();
        let pairs = LinkPairs::new(8, &faces, &order, 3);
        assert_eq!(pairs.len(), 8);
        assert_eq!(pairs.candidates, 3);
        assert_eq!(&pairs.negatives[..3], &[4, 5, 6], "face 0 skips its own vertices 0..4");
        assert_eq!(&pairs.negatives[4 * 3..4 * 3 + 3], &[0, 1, 2]);
        assert_eq!(pairs.centroid[0], 8);
        assert_eq!(pairs.centroid[7], 9);
    }

    /// Embeddings where each face's vertices sit on its centroid and the two faces are `gap`
    /// apart along one axis.
    fn embeddings(gap: f32, device: &Device) -> Tensor<2> {
        let mut rows = Vec::new();
        for i in 0..10 {
            let face = if i < 4 || i == 8 { 0.0 } else { gap };
            rows.extend([face, 0.0]);
        }
        Tensor::from_data(TensorData::new(rows, [10, 2]), device)
    }

    #[test]
    fn the_loss_is_the_margin_when_faces_coincide_and_zero_when_they_are_apart() {
        let device = device();
        let (faces, order) = two_faces();
        let pairs = LinkPairs::new(8, &faces, &order, 4);
        // All embeddings equal: every violation is 0, so every hinge is the margin.
        let loss = triplet_loss(embeddings(0.0, &device), &pairs, 2, 0.3).into_scalar::<f32>();
        assert!((loss - 0.3).abs() < 1e-6, "{loss}");
        // Faces 1 apart: d(A, N) = 1 > 0.3 for every negative, so nothing is violated.
        let loss = triplet_loss(embeddings(1.0, &device), &pairs, 2, 0.3).into_scalar::<f32>();
        assert_eq!(loss, 0.0);
        // 0.5 apart, margin 0.3: d(A, N) = 0.25, each hinge 0.3 − 0.25.
        let loss = triplet_loss(embeddings(0.5, &device), &pairs, 2, 0.3).into_scalar::<f32>();
        assert!((loss - 0.05).abs() < 1e-6, "{loss}");
        let emb: Vec<f32> = crate::to_vec(embeddings(0.5, &device));
        assert_eq!(separation(&emb, 2, 8, &faces), 1.0);
        assert_eq!(separation(&crate::to_vec(embeddings(0.0, &device)), 2, 8, &faces), 0.0);
    }

    #[test]
    fn schedules_follow_the_paper() {
        let s = TripletSchedule::new();
        assert_eq!((s.k(0), s.k(10), s.k(30), s.k(1000)), (20, 30, 50, 50));
        assert!((s.margin(0) - 0.2).abs() < 1e-12);
        assert!((s.margin(15) - 0.25).abs() < 1e-12);
        assert!((s.margin(30) - 0.3).abs() < 1e-12 && (s.margin(99) - 0.3).abs() < 1e-12);
    }
}
