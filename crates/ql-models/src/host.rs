//! Stage I decoding on the host: [`Hourglass::step`] written as plain `f32` loops over weights
//! read back from the device once. [`generate`](crate::generate) uses it by default.
//!
//! # Why a second decoder
//!
//! One decoding step of the tiny hourglass is about 6 M multiply-adds, almost all of them
//! products of a single row with a weight matrix. The tensor backends spend that step on
//! per-operation overhead and on matrix-multiply paths tuned for large operands: on flex here a
//! `1×256 · 256×1024` product takes about 100 µs (2.6 GFLOP/s), and the growing key/value
//! caches are copied whole at every step. Here every product is a row-times-matrix loop that
//! the compiler vectorises (for the CPU's best instruction set, chosen at run time with
//! [`pulp`]), the caches grow by `push`, and a step allocates nothing once the
//! caches have their capacity.
//!
//! # Exactness
//!
//! The same arithmetic as [`Hourglass::step`] in another summation order: the tests hold its
//! logits to the full forward pass ([`Hourglass::forward`], the reference) token by token to
//! 1e-4, and greedy decoding with it to the same tokens. It is single-threaded, so its results
//! do not depend on the thread count.
//!
//! # Layouts
//!
//! Linear weights keep burn's `[d_in, d_out]` row-major layout, so `y = b + Σᵢ xᵢ·W[i, :]`
//! streams each matrix once, four rows at a time. Keys and values are kept per head as
//! `[tokens, head_dim]` rows.

use crate::ModelError;
use crate::hourglass::{DecoderContext, Hourglass, SHORTEN};
use crate::layers::{Attention, Block, Rope};
use crate::to_vec;
use burn::nn::{LayerNorm, Linear};

/// burn's `LayerNormConfig` default, which every layer norm of the hourglass uses.
const LAYER_NORM_EPS: f32 = 1e-5;

/// A linear layer with its weight `[n_in, n_out]` row-major, on the host.
#[derive(Clone, Debug)]
struct HostLinear {
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    n_in: usize,
    n_out: usize,
}

impl HostLinear {
    fn new(linear: &Linear) -> Self {
        let [n_in, n_out] = linear.weight.dims();
        Self { weight: to_vec(linear.weight.val()), bias: linear.bias.as_ref().map(|b| to_vec(b.val())), n_in, n_out }
    }

    /// `y = x·W + b`.
    #[inline(always)]
    fn forward(&self, x: &[f32], y: &mut [f32]) {
        debug_assert_eq!((x.len(), y.len()), (self.n_in, self.n_out));
        match &self.bias {
            Some(b) => y.copy_from_slice(b),
            None => y.fill(0.0),
        }
        columns(&self.weight, self.n_out, 0, x, y);
    }

    /// [`HostLinear::forward`] for the outputs `mask` marks (all of them for `None`); the
    /// others are set to −∞.
    #[inline(always)]
    fn forward_where(&self, x: &[f32], mask: Option<&[bool]>, y: &mut [f32]) {
        let Some(mask) = mask else {
            self.forward(x, y);
            return;
        };
        y.fill(f32::NEG_INFINITY);
        let mut start = 0;
        while start < mask.len() {
            if !mask[start] {
                start += 1;
                continue;
            }
            let end = mask[start..].iter().position(|&m| !m).map_or(mask.len(), |k| start + k);
            let run = &mut y[start..end];
            match &self.bias {
                Some(b) => run.copy_from_slice(&b[start..end]),
                None => run.fill(0.0),
            }
            columns(&self.weight, self.n_out, start, x, run);
            start = end;
        }
    }
}

/// `y += x · W[:, from..from + y.len()]` for a row-major `W` of `n` columns, four rows at a
/// time (so each output is loaded and stored once per four rows).
#[inline(always)]
fn columns(weight: &[f32], n: usize, from: usize, x: &[f32], y: &mut [f32]) {
    let len = y.len();
    let row = |i: usize| &weight[i * n + from..i * n + from + len];
    let quads = x.len() / 4;
    for r in 0..quads {
        let i = 4 * r;
        let (x0, x1, x2, x3) = (x[i], x[i + 1], x[i + 2], x[i + 3]);
        for ((((yj, a), b), c), d) in y.iter_mut().zip(row(i)).zip(row(i + 1)).zip(row(i + 2)).zip(row(i + 3)) {
            *yj += x0 * a + x1 * b + x2 * c + x3 * d;
        }
    }
    for i in 4 * quads..x.len() {
        let xi = x[i];
        for (yj, wj) in y.iter_mut().zip(row(i)) {
            *yj += xi * wj;
        }
    }
}

