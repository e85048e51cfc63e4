//! Stage I sampling: token by token through the KV-cached hourglass, with ql-token's grammar
//! mask applied to the logits before each draw, so every output decodes.
//!
//! Each draw: logits of disallowed tokens are dropped; the rest are divided by the temperature;
//! the `top_k` largest are kept (ties by lower id); their softmax is cut to the smallest prefix
//! whose mass reaches `top_p`; one token is drawn from the renormalised remainder with a seeded
//! [`Rng`]. Temperature 0 is greedy decoding (the largest allowed logit). The forced `<pad>`s
//! after `<sep>` are fed without a draw. Decoding stops at `<eos>`; the grammar's point limit
//! (derived from `max_tokens`) makes the model close the sequence before the limit. With
//! [`SamplerConfig::surface_radius`] a [`SurfaceGuide`] over the input cloud narrows the mask
//! of vertex coordinates further.
//!
//! Three decoders give the same logits ([`DecodePath`]): the host decoder (the default and the
//! fastest on CPU), the KV-cached tensor step on the model's device, and a full forward pass
//! over the prefix at every step (the reference).

use std::time::Instant;

use burn::config::Config;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use ql_mesh::Rng;
use ql_token::{Anchors, Grammar, Guided, SurfaceGuide, Vocab, decode};

use crate::data::unframe;
use crate::host::HostContext;
use crate::hourglass::{DecodeState, DecoderContext};
use crate::{AnchorModel, HostHourglass, HostState, ModelError};

/// How [`generate`] computes each step's logits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DecodePath {
    /// [`HostHourglass`]: the KV-cached step as plain loops on the host, the weights read back
    /// from the device once.
    Host,
    /// [`Hourglass::step`](crate::Hourglass::step): the KV-cached step as tensor operations on
    /// the model's device.
    Device,
    /// A full forward pass over the prefix at every step: the reference the others are held to.
    Full,
}

/// Configuration of [`generate`].
#[derive(Config, Debug)]
pub struct SamplerConfig {
    /// Softmax temperature; 0 decodes greedily.
    #[config(default = 0.5)]
    pub temperature: f64,
    /// Tokens kept by top-k filtering (0 keeps all).
    #[config(default = 20)]
    pub top_k: usize,
    /// Nucleus mass of top-p filtering.
    #[config(default = 0.95)]
    pub top_p: f64,
    /// Seed of the draws.
    #[config(default = 0)]
    pub seed: u64,
    /// Longest model sequence; `None` uses the model's maximum.
    pub max_tokens: Option<usize>,
    /// Which decoder computes the logits (all three give the same tokens).
    #[config(default = "DecodePath::Host")]
    pub decoder: DecodePath,
    /// Threads of the host decoder: 0 takes one per core, and it uses at most
    /// [`LANES`](crate::host::LANES); the tokens are the same for every count.
    #[config(default = 0)]
    pub threads: usize,
    /// Keep sampled vertices within this many quantisation levels, on every axis, of a point
    /// of the input cloud ([`SurfaceGuide`]; not in the paper). `None` leaves them free.
    pub surface_radius: Option<u16>,
}

impl SamplerConfig {
    /// Greedy decoding.
    pub fn greedy() -> Self {
        Self::new().with_temperature(0.0)
    }
}

/// A generated anchor sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// The model sequence, `<bos>` … `<eos>`.
    pub tokens: Vec<u32>,
    /// The codec ids ([`unframe`]).
    pub ids: Vec<u32>,
    /// The decoded anchors.
    pub anchors: Anchors,
    /// Whether it ended with `<eos>` (false: stopped at the length limit).
    pub finished: bool,
    /// Wall seconds of decoding (after the encoder).
    pub seconds: f64,
    /// Vertex coordinates drawn with the grammar's mask alone because the surface guide would
    /// have allowed none of them ([`Guided::Fallback`]); 0 without a guide.
    pub guide_fallbacks: usize,
}

