//! Attention and the next-token loss as single autodiff operations with their own backward
//! passes.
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
//! feature). The forward pass runs on the inner backend, without autodiff, and keeps what the
//! backward pass needs.
//!
//! **Attention** ([`sdpa`]) keeps the softmax weights `P` and the output `O`; its value is
//! bit-identical to [`sdpa_reference`]'s (the same operations in the same order). Backward:
//!
//! ```text
//! dV = Pᵀ dO        dP = dO Vᵀ        D = rowsum(dO ⊙ O)   (= rowsum(P ⊙ dP))
//! dS = P ⊙ (dP − D) dQ = s · dS K     dK = s · dSᵀ Q
//! ```
//!
//! four matrix products and two passes over the scores. Masked scores have `P = 0`, so they get
//! no gradient, as with the composed mask.
//!
//! **The loss** ([`target_nll`]) is `−log softmax(x)[target]` per row, from the fused softmax
//! `p` and the row maxima: `log Σ exp(x) = max x − log max p`, so the row's `nll = max x −
//! x[target] − log max p` (`max p ≥ 1/vocabulary`, so the `log` never sees an underflow). It
//! keeps `p`; backward, `dx = g · (p − onehot(target))`, one pass and a scatter.
//!
//! The extension runs on flex and ndarray, with or without autodiff. On wgpu, whose tensors go
//! through burn's kernel fusion, [`sdpa`] and [`target_nll`] run their references. The tests
//! `fused_attention_matches_the_composed_reference` and `fused_loss_matches_log_softmax` hold
//! the two paths to each other in value and gradient.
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
//! Tasks have a fixed size (rows or elements), and partial sums are added in task order, so the
//! results are the same on any number of threads; the test
//! `fused_norm_and_gelu_match_burn_and_do_not_depend_on_the_thread_count` and its rotation
//! counterpart run them on one and on three. Tensors are moved to the host and back without a
//! copy where flex holds them contiguous and unshared.
//!
//! [`softmax_last`]: crate::layers::softmax_last

// The extension's generated dispatch names ndarray's backend type, deprecated upstream and kept
// on purpose (see `crate::backend`); an item-level `allow` does not reach the generated code.
#![allow(deprecated)]

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Autodiff, Backend, Dispatch, DispatchDevice, TensorMetadata, backend_extension};
use burn::tensor::activation::log_softmax;
use burn::tensor::ops::IndexingUpdateOp;
use burn::nn::LayerNorm;
use burn::tensor::{Bool, DType, Device, Int, Shape, Tensor, TensorData, try_read_sync};
use rayon::prelude::*;

use crate::layers::{LAYER_NORM_EPS, MASKED, softmax_last};

/// The fused operations, on every backend that the public functions here send them to.
#[backend_extension(Flex: cfg(feature = "flex"), NdArray: cfg(feature = "ndarray"), Autodiff)]
pub trait FusedOps: Backend {
    /// `softmax(q kᵀ / √head_dim, masked) v`: `q` is `[batch, heads, queries, head_dim]`, `k`
    /// and `v` `[batch, heads, keys, head_dim]`; `causal` hides key `j > i` from query `i`.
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
        let (y, ..) = norm_forward(&host::<Self>(x), &host::<Self>(gamma), &host::<Self>(beta));
        device_tensor::<Self>(y, shape, &device)
    }

    /// Rotary positions: each pair `(i, i + head_dim/2)` of a row of `x` (`[.., positions,
    /// head_dim]`) turned by its angle, whose cosine and sine `cos` and `sin` (`[positions,
    /// head_dim]`, each frequency written twice) hold: an `f32` host kernel, parallel over rows.
    fn rotate(x: FloatTensor<Self>, cos: FloatTensor<Self>, sin: FloatTensor<Self>) -> FloatTensor<Self> {
        rotated::<Self>(x, &host::<Self>(cos), &host::<Self>(sin), false)
    }

    /// GELU (the exact, `erf` form), element by element: an `f32` host kernel, parallel.
    fn gelu_exact(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (shape, device) = (x.shape(), x.device());
        let mut values = host::<Self>(x);
        map_in_place(&mut values, gelu_value);
        device_tensor::<Self>(values, shape, &device)
    }
}

#[cfg(feature = "flex")]
impl FusedOps for burn::backend::Flex {}

#[cfg(feature = "ndarray")]
impl FusedOps for burn::backend::NdArray {}

