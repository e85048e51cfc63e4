//! The transformer parts every model here shares: multi-head attention with rotary positions and
//! a per-layer key/value cache, the GELU feed-forward, the pre-norm block with an optional
//! residual cross-attention, and Fourier features of 3-D positions.
//!
//! Shapes: activations are `[batch, tokens, width]`; inside attention, `[batch, heads, tokens,
//! head_dim]`.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

use crate::fused::{gelu, layer_norm, linear, rotate, sdpa};

/// The value that masked attention scores take before the softmax (finite, so a fully masked
/// row gives a uniform distribution instead of NaN).
pub(crate) const MASKED: f32 = -1.0e9;

/// The ε of every layer normalisation here (burn's default), shared by [`norm`], the fused
/// kernel ([`layer_norm`]) and the host decoder.
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// A layer normalisation of width `d` with ε = [`LAYER_NORM_EPS`]; apply it with [`layer_norm`].
pub fn norm(d: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(d).with_epsilon(LAYER_NORM_EPS).init(device)
}

/// Rotary position tables for a run of positions: `cos` and `sin` of shape
/// `[1, 1, positions, head_dim]`, each frequency written twice (the rotate-half layout).
///
/// Pair `i` of a head (components `i` and `i + head_dim/2`) turns by `position · θ^(−2i/head_dim)`.
#[derive(Clone, Debug)]
pub struct Rope {
    cos: Tensor<4>,
    sin: Tensor<4>,
}

impl Rope {
    /// Tables for `positions` (absolute positions at one hourglass level).
    pub fn new(theta: f64, head_dim: usize, positions: std::ops::Range<usize>, device: &Device) -> Self {
        let n = positions.len();
        let (cos, sin) = Self::tables(theta, head_dim, positions);
        let shape = [1, 1, n, head_dim];
        Self {
            cos: Tensor::from_data(TensorData::new(cos, shape), device),
            sin: Tensor::from_data(TensorData::new(sin, shape), device),
        }
    }

    /// The raw `cos` and `sin` tables, `[positions, head_dim]` row-major (shared with the host
    /// decoder, so both rotate by the same numbers).
    pub fn tables(theta: f64, head_dim: usize, positions: std::ops::Range<usize>) -> (Vec<f32>, Vec<f32>) {
        assert!(head_dim % 2 == 0, "rotary positions need an even head width");
        let half = head_dim / 2;
        let mut cos = Vec::with_capacity(positions.len() * head_dim);
        let mut sin = Vec::with_capacity(positions.len() * head_dim);
        for p in positions {
            for _ in 0..2 {
                for i in 0..half {
                    let freq = theta.powf(-2.0 * i as f64 / head_dim as f64);
                    let angle = p as f64 * freq;
                    cos.push(angle.cos() as f32);
                    sin.push(angle.sin() as f32);
                }
            }
        }
        (cos, sin)
    }

    /// The table of one position (for a decoding step).
    pub fn at(&self, position: usize) -> Rope {
        Rope { cos: self.cos.clone().narrow(2, position, 1), sin: self.sin.clone().narrow(2, position, 1) }
    }

    /// Rotates `x` (`[batch, heads, tokens, head_dim]`, tokens = the table's positions).
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        rotate(x, &self.cos, &self.sin)
    }
}

/// Keys and values of one attention layer for the tokens seen so far (`[batch, heads, t,
/// head_dim]`), grown by one token per decoding step.
#[derive(Clone, Debug, Default)]
pub struct KvCache {
    kv: Option<(Tensor<4>, Tensor<4>)>,
}

impl KvCache {
    /// Number of cached tokens.
    pub fn len(&self) -> usize {
        self.kv.as_ref().map_or(0, |(k, _)| k.dims()[2])
    }

    /// Whether nothing is cached yet.
    pub fn is_empty(&self) -> bool {
        self.kv.is_none()
    }

    fn append(&mut self, k: Tensor<4>, v: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let kv = match self.kv.take() {
            None => (k, v),
            Some((k0, v0)) => (Tensor::cat(vec![k0, k], 2), Tensor::cat(vec![v0, v], 2)),
        };
        self.kv = Some(kv.clone());
        kv
    }
}

/// Configuration of [`Attention`].
#[derive(Config, Debug)]
pub struct AttentionConfig {
    /// Width of the queries' stream (and of the output).
    pub d_model: usize,
    /// Width of the keys' and values' stream (the context for cross-attention).
    pub d_context: usize,
    /// Number of heads; `d_model` must be a multiple.
    pub n_heads: usize,
}