/// Chooses the next token from `logits` under `allowed` (see the module docs).
///
/// # Panics
/// If nothing is allowed (the grammar guarantees a non-empty mask before `<eos>`).
pub fn choose(logits: &[f32], allowed: &[bool], config: &SamplerConfig, rng: &mut Rng) -> u32 {
    let mut cands: Vec<(f32, u32)> =
        logits.iter().zip(allowed).enumerate().filter(|&(_, (_, &a))| a).map(|(i, (&l, _))| (l, i as u32)).collect();
    assert!(!cands.is_empty(), "the grammar allows no token");
    let by_logit = |a: &(f32, u32), b: &(f32, u32)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    if config.temperature <= 0.0 {
        return cands.iter().min_by(|a, b| by_logit(a, b)).expect("non-empty").1;
    }
    let k = if config.top_k == 0 { cands.len() } else { config.top_k.min(cands.len()) };
    if k < cands.len() {
        cands.select_nth_unstable_by(k - 1, by_logit);
        cands.truncate(k);
    }
    cands.sort_by(by_logit);
    let top = f64::from(cands[0].0);
    let mut probs: Vec<f64> = cands.iter().map(|c| ((f64::from(c.0) - top) / config.temperature).exp()).collect();
    let total: f64 = probs.iter().sum();
    let mut mass = 0.0;
    let mut keep = probs.len();
    for (i, p) in probs.iter().enumerate() {
        mass += p / total;
        if mass >= config.top_p {
            keep = i + 1;
            break;
        }
    }
    probs.truncate(keep);
    let total: f64 = probs.iter().sum();
    let mut u = rng.next_f64() * total;
    for (p, c) in probs.iter().zip(&cands) {
        if u < *p {
            return c.1;
        }
        u -= p;
    }
    cands[keep - 1].1
}

/// The decoder of one [`generate`] run, with its per-sequence state.
enum Decoder<'a> {
    Host(&'a HostHourglass, HostState),
    Device(DecodeState),
    Full,
}

/// One step's logits: on the host already, or still on the device (read back only when a
/// draw needs them).
enum Logits<'a> {
    Host(&'a [f32]),
    Device(Tensor<2>),
}

/// The logits of the next token after `tokens` by a full forward pass (no cache).
fn full_logits(model: &AnchorModel, context: &DecoderContext, tokens: &[u32], device: &Device) -> Tensor<2> {
    let ids: Vec<i64> = tokens.iter().map(|&t| i64::from(t)).collect();
    let t = ids.len();
    let input = Tensor::<2, Int>::from_data(TensorData::new(ids, [1, t]), device);
    let logits = model.decoder.forward(input, context);
    let v = logits.dims()[2];
    logits.narrow(1, t - 1, 1).reshape([1, v])
}

/// What Stage I computes from a point cloud before its first token: the encoder's context
/// (with the topology tokens of a topology-conditioned model), and the decoder's weights and
/// that context read to the host for the host decoder. Nothing of it depends on the sampler,
/// so the candidates of one cloud share one ([`generate_from`]); [`generate`] makes one per
/// call, the reference the shared one is tested against.
#[derive(Debug)]
pub struct AnchorContext {
    /// The cloud, `[n, 6]` row-major (the surface guide is built from it).
    points: Vec<f32>,
    context: DecoderContext,
    host: HostHourglass,
    host_context: HostContext,
}

impl AnchorContext {
    /// Encodes `points` (`[n, 6]` row-major; `topology`: `T / T_max` for a topology-conditioned
    /// model) for `model`.
    ///
    /// # Errors
    /// [`ModelError::Example`] for an empty or ragged cloud; [`ModelError::Config`] for a
    /// topology given to a model without topology conditioning or missing for one with it.
    pub fn new(model: &AnchorModel, points: &[f32], topology: Option<f32>, device: &Device) -> Result<Self, ModelError> {
        if points.is_empty() || points.len() % 6 != 0 {
            return Err(ModelError::Example { name: "point cloud".into(), message: format!("{} floats are not rows of 6", points.len()) });
        }
        match (model.topology.is_some(), topology.is_some()) {
            (true, false) => return Err(ModelError::Config("this model is topology-conditioned (the Goldberg experiment): it needs a Goldberg index T".into())),
            (false, true) => return Err(ModelError::Config("this model has no topology conditioning: a Goldberg index T does not apply to it".into())),
            _ => {}
        }
        let cloud = cloud_tensor(points, device);
        let topology = topology.map(|t| Tensor::<2>::from_data(TensorData::new(vec![t], [1, 1]), device));
        let context = model.context(cloud, topology);
        let host = HostHourglass::new(&model.decoder);
        let host_context = host.read_context(&context)?;
        Ok(Self { points: points.to_vec(), context, host, host_context })
    }
}

/// A cloud's whole rows of 6 (`[n, 6]` row-major) as a batch of one, `[1, n, 6]`.
pub(crate) fn cloud_tensor(points: &[f32], device: &Device) -> Tensor<3> {
    let n = points.len() / 6;
    Tensor::<3>::from_data(TensorData::new(points[..6 * n].to_vec(), [1, n, 6]), device)
}

