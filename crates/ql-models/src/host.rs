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
//! # Two lanes, one or two threads
//!
//! A step streams every weight of the full-resolution levels once (about 21 MB for the tiny
//! preset, with the short level's share) and, late in a sequence, as much again of cached keys
//! and values. One core's share of memory bandwidth is then the limit: on the development
//! machine one sequence decodes 650–900 tokens/s on one core, and two sequences on the two
//! cores about twice that together (docs/BENCHMARKS.md). So a step is computed as [`LANES`] lanes,
//! each owning half of every attention layer's heads (their projections, caches and the
//! matching rows of the output projection), half of every feed-forward hidden layer, and half
//! of the columns of the shortening, upsampling and output layers. A lane's share of a block
//! ends in a partial sum of the residual update, and the lanes' partials are added in lane
//! order (`x += p₀ + p₁`, the bias in `p₀`); a column split ends in a concatenation.
//!
//! One thread runs both lanes in turn ([`HostHourglass::start`]), or two threads run one lane
//! each in lockstep ([`HostHourglass::start_threads`]), handing each other their partials at a
//! spin-waiting handshake: three per block, about 18 per token, some 0.1 µs each here. The
//! arithmetic is the same either way, so the logits are bit-for-bit the same for one thread and
//! for two, and a test holds them to that.
//!
//! # Exactness
//!
//! The same arithmetic as [`Hourglass::step`] in another summation order: the tests hold its
//! logits to the full forward pass ([`Hourglass::forward`], the reference) token by token to
//! 1e-4, and greedy decoding with it to the same tokens.
//!
//! # Layouts
//!
//! Linear weights keep burn's `[d_in, d_out]` row-major layout, so `y = b + Σᵢ xᵢ·W[i, :]`
//! streams each matrix once, four rows at a time; a lane's column share reads a band of each
//! row, its row share a block of whole rows. Keys and values are kept per head as
//! `[tokens, head_dim]` rows.

use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

use crate::ModelError;
use crate::hourglass::{DecoderContext, Hourglass, SHORTEN};
use crate::layers::{Attention, Block, Rope};
use crate::to_vec;
use burn::nn::{LayerNorm, Linear};

/// How many lanes a step is split into, and so the most threads one sequence uses.
pub const LANES: usize = 2;

/// The levels of the hourglass, as indices of its per-level state.
const PRE: usize = 0;
const SHORT: usize = 1;
const POST: usize = 2;

/// Lane `lane`'s share of `0..n`.
fn part(n: usize, lane: usize) -> Range<usize> {
    n * lane / LANES..n * (lane + 1) / LANES
}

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

    /// The columns `cols` of `x·W + b`.
    #[inline(always)]
    fn columns(&self, x: &[f32], cols: Range<usize>, y: &mut [f32]) {
        debug_assert_eq!((x.len(), y.len()), (self.n_in, cols.len()));
        match &self.bias {
            Some(b) => y.copy_from_slice(&b[cols.clone()]),
            None => y.fill(0.0),
        }
        accumulate(&self.weight, self.n_out, cols.start, x, y);
    }

    /// [`HostLinear::columns`] for the columns that `mask` (over all `n_out` columns) marks, or
    /// all of them for `None`; the others are set to −∞.
    #[inline(always)]
    fn columns_where(&self, x: &[f32], cols: Range<usize>, mask: Option<&[bool]>, y: &mut [f32]) {
        let Some(mask) = mask else {
            self.columns(x, cols, y);
            return;
        };
        y.fill(f32::NEG_INFINITY);
        let mask = &mask[cols.clone()];
        let mut start = 0;
        while start < mask.len() {
            if !mask[start] {
                start += 1;
                continue;
            }
            let end = mask[start..].iter().position(|&m| !m).map_or(mask.len(), |k| start + k);
            self.columns(x, cols.start + start..cols.start + end, &mut y[start..end]);
            start = end;
        }
    }

    /// The share of `x·W + b` from the rows `rows` (`x` holds just those inputs), with the bias
    /// only where `bias` is set: `y = [b] + Σ_{i ∈ rows} xᵢ·W[i, :]`.
    #[inline(always)]
    fn rows(&self, x: &[f32], rows: Range<usize>, bias: bool, y: &mut [f32]) {
        debug_assert_eq!((x.len(), y.len()), (rows.len(), self.n_out));
        match (&self.bias, bias) {
            (Some(b), true) => y.copy_from_slice(b),
            _ => y.fill(0.0),
        }
        let n = self.n_out;
        accumulate(&self.weight[rows.start * n..rows.end * n], n, 0, x, y);
    }
}

