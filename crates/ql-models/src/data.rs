//! Training examples built from meshes, and the model's framing of ql-token sequences.
//!
//! A mesh is expected normalised to `[-1, 1]^3` ([`ql_mesh::normalize`]).
//! - [`AnchorExample`]: a seeded surface sample (positions and normals) and the mesh's anchor
//!   tokens framed for the hourglass ([`frame`]).
//! - [`LinkExample`]: the same sample, the mesh's vertices and face centroids as anchors, and
//!   the (centroid, vertex) pairs with FPS negatives of the triplet loss.

use ql_mesh::{PolyMesh, SampleConfig, farthest_point_sampling, sample_surface};
use ql_token::{Vocab, encode};

use crate::ModelError;
use crate::triplet::LinkPairs;

/// The model sequence of codec ids: `<bos>`, the ids with each `<sep>` followed by two `<pad>`s
/// (so `<sep>` fills a whole group of 3; see [`hourglass`](crate::hourglass)), `<eos>`.
pub fn frame(ids: &[u32], vocab: Vocab) -> Vec<u32> {
    let mut out = Vec::with_capacity(ids.len() + 4);
    out.push(vocab.bos());
    for &id in ids {
        out.push(id);
        if Some(id) == vocab.sep() {
            out.extend([vocab.pad(), vocab.pad()]);
        }
    }
    out.push(vocab.eos());
    out
}

/// The codec ids of a model sequence: [`frame`] undone (`<bos>`, `<eos>` and `<pad>` dropped).
pub fn unframe(tokens: &[u32], vocab: Vocab) -> Vec<u32> {
    tokens.iter().copied().filter(|&t| t != vocab.bos() && t != vocab.eos() && t != vocab.pad()).collect()
}

/// The seed of view `k` of a mesh whose first view was drawn with `seed` (view 0 is `seed`
/// itself).
pub fn view_seed(seed: u64, k: usize) -> u64 {
    if k == 0 { seed } else { seed ^ (k as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93).rotate_left(17) }
}

/// A seeded surface sample as row-major `[n, 6]` floats: position, then unit normal.
///
/// # Errors
/// [`ModelError::Example`] if the mesh cannot be sampled (no faces or no area).
pub fn point_cloud(name: &str, mesh: &PolyMesh, n_points: usize, seed: u64) -> Result<Vec<f32>, ModelError> {
    let samples = sample_surface(mesh, &SampleConfig { n_points, seed })
        .map_err(|e| ModelError::Example { name: name.to_owned(), message: e.to_string() })?;
    let mut out = Vec::with_capacity(6 * n_points);
    for (p, n) in samples.points.iter().zip(&samples.normals) {
        out.extend([p.x, p.y, p.z, n.x, n.y, n.z].map(|v| v as f32));
    }
    Ok(out)
}

/// One Stage I training example.
#[derive(Clone, Debug, PartialEq)]
pub struct AnchorExample {
    /// Where it came from (for error messages and logs).
    pub name: String,
    /// `[n_points, 6]` row-major.
    pub points: Vec<f32>,
    /// Further point clouds of the same surface, each like `points` (drawn with other seeds):
    /// epoch `e` of training reads view `e mod (1 + extra_views.len())`, `points` being view 0
    /// ([`view`](Self::view)). Empty: every epoch sees the same cloud.
    pub extra_views: Vec<Vec<f32>>,
    /// The framed model sequence ([`frame`]).
    pub tokens: Vec<u32>,
    /// `T / T_max` for topology conditioning, if any.
    pub topology: Option<f32>,
}

impl AnchorExample {
    /// Builds the example of a normalised mesh.
    ///
    /// # Errors
    /// [`ModelError::Example`] for a mesh outside `[-1, 1]^3` or without area;
    /// [`ModelError::TooLong`] if its sequence exceeds `max_tokens`.
    pub fn from_mesh(name: &str, mesh: &PolyMesh, vocab: Vocab, n_points: usize, seed: u64, max_tokens: usize) -> Result<Self, ModelError> {
        let encoded = encode(mesh, vocab).map_err(|e| ModelError::Example { name: name.to_owned(), message: e.to_string() })?;
        let tokens = frame(&encoded.ids, vocab);
        if tokens.len() > max_tokens {
            return Err(ModelError::TooLong { name: name.to_owned(), tokens: tokens.len(), max: max_tokens });
        }
        Ok(Self { name: name.to_owned(), points: point_cloud(name, mesh, n_points, seed)?, extra_views: Vec::new(), tokens, topology: None })
    }

    /// [`from_mesh`](Self::from_mesh) with `views` point clouds in all (at least one): view 0
    /// drawn with `seed`, view `k` with [`view_seed`]`(seed, k)`.
    ///
    /// # Errors
    /// As [`from_mesh`](Self::from_mesh).
    pub fn from_mesh_views(name: &str, mesh: &PolyMesh, vocab: Vocab, n_points: usize, seed: u64, max_tokens: usize, views: usize) -> Result<Self, ModelError> {
        let mut e = Self::from_mesh(name, mesh, vocab, n_points, seed, max_tokens)?;
        e.extra_views = (1..views).map(|k| point_cloud(name, mesh, n_points, view_seed(seed, k))).collect::<Result<_, _>>()?;
        Ok(e)
    }

    /// Number of points.
    pub fn n_points(&self) -> usize {
        self.points.len() / 6
    }

    /// The point cloud training reads at `epoch` (see [`extra_views`](Self::extra_views)).
    pub fn view(&self, epoch: usize) -> &[f32] {
        match epoch % (1 + self.extra_views.len()) {
            0 => &self.points,
            k => &self.extra_views[k - 1],
        }
    }
}