/// A layer norm's scale and shift.
#[derive(Clone, Debug)]
struct HostNorm {
    gamma: Vec<f32>,
    beta: Option<Vec<f32>>,
}

impl HostNorm {
    fn new(norm: &LayerNorm) -> Self {
        Self { gamma: to_vec(norm.gamma.val()), beta: norm.beta.as_ref().map(|b| to_vec(b.val())) }
    }

    #[inline(always)]
    fn forward(&self, x: &[f32], y: &mut [f32]) {
        let n = x.len() as f32;
        let mean = x.iter().sum::<f32>() / n;
        let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
        for (i, (yi, xi)) in y.iter_mut().zip(x).enumerate() {
            *yi = (xi - mean) * inv * self.gamma[i] + self.beta.as_ref().map_or(0.0, |b| b[i]);
        }
    }
}

/// One attention layer's projections.
#[derive(Clone, Debug)]
struct HostAttention {
    query: HostLinear,
    key: HostLinear,
    value: HostLinear,
    output: HostLinear,
}

impl HostAttention {
    fn new(a: &Attention) -> Self {
        Self {
            query: HostLinear::new(&a.query),
            key: HostLinear::new(&a.key),
            value: HostLinear::new(&a.value),
            output: HostLinear::new(&a.output),
        }
    }
}

/// One pre-norm block (see [`Block`]).
#[derive(Clone, Debug)]
struct HostBlock {
    norm_self: HostNorm,
    self_attention: HostAttention,
    /// The cross-attention's norm, query and output projections (its keys and values of the
    /// context live in [`HostState`]).
    cross: Option<(HostNorm, HostLinear, HostLinear)>,
    norm_ff: HostNorm,
    up: HostLinear,
    down: HostLinear,
}

impl HostBlock {
    fn new(b: &Block) -> Self {
        Self {
            norm_self: HostNorm::new(&b.norm_self),
            self_attention: HostAttention::new(&b.self_attention),
            cross: b
                .norm_cross
                .as_ref()
                .zip(b.cross_attention.as_ref())
                .map(|(n, a)| (HostNorm::new(n), HostLinear::new(&a.query), HostLinear::new(&a.output))),
            norm_ff: HostNorm::new(&b.norm_ff),
            up: HostLinear::new(&b.feed_forward.up),
            down: HostLinear::new(&b.feed_forward.down),
        }
    }
}

/// Keys and values of one attention layer, per head `[tokens, head_dim]`.
#[derive(Clone, Debug, Default)]
struct HeadCache {
    keys: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
}

impl HeadCache {
    fn with_capacity(n_heads: usize, tokens: usize, head_dim: usize) -> Self {
        let v = || (0..n_heads).map(|_| Vec::with_capacity(tokens * head_dim)).collect();
        Self { keys: v(), values: v() }
    }
}

/// Scratch buffers of one step, sized once.
#[derive(Clone, Debug)]
struct Scratch {
    normed: Vec<f32>,
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    heads: Vec<f32>,
    hidden: Vec<f32>,
    scores: Vec<f32>,
    out: Vec<f32>,
}

/// The hourglass's weights on the host, read once from a model on any device.
#[derive(Clone, Debug)]
pub struct HostHourglass {
    width: usize,
    n_heads: usize,
    vocab: usize,
    max_tokens: usize,
    embedding: Vec<f32>,
    pre: Vec<HostBlock>,
    shorten: HostLinear,
    short: Vec<HostBlock>,
    upsample: HostLinear,
    post: Vec<HostBlock>,
    norm: HostNorm,
    head: HostLinear,
    /// RoPE `cos`/`sin` `[position, head_dim]` at full resolution and at the short level.
    rope: (Vec<f32>, Vec<f32>),
    rope_short: (Vec<f32>, Vec<f32>),
    arch: pulp::Arch,
}

/// The per-sequence state of [`HostHourglass::step`]: the context's cross-attention keys and
/// values, the per-layer caches, and the short level's pending group.
#[derive(Clone, Debug)]
pub struct HostState {
    position: usize,
    /// Per block of each level: the context's keys and values, per head `[tokens, head_dim]`.
    context: [Vec<Option<HeadCache>>; 3],
    caches: [Vec<HeadCache>; 3],
    /// The last three pre-block outputs, oldest first (zeros before position 0).
    recent: Vec<f32>,
    /// The upsampled group of the current short token, `[3, width]`.
    expanded: Vec<f32>,
    x: Vec<f32>,
    s: Vec<f32>,
    logits: Vec<f32>,
    scratch: Scratch,
}