/// `y += x · W[:, from..from + y.len()]` for a row-major `W` of `n` columns, four rows at a
/// time (so each output is loaded and stored once per four rows). Plain multiplies and adds:
/// fused multiply-adds (`f32::mul_add`) were slower here (docs/BENCHMARKS.md).
#[inline(always)]
fn accumulate(weight: &[f32], n: usize, from: usize, x: &[f32], y: &mut [f32]) {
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
        crate::fused::norm_row(x, &self.gamma, self.beta.as_deref(), y);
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
    /// context live in each [`Lane`]).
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

/// Keys and values of some heads of one attention layer: per head, the keys transposed,
/// `[head_dim, capacity]` (token `t`'s key is column `t`, so a query's scores are one
/// row-times-matrix product, like a linear layer's), and the values `[tokens, head_dim]`.
#[derive(Clone, Debug, Default)]
struct HeadCache {
    keys: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
    capacity: usize,
    len: usize,
}

impl HeadCache {
    fn with_capacity(n_heads: usize, capacity: usize, head_dim: usize) -> Self {
        Self {
            keys: vec![vec![0.0; head_dim * capacity]; n_heads],
            values: (0..n_heads).map(|_| Vec::with_capacity(capacity * head_dim)).collect(),
            capacity,
            len: 0,
        }
    }

    /// A full cache of the per-head `[tokens, head_dim]` rows `keys` and `values`.
    fn from_rows(keys: Vec<Vec<f32>>, values: Vec<Vec<f32>>, head_dim: usize) -> Self {
        let len = values.first().map_or(0, |v| v.len() / head_dim);
        let mut cache = Self { keys: Vec::new(), values, capacity: len, len };
        cache.keys = keys
            .iter()
            .map(|rows| {
                let mut t = vec![0.0; rows.len()];
                for (token, key) in rows.chunks_exact(head_dim).enumerate() {
                    for (i, &k) in key.iter().enumerate() {
                        t[i * len + token] = k;
                    }
                }
                t
            })
            .collect();
        cache
    }

    /// The heads `heads` of this cache.
    fn heads(&self, heads: Range<usize>) -> Self {
        Self { keys: self.keys[heads.clone()].to_vec(), values: self.values[heads].to_vec(), capacity: self.capacity, len: self.len }
    }

    /// Appends one token's keys and values (`[heads, head_dim]` each).
    #[inline(always)]
    fn push(&mut self, k: &[f32], v: &[f32]) {
        debug_assert!(self.len < self.capacity);
        let dh = k.len() / self.keys.len().max(1);
        for (j, (keys, values)) in self.keys.iter_mut().zip(&mut self.values).enumerate() {
            for (i, &ki) in k[j * dh..(j + 1) * dh].iter().enumerate() {
                keys[i * self.capacity + self.len] = ki;
            }
            values.extend_from_slice(&v[j * dh..(j + 1) * dh]);
        }
        self.len += 1;
    }

    /// Attention of head `j` with the query `q`, into `out`.
    #[inline(always)]
    fn attend(&self, j: usize, q: &[f32], scores: &mut Vec<f32>, out: &mut [f32]) {
        attend(q, &self.keys[j], self.capacity, self.len, &self.values[j], scores, out);
    }
}

/// The hourglass's weights on the host.
#[derive(Debug)]
struct Weights {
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

/// The hourglass's weights on the host, read once from a model on any device (cheap to clone:
/// the clones share the weights).
#[derive(Clone, Debug)]
pub struct HostHourglass {
    weights: Arc<Weights>,
}

/// A decoder context's keys and values on the host ([`HostHourglass::read_context`]), per
/// block of each level, for the decoder that read it.
#[derive(Clone, Debug)]
pub struct HostContext {
    levels: [Vec<Option<HeadCache>>; 3],
    weights: Arc<Weights>,
}

/// What every thread of a sequence keeps whole: the residual streams and a step's input and
/// output vectors.
#[derive(Clone, Debug)]
struct Replica {
    position: usize,
    /// Per block of each level, whether it cross-attends to a context.
    cross: [Vec<bool>; 3],
    x: Vec<f32>,
    /// The short level's residual stream.
    s: Vec<f32>,
    /// The last three pre-block outputs, oldest first (zeros before position 0).
    recent: Vec<f32>,
    /// The upsampled group of the current short token, `[3, width]`.
    expanded: Vec<f32>,
    normed: Vec<f32>,
    logits: Vec<f32>,
}

/// One lane's share of a sequence: its heads' context keys and values and caches, and its
/// scratch buffers, sized once.
#[derive(Debug)]
struct Lane {
    index: usize,
    heads: Range<usize>,
    /// Per block of each level: the context's keys and values of this lane's heads.
    context: [Vec<Option<HeadCache>>; 3],
    caches: [Vec<HeadCache>; 3],
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    attended: Vec<f32>,
    hidden: Vec<f32>,
    scores: Vec<f32>,
    /// This lane's result of the current phase.
    out: Vec<f32>,
}

/// The lanes a thread runs: both, or one with the link to the thread that runs the other.
#[derive(Debug)]
enum Lanes {
    Both(Box<[Lane; LANES]>),
    One(Box<Lane>, Link),
}

/// The per-sequence state of [`HostHourglass::step`]. With two threads it owns the helper
/// thread, which it stops and joins when dropped. After a step that failed, start afresh.
#[derive(Debug)]
pub struct HostState {
    replica: Replica,
    lanes: Lanes,
    helper: Option<JoinHandle<()>>,
}

impl HostState {
    /// Tokens fed so far.
    pub fn position(&self) -> usize {
        self.replica.position
    }

    /// Threads this sequence decodes on.
    pub fn threads(&self) -> usize {
        match self.lanes {
            Lanes::Both(_) => 1,
            Lanes::One(..) => LANES,
        }
    }
}

impl Drop for HostState {
    fn drop(&mut self) {
        if let Lanes::One(_, link) = &self.lanes {
            link.shared.stopped.store(true, Ordering::Release);
            if let Some(peer) = &link.peer {
                peer.unpark();
            }
        }
        if let Some(helper) = self.helper.take() {
            // A helper that panicked has already stopped; its panic is not this thread's.
            let _ = helper.join();
        }
    }
}

/// One part of a step: the same on every thread, with each lane's share in between.
#[derive(Clone, Copy, Debug)]
enum Phase {
    SelfAttention { level: usize, block: usize },
    CrossAttention { level: usize, block: usize },
    FeedForward { level: usize, block: usize },
    Shorten,
    Upsample,
    Head,
}

impl HostHourglass {
    /// Reads `decoder`'s weights back to the host.
    pub fn new(decoder: &Hourglass) -> Self {
        let blocks = |bs: &[Block]| bs.iter().map(HostBlock::new).collect();
        let dh = decoder.head_dim();
        let max = decoder.max_tokens;
        let weights = Weights {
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
        };
        Self { weights: Arc::new(weights) }
    }

    /// Longest sequence this decoder takes.
    pub fn max_tokens(&self) -> usize {
        self.weights.max_tokens
    }

    /// A fresh state for one sequence with the encoder context `context` (from
    /// [`AnchorModel::context`](crate::AnchorModel::context) of a batch of one), decoded on the
    /// calling thread.
    ///
    /// # Errors
    /// [`ModelError::Config`] for a context of a batch other than one, or of another model.
    pub fn start(&self, context: &DecoderContext) -> Result<HostState, ModelError> {
        self.start_threads(context, 1)
    }

    /// [`HostHourglass::start`] on `threads` threads: 1 runs both lanes on the calling thread;
    /// 2 or more run the second lane on a helper thread of this state (no more than [`LANES`]
    /// are used); 0 takes one per available core. The logits are the same for every count.
    ///
    /// # Errors
    /// As [`HostHourglass::start`], and [`ModelError::Thread`] if the helper thread cannot be
    /// started.
    pub fn start_threads(&self, context: &DecoderContext, threads: usize) -> Result<HostState, ModelError> {
        self.start_from(&self.read_context(context)?, threads)
    }

    /// `context`'s keys and values read to the host once, for any number of sequences
    /// ([`HostHourglass::start_from`]): the draws of one point cloud share them.
    ///
    /// # Errors
    /// As [`HostHourglass::start`].
    pub fn read_context(&self, context: &DecoderContext) -> Result<HostContext, ModelError> {
        let w = &*self.weights;
        let (h, dh) = (w.n_heads, w.head_dim());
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
                            Ok(HeadCache::from_rows(split(to_vec(k.clone())), split(to_vec(v.clone())), dh))
                        })
                        .transpose()
                })
                .collect()
        };
        let levels = [read(&context.pre, w.pre.len())?, read(&context.short, w.short.len())?, read(&context.post, w.post.len())?];
        Ok(HostContext { levels, weights: Arc::clone(&self.weights) })
    }

    /// [`HostHourglass::start_threads`] from a context already on the host: the same state,
    /// without reading the context again.
    ///
    /// # Errors
    /// [`ModelError::Config`] for a context read by another decoder; [`ModelError::Thread`] as
    /// [`HostHourglass::start_threads`].
    pub fn start_from(&self, context: &HostContext, threads: usize) -> Result<HostState, ModelError> {
        if !Arc::ptr_eq(&context.weights, &self.weights) {
            return Err(ModelError::Config("a host context read by another decoder".into()));
        }
        let w = &*self.weights;
        let (h, dh, d) = (w.n_heads, w.head_dim(), w.width);
        let context = &context.levels;
        let levels = [&w.pre, &w.short, &w.post];
        let max = w.max_tokens;
        let n_context = context.iter().flatten().flatten().map(|c| c.len).max().unwrap_or(0);
        let lane = |index: usize| {
            let heads = part(h, index);
            let share = |c: &Option<HeadCache>| c.as_ref().map(|c| c.heads(heads.clone()));
            let caches = |n: usize, t: usize| (0..n).map(|_| HeadCache::with_capacity(heads.len(), t, dh)).collect();
            let d_ff = levels.iter().flat_map(|l| l.iter()).map(|b| part(b.up.n_out, index).len()).max().unwrap_or(0);
            let out = d.max(part(SHORTEN * d, index).len()).max(part(w.vocab, index).len());
            Lane {
                index,
                heads: heads.clone(),
                context: [0, 1, 2].map(|l| context[l].iter().map(share).collect()),
                caches: [caches(w.pre.len(), max), caches(w.short.len(), max.div_ceil(SHORTEN)), caches(w.post.len(), max)],
                q: vec![0.0; heads.len() * dh],
                k: vec![0.0; heads.len() * dh],
                v: vec![0.0; heads.len() * dh],
                attended: vec![0.0; heads.len() * dh],
                hidden: vec![0.0; d_ff],
                scores: Vec::with_capacity(max.max(n_context)),
                out: Vec::with_capacity(out),
            }
        };
        let replica = Replica {
            position: 0,
            cross: [0, 1, 2].map(|l| levels[l].iter().zip(&context[l]).map(|(b, c)| b.cross.is_some() && c.is_some()).collect()),
            x: vec![0.0; d],
            s: vec![0.0; d],
            recent: vec![0.0; SHORTEN * d],
            expanded: vec![0.0; SHORTEN * d],
            normed: vec![0.0; d],
            logits: vec![0.0; w.vocab],
        };
        let threads = if threads == 0 { thread::available_parallelism().map_or(1, usize::from) } else { threads };
        if threads < 2 {
            return Ok(HostState { replica, lanes: Lanes::Both(Box::new([lane(0), lane(1)])), helper: None });
        }
        let shared = Arc::new(Shared::default());
        let link = |lane: usize| Link { shared: Arc::clone(&shared), lane, phase: 0, exchanges: 0, peer: None };
        let (weights, mut helper_replica, mut helper_lanes) = (Arc::clone(&self.weights), replica.clone(), Lanes::One(Box::new(lane(1)), link(1)));
        let stop = StopOnExit(Arc::clone(&shared));
        let helper = thread::Builder::new()
            .name("quadlink-host-decoder".into())
            .spawn(move || {
                let _stop = stop;
                weights.serve(&mut helper_replica, &mut helper_lanes);
            })
            .map_err(|e| ModelError::Thread(format!("cannot start the host decoder's helper thread: {e}")))?;
        let mut main = link(0);
        main.peer = Some(helper.thread().clone());
        Ok(HostState { replica, lanes: Lanes::One(Box::new(lane(0)), main), helper: Some(helper) })
    }

    /// Feeds the next token and returns the logits of the token after it (`vocab` values):
    /// the same numbers as row `position` of [`Hourglass::forward`].
    ///
    /// # Errors
    /// [`ModelError::Config`] for a token outside the vocabulary or a step past
    /// [`HostHourglass::max_tokens`]; [`ModelError::Thread`] if the helper thread stopped.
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
        let w = &*self.weights;
        if let Some(mask) = allowed
            && mask.len() != w.vocab
        {
            return Err(ModelError::Config(format!("a mask of {} flags for a vocabulary of {}", mask.len(), w.vocab)));
        }
        if state.replica.position >= w.max_tokens {
            return Err(ModelError::Config(format!("decoding past the model's {} tokens", w.max_tokens)));
        }
        if token as usize >= w.vocab {
            return Err(ModelError::Config(format!("token {token} outside the vocabulary of {}", w.vocab)));
        }
        let HostState { replica, lanes, .. } = state;
        if let Lanes::One(_, link) = lanes {
            link.send(token, allowed);
        }
        // Everything below is inlined into one function compiled for the best instruction set
        // this CPU has (AVX-512 or AVX2 registers where present); the arithmetic, and so the
        // result, is the same on every one.
        w.arch.dispatch(Step { weights: w, token: token as usize, mask: allowed, replica, lanes })?;
        Ok(&state.replica.logits)
    }
}

