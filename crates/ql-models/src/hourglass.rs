//! Stage I's anchor decoder: Meshtron's hourglass transformer (Hao et al. 2024; appendix B.1
//! of the paper), with a KV-cached decoding step.
//!
//! ```text
//! tokens ─ embed ─ pre blocks ─┬─ shift right 2, merge 3 ─ short blocks ─ expand to 3 ─(+)─ post blocks ─ norm ─ logits
//!                              └──────────────────────── residual ───────────────────┘
//! ```
//!
//! - **Pre and post blocks** run at full resolution; **short blocks** on one token per 3.
//! - **Shortening** (causality-preserving): the pre-block outputs `h` shift right by `k − 1 = 2`
//!   (two zero vectors in front), then each group of 3 is concatenated and merged by a linear
//!   layer `3D → D`. Short token `j` therefore summarises `h[3j−2..=3j]` (zeros before 0).
//! - **Upsampling**: a linear layer `D → 3D` expands short token `j` back to positions
//!   `3j..3j+2`, and the residual `h` is added. Position `3j + i` sees short tokens `≤ j`,
//!   which cover tokens `≤ 3j ≤ 3j + i`: nothing from the future.
//! - Every block has a **residual cross-attention** to the encoder context (context interval 1).
//! - **RoPE** with θ = 10⁶ on queries and keys, with its own positions per level (`0, 1, 2, …`
//!   at full resolution and again `0, 1, 2, …` at the short level).
//!
//! # How `<sep>` keeps the groups aligned with whole points
//!
//! The model sequence is `<bos>`, the vertex triples `z y x`, `<sep> <pad> <pad>`, the centroid
//! triples, `<eos>` ([`frame`](crate::data::frame)). With `<bos>` at position 0, point `p`'s
//! coordinates sit at `3p+1, 3p+2, 3p+3`, so short token `j ≥ 1` merges exactly the `z y x` of
//! one point and position `3j` (the point's `x`, which predicts the next point's `z`) sees it
//! whole. `<sep>` alone would shift every centroid by one; the two `<pad>`s after it make it
//! fill a whole group of 3, so the centroids stay aligned. The pads carry no choice: the sampler
//! feeds them without sampling and the loss skips them. Layouts without `<sep>` need nothing.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

use crate::fused::{layer_norm, linear};
use crate::layers::{Block, BlockConfig, KvCache, Rope, norm};

/// The shortening factor: one short token per coordinate triple.
pub const SHORTEN: usize = 3;

/// Configuration of [`Hourglass`].
#[derive(Config, Debug)]
pub struct HourglassConfig {
    /// Vocabulary size (ql-token's [`Vocab::size`](ql_token::Vocab::size)).
    pub vocab_size: usize,
    /// Width of every level.
    pub width: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forwards.
    pub d_ff: usize,
    /// Blocks before shortening, at the short level, and after upsampling (the paper: 8-16-8).
    pub depths: [usize; 3],
    /// Width of the encoder context.
    pub d_context: usize,
    /// Longest token sequence (model tokens, `<bos>` to `<eos>`).
    pub max_tokens: usize,
    /// RoPE base.
    #[config(default = 1.0e6)]
    pub rope_theta: f64,
}

impl HourglassConfig {
    /// The paper's scale: 8-16-8 blocks of width 1,536, 16 heads, feed-forward 4,096, context
    /// width 768 (about 1 B parameters).
    pub fn paper(vocab_size: usize) -> Self {
        Self::new(vocab_size, 1536, 16, 4096, [8, 16, 8], 768, 36_864)
    }

    /// The tiny preset: 2-4-2 blocks of width 256, 4 heads, feed-forward 1,024, context 256;
    /// sequences up to 3,072 tokens (1,022 points).
    pub fn tiny(vocab_size: usize) -> Self {
        Self::new(vocab_size, 256, 4, 1024, [2, 4, 2], 256, 3072)
    }

