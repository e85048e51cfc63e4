//! Training loops: teacher-forced next-token cross-entropy for Stage I, the hard-negative
//! triplet loss for Stage II, both with AdamW (β 0.9 / 0.95, weight decay 10⁻⁴), the
//! [`LrSchedule`] and per-parameter gradient-norm clipping, logging loss and throughput every
//! step and checkpointing so that a run resumes exactly where it stopped.
//!
//! Determinism: weights are initialised by [`init_seeded`](crate::init_seeded) with the run's seed, and the example order of
//! epoch `e` is a shuffle seeded by `(seed, e)`, so a resumed run sees the same batches as an
//! uninterrupted one.

use std::path::Path;
use std::time::Instant;

use burn::config::Config;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Int, Tensor, TensorData};

use ql_mesh::Rng;
use ql_token::Vocab;

use crate::checkpoint::{self, CheckpointFiles, CheckpointMeta, ModelKind, StepRecord, TokenizerMode, record_error};
use crate::data::{AnchorExample, LinkExample, TokenBatch};
use crate::fused::target_nll;
use crate::optim::HostAdamW;
use crate::{AnchorModel, AnchorModelConfig, LinkModel, LinkModelConfig, LrSchedule, ModelError, TripletSchedule, triplet};

/// Configuration of a training run.
#[derive(Config, Debug)]
pub struct TrainConfig {
    /// Total optimiser steps.
    pub steps: usize,
    /// Examples per step (Stage I; Stage II takes one mesh per step).
    #[config(default = 4)]
    pub batch_size: usize,
    /// The learning-rate schedule.
    #[config(default = "LrSchedule::new()")]
    pub lr: LrSchedule,
    /// AdamW weight decay.
    #[config(default = 1.0e-4)]
    pub weight_decay: f32,
    /// AdamW β₁.
    #[config(default = 0.9)]
    pub beta_1: f32,
    /// AdamW β₂.
    #[config(default = 0.95)]
    pub beta_2: f32,
    /// Largest L2 norm of each parameter's gradient.
    #[config(default = 1.0)]
    pub grad_clip: f32,
    /// Seed of the initialisation and of the example order.
    #[config(default = 42)]
    pub seed: u64,
    /// Write a checkpoint every this many steps (0: only at the end) when training with a
    /// checkpoint directory.
    #[config(default = 0)]
    pub checkpoint_every: usize,
    /// Length bucketing (Stage I): batches are cut from windows of this many batches of the
    /// shuffled epoch, each window sorted by sequence length, and the epoch's batches are then
    /// shuffled again (see [`epoch_batches`]). Less padding when lengths vary; `None` (the
    /// default, and what runs written before this field read as) cuts the shuffled epoch as it is.
    pub bucket: Option<usize>,
}

impl TrainConfig {
    /// AdamW with its update on the host ([`HostAdamW`]) and per-parameter gradient-norm
    /// clipping.
    fn optimizer(&self) -> ModuleOptimizer {
        ModuleOptimizer::from(HostAdamW::new(self.beta_1, self.beta_2, self.weight_decay))
            .with_grad_clipping(GradientClippingConfig::Norm(self.grad_clip).init())
    }
}

/// What a training step reports.
pub type StepLog = StepRecord;

/// The example order of one epoch: a seeded Fisher–Yates shuffle of `0..n`.
pub fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng = Rng::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        order.swap(i, j);
    }
    order
}

