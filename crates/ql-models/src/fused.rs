//! Attention, the linear layer and the next-token loss as single autodiff operations with their
//! own backward passes.
//!
//! burn 0.22.1's autodiff records an expression as the operations it is written with. Attention
//! becomes a matrix product, a scale, a mask, the softmax (max, subtract, `exp`, sum and divide,
//! or [`softmax_last`]'s multiplications) and a second matrix product; the loss becomes
//! `log_softmax` (max, subtract, `exp`, sum, `log`, subtract) and a gather. Every step keeps its
//! inputs and has its own backward pass, over the largest tensors of a training step: the
//! `[batch, heads, queries, keys]` attention scores and the `[batch, tokens, vocabulary]`
//! logits. burn's fused `attention` operation has no backward pass in 0.22.1 (its autodiff
//! falls back to the same composition).
//!
//! Here each is one operation, a burn backend extension ([`FusedOps`], burn's `extension`
//! feature), and keeps what its backward pass needs.
//!
//! **Attention** ([`sdpa`]) runs on the host, one task per head: `P = softmax(s · q kᵀ)`
//! (masked) and `O = P v`, with the matrix products of `gemm.rs` into buffers the
//! operation owns, the `[queries, keys]` weights of all heads kept for the backward pass:
//!
//! ```text
//! dV = Pᵀ dO        dP = dO Vᵀ        D = rowsum(dO ⊙ O)   (= rowsum(P ⊙ dP))
//! dS = P ⊙ (dP − D) dQ = s · dS K     dK = s · dSᵀ Q
//! ```
//!
//! four matrix products and one pass over each head's scores. Hidden keys have `P = 0`, so they
//! get no gradient, as with the composed mask. Its value agrees with [`sdpa_reference`]'s to
//! rounding (another matrix-product kernel, another `exp`).
//!
//! **The linear layer** ([`linear`]): `y = x W + b` as host matrix products over blocks of 128
//! rows, backward `dx = dy Wᵀ`, `dW = xᵀ dy` and `db = Σ dy` over the rows. burn's flex
//! allocates each product's output as a zero-filled byte vector and then copies it into an
//! aligned buffer, on the calling thread, while the other core waits.
//!
//! **The loss** ([`target_nll`]) is `−log softmax(x)[target]` per row, on the host, parallel
//! over rows: `nll = log Σ exp(x − max x) + max x − x[target]`, with the softmax `p` of the
//! same pass kept; backward, `dx = g · (p − onehot(target))`, in place over `p`.
//!
//! The extension runs on flex and ndarray, with or without autodiff. On wgpu, whose tensors go
//! through burn's kernel fusion, and for tensors that are not `f32`, every function here runs
//! its reference. The tests `fused_attention_matches_the_composed_reference`,
//! `fused_linear_matches_burn_and_does_not_depend_on_the_thread_count` and
//! `fused_loss_matches_log_softmax` hold the two paths to each other in value and gradient.
//!
//! **Host kernels.** Three more operations run as `f32` loops on the host, parallel with rayon,
//! because flex runs their compositions (or, for GELU, burn's own operation) on one thread
//! while the other core waits:
//! - [`layer_norm`]: burn records `LayerNorm` as ten steps with their backward passes; here
//!   one pass keeps `x̂` and each row's `1/√(var + ε)`, and the backward pass is
//!   `dx = r · (g − mean(g) − x̂ · mean(g ⊙ x̂))` with `g = dy ⊙ γ`, plus `dγ` and `dβ`;
//! - [`gelu`]: the exact (`erf`) GELU and its slope `Φ(x) + x φ(x)`;
//! - [`rotate`]: the rotary rotation; its backward pass is the rotation back.
//!
//! Tasks have a fixed size (rows, elements or heads), and partial sums are added in task order,
//! so the results are the same on any number of threads; the tests of attention and of the
//! linear layer, and the test
//! `fused_norm_and_gelu_match_burn_and_do_not_depend_on_the_thread_count` and its rotation
//! counterpart run them on one and on three. The kernels read a contiguous flex tensor in place,
//! even where other tensors share its buffer (`HostTensor`), and hand their results back to
//! burn without a copy.
//!
//! [`softmax_last`]: crate::layers::softmax_last

// The extension's generated dispatch names ndarray's backend type, deprecated upstream and kept
// on purpose (see `crate::backend`); an item-level `allow` does not reach the generated code.
#![allow(deprecated)]

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Dispatch, TensorMetadata, backend_extension};
#[cfg(any(feature = "flex", feature = "ndarray"))]
use burn::backend::DispatchDevice;
use burn::tensor::activation::log_softmax;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Bool, DType, Device, Int, Shape, Tensor, TensorData, try_read_sync};
use rayon::prelude::*;

use crate::gemm::{Mat, matmul, matmul_strided};
use crate::layers::{LAYER_NORM_EPS, MASKED, softmax_last};

/// The fused operations, on every backend that the public functions here send them to.
#[backend_extension(Flex: cfg(feature = "flex"), NdArray: cfg(feature = "ndarray"), Autodiff)]
pub trait FusedOps: Backend {
    /// `softmax(q kᵀ / √head_dim, masked) v`: `q` is `[batch, heads, queries, head_dim]`, `k`
    /// and `v` `[batch, heads, keys, head_dim]`; `causal` hides key `j > i` from query `i`.
    // A build with neither CPU backend (wgpu only) compiles no body of this method.
    #[cfg_attr(not(any(feature = "flex", feature = "ndarray")), allow(unused_variables))]
    fn sdpa(q: FloatTensor<Self>, k: FloatTensor<Self>, v: FloatTensor<Self>, causal: bool) -> FloatTensor<Self> {
        attention_forward::<Self>(q, k, v, causal).0
    }

    /// `−log softmax(logits)[target]` over the last axis: `logits` `[batch, tokens, vocab]`,
    /// `targets` `[batch, tokens, 1]`, the result `[batch, tokens, 1]`.
    fn target_nll(logits: FloatTensor<Self>, targets: IntTensor<Self>) -> FloatTensor<Self> {
        nll_forward::<Self>(logits, targets).0
    }

    /// Layer normalisation over the last axis with scale `gamma` and shift `beta` (both
    /// `[width]`) and ε = [`LAYER_NORM_EPS`]: an `f32` host kernel, parallel over rows.
    fn norm_rows(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let (y, ..) = norm_forward(values(&host_data::<Self>(x)), &host::<Self>(gamma), &host::<Self>(beta));
        device_tensor::<Self>(y, shape, &device)
    }