/// Attention's forward pass on a backend without autodiff: the output and the softmax weights.
fn attention_forward<B: Backend>(
    q: FloatTensor<B>,
    k: FloatTensor<B>,
    v: FloatTensor<B>,
    causal: bool,
) -> (FloatTensor<B>, FloatTensor<B>) {
    let [b, h, tq, dh] = q.shape().dims::<4>();
    let tk = k.shape().dims::<4>()[2];
    let scores = B::float_mul_scalar(B::float_matmul(q, B::float_transpose(k)), scale(dh).into());
    let scores = if causal {
        assert_eq!(tq, tk, "causal attention needs as many keys as queries");
        let device = scores.device();
        let above: Vec<bool> = (0..tq * tk).map(|i| i % tk > i / tk).collect();
        let mask = B::bool_from_data(TensorData::new(above, [1, 1, tq, tk]), &device);
        B::float_mask_fill(scores, B::bool_expand(mask, [b, h, tq, tk].into()), MASKED.into())
    } else {
        scores
    };
    let weights = B::softmax(scores, 3);
    (B::float_matmul(weights.clone(), v), weights)
}

fn scale(head_dim: usize) -> f64 {
    1.0 / (head_dim as f64).sqrt()
}

/// The loss's forward pass on a backend without autodiff: the per-row loss and the softmax.
fn nll_forward<B: Backend>(logits: FloatTensor<B>, targets: IntTensor<B>) -> (FloatTensor<B>, FloatTensor<B>) {
    let last = logits.shape().num_dims() - 1;
    let p = B::softmax(logits.clone(), last);
    let log_sum_exp = B::float_sub(B::float_max_dim(logits.clone(), last), B::float_log(B::float_max_dim(p.clone(), last)));
    (B::float_sub(log_sum_exp, B::float_gather(last, logits, targets)), p)
}

/// Rows per parallel task of the row-wise host kernels, and elements per task of the
/// element-wise ones. Fixed, so the partial sums, and with them every result, are the same on
/// any number of threads.
const ROWS_PER_TASK: usize = 16;
const ELEMENTS_PER_TASK: usize = 1 << 14;

/// A CPU tensor's values, row-major (moved out without a copy where the tensor is contiguous
/// and not shared).
fn host<B: Backend>(tensor: FloatTensor<B>) -> Vec<f32> {
    let data = try_read_sync(B::float_into_data(tensor)).expect("CPU tensors read synchronously").expect("a CPU tensor reads");
    data.try_into_vec::<f32>().expect("the host kernels run on f32 tensors (checked by their callers)")
}

fn device_tensor<B: Backend>(values: Vec<f32>, shape: Shape, device: &B::Device) -> FloatTensor<B> {
    B::float_from_data(TensorData::new(values, shape), device)
}

/// Layer normalisation of the rows of `x`, `gamma.len()` wide: `y = x̂ ⊙ γ + β` with `x̂ = (x −
/// mean) · r` and `r = 1/√(var + ε)`, the biased variance as burn's `LayerNorm` takes it.
/// Returns `y`, `x̂` and each row's `r`.
fn norm_forward(x: &[f32], gamma: &[f32], beta: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let d = gamma.len();
    let (mut y, mut normed, mut inv_std) = (vec![0.0; x.len()], vec![0.0; x.len()], vec![0.0; x.len() / d]);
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
    let mut dx = vec![0.0; dy.len()];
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

/// `GELU(x) = x Φ(x) = ½ x (1 + erf(x/√2))`, burn's exact form; the host decoder uses it too.
#[inline(always)]
pub(crate) fn gelu_value(x: f32) -> f32 {
    0.5 * x * (1.0 + libm::erff(x / std::f32::consts::SQRT_2))
}

/// `GELU′(x) = Φ(x) + x φ(x)`.
fn gelu_slope(x: f32) -> f32 {
    let inv_sqrt_2pi = 0.5 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
    0.5 * (1.0 + libm::erff(x / std::f32::consts::SQRT_2)) + x * inv_sqrt_2pi * (-0.5 * x * x).exp()
}

fn map_in_place(values: &mut [f32], f: impl Fn(f32) -> f32 + Sync) {
    values.par_chunks_mut(ELEMENTS_PER_TASK).for_each(|chunk| chunk.iter_mut().for_each(|v| *v = f(*v)));
}

/// The backward pass of [`FusedOps::sdpa`] under autodiff.
#[derive(Debug)]
struct Sdpa;

/// What attention's backward pass keeps: `q`, `k`, `v`, the softmax weights and the output.
type SdpaState<B> = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

impl<B: Backend> Backward<B, 3> for Sdpa {
    type State = SdpaState<B>;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_q, node_k, node_v] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (q, k, v, weights, output) = ops.state;
        let s = scale(q.shape().dims::<4>()[3]);
        if node_q.is_some() || node_k.is_some() {
            let d_weights = B::float_matmul(grad.clone(), B::float_transpose(v));
            let rows = B::float_sum_dim(B::float_mul(grad.clone(), output), 3);
            let d_scores = B::float_mul(weights.clone(), B::float_sub(d_weights, rows));
            if let Some(node) = node_k {
                let dk = B::float_matmul(B::float_transpose(d_scores.clone()), q);
                grads.register::<B>(node.id, B::float_mul_scalar(dk, s.into()));
            }
            if let Some(node) = node_q {
                let dq = B::float_matmul(d_scores, k);
                grads.register::<B>(node.id, B::float_mul_scalar(dq, s.into()));
            }
        }
        if let Some(node) = node_v {
            grads.register::<B>(node.id, B::float_matmul(B::float_transpose(weights), grad));
        }
    }
}