impl HostState {
    /// Tokens fed so far.
    pub fn position(&self) -> usize {
        self.position
    }
}

impl HostHourglass {
    /// Reads `decoder`'s weights back to the host.
    pub fn new(decoder: &Hourglass) -> Self {
        let blocks = |bs: &[Block]| bs.iter().map(HostBlock::new).collect();
        let dh = decoder.head_dim();
        let max = decoder.max_tokens;
        Self {
            width: decoder.width(),
            n_heads: decoder.n_heads,
            vocab: decoder.vocab_size(),
            max_tokens: max,
            embedding: to_vec(decoder.embedding.weight.val()),
            pre: blocks(&decoder.pre),
            shorten: HostLinear::new(&decoder.shorten),
            short: blocks(&decoder.short),
            upsample: HostLinear::new(&decoder.upsample),
            post: blocks(&decoder.post),
            norm: HostNorm::new(&decoder.norm),
            head: HostLinear::new(&decoder.head),
            rope: Rope::tables(decoder.rope_theta, dh, 0..max),
            rope_short: Rope::tables(decoder.rope_theta, dh, 0..max.div_ceil(SHORTEN)),
            arch: pulp::Arch::new(),
        }
    }

    fn head_dim(&self) -> usize {
        self.width / self.n_heads
    }

    /// Longest sequence this decoder takes.
    pub fn max_tokens(&self) -> usize {
        self.max_tokens
    }

    /// A fresh state for one sequence with the encoder context `context` (from
    /// [`AnchorModel::context`](crate::AnchorModel::context) of a batch of one).
    ///
    /// # Errors
    /// [`ModelError::Config`] for a context of a batch other than one, or of another model.
    pub fn start(&self, context: &DecoderContext) -> Result<HostState, ModelError> {
        let (h, dh, d) = (self.n_heads, self.head_dim(), self.width);
        let read = |blocks: &[Option<(burn::tensor::Tensor<4>, burn::tensor::Tensor<4>)>], n: usize| -> Result<Vec<Option<HeadCache>>, ModelError> {
            if blocks.len() != n {
                return Err(ModelError::Config(format!("a context for {} blocks given to a level of {n}", blocks.len())));
            }
            blocks
                .iter()
                .map(|kv| {
                    kv.as_ref()
                        .map(|(k, v)| {
                            let [b, heads, _, hd] = k.dims();
                            if (b, heads, hd) != (1, h, dh) {
                                return Err(ModelError::Config(format!(
                                    "host decoding takes a context of batch 1 with {h} heads of width {dh}, not [{b}, {heads}, _, {hd}]"
                                )));
                            }
                            let split = |x: Vec<f32>| -> Vec<Vec<f32>> { x.chunks_exact(x.len() / h).map(<[f32]>::to_vec).collect() };
                            Ok(HeadCache { keys: split(to_vec(k.clone())), values: split(to_vec(v.clone())) })
                        })
                        .transpose()
                })
                .collect()
        };
        let context = [read(&context.pre, self.pre.len())?, read(&context.short, self.short.len())?, read(&context.post, self.post.len())?];
        let max = self.max_tokens;
        let caches = |n: usize, t: usize| (0..n).map(|_| HeadCache::with_capacity(h, t, dh)).collect();
        let d_ff = self.pre.iter().chain(&self.short).chain(&self.post).map(|b| b.up.n_out).max().unwrap_or(0);
        let n_context = context.iter().flatten().flatten().map(|c| c.keys[0].len() / dh).max().unwrap_or(0);
        Ok(HostState {
            position: 0,
            context,
            caches: [caches(self.pre.len(), max), caches(self.short.len(), max.div_ceil(SHORTEN)), caches(self.post.len(), max)],
            recent: vec![0.0; SHORTEN * d],
            expanded: vec![0.0; SHORTEN * d],
            x: vec![0.0; d],
            s: vec![0.0; d],
            logits: vec![0.0; self.vocab],
            scratch: Scratch {
                normed: vec![0.0; d],
                q: vec![0.0; d],
                k: vec![0.0; d],
                v: vec![0.0; d],
                heads: vec![0.0; d],
                hidden: vec![0.0; d_ff],
                scores: Vec::with_capacity(max.max(n_context)),
                out: vec![0.0; d],
            },
        })
    }