/// The batches of epoch `epoch` over examples of the given sequence `lengths`, as indices.
///
/// Without bucketing (`bucket` `None`, 0 or 1) they are [`epoch_order`] cut into runs of
/// `batch_size`, the last one shorter. With `bucket = Some(w)`, that order is cut into windows
/// of `w · batch_size` examples, each window is sorted by length (stably, so ties keep their
/// shuffled order) and cut into batches, and then the order of all the epoch's batches is
/// shuffled (seeded by `seed` and `epoch`), so that an epoch does not run from short to long.
/// Either way every example is in exactly one batch and there are `⌈n / batch_size⌉` batches.
pub fn epoch_batches(lengths: &[usize], batch_size: usize, bucket: Option<usize>, seed: u64, epoch: usize) -> Vec<Vec<usize>> {
    let batch_size = batch_size.max(1);
    let order = epoch_order(lengths.len(), seed, epoch);
    let window = match bucket {
        Some(w) if w > 1 => w.saturating_mul(batch_size),
        _ => return order.chunks(batch_size).map(<[usize]>::to_vec).collect(),
    };
    let mut batches = Vec::with_capacity(lengths.len().div_ceil(batch_size));
    for chunk in order.chunks(window) {
        let mut sorted = chunk.to_vec();
        sorted.sort_by_key(|&i| lengths[i]);
        batches.extend(sorted.chunks(batch_size).map(<[usize]>::to_vec));
    }
    let mut rng = Rng::seed_from_u64(!seed ^ (epoch as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
    for i in (1..batches.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        batches.swap(i, j);
    }
    batches
}

/// The tokens `batches` cost once each is padded to its longest member: the sum over batches
/// of size × longest of `lengths`.
pub fn padded_tokens(lengths: &[usize], batches: &[Vec<usize>]) -> usize {
    batches.iter().map(|b| b.len() * b.iter().map(|&i| lengths[i]).max().unwrap_or(0)).sum()
}

fn float_tensor<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn int_tensor<const D: usize>(values: &[i64], shape: [usize; D], device: &Device) -> Tensor<D, Int> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

/// The mean cross-entropy of `batch`'s weighted targets under `model` (teacher forcing).
pub fn anchor_loss(model: &AnchorModel, batch: &TokenBatch, device: &Device) -> Tensor<1> {
    token_nll(model, batch, device).sum().div_scalar(batch.n_targets().max(1) as f64)
}

/// The weighted negative log-likelihood of every target of `batch` under `model`, `[batch,
/// len]`: 0 where the weight is (padding and the `<pad>`s after `<sep>`). [`anchor_loss`] is
/// its mean over the targets; `train score` reports it per position.
pub fn token_nll(model: &AnchorModel, batch: &TokenBatch, device: &Device) -> Tensor<2> {
    let (b, t) = (batch.batch, batch.len);
    let points = float_tensor(&batch.points, [b, batch.n_points, 6], device);
    let topology = model.topology.as_ref().map(|_| float_tensor(&batch.topology, [b, 1], device));
    let logits = model.forward(points, topology, int_tensor(&batch.inputs, [b, t], device));
    let nll = target_nll(logits, int_tensor(&batch.targets, [b, t, 1], device)).reshape([b, t]);
    nll * float_tensor(&batch.weights, [b, t], device)
}

/// The negative log-likelihood of each weighted target of the one-sequence `batch` with its
/// softmax taken over the tokens the grammar allows at its position only, as grammar-constrained
/// decoding renormalises them (`train score --masked`): in the targets' order, without the
/// forced `<pad>`s after `<sep>`, and never above [`token_nll`] at the same target. It compares
/// models of different vocabularies, e.g. a per-axis one, which also spends probability on the
/// other axes' ids that decoding never draws.
///
/// # Errors
/// [`ModelError::Example`] for a batch of more than one sequence; [`ModelError::Token`] for a
/// sequence the grammar rejects.
pub fn masked_token_nll(model: &AnchorModel, batch: &TokenBatch, vocab: Vocab, device: &Device) -> Result<Vec<f64>, ModelError> {
    if batch.batch != 1 {
        return Err(ModelError::Example { name: "batch".into(), message: format!("masked scoring takes one sequence, not {}", batch.batch) });
    }
    let (len, v) = (batch.len, vocab.size() as usize);
    let points = float_tensor(&batch.points, [1, batch.n_points, 6], device);
    let topology = model.topology.as_ref().map(|_| float_tensor(&batch.topology, [1, 1], device));
    let logits = crate::to_vec(model.forward(points, topology, int_tensor(&batch.inputs, [1, len], device)));
    // Bounded as sampling bounds it: <bos>, 3 per point, <sep> <pad> <pad>, <eos>.
    let mut grammar = ql_token::Grammar::new(vocab, model.decoder.max_tokens().saturating_sub(5) / 3);
    let mut allowed = vec![false; v];
    let mut out = Vec::new();
    for (j, (&target, &weight)) in batch.targets.iter().zip(&batch.weights).enumerate() {
        if weight == 0.0 {
            continue;
        }
        let target = target as u32;
        grammar.mask(&mut allowed);
        grammar.push(target)?;
        let row = &logits[j * v..(j + 1) * v];
        let kept = || row.iter().zip(&allowed).filter(|&(_, &a)| a).map(|(&x, _)| f64::from(x));
        let top = kept().fold(f64::NEG_INFINITY, f64::max);
        let lse = top + kept().map(|x| (x - top).exp()).sum::<f64>().ln();
        out.push(lse - f64::from(row[target as usize]));
    }
    Ok(out)
}

/// The triplet loss of one link example under `model`.
pub fn link_loss(model: &LinkModel, example: &LinkExample, k: usize, margin: f64, device: &Device) -> Tensor<1> {
    let n = example.points.len() / 6;
    let a = example.anchors.len() / 3;
    let points = float_tensor(&example.points, [1, n, 6], device);
    let positions = float_tensor(&example.anchors, [1, a, 3], device);
    let kinds = int_tensor(&example.kinds(), [1, a], device);
    let embeddings = model.forward(points, positions, kinds).reshape([a, model.embed_dim()]);
    triplet::triplet_loss(embeddings, &example.pairs, k, margin)
}

/// A model with its optimiser state and step count.
pub struct Trainer<M: Module, C> {
    model: Option<M>,
    optim: ModuleOptimizer,
    /// The model's configuration.
    pub model_config: C,
    /// The run's configuration.
    pub config: TrainConfig,
    /// Steps taken (the next step's index).
    pub step: usize,
    /// Every step's record.
    pub log: Vec<StepLog>,
    device: Device,
}

impl<M: Module, C: std::fmt::Debug> std::fmt::Debug for Trainer<M, C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer").field("model_config", &self.model_config).field("config", &self.config).field("step", &self.step).finish_non_exhaustive()
    }
}

