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
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

use crate::layers::{MASKED, softmax_last};

/// The fused operations, on every backend that [`sdpa`] and [`target_nll`] send them to.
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
