//! AdamW whose update is one parallel pass on the host per parameter.
//!
//! burn's `AdamW` updates a parameter with a dozen elementwise tensor operations (the two
//! moments, their bias corrections, a square root, a division, the decay), each a pass over
//! the parameter, each on one thread on flex while the other core waits: in a profile of a
//! training step of the tiny preset, 98 of the main thread's 258 samples, with the gradient
//! clipping (docs/BENCHMARKS.md). [`HostAdamW`] computes the same update in one pass over fixed
//! runs of elements, in parallel, in place over the weights and moments that burn hands over
//! unshared. Its state is burn's [`AdamWState`], so optimiser checkpoints are the same records.
//! On a device without the host kernels (wgpu) and for tensors that are not `f32` it runs
//! burn's [`AdamW`], which is also its reference: the test
//! `host_adamw_matches_burns_adamw_step_by_step` holds the two together over several
//! steps.

use burn::optim::{AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

use crate::fused::{ELEMENTS_PER_TASK, host_kernels_take};

/// AdamW's ε, burn's default (PyTorch's is 10⁻⁸).
pub const ADAMW_EPSILON: f32 = 1e-5;

/// AdamW (decoupled weight decay, no AMSGrad) with a host update; see the module docs.
#[derive(Clone)]
pub struct HostAdamW {
    reference: AdamW,
    beta_1: f32,
    beta_2: f32,
    weight_decay: f32,
}

impl std::fmt::Debug for HostAdamW {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Self { beta_1, beta_2, weight_decay, .. } = self;
        f.debug_struct("HostAdamW").field("beta_1", beta_1).field("beta_2", beta_2).field("epsilon", &ADAMW_EPSILON).field("weight_decay", weight_decay).finish()
    }
}

impl HostAdamW {
    /// The optimiser with moments' decay rates `beta_1` and `beta_2`, ε = [`ADAMW_EPSILON`], and
    /// `weight_decay`.
    pub fn new(beta_1: f32, beta_2: f32, weight_decay: f32) -> Self {
        let reference = AdamWConfig::new().with_beta_1(beta_1).with_beta_2(beta_2).with_epsilon(ADAMW_EPSILON).with_weight_decay(weight_decay).build();
        Self { reference, beta_1, beta_2, weight_decay }
    }

    /// burn's `AdamW` with the same settings: the path off the host, and the reference.
    pub fn reference(&self) -> &AdamW {
        &self.reference
    }
}

impl Optimizer for HostAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(&self, lr: LearningRate, tensor: Tensor<D>, grad: Tensor<D>, state: Option<Self::State<D>>) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let amsgrad = state.as_ref().is_some_and(|s| s.momentum.max_moment_2.is_some());
        if amsgrad || !host_kernels_take(&device, &[tensor.dtype(), grad.dtype()]) {
            return self.reference.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let zeros = || TensorData::new(vec![0.0f32; shape.num_elements()], shape.clone());
        let (time, moment_1, moment_2) = match state {
            Some(AdamWState { momentum }) => (momentum.time + 1, momentum.moment_1.into_data(), momentum.moment_2.into_data()),
            None => (1, zeros(), zeros()),
        };
        let (mut weights, grad, mut moment_1, mut moment_2) = (tensor.into_data(), grad.into_data(), moment_1, moment_2);
        let update = Update::new(self, lr, time);
        const F32: &str = "f32 values (checked above)";
        let (w, m1, m2) = (weights.as_mut_slice::<f32>().expect(F32), moment_1.as_mut_slice::<f32>().expect(F32), moment_2.as_mut_slice::<f32>().expect(F32));
        let g = grad.as_slice::<f32>().expect(F32);
        let tasks = w.par_chunks_mut(ELEMENTS_PER_TASK).zip(m1.par_chunks_mut(ELEMENTS_PER_TASK)).zip(m2.par_chunks_mut(ELEMENTS_PER_TASK));
        tasks.zip(g.par_chunks(ELEMENTS_PER_TASK)).for_each(|(((w, m1), m2), g)| {
            for (((w, m1), m2), &g) in w.iter_mut().zip(m1).zip(m2).zip(g) {
                update.apply(w, m1, m2, g);
            }
        });
        let tensor = |data: TensorData| Tensor::<D>::from_data(data, &device);
        let momentum = AdaptiveMomentumState::new(time, tensor(moment_1), tensor(moment_2));
        (tensor(weights), Some(AdamWState::new(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        <AdamW as Optimizer>::to_device(state, device)
    }
}

/// One step's constants, as burn's `AdamW` forms them (its scalars, in its order of operations).
#[derive(Clone, Copy, Debug)]
struct Update {
    beta_1: f32,
    beta_2: f32,
    correction_1: f32,
    correction_2: f32,
    keep: f32,
    lr: f32,
}

impl Update {
    fn new(optim: &HostAdamW, lr: LearningRate, time: usize) -> Self {
        let time = time as i32;
        Self {
            beta_1: optim.beta_1,
            beta_2: optim.beta_2,
            correction_1: 1.0 - optim.beta_1.powi(time),
            correction_2: 1.0 - optim.beta_2.powi(time),
            keep: (1.0 - lr * optim.weight_decay as f64) as f32,
            lr: lr as f32,
        }
    }

    /// `m₁ ← β₁ m₁ + (1 − β₁) g`, `m₂ ← β₂ m₂ + (1 − β₂) g²`, then `w ← w (1 − lr λ) − lr ·
    /// (m₁/c₁) / (√(m₂/c₂) + ε)` with the bias corrections `cᵢ = 1 − βᵢᵗ`.
    #[inline(always)]
    fn apply(&self, w: &mut f32, m1: &mut f32, m2: &mut f32, g: f32) {
        *m1 = *m1 * self.beta_1 + g * (1.0 - self.beta_1);
        *m2 = *m2 * self.beta_2 + g * g * (1.0 - self.beta_2);
        let delta = (*m1 / self.correction_1) / ((*m2 / self.correction_2).sqrt() + ADAMW_EPSILON);
        *w = *w * self.keep - delta * self.lr;
    }
}
