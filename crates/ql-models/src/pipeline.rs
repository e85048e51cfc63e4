//! Stages I and II together: a trained model folder (`anchors/` and `links/` checkpoints)
//! turned into anchors and their link embeddings for one point cloud, ready for Stage III
//! ([`ql-assembly`](https://docs.rs/ql-assembly)).
//!
//! Everything here works in the model's normalised `[-1, 1]^3` frame; mapping a cloud into it
//! and the mesh back out is the caller's ([`ql_mesh::Normalization`]).

use std::path::Path;
use std::time::Instant;

use burn::tensor::{Device, Int, Tensor, TensorData};
use ql_mesh::{LEVELS, dequantize_point, nalgebra::Point3};
use ql_token::Vocab;

use crate::checkpoint::{CheckpointFiles, CheckpointMeta};
use crate::link::{CENTROID, LinkContext, VERTEX};
use crate::sample::{AnchorContext, cloud_tensor, generate_from};
use crate::{AnchorModel, AnchorModelConfig, Generated, LinkModel, LinkModelConfig, ModelError, SamplerConfig};
use crate::train::{load_anchor_model_from, load_link_model_from};

/// A trained QuadLink model: Stage I and Stage II, loaded from one folder.
#[derive(Debug)]
pub struct QuadLinkModel {
    /// Stage I.
    pub anchors: AnchorModel,
    /// Its configuration.
    pub anchor_config: AnchorModelConfig,
    /// Its checkpoint's metadata (step, loss log).
    pub anchor_meta: CheckpointMeta,
    /// Stage II.
    pub links: LinkModel,
    /// Its configuration.
    pub link_config: LinkModelConfig,
    /// Its checkpoint's metadata.
    pub link_meta: CheckpointMeta,
    /// The anchor vocabulary Stage I was trained with.
    pub vocab: Vocab,
    device: Device,
}

/// What Stages I and II predict for one point cloud.
#[derive(Clone, Debug)]
pub struct Prediction {
    /// Stage I's sequence and decoded (quantised) anchors.
    pub generated: Generated,
    /// The vertices, dequantised to the centres of their cells.
    pub vertices: Vec<Point3<f64>>,
    /// The face centroids, dequantised.
    pub centroids: Vec<Point3<f64>>,
    /// Unit link embeddings of the vertices, `vertices.len() × dim` row-major.
    pub vertex_embeddings: Vec<f32>,
    /// Unit link embeddings of the centroids, `centroids.len() × dim`.
    pub centroid_embeddings: Vec<f32>,
    /// The embedding dimension.
    pub dim: usize,
    /// Wall seconds of Stage I and of Stage II: with [`QuadLinkModel::predict`] each stage's
    /// encoder included, with [`QuadLinkModel::predict_from`] without (it ran once, in
    /// [`QuadLinkModel::prepare`]).
    pub seconds: [f64; 2],
}