    /// Feeds the next token and returns the logits of the token after it (`vocab` values):
    /// the same numbers as row `position` of [`Hourglass::forward`].
    ///
    /// # Errors
    /// [`ModelError::Config`] for a token outside the vocabulary or a step past
    /// [`HostHourglass::max_tokens`].
    pub fn step<'s>(&self, token: u32, state: &'s mut HostState) -> Result<&'s [f32], ModelError> {
        self.step_masked(token, None, state)
    }

    /// [`HostHourglass::step`] computing only the logits that `allowed` marks (`vocab` flags;
    /// `None`: all of them); the others are −∞. The output layer is a seventh of a step's
    /// arithmetic and the grammar allows about a third of the vocabulary at a time, and an
    /// all-false mask (a forced `<pad>`) skips it.
    ///
    /// # Errors
    /// As [`HostHourglass::step`], and for a mask of the wrong length.
    pub fn step_masked<'s>(&self, token: u32, allowed: Option<&[bool]>, state: &'s mut HostState) -> Result<&'s [f32], ModelError> {
        if let Some(mask) = allowed
            && mask.len() != self.vocab
        {
            return Err(ModelError::Config(format!("a mask of {} flags for a vocabulary of {}", mask.len(), self.vocab)));
        }
        // Everything below is inlined into one function compiled for the best instruction set
        // this CPU has (AVX-512 or AVX2 registers where present); the arithmetic, and so the
        // result, is the same on every one.
        self.arch.dispatch(Step { decoder: self, token, allowed, state })?;
        Ok(&state.logits)
    }

    #[inline(always)]
    fn step_inline(&self, token: u32, allowed: Option<&[bool]>, state: &mut HostState) -> Result<(), ModelError> {
        let t = state.position;
        if t >= self.max_tokens {
            return Err(ModelError::Config(format!("decoding past the model's {} tokens", self.max_tokens)));
        }
        let token = token as usize;
        if token >= self.vocab {
            return Err(ModelError::Config(format!("token {token} outside the vocabulary of {}", self.vocab)));
        }
        let d = self.width;
        let HostState { context, caches, recent, expanded, x, s, logits, scratch, .. } = state;
        x.copy_from_slice(&self.embedding[token * d..(token + 1) * d]);
        let rope = rope_at(&self.rope, t, self.head_dim());
        for ((block, ctx), cache) in self.pre.iter().zip(&context[0]).zip(&mut caches[0]) {
            self.block_step(block, x, ctx.as_ref(), rope, cache, scratch);
        }
        recent.copy_within(d.., 0);
        recent[(SHORTEN - 1) * d..].copy_from_slice(x);
        if t % SHORTEN == 0 {
            // Short token j = t / 3 merges h[t−2], h[t−1], h[t]; `recent` holds zeros before 0.
            self.shorten.forward(recent, s);
            let rope_short = rope_at(&self.rope_short, t / SHORTEN, self.head_dim());
            for ((block, ctx), cache) in self.short.iter().zip(&context[1]).zip(&mut caches[1]) {
                self.block_step(block, s, ctx.as_ref(), rope_short, cache, scratch);
            }
            self.upsample.forward(s, expanded);
        }
        let i = t % SHORTEN;
        for (xi, ui) in x.iter_mut().zip(&expanded[i * d..(i + 1) * d]) {
            *xi += ui;
        }
        for ((block, ctx), cache) in self.post.iter().zip(&context[2]).zip(&mut caches[2]) {
            self.block_step(block, x, ctx.as_ref(), rope, cache, scratch);
        }
        self.norm.forward(x, &mut scratch.normed);
        self.head.forward_where(&scratch.normed, allowed, logits);
        state.position += 1;
        Ok(())
    }

    /// [`Block::step`] on the host: `x += SelfAttn(LN(x))`, `x += CrossAttn(LN(x), C)`,
    /// `x += FF(LN(x))`.
    #[inline(always)]
    fn block_step(&self, block: &HostBlock, x: &mut [f32], context: Option<&HeadCache>, rope: (&[f32], &[f32]), cache: &mut HeadCache, sc: &mut Scratch) {
        let dh = self.head_dim();
        // Self-attention over the cached tokens and this one.
        block.norm_self.forward(x, &mut sc.normed);
        let a = &block.self_attention;
        a.query.forward(&sc.normed, &mut sc.q);
        a.key.forward(&sc.normed, &mut sc.k);
        a.value.forward(&sc.normed, &mut sc.v);
        for (head, (keys, values)) in cache.keys.iter_mut().zip(&mut cache.values).enumerate() {
            let r = head * dh..(head + 1) * dh;
            rotate(&mut sc.q[r.clone()], rope);
            rotate(&mut sc.k[r.clone()], rope);
            keys.extend_from_slice(&sc.k[r.clone()]);
            values.extend_from_slice(&sc.v[r.clone()]);
            attend(&sc.q[r.clone()], keys, values, &mut sc.scores, &mut sc.heads[r]);
        }
        a.output.forward(&sc.heads, &mut sc.out);
        add(x, &sc.out);
        // Residual cross-attention to the context.
        if let (Some((norm, query, output)), Some(ctx)) = (&block.cross, context) {
            norm.forward(x, &mut sc.normed);
            query.forward(&sc.normed, &mut sc.q);
            for (head, (keys, values)) in ctx.keys.iter().zip(&ctx.values).enumerate() {
                let r = head * dh..(head + 1) * dh;
                attend(&sc.q[r.clone()], keys, values, &mut sc.scores, &mut sc.heads[r]);
            }
            output.forward(&sc.heads, &mut sc.out);
            add(x, &sc.out);
        }
        // Feed-forward.
        block.norm_ff.forward(x, &mut sc.normed);
        let hidden = &mut sc.hidden[..block.up.n_out];
        block.up.forward(&sc.normed, hidden);
        for v in hidden.iter_mut() {
            *v = gelu(*v);
        }
        block.down.forward(hidden, &mut sc.out);
        add(x, &sc.out);
    }
}