impl<M: Module, C> Trainer<M, C> {
    /// The model being trained.
    pub fn model(&self) -> &M {
        self.model.as_ref().expect("present between steps")
    }

    /// The device (with autodiff) it trains on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// One optimiser step on the loss `loss` computes; `items` is the step's token or pair
    /// count for the throughput figure.
    pub fn step_with(&mut self, items: usize, loss: impl FnOnce(&M, &Device) -> Tensor<1>) -> StepLog {
        let start = Instant::now();
        let model = self.model.take().expect("present between steps");
        let loss = loss(&model, &self.device);
        let value = f64::from(loss.clone().detach().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let lr = self.config.lr.at(self.step);
        self.model = Some(self.optim.step(lr, model, grads));
        let record = StepRecord { step: self.step, loss: value, lr, items, seconds: start.elapsed().as_secs_f64() };
        self.step += 1;
        self.log.push(record);
        record
    }

    /// Whether the step just taken ends the run or a checkpoint interval.
    fn checkpoint_due(&self) -> bool {
        self.step == self.config.steps || (self.config.checkpoint_every > 0 && self.step % self.config.checkpoint_every == 0)
    }

    fn save_with(&self, dir: &Path, kind: ModelKind, tokenizer: Option<TokenizerMode>, model_config: &dyn Fn(&Path) -> Result<(), ModelError>) -> Result<(), ModelError> {
        let meta = CheckpointMeta {
            format_version: checkpoint::FORMAT_VERSION,
            kind,
            tokenizer,
            step: self.step,
            seed: self.config.seed,
            log: self.log.clone(),
        };
        checkpoint::write_atomically(dir, |tmp| {
            checkpoint::write_json(&tmp.join("checkpoint.json"), &meta)?;
            model_config(&tmp.join("config.json"))?;
            let train = tmp.join("train.json");
            self.config.save(&train).map_err(|e| ModelError::io(&train, e))?;
            let weights = tmp.join("model.bpk");
            self.model().clone().save_file(&weights).map_err(|e| record_error(&weights, e))?;
            let optim = tmp.join("optimizer.bpk");
            self.optim.save(&optim).map_err(|e| record_error(&optim, e))
        })
    }
}

/// Loads weights saved at any float precision into the module `init` builds, cast to the
/// module's (so an exported half-precision model loads like a training checkpoint).
///
/// Applying the record draws each fresh parameter from burn's generator, so building and
/// applying run under [`with_generator`](crate::with_generator): unlocked, a load in one
/// thread changes the weights a seeded initialisation in another gets.
fn load_weights<M: Module>(init: impl FnOnce() -> M, files: CheckpointFiles<'_>) -> Result<M, ModelError> {
    let path = files.path("model.bpk");
    let bytes = burn::tensor::Bytes::from_bytes_vec(files.read("model.bpk")?.into_owned());
    let record = burn::store::ModuleRecord::from_bytes(bytes).map_err(|e| record_error(&path, e))?.cast_to_module_dtype();
    crate::with_generator(|| init().try_load_record(record)).map_err(|e| record_error(&path, e))
}

/// Casts every float parameter of a module to one dtype.
struct CastFloats(burn::tensor::DType);

impl burn::module::ModuleMapper for CastFloats {
    fn map_float<const D: usize>(&mut self, param: burn::module::Param<Tensor<D>>) -> burn::module::Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|t| t.cast(dtype))
    }
}