impl Weights {
    fn head_dim(&self) -> usize {
        self.width / self.n_heads
    }

    fn blocks(&self, level: usize) -> &[HostBlock] {
        match level {
            PRE => &self.pre,
            SHORT => &self.short,
            _ => &self.post,
        }
    }

    /// The helper thread's loop: one step per token the main thread sends, until it stops.
    fn serve(&self, replica: &mut Replica, lanes: &mut Lanes) {
        let mut mask = Vec::new();
        loop {
            let Lanes::One(_, link) = lanes else { return };
            let Ok((token, masked)) = link.receive(&mut mask) else { return };
            let step = Step { weights: self, token: token as usize, mask: masked.then_some(mask.as_slice()), replica: &mut *replica, lanes: &mut *lanes };
            if self.arch.dispatch(step).is_err() {
                return;
            }
        }
    }

    /// One step, after [`HostHourglass::step_masked`] checked its input.
    #[inline(always)]
    fn step_inline(&self, token: usize, mask: Option<&[bool]>, rep: &mut Replica, lanes: &mut Lanes) -> Result<(), ModelError> {
        let t = rep.position;
        let d = self.width;
        rep.x.copy_from_slice(&self.embedding[token * d..(token + 1) * d]);
        self.level_step(PRE, t, rep, lanes)?;
        rep.recent.copy_within(d.., 0);
        rep.recent[(SHORTEN - 1) * d..].copy_from_slice(&rep.x);
        if t % SHORTEN == 0 {
            // Short token j = t / 3 merges h[t−2], h[t−1], h[t]; `recent` holds zeros before 0.
            self.phase(Phase::Shorten, t, None, rep, lanes)?;
            self.level_step(SHORT, t, rep, lanes)?;
            self.phase(Phase::Upsample, t, None, rep, lanes)?;
        }
        let i = t % SHORTEN;
        add(&mut rep.x, &rep.expanded[i * d..(i + 1) * d]);
        self.level_step(POST, t, rep, lanes)?;
        self.phase(Phase::Head, t, mask, rep, lanes)?;
        rep.position += 1;
        Ok(())
    }