    /// Rotary positions: each pair `(i, i + head_dim/2)` of a row of `x` (`[.., positions,
    /// head_dim]`) turned by its angle, whose cosine and sine `cos` and `sin` (`[positions,
    /// head_dim]`, each frequency written twice) hold: an `f32` host kernel, parallel over rows.
    fn rotate(x: FloatTensor<Self>, cos: FloatTensor<Self>, sin: FloatTensor<Self>) -> FloatTensor<Self> {
        rotated::<Self>(x, &host::<Self>(cos), &host::<Self>(sin), false)
    }

    /// `x W + b` over the last axis of `x` (`[.., d_in]`), with `weight` `[d_in, d_out]` and
    /// `bias` `[d_out]`: `f32` host matrix products, parallel over blocks of rows.
    fn linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let [d_in, d_out] = weight.shape().dims::<2>();
        let (x, weight, bias) = (host_data::<Self>(x), host_data::<Self>(weight), host_data::<Self>(bias));
        let y = linear_forward(values(&x), values(&weight), values(&bias), d_in, d_out);
        device_tensor::<Self>(y, with_last(shape, d_out), &device)
    }

    /// GELU (the exact, `erf` form), element by element: an `f32` host kernel, parallel.
    fn gelu_exact(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let y = gelu_host(values(&host_data::<Self>(x)));
        device_tensor::<Self>(y, shape, &device)
    }
}

#[cfg(feature = "flex")]
impl FusedOps for burn::backend::Flex {}

#[cfg(feature = "ndarray")]
impl FusedOps for burn::backend::NdArray {}

/// Attention's sizes: `pairs` (batch × heads) independent heads of `queries` and `keys` rows,
/// `width` wide.
#[derive(Clone, Copy, Debug)]
struct Heads {
    pairs: usize,
    queries: usize,
    keys: usize,
    width: usize,
}

/// What attention's backward pass keeps, on the host: the inputs, the softmax weights `P` and the
/// output `O`, each head's rows after the other's.
#[derive(Clone, Debug)]
struct AttentionState {
    q: HostTensor,
    k: HostTensor,
    v: HostTensor,
    weights: Vec<f32>,
    output: Vec<f32>,
    heads: Heads,
    causal: bool,
}

/// Attention's forward pass on the host, one task per head: `P = softmax(s · q kᵀ)` (masked),
/// then `O = P v`. Returns the output tensor and what the backward pass needs.
fn attention_forward<B: Backend>(
    q: FloatTensor<B>,
    k: FloatTensor<B>,
    v: FloatTensor<B>,
    causal: bool,
) -> (FloatTensor<B>, AttentionState) {
    let (shape, device) = (q.shape(), q.device());
    let [b, h, queries, width] = shape.dims::<4>();
    let keys = k.shape().dims::<4>()[2];
    assert!(!causal || queries == keys, "causal attention needs as many keys as queries");
    let heads = Heads { pairs: b * h, queries, keys, width };
    let (q, k, v) = (host_data::<B>(q), host_data::<B>(k), host_data::<B>(v));
    let (qs, ks, vs) = (values(&q), values(&k), values(&v));
    let (mut weights, mut output) = (zeros(heads.pairs * queries * keys), zeros(heads.pairs * queries * width));
    let s = scale(width) as f32;
    weights.par_chunks_mut((queries * keys).max(1)).zip(output.par_chunks_mut((queries * width).max(1))).enumerate().for_each(|(pair, (p, o))| {
        let (q, k, v) = head(qs, ks, vs, heads, pair);
        for QueryBlock { start, rows, seen } in query_blocks(queries, keys, causal) {
            let p = &mut p[start * keys..(start + rows) * keys];
            matmul_strided(s, q.rows(start, rows), k.rows(0, seen).t(), p, keys, false);
            for (i, row) in p.chunks_mut(keys).enumerate() {
                softmax_row(row, if causal { start + i + 1 } else { keys });
            }
            let p = Mat::new(p, rows, keys).cols(0, seen);
            matmul(1.0, p, v.rows(0, seen), &mut o[start * width..(start + rows) * width], false);
        }
    });
    let out = device_tensor::<B>(output.clone(), shape, &device);
    (out, AttentionState { q, k, v, weights, output, heads, causal })
}

/// Queries per block of causal attention: block `b` sees the first `(b + 1) ·` this many keys,
/// so the products skip most of the hidden ones (with 513 queries, 38% of the work).
const CAUSAL_QUERY_BLOCK: usize = 128;

/// The queries `start..start + rows` of one head, which see its first `seen` keys.
#[derive(Clone, Copy, Debug)]
struct QueryBlock {
    start: usize,
    rows: usize,
    seen: usize,
}

/// A head's queries in blocks: all of them at once without a mask, blocks of
/// [`CAUSAL_QUERY_BLOCK`] under the causal one.
fn query_blocks(queries: usize, keys: usize, causal: bool) -> impl Iterator<Item = QueryBlock> {
    let block = if causal { CAUSAL_QUERY_BLOCK } else { queries.max(1) };
    (0..queries).step_by(block).map(move |start| {
        let rows = block.min(queries - start);
        QueryBlock { start, rows, seen: if causal { start + rows } else { keys } }
    })
}

/// Head `pair`'s queries, keys and values.
fn head<'a>(q: &'a [f32], k: &'a [f32], v: &'a [f32], heads: Heads, pair: usize) -> (Mat<'a>, Mat<'a>, Mat<'a>) {
    let Heads { queries, keys, width, .. } = heads;
    let rows = |x: &'a [f32], n: usize| Mat::new(&x[pair * n * width..(pair + 1) * n * width], n, width);
    (rows(q, queries), rows(k, keys), rows(v, keys))
}

/// A row of scores turned into softmax weights over its first `visible` entries; the rest
/// (the causal mask's hidden keys) get weight 0. The maximum and the sum run over eight lanes
/// combined in a fixed order, so that the loops vectorise. Returns the visible entries' maximum
/// and `Σ exp(x − max)` (the loss's log-sum-exp).
fn softmax_row(row: &mut [f32], visible: usize) -> (f32, f32) {
    let (seen, hidden) = row.split_at_mut(visible);
    let max = lanes(seen, f32::NEG_INFINITY, f32::max).into_iter().fold(f32::NEG_INFINITY, f32::max);
    seen.iter_mut().for_each(|x| *x = exp_or_zero(*x - max));
    let sum = lanes(seen, 0.0, |a, b| a + b).iter().sum::<f32>();
    let inv = 1.0 / sum;
    seen.iter_mut().for_each(|x| *x *= inv);
    hidden.fill(0.0);
    (max, sum)
}