/// Writes a model-only copy of checkpoint `src` to `dst` (its `checkpoint.json`, `config.json`
/// and weights; no optimiser state, so it cannot resume training), the weights stored as 16-bit
/// floats when `half` (half the size; loading casts them back, see [`load_anchor_model`]).
/// This is how the model that ships with the repository is made from a training run.
///
/// # Errors
/// What loading `src` reports; [`ModelError::Io`] if `dst` cannot be written.
pub fn export_model(src: &Path, dst: &Path, kind: ModelKind, half: bool, device: &Device) -> Result<(), ModelError> {
    let meta = checkpoint::read_meta(src, kind)?;
    checkpoint::write_atomically(dst, |tmp| {
        checkpoint::write_json(&tmp.join("checkpoint.json"), &meta)?;
        let config = tmp.join("config.json");
        std::fs::copy(src.join("config.json"), &config).map_err(|e| ModelError::io(&config, e))?;
        let weights = tmp.join("model.bpk");
        match kind {
            ModelKind::Anchors => cast_save(load_anchor_model(src, device)?.0, half, &weights),
            ModelKind::Links => cast_save(load_link_model(src, device)?.0, half, &weights),
        }
    })
}

fn cast_save<M: Module>(model: M, half: bool, weights: &Path) -> Result<(), ModelError> {
    let model = if half { model.map(&mut CastFloats(burn::tensor::DType::F16)) } else { model };
    model.save_file(weights).map_err(|e| record_error(weights, e))
}

fn save_config(config: &impl Config, path: &Path) -> Result<(), ModelError> {
    config.save(path).map_err(|e| ModelError::io(path, e))
}

/// A checkpoint's configuration file `name` (`config.json`, `train.json`).
fn load_config<C: Config>(files: CheckpointFiles<'_>, name: &str) -> Result<C, ModelError> {
    let bytes = files.read(name)?;
    C::load_binary(&bytes).map_err(|e| ModelError::Checkpoint { path: files.path(name), message: e.to_string() })
}

fn load_optimizer(dir: &Path, config: &TrainConfig) -> Result<ModuleOptimizer, ModelError> {
    let path = dir.join("optimizer.bpk");
    config.optimizer().load(&path).map_err(|e| record_error(&path, e))
}

/// Stage I training.
pub type AnchorTrainer = Trainer<AnchorModel, AnchorModelConfig>;

impl AnchorTrainer {
    /// A fresh model on `device` (an autodiff device) initialised with `config.seed`.
    pub fn new(model_config: AnchorModelConfig, vocab: Vocab, config: TrainConfig, device: &Device) -> Self {
        let model = crate::init_seeded(device, config.seed, || model_config.init(device));
        let _ = vocab;
        Self { model: Some(model), optim: config.optimizer(), model_config, config, step: 0, log: Vec::new(), device: device.clone() }
    }

    /// Resumes from a checkpoint directory (weights, optimiser state, step and log).
    ///
    /// # Errors
    /// See [`load_anchor_model`]; a missing optimiser state is an error too.
    pub fn resume(dir: &Path, device: &Device) -> Result<(Self, Vocab), ModelError> {
        let (model, model_config, vocab, meta) = load_anchor_model(dir, device)?;
        let config: TrainConfig = load_config(CheckpointFiles::Dir(dir), "train.json")?;
        let optim = load_optimizer(dir, &config)?;
        let trainer = Self { model: Some(model), optim, model_config, config, step: meta.step, log: meta.log, device: device.clone() };
        Ok((trainer, vocab))
    }

