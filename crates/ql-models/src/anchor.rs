//! Stage I as one model: the point encoder, the optional topology conditioning of the Goldberg
//! experiment, and the hourglass decoder that cross-attends to them.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Device, Int, Tensor};

use crate::encoder::{PointEncoder, PointEncoderConfig};
use crate::fused::linear;
use crate::hourglass::{DecodeState, DecoderContext, Hourglass, HourglassConfig};

/// The largest Goldberg parameter the topology input is scaled by (`T / T_max`).
pub const T_MAX: f64 = 500.0;

/// Extra context tokens the topology conditioning adds.
pub const TOPOLOGY_TOKENS: usize = 4;

/// Configuration of [`AnchorModel`].
#[derive(Config, Debug)]
pub struct AnchorModelConfig {
    /// The point encoder.
    pub encoder: PointEncoderConfig,
    /// The decoder; its `d_context` is the encoder's width.
    pub decoder: HourglassConfig,
    /// Whether a topology scalar `T / T_max` conditions the decoder (the Goldberg experiment).
    #[config(default = false)]
    pub topology: bool,
}

impl AnchorModelConfig {
    /// The paper's scale (see [`PointEncoderConfig::paper`] and [`HourglassConfig::paper`]).
    pub fn paper(vocab_size: usize) -> Self {
        Self::new(PointEncoderConfig::paper(), HourglassConfig::paper(vocab_size))
    }

    /// The tiny preset, which trains on 2 CPU cores.
    pub fn tiny(vocab_size: usize) -> Self {
        Self::new(PointEncoderConfig::tiny(), HourglassConfig::tiny(vocab_size))
    }

    /// Builds the model.
    pub fn init(&self, device: &Device) -> AnchorModel {
        assert_eq!(self.decoder.d_context, self.encoder.width, "the decoder's context width must be the encoder's");
        let w = self.encoder.width;
        AnchorModel {
            encoder: self.encoder.init(device),
            topology: self.topology.then(|| TopologyMlp {
                input: LinearConfig::new(1, w).init(device),
                hidden: LinearConfig::new(w, w).init(device),
                output: LinearConfig::new(w, TOPOLOGY_TOKENS * w).init(device),
            }),
            decoder: self.decoder.init(device),
        }
    }
}

/// The 3-layer MLP that maps `T / T_max` to [`TOPOLOGY_TOKENS`] context tokens.
#[derive(Module, Debug)]
pub struct TopologyMlp {
    input: Linear,
    hidden: Linear,
    output: Linear,
}

impl TopologyMlp {
    /// `t` is `[batch, 1]` holding `T / T_max`; the result is `[batch, 4, width]`.
    pub fn forward(&self, t: Tensor<2>) -> Tensor<3> {
        let b = t.dims()[0];
        let h = gelu(linear(&self.hidden, gelu(linear(&self.input, t))));
        let out = linear(&self.output, h);
        let w = out.dims()[1] / TOPOLOGY_TOKENS;
        out.reshape([b, TOPOLOGY_TOKENS, w])
    }
}

/// Stage I: point cloud (and optional topology) in, anchor-token logits out.
#[derive(Module, Debug)]
pub struct AnchorModel {
    /// The point encoder.
    pub encoder: PointEncoder,
    /// The topology conditioning, if configured.
    pub topology: Option<TopologyMlp>,
    /// The hourglass decoder.
    pub decoder: Hourglass,
}

impl AnchorModel {
    /// The decoder context of `points` (`[batch, n, 6]`), with the topology tokens appended when
    /// the model has them (`topology` is `[batch, 1]` of `T / T_max`).
    ///
    /// # Panics
    /// If the model is topology-conditioned and `topology` is `None`.
    pub fn context(&self, points: Tensor<3>, topology: Option<Tensor<2>>) -> DecoderContext {
        let mut context = self.encoder.forward(points, None);
        if let Some(mlp) = &self.topology {
            let t = topology.expect("a topology-conditioned model needs T / T_max");
            context = Tensor::cat(vec![context, mlp.forward(t)], 1);
        }
        self.decoder.context(&context)
    }

    /// Teacher-forced logits `[batch, tokens, vocab]` of `tokens` (`[batch, tokens]`).
    pub fn forward(&self, points: Tensor<3>, topology: Option<Tensor<2>>, tokens: Tensor<2, Int>) -> Tensor<3> {
        let context = self.context(points, topology);
        self.decoder.forward(tokens, &context)
    }

    /// A decoding state (see [`Hourglass::step`]).
    pub fn start(&self, batch: usize, device: &Device) -> DecodeState {
        self.decoder.start(batch, device)
    }
}