/// `values` folded into eight lanes: lane `i` takes the elements at `i`, `i + 8`, … in order.
#[inline(always)]
fn lanes(values: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> [f32; 8] {
    let mut acc = [init; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (a, &x) in acc.iter_mut().zip(chunk) {
            *a = f(*a, x);
        }
    }
    for (a, &x) in acc.iter_mut().zip(rest) {
        *a = f(*a, x);
    }
    acc
}

/// `eˣ` in `f32`, or 0 where it would be below `f32`'s smallest normal number (a softmax weight
/// or a Gaussian that small is 0 to `f32` anyway). Branch-free, so that loops over it
/// vectorise: `eˣ = 2ⁿ · eʳ` with `n = round(x / ln 2)` and `r = x − n ln 2` (ln 2 in two
/// parts), `eʳ` from Cephes' `expf` polynomial. The test `exp_or_zero_matches_libm` holds it to
/// libm's `expf`, which took a third of a training step's samples when called here.
#[inline(always)]
pub(crate) fn exp_or_zero(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 · 2²³: adding and subtracting it rounds to an integer
    let clamped = x.clamp(-87.0, 88.0);
    let n = (clamped * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = clamped - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    let scale = f32::from_bits((((n as i32) + 127) << 23) as u32);
    if x < -87.0 { 0.0 } else { e * scale }
}

/// Attention's backward pass on the host, one task per head (see the module docs): `dq`, `dk`
/// and `dv` for the output's gradient `grad`.
fn attention_backward(state: &AttentionState, grad: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let AttentionState { heads, causal, .. } = *state;
    let Heads { pairs, queries, keys, width } = heads;
    let (qs, ks, vs) = (values(&state.q), values(&state.k), values(&state.v));
    let s = scale(width) as f32;
    let (mut dq, mut dk, mut dv) = (zeros(pairs * queries * width), zeros(pairs * keys * width), zeros(pairs * keys * width));
    let tasks = dq.par_chunks_mut((queries * width).max(1)).zip(dk.par_chunks_mut((keys * width).max(1))).zip(dv.par_chunks_mut((keys * width).max(1)));
    tasks.enumerate().for_each(|(pair, ((dq, dk), dv))| {
        let (q, k, v) = head(qs, ks, vs, heads, pair);
        let p_values = &state.weights[pair * queries * keys..(pair + 1) * queries * keys];
        let p = Mat::new(p_values, queries, keys);
        let rows = pair * queries * width..(pair + 1) * queries * width;
        let (g_values, o_values) = (&grad[rows.clone()], &state.output[rows]);
        let g = Mat::new(g_values, queries, width);
        // Keys a block does not see get nothing from it; dv and dk add up the blocks in order.
        let mut d_scores = vec![0.0; queries * keys];
        for QueryBlock { start, rows, seen } in query_blocks(queries, keys, causal) {
            let (p, g) = (p.rows(start, rows).cols(0, seen), g.rows(start, rows));
            matmul(1.0, p.t(), g, &mut dv[..seen * width], start > 0);
            // dS = P ⊙ (dO vᵀ − rowsum(dO ⊙ O)), row by row in place.
            let ds_values = &mut d_scores[start * keys..(start + rows) * keys];
            matmul_strided(1.0, g, v.rows(0, seen).t(), ds_values, keys, false);
            let block = start * width..(start + rows) * width;
            let rows_of = ds_values.chunks_mut(keys).zip(p_values[start * keys..].chunks(keys));
            for ((ds, p), (g, o)) in rows_of.zip(g_values[block.clone()].chunks(width).zip(o_values[block].chunks(width))) {
                let d: f32 = g.iter().zip(o).map(|(g, o)| g * o).sum();
                ds[..seen].iter_mut().zip(p).for_each(|(ds, &p)| *ds = p * (*ds - d));
            }
            let ds = Mat::new(ds_values, rows, keys).cols(0, seen);
            matmul(s, ds, k.rows(0, seen), &mut dq[start * width..(start + rows) * width], false);
            matmul(s, ds.t(), q.rows(start, rows), &mut dk[..seen * width], start > 0);
        }
    });
    (dq, dk, dv)
}

fn scale(head_dim: usize) -> f64 {
    1.0 / (head_dim as f64).sqrt()
}

/// The loss's forward pass on the host: the per-row loss `[.., 1]` and what its backward pass
/// needs (the softmax and the targets).
fn nll_forward<B: Backend>(logits: FloatTensor<B>, targets: IntTensor<B>) -> (FloatTensor<B>, NllState) {
    let (mut shape, device) = (logits.shape(), logits.device());
    let vocab = shape[shape.num_dims() - 1];
    let logits = host_data::<B>(logits);
    let targets: Vec<i64> = try_read_sync(B::int_into_data(targets)).expect("CPU tensors read synchronously").expect("a CPU tensor reads").iter::<i64>().collect();
    let (nll, softmax) = nll_rows(values(&logits), &targets, vocab);
    *shape.as_mut_slice().last_mut().expect("logits have an axis") = 1;
    (device_tensor::<B>(nll, shape, &device), NllState { softmax, targets, vocab })
}

/// What the loss's backward pass keeps, on the host: each row's softmax and target.
#[derive(Clone, Debug)]
struct NllState {
    softmax: Vec<f32>,
    targets: Vec<i64>,
    vocab: usize,
}

/// Per `vocab`-wide row of `logits`: `p = softmax(x)` and `nll = log Σ exp(x − max x) + max x −
/// x[target]`, with [`softmax_row`].
fn nll_rows(logits: &[f32], targets: &[i64], vocab: usize) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(logits.len(), targets.len() * vocab, "one target per row of logits");
    // The softmax is computed in place over a copy of the logits.
    let (mut nll, mut softmax) = (vec![0.0; targets.len()], par_vec(logits.par_iter().copied()));
    let tasks = nll.par_chunks_mut(ROWS_PER_TASK).zip(softmax.par_chunks_mut(ROWS_PER_TASK * vocab)).zip(logits.par_chunks(ROWS_PER_TASK * vocab));
    tasks.zip(targets.par_chunks(ROWS_PER_TASK)).for_each(|(((nll, p), x), targets)| {
        for (((nll, p), x), &target) in nll.iter_mut().zip(p.chunks_mut(vocab)).zip(x.chunks(vocab)).zip(targets) {
            let target = usize::try_from(target).ok().filter(|&t| t < vocab).unwrap_or_else(|| panic!("target {target} outside a vocabulary of {vocab}"));
            let (max, sum) = softmax_row(p, vocab);
            *nll = sum.ln() + max - x[target];
        }
    });
    (nll, softmax)
}

/// Rows per parallel task of the row-wise host kernels, and elements per task of the
/// element-wise ones. Fixed, so the partial sums, and with them every result, are the same on
/// any number of threads.
const ROWS_PER_TASK: usize = 16;
pub(crate) const ELEMENTS_PER_TASK: usize = 1 << 14;

/// A CPU tensor's values, row-major, copied into a vector the caller owns (in parallel; moved
/// out without a copy where burn's tensor is unshared and its buffer is a `Vec<f32>`'s).
fn host<B: Backend>(tensor: FloatTensor<B>) -> Vec<f32> {
    match host_data::<B>(tensor) {
        HostTensor::Data(data) => data.try_into_vec::<f32>().expect("the host kernels run on f32 tensors (checked by their callers)"),
        #[cfg(feature = "flex")]
        flex @ HostTensor::Flex(_) => par_vec(flex.values().par_iter().copied()),
    }
}

/// A CPU tensor's values on the host, row-major, read in place: a flex tensor whose values lie
/// contiguous in its buffer is kept as it is (its buffer shared, not copied, even where other
/// tensors hold it too); other tensors are moved out of burn, without a copy where they are
/// contiguous and not shared.
#[derive(Clone, Debug)]
enum HostTensor {
    Data(TensorData),
    #[cfg(feature = "flex")]
    Flex(burn_flex::FlexTensor),
}

impl HostTensor {
    fn values(&self) -> &[f32] {
        const F32: &str = "the host kernels run on f32 tensors (checked by their callers)";
        match self {
            HostTensor::Data(data) => data.as_slice::<f32>().expect(F32),
            #[cfg(feature = "flex")]
            HostTensor::Flex(tensor) => tensor.as_slice::<f32>().expect(F32),
        }
    }

    fn shape(&self) -> Shape {
        match self {
            HostTensor::Data(data) => data.shape().clone(),
            #[cfg(feature = "flex")]
            HostTensor::Flex(tensor) => tensor.shape(),
        }
    }
}

/// `tensor` on the host, as [`HostTensor`] says.
fn host_data<B: Backend>(tensor: FloatTensor<B>) -> HostTensor {
    #[cfg(feature = "flex")]
    let tensor = {
        let any: Box<dyn std::any::Any> = Box::new(tensor);
        match any.downcast::<burn_flex::FlexTensor>() {
            Ok(flex) if flex.dtype() == DType::F32 && flex.as_slice::<f32>().is_some() => return HostTensor::Flex(*flex),
            Ok(flex) => *(flex as Box<dyn std::any::Any>).downcast::<FloatTensor<B>>().expect("the same tensor"),
            Err(other) => *other.downcast::<FloatTensor<B>>().expect("the same tensor"),
        }
    };
    HostTensor::Data(try_read_sync(B::float_into_data(tensor)).expect("CPU tensors read synchronously").expect("a CPU tensor reads"))
}

/// The values of `values`, collected into a new vector in parallel (a large `vec![0.0; n]` is
/// zeroed, and a copy made, on the calling thread while the other core waits).
fn par_vec(values: impl IndexedParallelIterator<Item = f32>) -> Vec<f32> {
    let mut out = Vec::with_capacity(values.len());
    out.par_extend(values.with_min_len(ELEMENTS_PER_TASK));
    out
}

/// `n` zeros, written in parallel.
fn zeros(n: usize) -> Vec<f32> {
    par_vec(rayon::iter::repeat_n(0.0, n))
}

/// Registers each parent's gradient, computed on the host, where the parent wants one (a node)
/// and the gradient was computed.
fn register_host<B: Backend>(grads: &mut Gradients, device: &B::Device, parents: impl IntoIterator<Item = (Option<NodeId>, Option<Vec<f32>>, Shape)>) {
    for (node, values, shape) in parents {
        if let (Some(node), Some(values)) = (node, values) {
            grads.register::<B>(node, device_tensor::<B>(values, shape, device));
        }
    }
}

fn values(data: &HostTensor) -> &[f32] {
    data.values()
}

fn device_tensor<B: Backend>(values: Vec<f32>, shape: Shape, device: &B::Device) -> FloatTensor<B> {
    B::float_from_data(TensorData::new(values, shape), device)
}

/// Layer normalisation of the rows of `x`, `gamma.len()` wide: `y = x̂ ⊙ γ + β` with `x̂ = (x −
/// mean) · r` and `r = 1/√(var + ε)`, the biased variance as burn's `LayerNorm` takes it.
/// Returns `y`, `x̂` and each row's `r`.
fn norm_forward(x: &[f32], gamma: &[f32], beta: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = gamma.len();
    let (mut y, mut normed, mut inv_std) = (zeros(x.len()), zeros(x.len()), vec![0.0; x.len() / d]);
    let chunk = ROWS_PER_TASK * d;
    y.par_chunks_mut(chunk).zip(normed.par_chunks_mut(chunk)).zip(inv_std.par_chunks_mut(ROWS_PER_TASK)).zip(x.par_chunks(chunk)).for_each(
        |(((y, normed), inv_std), x)| {
            for (((y, normed), r), x) in y.chunks_mut(d).zip(normed.chunks_mut(d)).zip(inv_std).zip(x.chunks(d)) {
                let mean;
                (mean, *r) = norm_row(x, gamma, Some(beta), y);
                normed.iter_mut().zip(x).for_each(|(n, &v)| *n = (v - mean) * *r);
            }
        },
    );
    (y, normed, inv_std)
}

/// One row of layer normalisation, `y = (x − mean) · r ⊙ γ + β` with `r = 1/√(var + ε)`;
/// returns the mean and `r`. The host decoder normalises with it too.
pub(crate) fn norm_row(x: &[f32], gamma: &[f32], beta: Option<&[f32]>, y: &mut [f32]) -> (f32, f32) {
    let d = x.len() as f32;
    let mean = x.iter().sum::<f32>() / d;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / d;
    let r = 1.0 / (var + LAYER_NORM_EPS as f32).sqrt();
    match beta {
        Some(beta) => y.iter_mut().zip(x).zip(gamma).zip(beta).for_each(|(((y, &v), &g), &b)| *y = (v - mean) * r * g + b),
        None => y.iter_mut().zip(x).zip(gamma).for_each(|((y, &v), &g)| *y = (v - mean) * r * g),
    }
    (mean, r)
}

/// The backward pass of [`norm_forward`] for the output gradient `dy`: with `g = dy ⊙ γ`,
/// `dx = r · (g − mean(g) − x̂ · mean(g ⊙ x̂))` per row, `dγ = Σ dy ⊙ x̂` and `dβ = Σ dy` over rows.
fn norm_backward(dy: &[f32], normed: &[f32], inv_std: &[f32], gamma: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = gamma.len();
    let mut dx = zeros(dy.len());
    let chunk = ROWS_PER_TASK * d;
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(chunk)
        .zip(dy.par_chunks(chunk))
        .zip(normed.par_chunks(chunk))
        .zip(inv_std.par_chunks(ROWS_PER_TASK))
        .map(|(((dx, dy), normed), inv_std)| {
            let (mut d_gamma, mut d_beta) = (vec![0.0f32; d], vec![0.0f32; d]);
            for (((dx, dy), normed), &r) in dx.chunks_mut(d).zip(dy.chunks(d)).zip(normed.chunks(d)).zip(inv_std) {
                let (mut sum_g, mut sum_gn) = (0.0f32, 0.0f32);
                for ((((&dy, &n), &g), dg), db) in dy.iter().zip(normed).zip(gamma).zip(&mut d_gamma).zip(&mut d_beta) {
                    sum_g += dy * g;
                    sum_gn += dy * g * n;
                    *dg += dy * n;
                    *db += dy;
                }
                let (mean_g, mean_gn) = (sum_g / d as f32, sum_gn / d as f32);
                for (((dx, &dy), &n), &g) in dx.iter_mut().zip(dy).zip(normed).zip(gamma) {
                    *dx = r * (dy * g - mean_g - n * mean_gn);
                }
            }
            (d_gamma, d_beta)
        })
        .collect();
    // Summed in task order, so the same on any number of threads.
    let (mut d_gamma, mut d_beta) = (vec![0.0f32; d], vec![0.0f32; d]);
    for (pg, pb) in partials {
        d_gamma.iter_mut().zip(pg).for_each(|(a, b)| *a += b);
        d_beta.iter_mut().zip(pb).for_each(|(a, b)| *a += b);
    }
    (dx, d_gamma, d_beta)
}

/// Turns each pair `(x₁, x₂) = (x[i], x[i + d/2])` of every `d`-wide row by its position's angle
/// (`cos`/`sin` tables of `positions × d`, rows cycling through the positions): `(x₁ c − x₂ s,
/// x₂ c + x₁ s)`, the same products and sums, in the same order, as [`Rope::apply`]'s
/// `x ⊙ cos + rotate_half(x) ⊙ sin`. With `inverse`, turns back by the angle (the transpose, so
/// the backward pass).
///
/// [`Rope::apply`]: crate::layers::Rope::apply
fn rotate_rows(x: &mut [f32], cos: &[f32], sin: &[f32], d: usize, inverse: bool) {
    let half = d / 2;
    let sign = if inverse { -1.0 } else { 1.0 };
    x.par_chunks_mut(ROWS_PER_TASK * d).enumerate().for_each(|(task, rows)| {
        for (r, row) in rows.chunks_mut(d).enumerate() {
            let at = ((task * ROWS_PER_TASK + r) * d) % cos.len();
            let (c, s) = (&cos[at..at + half], &sin[at..at + half]);
            let (x1, x2) = row.split_at_mut(half);
            for (((a, b), &c), &s) in x1.iter_mut().zip(x2).zip(c).zip(s) {
                let s = sign * s;
                (*a, *b) = (*a * c + -*b * s, *b * c + *a * s);
            }
        }
    });
}

/// `x` turned by [`rotate_rows`] (back, with `inverse`), on the host and returned to `x`'s device.
fn rotated<B: Backend>(x: FloatTensor<B>, cos: &[f32], sin: &[f32], inverse: bool) -> FloatTensor<B> {
    let (shape, device) = (x.shape(), x.device());
    let mut values = host::<B>(x);
    rotate_rows(&mut values, cos, sin, shape[shape.num_dims() - 1], inverse);
    device_tensor::<B>(values, shape, &device)
}

/// Rows per parallel task of the linear layer's host products.
const PRODUCT_ROWS_PER_TASK: usize = 128;

/// `shape` with its last axis `n` long.
fn with_last(mut shape: Shape, n: usize) -> Shape {
    *shape.as_mut_slice().last_mut().expect("a linear layer's input has an axis") = n;
    shape
}

/// `y = x W + b` for the `k`-wide rows of `x`, `W` (`k × n`) and `b` (`n`): each block of rows
/// starts as copies of `b` and gets `x W` added.
fn linear_forward(x: &[f32], w: &[f32], b: &[f32], k: usize, n: usize) -> Vec<f32> {
    let m = x.len() / k.max(1);
    let (x, w) = (Mat::new(x, m, k), Mat::new(w, k, n));
    let mut y = zeros(m * n);
    y.par_chunks_mut(PRODUCT_ROWS_PER_TASK * n.max(1)).enumerate().for_each(|(task, y)| {
        y.chunks_mut(n).for_each(|row| row.copy_from_slice(b));
        matmul(1.0, x.rows(task * PRODUCT_ROWS_PER_TASK, y.len() / n), w, y, true);
    });
    y
}

/// The gradients of [`linear_forward`] for the output's gradient `g` (`m × n`), each where
/// `need` asks for it: `dx = g Wᵀ`, `dW = xᵀ g` and `db`, the column sums of `g` (added row
/// by row, in order).
fn linear_backward(g: &[f32], x: &[f32], w: &[f32], k: usize, n: usize, need: [bool; 3]) -> [Option<Vec<f32>>; 3] {
    let m = g.len() / n.max(1);
    let (g_rows, x, w) = (Mat::new(g, m, n), Mat::new(x, m, k), Mat::new(w, k, n));
    // Row blocks of a product `a b` into a new `rows × cols` buffer.
    let product = |a: Mat, b: Mat, cols: usize| {
        let mut c = zeros(a.shape().0 * cols);
        c.par_chunks_mut(PRODUCT_ROWS_PER_TASK * cols.max(1)).enumerate().for_each(|(task, c)| {
            matmul(1.0, a.rows(task * PRODUCT_ROWS_PER_TASK, c.len() / cols), b, c, false);
        });
        c
    };
    let dx = need[0].then(|| product(g_rows, w.t(), k));
    let dw = need[1].then(|| product(x.t(), g_rows, n));
    let db = need[2].then(|| {
        let mut db = vec![0.0; n];
        db.par_chunks_mut(PRODUCT_ROWS_PER_TASK).enumerate().for_each(|(task, db)| {
            let start = task * PRODUCT_ROWS_PER_TASK;
            for row in g.chunks(n) {
                db.iter_mut().zip(&row[start..]).for_each(|(d, &v)| *d += v);
            }
        });
        db
    });
    [dx, dw, db]
}

/// `GELU(x) = x Φ(x) = ½ x (1 + erf(x/√2))`, burn's exact form, one element through
/// `libm::erff`: the reference that [`crate::erf::gelu_in_place`] (the forward kernels here and
/// the host decoder) is tested against, to the bit.
#[cfg_attr(not(test), allow(dead_code))]
#[inline(always)]
pub(crate) fn gelu_value(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x / std::f32::consts::SQRT_2))
}