/// The backward pass of [`FusedOps::target_nll`] under autodiff.
#[derive(Debug)]
struct TargetNll;

impl<B: Backend> Backward<B, 1> for TargetNll {
    /// The softmax and the targets.
    type State = (FloatTensor<B>, IntTensor<B>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let Some(node) = node else { return };
        let (p, targets) = ops.state;
        let last = p.shape().num_dims() - 1;
        let d_logits = B::float_mul(p, grad.clone());
        let d_logits = B::float_scatter(last, d_logits, targets, B::float_neg(grad), IndexingUpdateOp::Add);
        grads.register::<B>(node.id, d_logits);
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
        let (dx, d_gamma, d_beta) = norm_backward(&host::<B>(grad), &state.normed, &state.inv_std, &state.gamma);
        let width = Shape::from([state.gamma.len()]);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, device_tensor::<B>(dx, shape, &device));
        }
        if let Some(node) = node_gamma {
            grads.register::<B>(node.id, device_tensor::<B>(d_gamma, width.clone(), &device));
        }
        if let Some(node) = node_beta {
            grads.register::<B>(node.id, device_tensor::<B>(d_beta, width, &device));
        }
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

/// The backward pass of [`FusedOps::gelu_exact`] under autodiff; it keeps the input on the host.
#[derive(Debug)]
struct GeluExact;

impl<B: Backend> Backward<B, 1> for GeluExact {
    type State = Vec<f32>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let Some(node) = node else { return };
        let (shape, device) = (grad.shape(), grad.device());
        let mut d_x = host::<B>(grad);
        d_x.par_chunks_mut(ELEMENTS_PER_TASK).zip(ops.state.par_chunks(ELEMENTS_PER_TASK)).for_each(|(g, x)| {
            g.iter_mut().zip(x).for_each(|(g, &x)| *g *= gelu_slope(x));
        });
        grads.register::<B>(node.id, device_tensor::<B>(d_x, shape, &device));
    }
}

impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn sdpa(q: FloatTensor<Self>, k: FloatTensor<Self>, v: FloatTensor<Self>, causal: bool) -> FloatTensor<Self> {
        match Sdpa.prepare::<C>([q.node(), k.node(), v.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (q, k, v) = (q.into_primitive(), k.into_primitive(), v.into_primitive());
                let (output, weights) = attention_forward::<B>(q.clone(), k.clone(), v.clone(), causal);
                prep.finish((q, k, v, weights, output.clone()), output)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::sdpa(q.into_primitive(), k.into_primitive(), v.into_primitive(), causal))
            }
        }
    }

    fn target_nll(logits: FloatTensor<Self>, targets: IntTensor<Self>) -> FloatTensor<Self> {
        match TargetNll.prepare::<C>([logits.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (nll, p) = nll_forward::<B>(logits.into_primitive(), targets.clone());
                prep.finish((p, targets), nll)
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
                let (y, normed, inv_std) = norm_forward(&host::<B>(x), &gamma, &host::<B>(beta));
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

    fn gelu_exact(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match GeluExact.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let (shape, device) = (x.shape(), x.device());
                let input = host::<B>(x);
                let mut y = input.clone();
                map_in_place(&mut y, gelu_value);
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
    if !has_fused_ops(&q.device()) {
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
    if !has_fused_ops(&logits.device()) {
        return target_nll_reference(logits, targets);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::target_nll(logits.into_dispatch(), targets.into_dispatch()))
}

/// [`target_nll`] as burn's `log_softmax` and a gather: the reference, and the path on wgpu.
pub fn target_nll_reference(logits: Tensor<3>, targets: Tensor<3, Int>) -> Tensor<3> {
    log_softmax(logits, 2).gather(2, targets).neg()
}

/// Whether the host kernels take tensors of these dtypes on `device`: one with [`FusedOps`],
/// and `f32` values only.
fn host_kernels_take(device: &Device, dtypes: &[DType]) -> bool {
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