    /// The blocks of one level ([`Block::step`]): `r += SelfAttn(LN(r))`,
    /// `r += CrossAttn(LN(r), C)`, `r += FF(LN(r))` for its residual stream `r`.
    #[inline(always)]
    fn level_step(&self, level: usize, t: usize, rep: &mut Replica, lanes: &mut Lanes) -> Result<(), ModelError> {
        for block in 0..self.blocks(level).len() {
            self.phase(Phase::SelfAttention { level, block }, t, None, rep, lanes)?;
            if rep.cross[level][block] {
                self.phase(Phase::CrossAttention { level, block }, t, None, rep, lanes)?;
            }
            self.phase(Phase::FeedForward { level, block }, t, None, rep, lanes)?;
        }
        Ok(())
    }

    /// One phase: what comes before the lanes, each lane's share, and their combination, on
    /// one thread or in lockstep on two.
    #[inline(always)]
    fn phase(&self, phase: Phase, t: usize, mask: Option<&[bool]>, rep: &mut Replica, lanes: &mut Lanes) -> Result<(), ModelError> {
        self.prologue(phase, rep);
        match lanes {
            Lanes::Both(both) => {
                for lane in both.iter_mut() {
                    self.share(phase, t, mask, rep, lane);
                }
                self.combine(phase, rep, [&both[0].out, &both[1].out]);
            }
            Lanes::One(lane, link) => {
                self.share(phase, t, mask, rep, lane);
                let other = link.exchange(&lane.out)?;
                let parts = if lane.index == 0 { [&lane.out[..], &other[..]] } else { [&other[..], &lane.out[..]] };
                self.combine(phase, rep, parts);
            }
        }
        Ok(())
    }