/// [`gelu_value`] of every element, in parallel tasks of a fixed size ([`crate::erf`]'s
/// branch-free form, each value the same to the bit).
fn gelu_host(x: &[f32]) -> Vec<f32> {
    let mut y = x.to_vec();
    y.par_chunks_mut(ELEMENTS_PER_TASK).for_each(crate::erf::gelu_dispatched);
    y
}

/// `GELU′(x) = Φ(x) + x φ(x)`, one element through `libm::erff`: the reference of
/// [`crate::erf::gelu_grad_in_place`].
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) fn gelu_slope(x: f32) -> f32 {
    let inv_sqrt_2pi = 0.5 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
    0.5 * (1.0 + libm::erff(x / std::f32::consts::SQRT_2)) + x * inv_sqrt_2pi * exp_or_zero(-0.5 * x * x)
}

/// The backward pass of [`FusedOps::sdpa`] under autodiff.
#[derive(Debug)]
struct Sdpa;

impl<B: Backend> Backward<B, 3> for Sdpa {
    type State = AttentionState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_q, node_k, node_v] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let state = ops.state;
        let (shape_q, shape_kv) = (state.q.shape(), state.k.shape());
        let (dq, dk, dv) = attention_backward(&state, values(&host_data::<B>(grad)));
        let parents = [
            (node_q.map(|n| n.id), Some(dq), shape_q),
            (node_k.map(|n| n.id), Some(dk), shape_kv.clone()),
            (node_v.map(|n| n.id), Some(dv), shape_kv),
        ];
        register_host::<B>(grads, &device, parents);
    }
}

