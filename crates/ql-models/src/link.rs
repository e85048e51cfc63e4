//! Stage II's link encoder (the paper's "adaptive" encoder, Sec. 3.2 and appendix B.2): one
//! embedding per anchor, so that a face's vertices lie near its centroid in embedding space.
//!
//! 1. Every anchor (each vertex and each face centroid) is a query: Fourier features of its
//!    position (8 frequencies with the raw coordinates), a linear projection, plus a learned
//!    embedding of its kind (vertex or centroid). The number of queries follows the mesh.
//! 2. Blocks of self-attention among the anchors (no mask, no positions: a set) and residual
//!    cross-attention to the point-cloud latents of the link model's own [`PointEncoder`].
//! 3. A final norm and a linear projection to `d_embed` dimensions, then L2 normalisation, so
//!    squared distances lie in `[0, 4]` and the triplet margins 0.2–0.3 have a fixed scale.
//!
//! `d_embed` is 64 in the tiny preset and 128 at paper scale (the paper does not state it; 64
//! is what [`ql_assembly`'s](https://docs.rs/ql-assembly) benchmarks retrieve with).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig, Initializer, LayerNorm, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

use crate::encoder::{PointEncoder, PointEncoderConfig};
use crate::fused::{layer_norm, linear};
use crate::layers::{Block, BlockConfig, fourier_features, fourier_width, norm};

/// Kind ids of [`LinkModel::forward`]'s `kinds` input.
pub const VERTEX: i64 = 0;
/// See [`VERTEX`].
pub const CENTROID: i64 = 1;

/// Standard deviation of the kind embedding's initial weights (burn's default is 1).
///
/// The kind embedding is the same for every vertex (and for every centroid), so at burn's
/// default it is a large component common to all anchors, beside a position projection of
/// standard deviation about 0.4: the initial unit embeddings were nearly collapsed (squared
/// distance 0.02–0.18 between a mesh's vertices, where 2 is that of random directions). From
/// there the triplet loss collapsed them entirely (loss equal to the margin, where the
/// gradient vanishes) and escaped after a run-dependent wait: the four-mesh overfitting test
/// separated at step 200–600 depending on the seed, and on one machine not within 800. At 0.02
/// (GPT-2's embedding scale) the same seeds separate at step 60–140 (issue 8's note has the
/// runs). This sets only the initialisation; trained weights load as they are. It is the
/// default of [`LinkModelConfig::kind_init_std`]; 1 gives burn's default, as the shipped
/// `models/nano` Stage II was trained.
pub const KIND_INIT_STD: f64 = 0.02;

/// Configuration of [`LinkModel`].
#[derive(Config, Debug)]
pub struct LinkModelConfig {
    /// The point encoder (its width is the anchors' context width).
    pub encoder: PointEncoderConfig,
    /// Width of the anchor stream.
    pub width: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forwards.
    pub d_ff: usize,
    /// Anchor blocks.
    pub n_layers: usize,
    /// Embedding dimension D.
    pub d_embed: usize,
    /// Fourier frequencies of the anchor positions.
    #[config(default = 8)]
    pub n_freqs: usize,
    /// Standard deviation of the kind embedding's initial weights, [`KIND_INIT_STD`] when
    /// `None`. Only [`init`](Self::init) reads it. An `Option` so that configurations written
    /// before it existed (as `models/nano`'s) still load: burn's `Config` gives a missing field
    /// its default in `new` but not when it reads a file, where only an `Option` may be absent.
    pub kind_init_std: Option<f64>,
}

impl LinkModelConfig {
    /// Paper scale: the paper-size encoder, 8 anchor blocks of width 768, D = 128.
    pub fn paper() -> Self {
        Self::new(PointEncoderConfig::paper(), 768, 12, 3072, 8, 128)
    }

    /// The tiny preset: the tiny encoder, 4 anchor blocks of width 256, D = 64.
    pub fn tiny() -> Self {
        Self::new(PointEncoderConfig::tiny(), 256, 4, 1024, 4, 64)
    }

    /// Builds the model.
    pub fn init(&self, device: &Device) -> LinkModel {
        let block = BlockConfig::new(self.width, self.n_heads, self.d_ff).with_d_context(Some(self.encoder.width));
        LinkModel {
            encoder: self.encoder.init(device),
            input: LinearConfig::new(fourier_width(self.n_freqs), self.width).init(device),
            kind: EmbeddingConfig::new(2, self.width).with_initializer(Initializer::Normal { mean: 0.0, std: self.kind_init_std.unwrap_or(KIND_INIT_STD) }).init(device),
            blocks: (0..self.n_layers).map(|_| block.init(device)).collect(),
            norm: norm(self.width, device),
            output: LinearConfig::new(self.width, self.d_embed).init(device),
            n_freqs: self.n_freqs,
        }
    }
}