    /// The layer norm a phase starts with, into `rep.normed`.
    #[inline(always)]
    fn prologue(&self, phase: Phase, rep: &mut Replica) {
        let Replica { x, s, normed, .. } = rep;
        let stream = |level: usize| if level == SHORT { &*s } else { &*x };
        match phase {
            Phase::SelfAttention { level, block } => self.blocks(level)[block].norm_self.forward(stream(level), normed),
            Phase::CrossAttention { level, block } => {
                if let Some((norm, ..)) = &self.blocks(level)[block].cross {
                    norm.forward(stream(level), normed);
                }
            }
            Phase::FeedForward { level, block } => self.blocks(level)[block].norm_ff.forward(stream(level), normed),
            Phase::Shorten | Phase::Upsample => {}
            Phase::Head => self.norm.forward(x, normed),
        }
    }

    /// One lane's share of a phase, into `lane.out`.
    #[inline(always)]
    fn share(&self, phase: Phase, t: usize, mask: Option<&[bool]>, rep: &Replica, lane: &mut Lane) {
        let (d, dh) = (self.width, self.head_dim());
        let Lane { index, heads, context, caches, q, k, v, attended, hidden, scores, out } = lane;
        let cols = heads.start * dh..heads.end * dh;
        let first = *index == 0;
        match phase {
            Phase::SelfAttention { level, block } => {
                let a = &self.blocks(level)[block].self_attention;
                let rope = self.rope_at(level, t);
                a.query.columns(&rep.normed, cols.clone(), q);
                a.key.columns(&rep.normed, cols.clone(), k);
                a.value.columns(&rep.normed, cols.clone(), v);
                for (q, k) in q.chunks_exact_mut(dh).zip(k.chunks_exact_mut(dh)) {
                    rotate(q, rope);
                    rotate(k, rope);
                }
                let cache = &mut caches[level][block];
                cache.push(k, v);
                for (j, (q, out)) in q.chunks_exact(dh).zip(attended.chunks_exact_mut(dh)).enumerate() {
                    cache.attend(j, q, scores, out);
                }
                out.resize(d, 0.0);
                a.output.rows(attended, cols, first, out);
            }
            Phase::CrossAttention { level, block } => {
                out.resize(d, 0.0);
                let (Some((_, query, output)), Some(ctx)) = (&self.blocks(level)[block].cross, &context[level][block]) else {
                    // Never reached: the phase runs only for blocks with both.
                    out.fill(0.0);
                    return;
                };
                query.columns(&rep.normed, cols.clone(), q);
                for (j, (q, out)) in q.chunks_exact(dh).zip(attended.chunks_exact_mut(dh)).enumerate() {
                    ctx.attend(j, q, scores, out);
                }
                output.rows(attended, cols, first, out);
            }
            Phase::FeedForward { level, block } => {
                let b = &self.blocks(level)[block];
                let f = part(b.up.n_out, *index);
                let h = &mut hidden[..f.len()];
                b.up.columns(&rep.normed, f.clone(), h);
                crate::erf::gelu_in_place(h);
                out.resize(d, 0.0);
                b.down.rows(h, f, first, out);
            }
            Phase::Shorten => {
                let c = part(d, *index);
                out.resize(c.len(), 0.0);
                self.shorten.columns(&rep.recent, c, out);
            }
            Phase::Upsample => {
                let c = part(SHORTEN * d, *index);
                out.resize(c.len(), 0.0);
                self.upsample.columns(&rep.s, c, out);
            }
            Phase::Head => {
                let c = part(self.vocab, *index);
                out.resize(c.len(), 0.0);
                self.head.columns_where(&rep.normed, c, mask, out);
            }
        }
    }