/// The backward pass of [`FusedOps::target_nll`] under autodiff.
#[derive(Debug)]
struct TargetNll;

impl<B: Backend> Backward<B, 1> for TargetNll {
    type State = NllState;

    /// `dx = g · (p − onehot(target))` per row, in place over the kept softmax.
    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let Some(node) = node else { return };
        let (mut shape, device) = (grad.shape(), grad.device());
        let grad = host_data::<B>(grad);
        let NllState { mut softmax, targets, vocab } = ops.state;
        let tasks = softmax.par_chunks_mut(ROWS_PER_TASK * vocab).zip(values(&grad).par_chunks(ROWS_PER_TASK)).zip(targets.par_chunks(ROWS_PER_TASK));
        tasks.for_each(|((p, g), targets)| {
            for ((p, &g), &target) in p.chunks_mut(vocab).zip(g).zip(targets) {
                p.iter_mut().for_each(|p| *p *= g);
                p[target as usize] -= g;
            }
        });
        *shape.as_mut_slice().last_mut().expect("the loss has an axis") = vocab;
        grads.register::<B>(node.id, device_tensor::<B>(softmax, shape, &device));
    }
}

/// The backward pass of [`FusedOps::norm_rows`] under autodiff.
#[derive(Debug)]
struct NormRows;