/// Generates anchors for one point cloud (`points`: `[n, 6]` row-major; `topology`: `T / T_max`
/// for a topology-conditioned model): [`AnchorContext::new`], then [`generate_from`].
///
/// # Errors
/// [`ModelError::Token`] if the decoded sequence is rejected (which the grammar prevents);
/// [`ModelError::Config`] for a model whose vocabulary does not match `vocab`, and for a
/// topology given to a model without topology conditioning or missing for one with it;
/// [`ModelError::Example`] for an empty or ragged cloud.
pub fn generate(model: &AnchorModel, points: &[f32], topology: Option<f32>, vocab: Vocab, config: &SamplerConfig, device: &Device) -> Result<Generated, ModelError> {
    generate_from(model, &AnchorContext::new(model, points, topology, device)?, vocab, config, device)
}

/// Draws one anchor sequence from a cloud `model` has encoded ([`AnchorContext::new`] with the
/// same model); the same tokens as [`generate`] on that cloud.
///
/// # Errors
/// As [`generate`].
pub fn generate_from(model: &AnchorModel, prepared: &AnchorContext, vocab: Vocab, config: &SamplerConfig, device: &Device) -> Result<Generated, ModelError> {
    let v = vocab.size() as usize;
    if model.decoder.vocab_size() != v {
        return Err(ModelError::Config(format!("the model has {} tokens, the vocabulary {v}", model.decoder.vocab_size())));
    }
    let max_tokens = config.max_tokens.unwrap_or(model.decoder.max_tokens()).min(model.decoder.max_tokens());
    // <bos>, 3 per point, <sep> <pad> <pad>, <eos>.
    let max_points = max_tokens.saturating_sub(5) / 3;
    let (points, context) = (&prepared.points, &prepared.context);
    let start = Instant::now();
    let mut grammar = Grammar::new(vocab, max_points);
    let guide = config.surface_radius.map(|r| {
        let cloud: Vec<_> = points.chunks_exact(6).map(|p| ql_mesh::nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))).collect();
        SurfaceGuide::new(&cloud, r)
    });
    let mut guide_fallbacks = 0;
    let mut rng = Rng::seed_from_u64(config.seed);
    let mut decoder = match config.decoder {
        DecodePath::Host => Decoder::Host(&prepared.host, prepared.host.start_from(&prepared.host_context, config.threads)?),
        DecodePath::Device => Decoder::Device(model.start(1, device)),
        DecodePath::Full => Decoder::Full,
    };
    let mut tokens = vec![vocab.bos()];
    let mut forced = 0usize;
    let mut allowed = vec![false; v];
    let mut finished = false;
    while tokens.len() < max_tokens {
        let last = *tokens.last().expect("starts with <bos>");
        // The grammar's mask is known before the step, so the host decoder computes only the
        // allowed logits (none for a forced <pad>).
        let is_forced = forced > 0;
        if is_forced {
            allowed.fill(false);
        } else {
            grammar.mask(&mut allowed);
            if guide.as_ref().is_some_and(|g| g.restrict(&grammar, &mut allowed) == Guided::Fallback) {
                guide_fallbacks += 1;
            }
        }
        let logits = match &mut decoder {
            Decoder::Host(host, state) => Logits::Host(host.step_masked(last, Some(&allowed), state)?),
            Decoder::Device(state) => {
                let input = Tensor::<2, Int>::from_data(TensorData::new(vec![i64::from(last)], [1, 1]), device);
                Logits::Device(model.decoder.step(input, context, state))
            }
            Decoder::Full => Logits::Device(full_logits(model, context, &tokens, device)),
        };
        let next = if is_forced {
            forced -= 1;
            vocab.pad()
        } else {
            let device_logits;
            let logits = match logits {
                Logits::Host(l) => l,
                Logits::Device(l) => {
                    device_logits = crate::to_vec(l);
                    &device_logits
                }
            };
            let next = choose(logits, &allowed, config, &mut rng);
            grammar.push(next)?;
            next
        };
        tokens.push(next);
        if Some(next) == vocab.sep() {
            forced = 2;
        }
        if next == vocab.eos() {
            finished = true;
            break;
        }
    }
    let ids = unframe(&tokens, vocab);
    let anchors = decode(&ids, vocab)?;
    Ok(Generated { tokens, ids, anchors, finished, seconds: start.elapsed().as_secs_f64(), guide_fallbacks })
}
