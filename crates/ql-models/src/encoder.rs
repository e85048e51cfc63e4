//! The point-cloud encoder, in Michelangelo's form (Zhao et al. 2023; appendix B.2 of the
//! paper).
//!
//! 1. Each input point is `[x, y, z, nx, ny, nz]`. The position becomes Fourier features
//!    (8 frequencies with the raw coordinates, [`fourier_features`]); the normal is appended.
//! 2. A linear layer projects them to the encoder width.
//! 3. One cross-attention from the queries to all projected points. The queries are learnable
//!    latent tokens ([`QueryMode::Learned`], the canonical setting Stage I uses) or the
//!    projected points at given (farthest-point-sampled) indices ([`QueryMode::Sampled`], the
//!    "adaptive" setting, where the number of output tokens follows the input).
//! 4. Self-attention blocks over the latents (pre-norm, GELU feed-forward, no positions: the
//!    latents are a set).
//!
//! Output: `[batch, latents, width]`, the context the decoders cross-attend to.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, LayerNorm, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

use crate::fused::{layer_norm, linear};
use crate::layers::{Attention, AttentionConfig, Block, BlockConfig, FeedForward, fourier_features, fourier_width, norm};

/// Where the encoder's queries come from.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum QueryMode {
    /// `n_latents` learnable tokens.
    Learned,
    /// The input points at indices the caller gives (farthest-point sampled).
    Sampled,
}

/// Configuration of [`PointEncoder`].
#[derive(Config, Debug)]
pub struct PointEncoderConfig {
    /// Number of Fourier frequencies of the positions.
    #[config(default = 8)]
    pub n_freqs: usize,
    /// Width of the latents.
    pub width: usize,
    /// Number of learnable latent queries ([`QueryMode::Learned`]).
    pub n_latents: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forwards.
    pub d_ff: usize,
    /// Self-attention blocks after the cross-attention.
    pub n_layers: usize,
    /// Points the encoder is trained with (a data setting kept with the model).
    pub n_points: usize,
    /// Where the queries come from.
    #[config(default = "QueryMode::Learned")]
    pub queries: QueryMode,
}

impl PointEncoderConfig {
    /// The paper's scale: 49,152 points to 4,096 latents of width 768 (Michelangelo's encoder
    /// has 8 self-attention layers of 12 heads).
    pub fn paper() -> Self {
        Self::new(768, 4096, 12, 3072, 8, 49_152)
    }

    /// The tiny preset: 2,048 points to 256 latents of width 256, two self-attention layers.
    pub fn tiny() -> Self {
        Self::new(256, 256, 4, 1024, 2, 2048)
    }

    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> PointEncoder {
        let block = BlockConfig::new(self.width, self.n_heads, self.d_ff);
        PointEncoder {
            input: LinearConfig::new(fourier_width(self.n_freqs) + 3, self.width).init(device),
            latents: (self.queries == QueryMode::Learned)
                .then(|| Initializer::Normal { mean: 0.0, std: 0.02 }.init([self.n_latents, self.width], device)),
            norm_query: norm(self.width, device),
            norm_points: norm(self.width, device),
            cross_attention: AttentionConfig::new(self.width, self.width, self.n_heads).init(device),
            norm_ff: norm(self.width, device),
            feed_forward: FeedForward::new(self.width, self.d_ff, device),
            blocks: (0..self.n_layers).map(|_| block.init(device)).collect(),
            norm_out: norm(self.width, device),
            n_freqs: self.n_freqs,
        }
    }
}

/// The point-cloud encoder (see the module docs).
#[derive(Module, Debug)]
pub struct PointEncoder {
    input: Linear,
    latents: Option<Param<Tensor<2>>>,
    norm_query: LayerNorm,
    norm_points: LayerNorm,
    cross_attention: Attention,
    norm_ff: LayerNorm,
    feed_forward: FeedForward,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    n_freqs: usize,
}

impl PointEncoder {
    /// Projected per-point features of `points` (`[batch, n, 6]`: position, then normal).
    fn embed(&self, points: Tensor<3>) -> Tensor<3> {
        let xyz = points.clone().narrow(2, 0, 3);
        let normals = points.narrow(2, 3, 3);
        let features = Tensor::cat(vec![fourier_features(xyz, self.n_freqs), normals], 2);
        linear(&self.input, features)
    }

    /// Encodes `points` (`[batch, n, 6]`) into latents `[batch, latents, width]`.
    ///
    /// `query_index` (`[batch, m]`) picks the query points in [`QueryMode::Sampled`]; it is
    /// ignored with learned queries.
    ///
    /// # Panics
    /// If the encoder has sampled queries and `query_index` is `None`.
    pub fn forward(&self, points: Tensor<3>, query_index: Option<Tensor<2, Int>>) -> Tensor<3> {
        let embedded = self.embed(points);
        let [b, _, w] = embedded.dims();
        let queries = match &self.latents {
            Some(latents) => latents.val().unsqueeze_dim::<3>(0).expand([b as i64, -1, -1]),
            None => {
                let index = query_index.expect("an encoder with sampled queries needs query indices");
                let m = index.dims()[1];
                let index = index.reshape([b, m, 1]).expand([b as i64, m as i64, w as i64]);
                embedded.clone().gather(1, index)
            }
        };
        let context = self.cross_attention.context(layer_norm(&self.norm_points, embedded));
        let mut x = queries.clone() + self.cross_attention.forward_cross(layer_norm(&self.norm_query, queries), &context);
        x = x.clone() + self.feed_forward.forward(layer_norm(&self.norm_ff, x));
        for block in &self.blocks {
            x = block.forward(x, None, None, false);
        }
        layer_norm(&self.norm_out, x)
    }
}