/// What layer normalisation's backward pass keeps, on the host: `x̂`, each row's `1/√(var + ε)`
/// and `γ`.
#[derive(Clone, Debug)]
struct NormState {
    normed: Vec<f32>,
    inv_std: Vec<f32>,
    gamma: Vec<f32>,
}

impl<B: Backend> Backward<B, 3> for NormRows {
    type State = NormState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (state, shape, device) = (ops.state, grad.shape(), grad.device());
        let (dx, d_gamma, d_beta) = norm_backward(values(&host_data::<B>(grad)), &state.normed, &state.inv_std, &state.gamma);
        let width = Shape::from([state.gamma.len()]);
        let parents = [
            (node_x.map(|n| n.id), Some(dx), shape),
            (node_gamma.map(|n| n.id), Some(d_gamma), width.clone()),
            (node_beta.map(|n| n.id), Some(d_beta), width),
        ];
        register_host::<B>(grads, &device, parents);
    }
}

/// The backward pass of [`FusedOps::linear`] under autodiff.
#[derive(Debug)]
struct Dense;

/// What the linear layer's backward pass keeps, on the host: the input and the weight.
#[derive(Clone, Debug)]
struct DenseState {
    x: HostTensor,
    weight: HostTensor,
}

impl<B: Backend> Backward<B, 3> for Dense {
    type State = DenseState;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let device = grad.device();
        let DenseState { x, weight } = ops.state;
        let (x_shape, w_shape) = (x.shape(), weight.shape());
        let [k, n] = [w_shape[0], w_shape[1]];
        let need = [node_x.is_some(), node_w.is_some(), node_b.is_some()];
        let grad = host_data::<B>(grad);
        let [dx, dw, db] = linear_backward(values(&grad), values(&x), values(&weight), k, n, need);
        let parents = [
            (node_x.map(|n| n.id), dx, x_shape),
            (node_w.map(|n| n.id), dw, w_shape),
            (node_b.map(|n| n.id), db, Shape::from([n])),
        ];
        register_host::<B>(grads, &device, parents);
    }
}

/// The backward pass of [`FusedOps::rotate`] under autodiff: the rotation back. It keeps the
/// tables on the host.
#[derive(Debug)]
struct Rotate;

impl<B: Backend> Backward<B, 1> for Rotate {
    type State = (Vec<f32>, Vec<f32>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let Some(node) = node else { return };
        let (cos, sin) = ops.state;
        grads.register::<B>(node.id, rotated::<B>(grad, &cos, &sin, true));
    }
}

/// The backward pass of [`FusedOps::gelu_exact`] under autodiff; it keeps the input.
#[derive(Debug)]
struct GeluExact;