impl AttentionConfig {
    /// Builds the layer with burn's default (Kaiming-uniform) initialisation.
    pub fn init(&self, device: &Device) -> Attention {
        assert!(self.d_model % self.n_heads == 0, "width {} is not a multiple of {} heads", self.d_model, self.n_heads);
        Attention {
            query: LinearConfig::new(self.d_model, self.d_model).init(device),
            key: LinearConfig::new(self.d_context, self.d_model).init(device),
            value: LinearConfig::new(self.d_context, self.d_model).init(device),
            output: LinearConfig::new(self.d_model, self.d_model).init(device),
            n_heads: self.n_heads,
        }
    }
}

/// Multi-head scaled dot-product attention ([`sdpa`]: one fused operation with its own backward
/// pass on the CPU backends, burn's operations composed on wgpu).
#[derive(Module, Debug)]
pub struct Attention {
    pub(crate) query: Linear,
    pub(crate) key: Linear,
    pub(crate) value: Linear,
    pub(crate) output: Linear,
    pub(crate) n_heads: usize,
}

impl Attention {
    fn split(&self, x: Tensor<3>) -> Tensor<4> {
        let [b, t, d] = x.dims();
        x.reshape([b, t, self.n_heads, d / self.n_heads]).swap_dims(1, 2)
    }

    fn merge(x: Tensor<4>) -> Tensor<3> {
        let [b, h, t, dh] = x.dims();
        x.swap_dims(1, 2).reshape([b, t, h * dh])
    }

    /// Keys and values of a context (`[batch, tokens, d_context]`), split into heads; decoding
    /// computes them once per sequence.
    pub fn context(&self, context: Tensor<3>) -> (Tensor<4>, Tensor<4>) {
        (self.split(linear(&self.key, context.clone())), self.split(linear(&self.value, context)))
    }

    fn attend(&self, q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, causal: bool) -> Tensor<3> {
        linear(&self.output, Self::merge(sdpa(q, k, v, causal)))
    }

    /// Queries, keys and values of `x` split into heads, queries and keys rotated by `rope`.
    fn self_qkv(&self, x: Tensor<3>, rope: Option<&Rope>) -> (Tensor<4>, Tensor<4>, Tensor<4>) {
        let q = self.split(linear(&self.query, x.clone()));
        let k = self.split(linear(&self.key, x.clone()));
        let v = self.split(linear(&self.value, x));
        match rope {
            Some(rope) => (rope.apply(q), rope.apply(k), v),
            None => (q, k, v),
        }
    }

    /// Self-attention over a whole sequence; `causal` hides later tokens, `rope` (tables for
    /// positions `0..tokens`) rotates queries and keys.
    pub fn forward_self(&self, x: Tensor<3>, rope: Option<&Rope>, causal: bool) -> Tensor<3> {
        let (q, k, v) = self.self_qkv(x, rope);
        self.attend(q, k, v, causal)
    }

    /// One decoding step of causal self-attention: `x` is `[batch, 1, width]`, `rope` holds the
    /// table of the token's position, and `cache` the earlier tokens' keys and values.
    pub fn step_self(&self, x: Tensor<3>, rope: Option<&Rope>, cache: &mut KvCache) -> Tensor<3> {
        let (q, k, v) = self.self_qkv(x, rope);
        let (k, v) = cache.append(k, v);
        self.attend(q, k, v, false)
    }

    /// Cross-attention to a context whose keys and values come from [`Attention::context`].
    pub fn forward_cross(&self, x: Tensor<3>, context: &(Tensor<4>, Tensor<4>)) -> Tensor<3> {
        let q = self.split(linear(&self.query, x));
        self.attend(q, context.0.clone(), context.1.clone(), false)
    }
}

/// Softmax over the last axis of `x`, with the same value and gradient as burn's [`softmax`]
/// but cheaper to train through.
///
/// Under autodiff, burn 0.22 records `softmax` as five operations (max, subtract, `exp`, sum,
/// divide), and the `exp` runs element by element through libm: about a tenth of a tiny-preset
/// training step on flex went to `expf` (`perf`). Here the value comes from the inner
/// backend's own softmax (flex fuses it, with a vectorised `exp`), taken as a constant `y`, and
/// the gradient is attached through `z = x − detach(x)`, which is zero with the identity as its
/// gradient:
///
/// `f = y ⊙ (z − Σⱼ yⱼ zⱼ) + y`, so `f = y` exactly and `∂f/∂x = diag(y) − y yᵀ`, the
/// softmax Jacobian; the graph holds only multiplications, subtractions and a sum. Outside
/// autodiff (or on an untracked tensor) this is `softmax` itself. The test
/// `softmax_last_matches_burns_softmax_in_value_and_gradient` compares the two.
pub fn softmax_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !x.is_tracked() {
        return softmax(x, D - 1);
    }
    let y = softmax(x.clone().inner(), D - 1).autodiff();
    let z = x.clone() - x.detach();
    let s = (y.clone() * z.clone()).sum_dim(D - 1);
    y.clone() * (z - s) + y
}