    /// Combines the lanes' shares of a phase, in lane order.
    #[inline(always)]
    fn combine(&self, phase: Phase, rep: &mut Replica, [p0, p1]: [&[f32]; LANES]) {
        let Replica { x, s, expanded, logits, .. } = rep;
        let concat = |y: &mut [f32]| {
            let (a, b) = y.split_at_mut(p0.len());
            a.copy_from_slice(p0);
            b.copy_from_slice(p1);
        };
        match phase {
            Phase::SelfAttention { level, .. } | Phase::CrossAttention { level, .. } | Phase::FeedForward { level, .. } => {
                let stream = if level == SHORT { s } else { x };
                for ((r, a), b) in stream.iter_mut().zip(p0).zip(p1) {
                    *r += a + b;
                }
            }
            Phase::Shorten => concat(s),
            Phase::Upsample => concat(expanded),
            Phase::Head => concat(logits),
        }
    }

    /// The RoPE row of step `t` at `level`.
    fn rope_at(&self, level: usize, t: usize) -> (&[f32], &[f32]) {
        let (tables, position) = if level == SHORT { (&self.rope_short, t / SHORTEN) } else { (&self.rope, t) };
        let dh = self.head_dim();
        let r = position * dh..(position + 1) * dh;
        (&tables.0[r.clone()], &tables.1[r])
    }
}