impl<B: Backend> Backward<B, 1> for GeluExact {
    type State = HostTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let Some(node) = node else { return };
        let (shape, device) = (grad.shape(), grad.device());
        let grad = host_data::<B>(grad);
        let mut d_x = values(&ops.state).to_vec();
        d_x.par_chunks_mut(ELEMENTS_PER_TASK).zip(values(&grad).par_chunks(ELEMENTS_PER_TASK)).for_each(|(x, g)| crate::erf::gelu_grad_dispatched(x, g));
        grads.register::<B>(node.id, device_tensor::<B>(d_x, shape, &device));
    }
}

impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn sdpa(q: FloatTensor<Self>, k: FloatTensor<Self>, v: FloatTensor<Self>, causal: bool) -> FloatTensor<Self> {
        match Sdpa.prepare::<C>([q.node(), k.node(), v.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (output, state) = attention_forward::<B>(q.into_primitive(), k.into_primitive(), v.into_primitive(), causal);
                prep.finish(state, output)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::sdpa(q.into_primitive(), k.into_primitive(), v.into_primitive(), causal))
            }
        }
    }

    fn target_nll(logits: FloatTensor<Self>, targets: IntTensor<Self>) -> FloatTensor<Self> {
        match TargetNll.prepare::<C>([logits.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (nll, state) = nll_forward::<B>(logits.into_primitive(), targets);
                prep.finish(state, nll)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::target_nll(logits.into_primitive(), targets)),
        }
    }

    fn norm_rows(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>) -> FloatTensor<Self> {
        match NormRows.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, gamma, beta) = (x.into_primitive(), gamma.into_primitive(), beta.into_primitive());
                let (shape, device) = (x.shape(), x.device());
                let gamma = host::<B>(gamma);
                let (y, normed, inv_std) = norm_forward(values(&host_data::<B>(x)), &gamma, &host::<B>(beta));
                prep.finish(NormState { normed, inv_std, gamma }, device_tensor::<B>(y, shape, &device))
            }
            OpsKind::UnTracked(prep) => prep.finish(B::norm_rows(x.into_primitive(), gamma.into_primitive(), beta.into_primitive())),
        }
    }

    fn rotate(x: FloatTensor<Self>, cos: FloatTensor<Self>, sin: FloatTensor<Self>) -> FloatTensor<Self> {
        // The tables are constants: only `x` is a parent.
        let (cos, sin) = (cos.into_primitive(), sin.into_primitive());
        match Rotate.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (cos, sin) = (host::<B>(cos), host::<B>(sin));
                let y = rotated::<B>(x.into_primitive(), &cos, &sin, false);
                prep.finish((cos, sin), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::rotate(x.into_primitive(), cos, sin)),
        }
    }

    fn linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        match Dense.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, weight, bias) = (x.into_primitive(), weight.into_primitive(), bias.into_primitive());
                let (shape, device) = (x.shape(), x.device());
                let [d_in, d_out] = weight.shape().dims::<2>();
                let (x, weight, bias) = (host_data::<B>(x), host_data::<B>(weight), host_data::<B>(bias));
                let y = linear_forward(values(&x), values(&weight), values(&bias), d_in, d_out);
                prep.finish(DenseState { x, weight }, device_tensor::<B>(y, with_last(shape, d_out), &device))
            }
            OpsKind::UnTracked(prep) => prep.finish(<B as FusedOps>::linear(x.into_primitive(), weight.into_primitive(), bias.into_primitive())),
        }
    }

    fn gelu_exact(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match GeluExact.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let (shape, device) = (x.shape(), x.device());
                let input = host_data::<B>(x);
                let y = gelu_host(values(&input));
                prep.finish(input, device_tensor::<B>(y, shape, &device))
            }
            OpsKind::UnTracked(prep) => prep.finish(B::gelu_exact(x.into_primitive())),
        }
    }
}

/// Whether [`FusedOps`] runs on `device` (flex and ndarray, with or without autodiff).
pub fn has_fused_ops(device: &Device) -> bool {
    match device.clone().inner().as_dispatch() {
        #[cfg(feature = "flex")]
        DispatchDevice::Flex(_) => true,
        #[cfg(feature = "ndarray")]
        DispatchDevice::NdArray(_) => true,
        #[allow(unreachable_patterns)] // a build with only the CPU backends
        _ => false,
    }
}

/// Scaled dot-product attention of `[batch, heads, tokens, head_dim]` queries, keys and values:
/// the fused operation where the backend has it ([`has_fused_ops`]), else [`sdpa_reference`].
/// Both give the same value; under autodiff the gradients agree to rounding.
pub fn sdpa(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, causal: bool) -> Tensor<4> {
    let [b, h, queries, _] = q.dims();
    if b * h * queries < HOST_MIN_ROWS || !host_kernels_take(&q.device(), &[q.dtype(), k.dtype(), v.dtype()]) {
        return sdpa_reference(q, k, v, causal);
    }
    let out = <Dispatch as FusedOps>::sdpa(q.into_dispatch(), k.into_dispatch(), v.into_dispatch(), causal);
    Tensor::from_dispatch(out)
}

/// The same attention composed of burn's tensor operations (matrix product, scale, mask,
/// [`softmax_last`], matrix product), which autodiff differentiates step by step: the
/// reference for [`sdpa`], and its path on wgpu.
pub fn sdpa_reference(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, causal: bool) -> Tensor<4> {
    let [b, h, tq, dh] = q.dims();
    let tk = k.dims()[2];
    let mut scores = q.matmul(k.swap_dims(2, 3)).mul_scalar(scale(dh));
    if causal {
        let mask = Tensor::<2, Bool>::tril_mask([tq, tk], 0, &scores.device()).reshape([1, 1, tq, tk]).expand([b, h, tq, tk]);
        scores = scores.mask_fill(mask, MASKED);
    }
    softmax_last(scores).matmul(v)
}

/// The negative log-likelihood of each row's target, `−log softmax(logits)[target]`, for
/// `[batch, tokens, vocab]` logits and `[batch, tokens, 1]` targets: the fused operation where
/// the backend has it, else [`target_nll_reference`].
pub fn target_nll(logits: Tensor<3>, targets: Tensor<3, Int>) -> Tensor<3> {
    if !host_kernels_take(&logits.device(), &[logits.dtype()]) {
        return target_nll_reference(logits, targets);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::target_nll(logits.into_dispatch(), targets.into_dispatch()))
}

