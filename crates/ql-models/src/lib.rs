//! The learned stages of QuadLink in [burn](https://burn.dev) 0.22: Stage I's point encoder and
//! hourglass anchor transformer, Stage II's contrastive link encoder, their training loops,
//! checkpoints, and grammar-constrained KV-cached sampling.
//!
//! # Overview
//!
//! - [`PointEncoder`] (Michelangelo's form) turns a surface sample into latent tokens.
//! - [`Hourglass`] (Meshtron's hourglass, shortening by 3) predicts anchor tokens with a
//!   residual cross-attention to those latents in every block; [`AnchorModel`] joins them, with
//!   the optional topology conditioning of the Goldberg experiment.
//! - [`LinkModel`] embeds every vertex and face centroid so that a face's vertices lie near its
//!   centroid; [`triplet`] has its hard-negative loss.
//! - [`fused`] has attention and the next-token loss as single autodiff operations with their
//!   own backward passes (a burn backend extension on flex and ndarray).
//! - [`AnchorTrainer`] and [`LinkTrainer`] train and checkpoint them; [`generate`] samples,
//!   by default through [`HostHourglass`], the decoding step as plain loops on the host.
//! - [`QuadLinkModel`] loads both stages from one folder and predicts anchors and their link
//!   embeddings for a point cloud ([`pipeline`]), the input of Stage III; many draws from one
//!   cloud share one run of the encoders ([`QuadLinkModel::prepare`]).
//! - The library takes a [`Device`](burn::tensor::Device); [`Backend`] maps a name (`flex`,
//!   `ndarray`, `wgpu`: cargo features of this crate) to one.
//!
//! Every configuration is a burn [`Config`](burn::config::Config) with a `paper()` preset (the
//! paper's sizes) and a `tiny()` preset that trains on two CPU cores; [`Preset`] names those
//! and the `nano` size the shipped model has, for both stages at once.
//!
//! # What this crate is not for
//!
//! Tokenisation rules live in [`ql_token`]; turning embeddings into faces is
//! [`ql-assembly`](https://docs.rs/ql-assembly)'s job; datasets and run directories belong to
//! the `xtask`.

/// The burn release this crate is written against, re-exported so callers use the same one.
pub use burn;

pub mod anchor;
pub mod backend;
pub mod checkpoint;
pub mod data;
pub mod encoder;
mod erf;
mod error;
pub mod fused;
mod gemm;
pub mod host;
pub mod hourglass;
pub mod layers;
pub mod link;
pub mod optim;
pub mod pipeline;
pub mod preset;
pub mod sample;
pub mod schedule;
pub mod train;
pub mod triplet;

pub use anchor::{AnchorModel, AnchorModelConfig};
pub use backend::Backend;
pub use encoder::{PointEncoder, PointEncoderConfig, QueryMode};
pub use error::ModelError;
pub use hourglass::{Hourglass, HourglassConfig};
pub use host::{HostContext, HostHourglass, HostState};
pub use link::{LinkContext, LinkModel, LinkModelConfig};
pub use pipeline::{CloudContext, Prediction, QuadLinkModel};
pub use preset::Preset;
pub use sample::{AnchorContext, DecodePath, Generated, SamplerConfig, generate, generate_from};
pub use schedule::LrSchedule;
pub use train::{AnchorTrainer, LinkTrainer, Progress, TrainConfig, export_model, load_anchor_model, load_anchor_model_from, load_link_model, load_link_model_from};
pub use triplet::TripletSchedule;

/// Reads a float tensor back to the host as `f32`s (row-major).
pub fn to_vec<const D: usize>(tensor: burn::tensor::Tensor<D>) -> Vec<f32> {
    tensor.into_data().convert::<f32>().try_into_vec::<f32>().expect("converted to f32 above")
}

static GENERATOR_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `f` holding the process-wide lock on burn's random generator.
///
/// Everything in this crate that draws from the generator runs under it: [`init_seeded`], and
/// loading weights into a freshly built module, which draws each parameter's initial values
/// before replacing them (burn's `CastToModule` policy reads the parameter to learn its dtype).
pub(crate) fn with_generator<T>(f: impl FnOnce() -> T) -> T {
    let _guard = GENERATOR_LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    f()
}

/// Builds a module with `init` right after seeding `device` with `seed`, and draws every
/// parameter before returning, under a process-wide lock.
///
/// burn's generator is global to a backend and its parameters are initialised lazily, so a
/// plain `device.seed(s); config.init(&device)` gives other weights whenever another thread
/// draws random numbers in between (parallel tests do: one loading a checkpoint draws too).
/// Every initialisation in this crate goes through here, and every load through the same lock.
pub fn init_seeded<M: burn::module::Module>(device: &burn::tensor::Device, seed: u64, init: impl FnOnce() -> M) -> M {
    struct Draw;
    impl burn::module::ModuleVisitor for Draw {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D>>) {
            let _ = param.val();
        }
    }
    with_generator(|| {
        device.seed(seed);
        let module = init();
        module.visit(&mut Draw);
        module
    })
}