/// One [`HostHourglass::step_inline`] as a [`pulp::WithSimd`] operation. A closure would do,
/// but its body is a function of its own that LLVM need not inline into the dispatched
/// function, and then it runs as baseline SSE2 code: `perf annotate` showed `mulps %xmm` in the
/// hot loop, and the same binary decoded 176–194 tokens/s that way against 363–482 with this
/// struct (docs/BENCHMARKS.md). `with_simd` and everything it calls are `#[inline(always)]`, so
/// the whole step is compiled inside the dispatched function.
struct Step<'a> {
    decoder: &'a HostHourglass,
    token: u32,
    allowed: Option<&'a [bool]>,
    state: &'a mut HostState,
}

impl pulp::WithSimd for Step<'_> {
    type Output = Result<(), ModelError>;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Self::Output {
        self.decoder.step_inline(self.token, self.allowed, self.state)
    }
}

/// The RoPE row of one position.
fn rope_at(tables: &(Vec<f32>, Vec<f32>), position: usize, head_dim: usize) -> (&[f32], &[f32]) {
    let r = position * head_dim..(position + 1) * head_dim;
    (&tables.0[r.clone()], &tables.1[r])
}

/// Rotates one head's vector in the rotate-half layout ([`Rope::apply`]):
/// `x·cos + [−x₂, x₁]·sin`.
#[inline(always)]
fn rotate(x: &mut [f32], (cos, sin): (&[f32], &[f32])) {
    let half = x.len() / 2;
    for i in 0..half {
        let (a, b) = (x[i], x[i + half]);
        x[i] = a * cos[i] - b * sin[i];
        x[i + half] = b * cos[i + half] + a * sin[i + half];
    }
}

/// Scaled dot-product attention of one query over `keys`/`values` (`[tokens, head_dim]`).
#[inline(always)]
fn attend(q: &[f32], keys: &[f32], values: &[f32], scores: &mut Vec<f32>, out: &mut [f32]) {
    let dh = q.len();
    let scale = (1.0 / (dh as f64).sqrt()) as f32;
    scores.clear();
    for k in keys.chunks_exact(dh) {
        scores.push(dot(q, k) * scale);
    }
    let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut total = 0.0;
    for s in scores.iter_mut() {
        *s = (*s - max).exp();
        total += *s;
    }
    out.fill(0.0);
    for (s, v) in scores.iter().zip(values.chunks_exact(dh)) {
        let w = s / total;
        for (o, vi) in out.iter_mut().zip(v) {
            *o += w * vi;
        }
    }
}

/// A dot product with eight partial sums (so the compiler can vectorise it).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// burn's exact GELU: `x/2 · (1 + erf(x/√2))`.
#[inline(always)]
fn add(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

#[inline(always)]
fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x / std::f32::consts::SQRT_2))
}