/// The position-wise feed-forward: linear, GELU, linear.
#[derive(Module, Debug)]
pub struct FeedForward {
    pub(crate) up: Linear,
    pub(crate) down: Linear,
}

impl FeedForward {
    /// A feed-forward of width `d_model` with a hidden layer of `d_ff`.
    pub fn new(d_model: usize, d_ff: usize, device: &Device) -> Self {
        Self { up: LinearConfig::new(d_model, d_ff).init(device), down: LinearConfig::new(d_ff, d_model).init(device) }
    }

    /// Applies it token by token.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(&self.down, gelu(linear(&self.up, x)))
    }
}

/// Configuration of [`Block`].
#[derive(Config, Debug)]
pub struct BlockConfig {
    /// Width of the token stream.
    pub d_model: usize,
    /// Number of attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forward.
    pub d_ff: usize,
    /// Width of the cross-attention context, or `None` (the default) for a block without
    /// cross-attention.
    pub d_context: Option<usize>,
}

impl BlockConfig {
    /// Builds the block.
    pub fn init(&self, device: &Device) -> Block {
        let norm = || norm(self.d_model, device);
        Block {
            norm_self: norm(),
            self_attention: AttentionConfig::new(self.d_model, self.d_model, self.n_heads).init(device),
            norm_cross: self.d_context.map(|_| norm()),
            cross_attention: self.d_context.map(|c| AttentionConfig::new(self.d_model, c, self.n_heads).init(device)),
            norm_ff: norm(),
            feed_forward: FeedForward::new(self.d_model, self.d_ff, device),
        }
    }
}

/// A pre-norm transformer block: `x += SelfAttn(LN(x))`, then (when it has one) the residual
/// cross-attention `x += CrossAttn(LN(x), C)`, then `x += FF(LN(x))`.
#[derive(Module, Debug)]
pub struct Block {
    pub(crate) norm_self: LayerNorm,
    pub(crate) self_attention: Attention,
    pub(crate) norm_cross: Option<LayerNorm>,
    pub(crate) cross_attention: Option<Attention>,
    pub(crate) norm_ff: LayerNorm,
    pub(crate) feed_forward: FeedForward,
}

impl Block {
    /// The cross-attention's keys and values of `context` (`None` for a block without one).
    pub fn context(&self, context: &Tensor<3>) -> Option<(Tensor<4>, Tensor<4>)> {
        self.cross_attention.as_ref().map(|a| a.context(context.clone()))
    }

    fn cross_and_ff(&self, mut x: Tensor<3>, context: Option<&(Tensor<4>, Tensor<4>)>) -> Tensor<3> {
        if let (Some(norm), Some(attn), Some(ctx)) = (&self.norm_cross, &self.cross_attention, context) {
            x = x.clone() + attn.forward_cross(layer_norm(norm, x), ctx);
        }
        x.clone() + self.feed_forward.forward(layer_norm(&self.norm_ff, x))
    }

    /// The block over a whole sequence.
    pub fn forward(&self, x: Tensor<3>, context: Option<&(Tensor<4>, Tensor<4>)>, rope: Option<&Rope>, causal: bool) -> Tensor<3> {
        let x = x.clone() + self.self_attention.forward_self(layer_norm(&self.norm_self, x), rope, causal);
        self.cross_and_ff(x, context)
    }

    /// The block for one new token of a causal sequence.
    pub fn step(&self, x: Tensor<3>, context: Option<&(Tensor<4>, Tensor<4>)>, rope: Option<&Rope>, cache: &mut KvCache) -> Tensor<3> {
        let x = x.clone() + self.self_attention.step_self(layer_norm(&self.norm_self, x), rope, cache);
        self.cross_and_ff(x, context)
    }
}

/// Width of [`fourier_features`] for `n_freqs` frequencies: the raw coordinates plus a sine and a
/// cosine per coordinate and frequency.
pub fn fourier_width(n_freqs: usize) -> usize {
    3 + 6 * n_freqs
}

/// Fourier features of positions `[batch, n, 3]`: `[x, sin(2^i π x), cos(2^i π x)]` for
/// `i < n_freqs`, per coordinate (NeRF's encoding, as Michelangelo uses it).
pub fn fourier_features(xyz: Tensor<3>, n_freqs: usize) -> Tensor<3> {
    let [b, n, _] = xyz.dims();
    let freqs: Vec<f32> = (0..n_freqs).map(|i| (2f64.powi(i as i32) * std::f64::consts::PI) as f32).collect();
    let freqs = Tensor::<4>::from_data(TensorData::new(freqs, [1, 1, 1, n_freqs]), &xyz.device());
    let angles = (xyz.clone().reshape([b, n, 3, 1]) * freqs).reshape([b, n, 3 * n_freqs]);
    Tensor::cat(vec![xyz, angles.clone().sin(), angles.cos()], 2)
}