/// One [`Weights::step_inline`] as a [`pulp::WithSimd`] operation. A closure would do, but its
/// body is a function of its own that LLVM need not inline into the dispatched function, and
/// then it runs as baseline SSE2 code: `perf annotate` showed `mulps %xmm` in the hot loop, and
/// the same binary decoded 176–194 tokens/s that way against 363–482 with this struct
/// (docs/BENCHMARKS.md). `with_simd` and everything it calls are `#[inline(always)]`, so the
/// whole step is compiled inside the dispatched function.
struct Step<'a> {
    weights: &'a Weights,
    token: usize,
    mask: Option<&'a [bool]>,
    replica: &'a mut Replica,
    lanes: &'a mut Lanes,
}

impl pulp::WithSimd for Step<'_> {
    type Output = Result<(), ModelError>;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Self::Output {
        self.weights.step_inline(self.token, self.mask, self.replica, self.lanes)
    }
}

/// A flag on a cache line of its own, so the two threads' flags do not share one.
#[derive(Debug, Default)]
#[repr(align(128))]
struct Flag(AtomicU64);

/// The token a step is for, from the main thread to the helper.
#[derive(Debug, Default)]
struct Command {
    token: u32,
    masked: bool,
    mask: Vec<bool>,
}

/// What the two threads of a sequence share.
#[derive(Debug, Default)]
struct Shared {
    /// Per lane, the number of the last phase its thread published.
    published: [Flag; LANES],
    /// Each lane's share of the last two exchanges (by parity), so a thread never writes a
    /// share the other may still be reading: it reuses a slot only after the other published
    /// the exchange in between, which it does after reading.
    slots: [[Mutex<Vec<f32>>; LANES]; 2],
    command: Mutex<Command>,
    /// Set when either side stops (the state dropped, or the helper returned or panicked).
    stopped: AtomicBool,
}