    /// Builds the decoder.
    pub fn init(&self, device: &Device) -> Hourglass {
        let block = BlockConfig::new(self.width, self.n_heads, self.d_ff).with_d_context(Some(self.d_context));
        let blocks = |n: usize| (0..n).map(|_| block.init(device)).collect::<Vec<_>>();
        Hourglass {
            embedding: EmbeddingConfig::new(self.vocab_size, self.width).init(device),
            pre: blocks(self.depths[0]),
            shorten: LinearConfig::new(SHORTEN * self.width, self.width).init(device),
            short: blocks(self.depths[1]),
            upsample: LinearConfig::new(self.width, SHORTEN * self.width).init(device),
            post: blocks(self.depths[2]),
            norm: norm(self.width, device),
            head: LinearConfig::new(self.width, self.vocab_size).init(device),
            n_heads: self.n_heads,
            rope_theta: self.rope_theta,
            max_tokens: self.max_tokens,
        }
    }
}

/// The hourglass decoder (see the module docs).
#[derive(Module, Debug)]
pub struct Hourglass {
    pub(crate) embedding: Embedding,
    pub(crate) pre: Vec<Block>,
    pub(crate) shorten: Linear,
    pub(crate) short: Vec<Block>,
    pub(crate) upsample: Linear,
    pub(crate) post: Vec<Block>,
    pub(crate) norm: LayerNorm,
    pub(crate) head: Linear,
    pub(crate) n_heads: usize,
    pub(crate) rope_theta: f64,
    pub(crate) max_tokens: usize,
}

/// The cross-attention keys and values of one context, for every block of each level.
#[derive(Clone, Debug)]
pub struct DecoderContext {
    pub(crate) pre: Vec<Option<(Tensor<4>, Tensor<4>)>>,
    pub(crate) short: Vec<Option<(Tensor<4>, Tensor<4>)>>,
    pub(crate) post: Vec<Option<(Tensor<4>, Tensor<4>)>>,
}

impl Hourglass {
    pub(crate) fn width(&self) -> usize {
        self.embedding.weight.dims()[1]
    }

    pub(crate) fn head_dim(&self) -> usize {
        self.width() / self.n_heads
    }

    /// Vocabulary size.
    pub fn vocab_size(&self) -> usize {
        self.embedding.weight.dims()[0]
    }

    /// Longest sequence this decoder takes.
    pub fn max_tokens(&self) -> usize {
        self.max_tokens
    }

    /// Precomputes every block's cross-attention keys and values of `context`
    /// (`[batch, tokens, d_context]`).
    pub fn context(&self, context: &Tensor<3>) -> DecoderContext {
        let level = |blocks: &[Block]| blocks.iter().map(|b| b.context(context)).collect();
        DecoderContext { pre: level(&self.pre), short: level(&self.short), post: level(&self.post) }
    }

    /// Logits `[batch, tokens, vocab]` of a whole sequence (`[batch, tokens]`): row `t` scores
    /// the token at `t + 1`. Causal: row `t` depends on tokens `0..=t` only.
    pub fn forward(&self, tokens: Tensor<2, Int>, context: &DecoderContext) -> Tensor<3> {
        let [b, t] = tokens.dims();
        let device = tokens.device();
        let padded = t.div_ceil(SHORTEN) * SHORTEN;
        let d = self.width();
        let mut x = self.embedding.forward(tokens);
        if padded > t {
            // Zeros after the end: causal attention keeps them from every real position.
            x = Tensor::cat(vec![x, Tensor::zeros([b, padded - t, d], &device)], 1);
        }
        let rope = Rope::new(self.rope_theta, self.head_dim(), 0..padded, &device);
        for (block, ctx) in self.pre.iter().zip(&context.pre) {
            x = block.forward(x, ctx.as_ref(), Some(&rope), true);
        }
        let residual = x.clone();
        let shifted = Tensor::cat(vec![Tensor::zeros([b, SHORTEN - 1, d], &device), x.narrow(1, 0, padded - (SHORTEN - 1))], 1);
        let n_short = padded / SHORTEN;
        let mut s = linear(&self.shorten, shifted.reshape([b, n_short, SHORTEN * d]));
        let rope_short = Rope::new(self.rope_theta, self.head_dim(), 0..n_short, &device);
        for (block, ctx) in self.short.iter().zip(&context.short) {
            s = block.forward(s, ctx.as_ref(), Some(&rope_short), true);
        }
        let mut x = linear(&self.upsample, s).reshape([b, padded, d]) + residual;
        for (block, ctx) in self.post.iter().zip(&context.post) {
            x = block.forward(x, ctx.as_ref(), Some(&rope), true);
        }
        // The padding goes before the head: its backward pass then fills a `[b, padded, d]`
        // gradient, not one as wide as the vocabulary.
        linear(&self.head, layer_norm(&self.norm, x.narrow(1, 0, t)))
    }