    /// Starts a new run from another run's checkpoint: its weights, model configuration,
    /// tokenizer and optimiser state (AdamW's moments and step count), under a new training
    /// `config` whose steps and schedule count from 0. The other run is only read.
    ///
    /// # Errors
    /// As [`resume`](Self::resume).
    pub fn continue_from(dir: &Path, config: TrainConfig, device: &Device) -> Result<(Self, Vocab), ModelError> {
        let (mut trainer, vocab) = Self::fine_tune(dir, config, device)?;
        trainer.optim = load_optimizer(dir, &trainer.config)?;
        Ok((trainer, vocab))
    }

    /// Starts a new run from the weights alone of a checkpoint or of an exported model folder
    /// ([`export_model`], such as the shipped `models/nano/anchors`), with a fresh optimiser
    /// state under `config`: fine-tuning a model whose training run is not at hand. Weights
    /// stored in half precision are cast back to f32. The folder is only read.
    ///
    /// # Errors
    /// As [`load_anchor_model`].
    pub fn fine_tune(dir: &Path, config: TrainConfig, device: &Device) -> Result<(Self, Vocab), ModelError> {
        let (model, model_config, vocab, _) = load_anchor_model(dir, device)?;
        Ok((Self { model: Some(model), optim: config.optimizer(), model_config, config, step: 0, log: Vec::new(), device: device.clone() }, vocab))
    }

    /// One step on `batch`.
    pub fn step(&mut self, batch: &TokenBatch) -> StepLog {
        self.step_with(batch.batch * batch.len, |model, device| anchor_loss(model, batch, device))
    }

    /// Trains until `config.steps`, calling `observe` after every step (for example
    /// [`Progress::observe`]). Examples are taken in the [`epoch_batches`] of the run's
    /// `batch_size` and `bucket` (the last batch of an epoch may be smaller), each with its
    /// point cloud for the epoch ([`AnchorExample::view`]). With a
    /// `checkpoint` directory, a checkpoint is written every `config.checkpoint_every` steps
    /// and at the end.
    ///
    /// # Errors
    /// [`ModelError::Io`] if a checkpoint cannot be written.
    ///
    /// # Panics
    /// If `examples` is empty.
    pub fn train(&mut self, examples: &[AnchorExample], vocab: Vocab, checkpoint: Option<&Path>, observe: &mut dyn FnMut(&StepLog)) -> Result<(), ModelError> {
        assert!(!examples.is_empty(), "training needs examples");
        let batch_size = self.config.batch_size.max(1);
        let per_epoch = examples.len().div_ceil(batch_size);
        let lengths: Vec<usize> = examples.iter().map(|e| e.tokens.len()).collect();
        let mut batches: (usize, Vec<Vec<usize>>) = (usize::MAX, Vec::new());
        while self.step < self.config.steps {
            let (epoch, slot) = (self.step / per_epoch, self.step % per_epoch);
            if batches.0 != epoch {
                batches = (epoch, epoch_batches(&lengths, batch_size, self.config.bucket, self.config.seed, epoch));
            }
            let chosen: Vec<&AnchorExample> = batches.1[slot].iter().map(|&i| &examples[i]).collect();
            let record = self.step(&TokenBatch::at_epoch(&chosen, vocab, epoch));
            observe(&record);
            if let Some(dir) = checkpoint.filter(|_| self.checkpoint_due()) {
                self.save(dir, vocab)?;
            }
        }
        Ok(())
    }

    /// Writes a checkpoint (see [`checkpoint`]).
    ///
    /// # Errors
    /// [`ModelError::Io`] naming the file that failed.
    pub fn save(&self, dir: &Path, vocab: Vocab) -> Result<(), ModelError> {
        self.save_with(dir, ModelKind::Anchors, Some(TokenizerMode::of(vocab)), &|p| save_config(&self.model_config, p))
    }
}

/// Loads a Stage I checkpoint's model (without optimiser state) onto `device`.
///
/// # Errors
/// [`ModelError::FormatVersion`] for a checkpoint of another format version,
/// [`ModelError::Checkpoint`] for one that does not parse or does not fit its config.
pub fn load_anchor_model(dir: &Path, device: &Device) -> Result<(AnchorModel, AnchorModelConfig, Vocab, CheckpointMeta), ModelError> {
    load_anchor_model_from(CheckpointFiles::Dir(dir), device)
}