/// One Stage II training example.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkExample {
    /// Where it came from.
    pub name: String,
    /// `[n_points, 6]` row-major.
    pub points: Vec<f32>,
    /// Anchor positions `[anchors, 3]` row-major: the vertices, then the face centroids.
    pub anchors: Vec<f32>,
    /// Number of vertices among the anchors.
    pub n_vertices: usize,
    /// Each face's vertex indices.
    pub faces: Vec<Vec<u32>>,
    /// The triplet loss's pairs and negatives.
    pub pairs: LinkPairs,
}

impl LinkExample {
    /// Builds the example of a normalised mesh, with up to `candidates` FPS negatives per face.
    ///
    /// # Errors
    /// [`ModelError::Example`] for a mesh without area or with fewer vertices than needed for
    /// one negative per face.
    pub fn from_mesh(name: &str, mesh: &PolyMesh, n_points: usize, seed: u64, candidates: usize) -> Result<Self, ModelError> {
        let err = |message: String| ModelError::Example { name: name.to_owned(), message };
        let points = point_cloud(name, mesh, n_points, seed)?;
        let positions = mesh.positions();
        let faces: Vec<Vec<u32>> = mesh.faces().map(<[u32]>::to_vec).collect();
        let mut anchors = Vec::with_capacity(3 * (positions.len() + faces.len()));
        for p in positions {
            anchors.extend([p.x, p.y, p.z].map(|v| v as f32));
        }
        for face in &faces {
            let n = face.len() as f64;
            let c = face.iter().fold([0.0f64; 3], |acc, &v| {
                let p = positions[v as usize];
                [acc[0] + p.x / n, acc[1] + p.y / n, acc[2] + p.z / n]
            });
            anchors.extend(c.map(|v| v as f32));
        }
        let largest = faces.iter().map(Vec::len).max().unwrap_or(0);
        // Only the first `candidates + largest` vertices of the order can ever be used.
        let order = farthest_point_sampling(positions, positions.len().min(candidates + largest), 0).map_err(|e| err(e.to_string()))?;
        let pairs = LinkPairs::new(positions.len(), &faces, &order, candidates);
        if pairs.is_empty() || pairs.candidates == 0 {
            return Err(err(format!("{} vertices and {} faces leave no negative vertex for a face", positions.len(), faces.len())));
        }
        Ok(Self { name: name.to_owned(), points, anchors, n_vertices: positions.len(), faces, pairs })
    }

    /// Kind ids of the anchors ([`VERTEX`](crate::link::VERTEX) then [`CENTROID`](crate::link::CENTROID)).
    pub fn kinds(&self) -> Vec<i64> {
        let n = self.anchors.len() / 3;
        (0..n).map(|i| if i < self.n_vertices { crate::link::VERTEX } else { crate::link::CENTROID }).collect()
    }
}

/// A padded batch of anchor examples: inputs are the sequences without their last token,
/// targets without their first; weights are 0 on padding and on the `<pad>`s after `<sep>`.
#[derive(Clone, Debug, PartialEq)]
pub struct TokenBatch {
    /// Rows.
    pub batch: usize,
    /// Columns (the longest sequence minus one).
    pub len: usize,
    /// `[batch, len]` input ids.
    pub inputs: Vec<i64>,
    /// `[batch, len]` target ids.
    pub targets: Vec<i64>,
    /// `[batch, len]` loss weights (1 or 0).
    pub weights: Vec<f32>,
    /// `[batch, n_points, 6]` points.
    pub points: Vec<f32>,
    /// Points per example.
    pub n_points: usize,
    /// `[batch]` topology inputs (0 where an example has none).
    pub topology: Vec<f32>,
}

impl TokenBatch {
    /// Pads `examples` (all with the same number of points) with `vocab`'s `<pad>`.
    ///
    /// # Panics
    /// If `examples` is empty or their point counts differ.
    pub fn new(examples: &[&AnchorExample], vocab: Vocab) -> Self {
        Self::at_epoch(examples, vocab, 0)
    }

    /// [`new`](Self::new) with each example's point cloud for `epoch`
    /// ([`AnchorExample::view`]).
    ///
    /// # Panics
    /// As [`new`](Self::new).
    pub fn at_epoch(examples: &[&AnchorExample], vocab: Vocab, epoch: usize) -> Self {
        assert!(!examples.is_empty(), "an empty batch");
        let n_points = examples[0].n_points();
        assert!(examples.iter().all(|e| e.n_points() == n_points), "every example of a batch needs the same number of points");
        let len = examples.iter().map(|e| e.tokens.len()).max().unwrap_or(1) - 1;
        let pad = i64::from(vocab.pad());
        let mut batch = TokenBatch {
            batch: examples.len(),
            len,
            inputs: vec![pad; examples.len() * len],
            targets: vec![pad; examples.len() * len],
            weights: vec![0.0; examples.len() * len],
            points: Vec::with_capacity(examples.len() * n_points * 6),
            n_points,
            topology: Vec::with_capacity(examples.len()),
        };
        for (r, e) in examples.iter().enumerate() {
            for (i, w) in e.tokens.windows(2).enumerate() {
                batch.inputs[r * len + i] = i64::from(w[0]);
                batch.targets[r * len + i] = i64::from(w[1]);
                batch.weights[r * len + i] = if w[1] == vocab.pad() { 0.0 } else { 1.0 };
            }
            batch.points.extend_from_slice(e.view(epoch));
            batch.topology.push(e.topology.unwrap_or(0.0));
        }
        batch
    }

    /// Target tokens that count in the loss.
    pub fn n_targets(&self) -> usize {
        self.weights.iter().filter(|&&w| w > 0.0).count()
    }
}