/// [`target_nll`] as burn's `log_softmax` and a gather: the reference, and the path on wgpu.
pub fn target_nll_reference(logits: Tensor<3>, targets: Tensor<3, Int>) -> Tensor<3> {
    log_softmax(logits, 2).gather(2, targets).neg()
}

/// The fewest rows (query rows, over all heads, for attention) that [`linear`] and [`sdpa`]
/// take to the host: below it, reading the weights (or the cached keys and values) to the host
/// costs more than it saves, and a decoding step on the device, one row at a time, was 2 to 10
/// times slower on the host path (docs/BENCHMARKS.md).
pub const HOST_MIN_ROWS: usize = 128;

/// Whether the host kernels take tensors of these dtypes on `device`: one with [`FusedOps`],
/// and `f32` values only.
pub(crate) fn host_kernels_take(device: &Device, dtypes: &[DType]) -> bool {
    has_fused_ops(device) && dtypes.iter().all(|&d| d == DType::F32)
}

/// Layer normalisation of `x` over its last axis with `norm`'s scale and shift: one operation
/// with a parallel host kernel and its own backward pass where the backend has [`FusedOps`]
/// (and the tensors are `f32`), else burn's [`LayerNorm::forward`] ([`layer_norm_reference`]).
///
/// Under autodiff burn records `LayerNorm` as its ten steps (mean, subtract, square, mean,
/// add ε, square root, divide, scale, shift), each with a backward pass over the activations,
/// one thread each on flex. `norm` must have a shift and ε = [`LAYER_NORM_EPS`], as every norm
/// [`crate::layers`] builds does; the test
/// `fused_norm_and_gelu_match_burn_and_do_not_depend_on_the_thread_count` holds the two paths
/// to each other.
pub fn layer_norm<const D: usize>(norm: &LayerNorm, x: Tensor<D>) -> Tensor<D> {
    let Some(beta) = &norm.beta else { return norm.forward(x) };
    let (gamma, beta) = (norm.gamma.val(), beta.val());
    if !host_kernels_take(&x.device(), &[x.dtype(), gamma.dtype(), beta.dtype()]) {
        return norm.forward(x);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::norm_rows(x.into_dispatch(), gamma.into_dispatch(), beta.into_dispatch()))
}

/// burn's `LayerNorm`: the reference for [`layer_norm`], and its path on wgpu.
pub fn layer_norm_reference<const D: usize>(norm: &LayerNorm, x: Tensor<D>) -> Tensor<D> {
    norm.forward(x)
}

/// Rotary positions (see [`Rope`](crate::layers::Rope)): `x` (`[batch, heads, positions,
/// head_dim]`) turned by the tables `cos` and `sin` (`[1, 1, positions, head_dim]`). One
/// operation with a parallel host kernel where the backend has [`FusedOps`] (its backward pass
/// is the rotation back), else [`rotate_reference`]; both give the same value bit for bit.
pub fn rotate(x: Tensor<4>, cos: &Tensor<4>, sin: &Tensor<4>) -> Tensor<4> {
    if !host_kernels_take(&x.device(), &[x.dtype(), cos.dtype(), sin.dtype()]) {
        return rotate_reference(x, cos, sin);
    }
    let (cos, sin) = (cos.clone().into_dispatch(), sin.clone().into_dispatch());
    Tensor::from_dispatch(<Dispatch as FusedOps>::rotate(x.into_dispatch(), cos, sin))
}

/// [`rotate`] as burn's operations: `x ⊙ cos + rotate_half(x) ⊙ sin`, with `rotate_half(x) =
/// [−x₂, x₁]` for the halves `x₁`, `x₂` of the last axis. The reference, and the path on wgpu.
pub fn rotate_reference(x: Tensor<4>, cos: &Tensor<4>, sin: &Tensor<4>) -> Tensor<4> {
    let [_, _, _, d] = x.dims();
    let half = d / 2;
    let x1 = x.clone().narrow(3, 0, half);
    let x2 = x.clone().narrow(3, half, half);
    let rotated = Tensor::cat(vec![x2.neg(), x1], 3);
    x * cos.clone() + rotated * sin.clone()
}

/// GELU in its exact (`erf`) form: a parallel host kernel with its own backward pass where the
/// backend has [`FusedOps`], else burn's [`gelu`](burn::tensor::activation::gelu), which on flex
/// runs forward and backward on one thread.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !host_kernels_take(&x.device(), &[x.dtype()]) {
        return burn::tensor::activation::gelu(x);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::gelu_exact(x.into_dispatch()))
}

/// `layer` applied to the last axis of `x`: one operation with parallel host matrix products
/// and its own backward pass where the backend has [`FusedOps`] (and the tensors are `f32`),
/// else burn's [`Linear::forward`] ([`linear_reference`]). A layer without a bias always takes
/// burn's path.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let Some(bias) = &layer.bias else { return layer.forward(x) };
    let (weight, bias) = (layer.weight.val(), bias.val());
    let rows = x.shape().num_elements() / weight.dims()[0].max(1);
    if rows < HOST_MIN_ROWS || !host_kernels_take(&x.device(), &[x.dtype(), weight.dtype(), bias.dtype()]) {
        return layer.forward(x);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::linear(x.into_dispatch(), weight.into_dispatch(), bias.into_dispatch()))
}

/// burn's [`Linear::forward`]: the reference for [`linear`], and its path on wgpu.
pub fn linear_reference<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    layer.forward(x)
}

#[cfg(test)]
mod tests {
    use super::exp_or_zero;

    #[test]
    fn exp_or_zero_matches_libm() {
        // Every 2⁻¹⁰ from −100 to 88, and the points where the polynomial's range reduction
        // changes `n`.
        let grid = (-100 * 1024..=88 * 1024).map(|i| i as f32 / 1024.0);
        let steps = (-126..=126).map(|n| n as f32 * std::f32::consts::LN_2 * 0.5);
        let mut worst = 0.0f64;
        for x in grid.chain(steps) {
            let got = exp_or_zero(x);
            if x < -87.0 {
                assert_eq!(got, 0.0, "exp({x}) is below the smallest normal number");
                continue;
            }
            let exact = (x as f64).exp();
            let error = ((got as f64 - exact) / exact).abs();
            assert!(got.is_normal() && error < 3e-7, "exp({x}) = {got}, off by {error:e} (relative)");
            worst = worst.max(error);
        }
        // libm's `expf` itself is within 0.5 ulp, 6e-8; the polynomial may be a few times that.
        assert!(worst > 0.0, "a result this exact means the reference is the function itself");
    }
}