/// [`load_anchor_model`] from a checkpoint's files wherever they are (e.g. in memory).
///
/// # Errors
/// As [`load_anchor_model`].
pub fn load_anchor_model_from(files: CheckpointFiles<'_>, device: &Device) -> Result<(AnchorModel, AnchorModelConfig, Vocab, CheckpointMeta), ModelError> {
    let meta = checkpoint::read_meta_in(files, ModelKind::Anchors)?;
    let meta_path = files.path("checkpoint.json");
    let vocab = meta
        .tokenizer
        .as_ref()
        .and_then(TokenizerMode::vocab)
        .ok_or_else(|| ModelError::Checkpoint { path: meta_path.clone(), message: "no known tokenizer mode".into() })?;
    let config: AnchorModelConfig = load_config(files, "config.json")?;
    if config.decoder.vocab_size != vocab.size() as usize {
        return Err(ModelError::Checkpoint {
            path: meta_path,
            message: format!("the decoder has {} tokens but the tokenizer `{}` has {}", config.decoder.vocab_size, vocab.layout, vocab.size()),
        });
    }
    let model = load_weights(|| config.init(device), files)?;
    Ok((model, config, vocab, meta))
}

/// Stage II training.
pub type LinkTrainer = Trainer<LinkModel, LinkModelConfig>;

impl LinkTrainer {
    /// A fresh model on `device` (an autodiff device) initialised with `config.seed`.
    pub fn new(model_config: LinkModelConfig, config: TrainConfig, device: &Device) -> Self {
        let model = crate::init_seeded(device, config.seed, || model_config.init(device));
        Self { model: Some(model), optim: config.optimizer(), model_config, config, step: 0, log: Vec::new(), device: device.clone() }
    }

    /// Resumes from a checkpoint directory.
    ///
    /// # Errors
    /// See [`load_link_model`].
    pub fn resume(dir: &Path, device: &Device) -> Result<Self, ModelError> {
        let (model, model_config, meta) = load_link_model(dir, device)?;
        let config: TrainConfig = load_config(CheckpointFiles::Dir(dir), "train.json")?;
        let optim = load_optimizer(dir, &config)?;
        Ok(Self { model: Some(model), optim, model_config, config, step: meta.step, log: meta.log, device: device.clone() })
    }

    /// Starts a new run from another run's checkpoint, as [`AnchorTrainer::continue_from`].
    ///
    /// # Errors
    /// As [`resume`](Self::resume).
    pub fn continue_from(dir: &Path, config: TrainConfig, device: &Device) -> Result<Self, ModelError> {
        let (model, model_config, _) = load_link_model(dir, device)?;
        let optim = load_optimizer(dir, &config)?;
        Ok(Self { model: Some(model), optim, model_config, config, step: 0, log: Vec::new(), device: device.clone() })
    }

    /// One step on one mesh at epoch `epoch` of `schedule`.
    pub fn step(&mut self, example: &LinkExample, schedule: &TripletSchedule, epoch: usize) -> StepLog {
        let (k, margin) = (schedule.k(epoch), schedule.margin(epoch));
        self.step_with(example.pairs.len(), |model, device| link_loss(model, example, k, margin, device))
    }

    /// Trains until `config.steps`, one mesh per step in [`epoch_order`], checkpointing as
    /// [`AnchorTrainer::train`] does.
    ///
    /// # Errors
    /// [`ModelError::Io`] if a checkpoint cannot be written.
    ///
    /// # Panics
    /// If `examples` is empty.
    pub fn train(&mut self, examples: &[LinkExample], schedule: &TripletSchedule, checkpoint: Option<&Path>, observe: &mut dyn FnMut(&StepLog)) -> Result<(), ModelError> {
        assert!(!examples.is_empty(), "training needs examples");
        while self.step < self.config.steps {
            let (epoch, slot) = (self.step / examples.len(), self.step % examples.len());
            let i = epoch_order(examples.len(), self.config.seed, epoch)[slot];
            let record = self.step(&examples[i], schedule, epoch);
            observe(&record);
            if let Some(dir) = checkpoint.filter(|_| self.checkpoint_due()) {
                self.save(dir)?;
            }
        }
        Ok(())
    }

    /// Writes a checkpoint.
    ///
    /// # Errors
    /// [`ModelError::Io`] naming the file that failed.
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        self.save_with(dir, ModelKind::Links, None, &|p| save_config(&self.model_config, p))
    }
}

/// Loads a Stage II checkpoint's model onto `device`.
///
/// # Errors
/// As [`load_anchor_model`].
pub fn load_link_model(dir: &Path, device: &Device) -> Result<(LinkModel, LinkModelConfig, CheckpointMeta), ModelError> {
    load_link_model_from(CheckpointFiles::Dir(dir), device)
}