impl QuadLinkModel {
    /// Loads `dir/anchors` and `dir/links` onto `device`.
    ///
    /// # Errors
    /// What [`load_anchor_model`](crate::load_anchor_model) and
    /// [`load_link_model`](crate::load_link_model) report (the file, and what is
    /// wrong with it); [`ModelError::Config`] if the two models expect different point clouds.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, ModelError> {
        Self::load_from(CheckpointFiles::Dir(&dir.join("anchors")), CheckpointFiles::Dir(&dir.join("links")), device)
    }

    /// Loads the two checkpoints from their files wherever they are: a model folder's
    /// `anchors/` and `links/`, or their files held in memory (a model compiled into a program).
    ///
    /// # Errors
    /// As [`load`](Self::load).
    pub fn load_from(anchors: CheckpointFiles<'_>, links: CheckpointFiles<'_>, device: &Device) -> Result<Self, ModelError> {
        let (anchors, anchor_config, vocab, anchor_meta) = load_anchor_model_from(anchors, device)?;
        let (links, link_config, link_meta) = load_link_model_from(links, device)?;
        Ok(Self { anchors, anchor_config, anchor_meta, links, link_config, link_meta, vocab, device: device.clone() })
    }

    /// Points per cloud the encoders were configured for.
    pub fn n_points(&self) -> usize {
        self.anchor_config.encoder.n_points
    }

    /// Stage I then Stage II for `points` (`[n, 6]` row-major: normalised position, unit
    /// normal); `topology` is `T / T_max` for a topology-conditioned model:
    /// [`QuadLinkModel::prepare`], then [`QuadLinkModel::predict_from`].
    ///
    /// # Errors
    /// [`ModelError::Example`] for an empty or ragged cloud; what [`generate`](crate::generate)
    /// reports.
    pub fn predict(&self, points: &[f32], topology: Option<f32>, sampler: &SamplerConfig) -> Result<Prediction, ModelError> {
        let cloud = self.prepare(points, topology)?;
        let mut p = self.predict_from(&cloud, sampler)?;
        p.seconds[0] += cloud.seconds[0];
        p.seconds[1] += cloud.seconds[1];
        Ok(p)
    }

    /// Both encoders' work on `points` (as [`QuadLinkModel::predict`] takes them), which
    /// depends on the cloud alone: every draw from it ([`QuadLinkModel::predict_from`]) shares
    /// it, as the candidates of `quadlink generate` do.
    ///
    /// # Errors
    /// [`ModelError::Example`] for an empty or ragged cloud; [`ModelError::Config`] for a
    /// topology this model does not take (see [`AnchorContext::new`]).
    pub fn prepare(&self, points: &[f32], topology: Option<f32>) -> Result<CloudContext, ModelError> {
        let start = Instant::now();
        let anchors = AnchorContext::new(&self.anchors, points, topology, &self.device)?;
        let stage_1 = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let links = self.links.context(cloud_tensor(points, &self.device));
        Ok(CloudContext { anchors, links, seconds: [stage_1, start.elapsed().as_secs_f64()] })
    }

    /// Stage I then Stage II from a cloud this model has [prepared](QuadLinkModel::prepare):
    /// the same prediction as [`QuadLinkModel::predict`] on that cloud. Its `seconds` leave
    /// out the encoders ([`CloudContext::seconds`]).
    ///
    /// # Errors
    /// What [`generate_from`] reports.
    pub fn predict_from(&self, cloud: &CloudContext, sampler: &SamplerConfig) -> Result<Prediction, ModelError> {
        let start = Instant::now();
        let generated = generate_from(&self.anchors, &cloud.anchors, self.vocab, sampler, &self.device)?;
        let stage_1 = start.elapsed().as_secs_f64();
        let start = Instant::now();
        let to_point = |q: &ql_token::QPoint| dequantize_point([u32::from(q.x), u32::from(q.y), u32::from(q.z)], LEVELS);
        let vertices: Vec<Point3<f64>> = generated.anchors.vertices.iter().map(to_point).collect();
        let centroids: Vec<Point3<f64>> = generated.anchors.centroids.iter().map(to_point).collect();
        let (vertex_embeddings, centroid_embeddings) = embed_in(&self.links, &cloud.links, &self.device, &vertices, &centroids);
        let dim = self.links.embed_dim();
        Ok(Prediction { generated, vertices, centroids, vertex_embeddings, centroid_embeddings, dim, seconds: [stage_1, start.elapsed().as_secs_f64()] })
    }

    /// Stage II alone for this model: see [`embed_anchors`].
    pub fn embed(&self, points: &[f32], vertices: &[Point3<f64>], centroids: &[Point3<f64>]) -> (Vec<f32>, Vec<f32>) {
        embed_anchors(&self.links, &self.device, points, vertices, centroids)
    }
}

/// A point cloud encoded by both stages of one [`QuadLinkModel`] ([`QuadLinkModel::prepare`]).
#[derive(Debug)]
pub struct CloudContext {
    anchors: AnchorContext,
    links: LinkContext,
    seconds: [f64; 2],
}

impl CloudContext {
    /// Wall seconds of Stage I's encoder (with the decoder's context) and Stage II's.
    pub fn seconds(&self) -> [f64; 2] {
        self.seconds
    }
}

/// Stage II alone: unit link embeddings (`links.embed_dim()` floats per row) of `vertices` and
/// `centroids` for the shape sampled as `points` (`[n, 6]`, normalised), e.g. a mesh's own
/// anchors for the paper's retrieval ablation. Empty without anchors or points.
pub fn embed_anchors(links: &LinkModel, device: &Device, points: &[f32], vertices: &[Point3<f64>], centroids: &[Point3<f64>]) -> (Vec<f32>, Vec<f32>) {
    if vertices.len() + centroids.len() == 0 || points.len() < 6 {
        return (Vec::new(), Vec::new());
    }
    let context = links.context(cloud_tensor(points, device));
    embed_in(links, &context, device, vertices, centroids)
}

/// [`embed_anchors`] for a cloud already encoded ([`LinkModel::context`]).
fn embed_in(links: &LinkModel, context: &LinkContext, device: &Device, vertices: &[Point3<f64>], centroids: &[Point3<f64>]) -> (Vec<f32>, Vec<f32>) {
    let dim = links.embed_dim();
    let a = vertices.len() + centroids.len();
    if a == 0 {
        return (Vec::new(), Vec::new());
    }
    let positions: Vec<f32> = vertices.iter().chain(centroids).flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
    let kinds: Vec<i64> = std::iter::repeat_n(VERTEX, vertices.len()).chain(std::iter::repeat_n(CENTROID, centroids.len())).collect();
    let e = links.embed(
        context,
        Tensor::<3>::from_data(TensorData::new(positions, [1, a, 3]), device),
        Tensor::<2, Int>::from_data(TensorData::new(kinds, [1, a]), device),
    );
    let mut all = crate::to_vec(e);
    let centroid_part = all.split_off(vertices.len() * dim);
    (all, centroid_part)
}