/// The link encoder (see the module docs).
#[derive(Module, Debug)]
pub struct LinkModel {
    /// The point encoder of the link model.
    pub encoder: PointEncoder,
    input: Linear,
    kind: Embedding,
    blocks: Vec<Block>,
    norm: LayerNorm,
    output: Linear,
    n_freqs: usize,
}

impl LinkModel {
    /// The embedding dimension D.
    pub fn embed_dim(&self) -> usize {
        self.output.weight.dims()[1]
    }

    /// Unit embeddings `[batch, anchors, d_embed]` of anchors at `positions` (`[batch, anchors,
    /// 3]`) of the given `kinds` ([`VERTEX`] or [`CENTROID`], `[batch, anchors]`), for the
    /// shape sampled as `points` (`[batch, n, 6]`): [`LinkModel::context`], then
    /// [`LinkModel::embed`].
    pub fn forward(&self, points: Tensor<3>, positions: Tensor<3>, kinds: Tensor<2, Int>) -> Tensor<3> {
        self.embed(&self.context(points), positions, kinds)
    }

    /// What the anchor blocks cross-attend to for the shape sampled as `points` (`[batch, n,
    /// 6]`): the encoder's latents, projected to each block's keys and values. It depends on
    /// the cloud alone, so every anchor set drawn for one cloud can share it.
    pub fn context(&self, points: Tensor<3>) -> LinkContext {
        let latents = self.encoder.forward(points, None);
        LinkContext { blocks: self.blocks.iter().map(|b| b.context(&latents)).collect() }
    }

    /// [`LinkModel::forward`] for a cloud already encoded by [`LinkModel::context`].
    ///
    /// # Panics
    /// If `context` is another model's (a different number of blocks).
    pub fn embed(&self, context: &LinkContext, positions: Tensor<3>, kinds: Tensor<2, Int>) -> Tensor<3> {
        assert_eq!(context.blocks.len(), self.blocks.len(), "a link context of another model");
        let mut x = linear(&self.input, fourier_features(positions, self.n_freqs)) + self.kind.forward(kinds);
        for (block, context) in self.blocks.iter().zip(&context.blocks) {
            x = block.forward(x, context.as_ref(), None, false);
        }
        let e = self.output.forward(layer_norm(&self.norm, x));
        let norm = e.clone().powf_scalar(2.0).sum_dim(2).sqrt().clamp_min(1e-12);
        e / norm
    }
}

/// A point cloud encoded for [`LinkModel::embed`]: each anchor block's keys and values of the
/// encoder's latents.
#[derive(Clone, Debug)]
pub struct LinkContext {
    blocks: Vec<Option<(Tensor<4>, Tensor<4>)>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kind_weight_std(config: &LinkModelConfig, device: &Device) -> f64 {
        let model = crate::init_seeded(device, 7, || config.init(device));
        let w = crate::to_vec(model.kind.weight.val());
        let mean = w.iter().map(|&x| f64::from(x)).sum::<f64>() / w.len() as f64;
        (w.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / w.len() as f64).sqrt()
    }

    #[test]
    fn the_kind_embedding_starts_at_its_configured_scale_and_older_configs_load_with_the_default() {
        let device = crate::Backend::enabled()[0].device().expect("an enabled backend");
        let config = crate::Preset::Nano.links();
        assert_eq!(config.kind_init_std, None);
        // 2 × 128 draws: the sample standard deviation is within 20% of the configured one.
        for (std, expected) in [(None, KIND_INIT_STD), (Some(1.0), 1.0)] {
            let got = kind_weight_std(&config.clone().with_kind_init_std(std), &device);
            assert!((got / expected - 1.0).abs() < 0.2, "configured {std:?}, drawn {got}");
        }
        // A configuration written before the field existed (as models/nano's) loads with it.
        let mut json = serde_json::to_value(&config).expect("serialises");
        assert!(json.as_object_mut().expect("an object").remove("kind_init_std").is_some());
        let old = LinkModelConfig::load_binary(json.to_string().as_bytes()).expect("loads");
        assert_eq!(old.kind_init_std, None);
        assert_eq!(old.width, config.width);
    }
}