/// [`load_link_model`] from a checkpoint's files wherever they are (e.g. in memory).
///
/// # Errors
/// As [`load_anchor_model`].
pub fn load_link_model_from(files: CheckpointFiles<'_>, device: &Device) -> Result<(LinkModel, LinkModelConfig, CheckpointMeta), ModelError> {
    let meta = checkpoint::read_meta_in(files, ModelKind::Links)?;
    let config: LinkModelConfig = load_config(files, "config.json")?;
    let model = load_weights(|| config.init(device), files)?;
    Ok((model, config, meta))
}

/// Unit embeddings `[anchors, d]` (row-major) of a link example, without autodiff.
pub fn embed(model: &LinkModel, example: &LinkExample, device: &Device) -> Vec<f32> {
    let n = example.points.len() / 6;
    let a = example.anchors.len() / 3;
    let e = model.forward(
        float_tensor(&example.points, [1, n, 6], device),
        float_tensor(&example.anchors, [1, a, 3], device),
        int_tensor(&example.kinds(), [1, a], device),
    );
    crate::to_vec(e)
}

/// A progress bar for a training run (on stderr): step, loss, learning rate, items per second
/// and the time left. Pass `|r| progress.observe(r)` to `train`. Where stderr is not a
/// terminal (a run under `nohup`, its output in a file), the bar is hidden and a plain line is
/// printed every [`PLAIN_EVERY`] steps instead, with the mean loss and throughput of those steps.
#[derive(Debug)]
pub struct Progress {
    bar: indicatif::ProgressBar,
    unit: &'static str,
    /// Steps, loss sum, items and seconds since the last plain line.
    window: std::cell::Cell<(usize, f64, usize, f64)>,
    /// Step seconds observed by this process, and their count (for the time left).
    timed: std::cell::Cell<(f64, usize)>,
}

/// Steps between two plain progress lines.
pub const PLAIN_EVERY: usize = 50;

/// A plain progress line: `step` of `total`, the mean loss and the rate over the steps since
/// the last line, the learning rate, and the time left at `seconds_per_step`.
fn plain_line(step: usize, total: usize, mean_loss: f64, lr: f64, rate: f64, unit: &str, seconds_per_step: f64) -> String {
    let left = (seconds_per_step * total.saturating_sub(step) as f64).round() as u64;
    let eta = if left >= 3600 { format!("{}h {:02}m", left / 3600, left % 3600 / 60) } else { format!("{}m {:02}s", left / 60, left % 60) };
    format!("step {step}/{total}  loss {mean_loss:.4}  lr {lr:.2e}  {rate:.0} {unit}/s  ETA {eta}")
}