/// Sets [`Shared::stopped`] when the helper thread ends, however it ends.
struct StopOnExit(Arc<Shared>);

impl Drop for StopOnExit {
    fn drop(&mut self) {
        self.0.stopped.store(true, Ordering::Release);
    }
}

/// One thread's end of the handshake. Both threads run the same phases in the same order, so
/// their counters agree.
#[derive(Debug)]
struct Link {
    shared: Arc<Shared>,
    lane: usize,
    /// Phases passed (commands and exchanges).
    phase: u64,
    exchanges: u64,
    /// The helper thread, woken when a command is sent (main thread only).
    peer: Option<Thread>,
}

/// How long a wait spins before it sleeps in short naps: longer than any phase of a step, far
/// shorter than a pause between steps worth sleeping through.
const SPIN: Duration = Duration::from_micros(200);
const NAP: Duration = Duration::from_micros(200);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Link {
    fn publish(&mut self) {
        self.phase += 1;
        self.shared.published[self.lane].0.store(self.phase, Ordering::Release);
    }

    /// Waits until lane `lane`'s thread has published phase `phase`.
    fn wait(&self, lane: usize, phase: u64) -> Result<(), ModelError> {
        let flag = &self.shared.published[lane].0;
        let start = Instant::now();
        let mut spins = 0u32;
        loop {
            if flag.load(Ordering::Acquire) >= phase {
                return Ok(());
            }
            if self.shared.stopped.load(Ordering::Acquire) {
                return Err(ModelError::Thread("the host decoder's other thread stopped".into()));
            }
            spins = spins.wrapping_add(1);
            if spins % 64 != 0 || start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                thread::park_timeout(NAP);
            }
        }
    }

    /// Publishes this lane's share of the current exchange and returns the other lane's.
    fn exchange(&mut self, own: &[f32]) -> Result<MutexGuard<'_, Vec<f32>>, ModelError> {
        let parity = (self.exchanges % 2) as usize;
        self.exchanges += 1;
        {
            let mut slot = lock(&self.shared.slots[parity][self.lane]);
            slot.clear();
            slot.extend_from_slice(own);
        }
        self.publish();
        let other = 1 - self.lane;
        self.wait(other, self.phase)?;
        Ok(lock(&self.shared.slots[parity][other]))
    }

    /// The main thread's side of a step's start.
    fn send(&mut self, token: u32, mask: Option<&[bool]>) {
        {
            let mut command = lock(&self.shared.command);
            command.token = token;
            command.masked = mask.is_some();
            command.mask.clear();
            command.mask.extend_from_slice(mask.unwrap_or(&[]));
        }
        self.publish();
        if let Some(peer) = &self.peer {
            peer.unpark();
        }
    }

    /// The helper's side: waits for the next step's token (and mask, into `mask`).
    fn receive(&mut self, mask: &mut Vec<bool>) -> Result<(u32, bool), ModelError> {
        self.phase += 1;
        self.wait(0, self.phase)?;
        let command = lock(&self.shared.command);
        mask.clear();
        mask.extend_from_slice(&command.mask);
        Ok((command.token, command.masked))
    }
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

/// Scaled dot-product attention of one query over the first `len` keys (`keys`: transposed,
/// `[head_dim, capacity]`) and values (`[tokens, head_dim]`).
#[inline(always)]
fn attend(q: &[f32], keys: &[f32], capacity: usize, len: usize, values: &[f32], scores: &mut Vec<f32>, out: &mut [f32]) {
    let dh = q.len();
    let scale = (1.0 / (dh as f64).sqrt()) as f32;
    scores.clear();
    scores.resize(len, 0.0);
    accumulate(keys, capacity, 0, q, scores);
    let mut max = f32::NEG_INFINITY;
    for s in scores.iter_mut() {
        *s *= scale;
        max = max.max(*s);
    }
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

/// `x += y`.
#[inline(always)]
fn add(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}