    /// A fresh decoding state for a batch of `batch` sequences.
    pub fn start(&self, batch: usize, device: &Device) -> DecodeState {
        let dh = self.head_dim();
        let caches = |n: usize| (0..n).map(|_| KvCache::default()).collect();
        DecodeState {
            position: 0,
            pre: caches(self.pre.len()),
            short: caches(self.short.len()),
            post: caches(self.post.len()),
            recent: Vec::with_capacity(SHORTEN),
            expanded: None,
            rope: Rope::new(self.rope_theta, dh, 0..self.max_tokens, device),
            rope_short: Rope::new(self.rope_theta, dh, 0..self.max_tokens.div_ceil(SHORTEN), device),
            batch,
        }
    }

    /// Feeds the next token (`[batch, 1]`) and returns the logits of the token after it
    /// (`[batch, vocab]`). The same numbers as row `position` of [`Hourglass::forward`], with
    /// one new token through each full-resolution block per call and one through the short
    /// blocks every 3 calls.
    ///
    /// # Panics
    /// Past [`Hourglass::max_tokens`].
    pub fn step(&self, token: Tensor<2, Int>, context: &DecoderContext, state: &mut DecodeState) -> Tensor<2> {
        let t = state.position;
        assert!(t < self.max_tokens, "decoding past the model's {} tokens", self.max_tokens);
        let device = token.device();
        let (b, d) = (state.batch, self.width());
        let rope = state.rope.at(t);
        let mut x = self.embedding.forward(token);
        for ((block, ctx), cache) in self.pre.iter().zip(&context.pre).zip(&mut state.pre) {
            x = block.step(x, ctx.as_ref(), Some(&rope), cache);
        }
        if state.recent.len() == SHORTEN {
            state.recent.remove(0);
        }
        state.recent.push(x.clone());
        if t % SHORTEN == 0 {
            // Short token j = t / 3 merges h[t−2], h[t−1], h[t] (zeros before position 0).
            let j = t / SHORTEN;
            let mut group: Vec<Tensor<3>> =
                (0..SHORTEN - state.recent.len()).map(|_| Tensor::zeros([b, 1, d], &device)).collect();
            group.extend(state.recent.iter().cloned());
            let mut s = linear(&self.shorten, Tensor::cat(group, 1).reshape([b, 1, SHORTEN * d]));
            let rope_short = state.rope_short.at(j);
            for ((block, ctx), cache) in self.short.iter().zip(&context.short).zip(&mut state.short) {
                s = block.step(s, ctx.as_ref(), Some(&rope_short), cache);
            }
            state.expanded = Some(linear(&self.upsample, s).reshape([b, SHORTEN, d]));
        }
        let up = state.expanded.as_ref().expect("set at every position divisible by 3").clone().narrow(1, t % SHORTEN, 1);
        let mut x = up + x;
        for ((block, ctx), cache) in self.post.iter().zip(&context.post).zip(&mut state.post) {
            x = block.step(x, ctx.as_ref(), Some(&rope), cache);
        }
        state.position += 1;
        linear(&self.head, layer_norm(&self.norm, x)).reshape([b, self.vocab_size()])
    }
}

/// The per-layer key/value caches and the short level's pending state of one decoding run.
#[derive(Clone, Debug)]
pub struct DecodeState {
    position: usize,
    pre: Vec<KvCache>,
    short: Vec<KvCache>,
    post: Vec<KvCache>,
    /// The last (up to) 3 pre-block outputs.
    recent: Vec<Tensor<3>>,
    /// The upsampled group of the current short token, `[batch, 3, width]`.
    expanded: Option<Tensor<3>>,
    rope: Rope,
    rope_short: Rope,
    batch: usize,
}

impl DecodeState {
    /// Tokens fed so far.
    pub fn position(&self) -> usize {
        self.position
    }
}