impl Progress {
    /// A bar for `total` steps that starts at `done` (a resumed run); `unit` names what a step
    /// counts (`"tokens"` or `"pairs"`).
    pub fn new(total: usize, done: usize, unit: &'static str) -> Self {
        let bar = indicatif::ProgressBar::new(total as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  ETA {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_position(done as u64);
        Self { bar, unit, window: std::cell::Cell::new((0, 0.0, 0, 0.0)), timed: std::cell::Cell::new((0.0, 0)) }
    }

    /// Advances the bar by one step's record (or, with the bar hidden, prints a plain line
    /// every [`PLAIN_EVERY`] steps and at the last).
    pub fn observe(&self, record: &StepLog) {
        let rate = record.items as f64 / record.seconds.max(1e-9);
        self.bar.set_message(format!("loss {:.4}  lr {:.2e}  {rate:.0} {}/s", record.loss, record.lr, self.unit));
        self.bar.inc(1);
        if !self.bar.is_hidden() {
            return;
        }
        let (n, loss, items, seconds) = self.window.get();
        let (n, loss, items, seconds) = (n + 1, loss + record.loss, items + record.items, seconds + record.seconds);
        let (timed, count) = self.timed.get();
        let (timed, count) = (timed + record.seconds, count + 1);
        self.timed.set((timed, count));
        let (step, total) = (record.step + 1, self.bar.length().unwrap_or(0) as usize);
        if n >= PLAIN_EVERY || step >= total {
            eprintln!("{}", plain_line(step, total, loss / n as f64, record.lr, items as f64 / seconds.max(1e-9), self.unit, timed / count as f64));
            self.window.set((0, 0.0, 0, 0.0));
        } else {
            self.window.set((n, loss, items, seconds));
        }
    }

    /// Closes the bar, leaving its last line.
    pub fn finish(&self) {
        self.bar.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_progress_lines_give_the_step_the_loss_and_the_time_left() {
        assert_eq!(plain_line(450, 3600, 3.01234, 3.99e-4, 3812.4, "tokens", 1.8), "step 450/3600  loss 3.0123  lr 3.99e-4  3812 tokens/s  ETA 1h 34m");
        assert_eq!(plain_line(590, 600, 0.5, 1e-3, 10.0, "pairs", 2.0), "step 590/600  loss 0.5000  lr 1.00e-3  10 pairs/s  ETA 0m 20s");
        assert_eq!(plain_line(600, 600, 0.5, 1e-3, 10.0, "pairs", 2.0), "step 600/600  loss 0.5000  lr 1.00e-3  10 pairs/s  ETA 0m 00s");
    }

    #[test]
    fn unbucketed_batches_are_the_shuffled_epoch_cut_in_runs() {
        let lengths: Vec<usize> = (0..23).map(|i| 10 + (i * 37) % 91).collect();
        for bucket in [None, Some(0), Some(1)] {
            let batches = epoch_batches(&lengths, 4, bucket, 7, 3);
            let reference: Vec<Vec<usize>> = epoch_order(23, 7, 3).chunks(4).map(<[usize]>::to_vec).collect();
            assert_eq!(batches, reference, "bucket {bucket:?}");
        }
    }

    #[test]
    fn bucketed_batches_cover_the_epoch_once_with_less_padding() {
        // Lengths of two very different sizes, interleaved, as Goldberg classes or artist meshes give.
        let lengths: Vec<usize> = (0..40).map(|i| if i % 2 == 0 { 100 + i } else { 1900 - i }).collect();
        for bucket in [2, 5, 10, 64] {
            for epoch in 0..4 {
                let batches = epoch_batches(&lengths, 4, Some(bucket), 42, epoch);
                assert_eq!(batches.len(), 10, "⌈40 / 4⌉ batches");
                let mut seen: Vec<usize> = batches.concat();
                seen.sort_unstable();
                assert_eq!(seen, (0..40).collect::<Vec<_>>(), "every example once");
                assert_eq!(batches, epoch_batches(&lengths, 4, Some(bucket), 42, epoch), "seeded");
                let plain = epoch_batches(&lengths, 4, None, 42, epoch);
                assert!(padded_tokens(&lengths, &batches) <= padded_tokens(&lengths, &plain), "bucket {bucket}, epoch {epoch}");
            }
        }
        // One window over the whole epoch: every batch holds sequences of one size class.
        let batches = epoch_batches(&lengths, 4, Some(10), 42, 0);
        assert!(batches.iter().all(|b| b.iter().all(|&i| i % 2 == b[0] % 2)), "{batches:?}");
        let plain = epoch_batches(&lengths, 4, None, 42, 0);
        assert!(padded_tokens(&lengths, &batches) < padded_tokens(&lengths, &plain) * 2 / 3);
        // The batch order is shuffled, not short to long, and changes with the epoch.
        let first_lengths: Vec<usize> = batches.iter().map(|b| lengths[b[0]]).collect();
        assert!(!first_lengths.is_sorted(), "{first_lengths:?}");
        assert_ne!(batches, epoch_batches(&lengths, 4, Some(10), 42, 1));
        // A last window shorter than the others still gives ⌈n / batch⌉ batches.
        let batches = epoch_batches(&lengths[..23], 4, Some(3), 1, 0);
        assert_eq!((batches.len(), batches.concat().len()), (6, 23));
    }

    #[test]
    fn runs_written_before_bucketing_read_as_unbucketed() {
        let json = r#"{"steps": 3, "batch_size": 4, "lr": {"lr": 0.001, "warmup": 1, "cycle": 2, "min_ratio": 0.1},
            "weight_decay": 0.0001, "beta_1": 0.9, "beta_2": 0.95, "grad_clip": 1.0, "seed": 42, "checkpoint_every": 0}"#;
        let config: TrainConfig = serde_json::from_str(json).expect("an old train.json");
        assert_eq!((config.steps, config.bucket), (3, None));
    }
}
