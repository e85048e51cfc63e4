//! `models-bench`: training and decoding throughput of the tiny preset on one backend, as JSON
//! on stdout. Run by `cargo xtask bench models`, which builds it in release mode (or, with
//! `--dev`, takes the copy `cargo test --workspace` builds: dependencies at opt-level 2).
//!
//! ```text
//! models-bench --backend flex|ndarray|wgpu [--train-steps N] [--decode-tokens N] [--uncached-tokens N]
//! ```
//!
//! - Training: the tiny [`AnchorModelConfig`] (2,048 points per cloud), batch 4 × 512 tokens,
//!   one untimed warm-up step (on wgpu it compiles the kernels), then `N` timed AdamW steps.
//! - Decoding, batch 1: `--decode-tokens` steps through the KV-cached hourglass and
//!   `--uncached-tokens` steps by a full forward pass over the prefix, each reading the logits
//!   back to the host as sampling does (the token fed is fixed, so the figure is the model's).

use std::time::Instant;

use anyhow::{Context, Result, bail};
use ql_models::burn::module::Module;
use ql_models::burn::tensor::{Device, Int, Tensor, TensorData};
use ql_models::data::TokenBatch;
use ql_models::data::AnchorExample;
use ql_models::{AnchorModelConfig, AnchorTrainer, Backend, TrainConfig, to_vec};
use ql_token::Vocab;

const BATCH: usize = 4;
const SEQ: usize = 512;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut backend = None;
    let (mut train_steps, mut decode_tokens, mut uncached_tokens) = (3usize, 512usize, 128usize);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().context("a flag without its value");
        match a.as_str() {
            "--backend" => backend = Some(Backend::from_name(value()?)?),
            "--train-steps" => train_steps = value()?.parse()?,
            "--decode-tokens" => decode_tokens = value()?.parse()?,
            "--uncached-tokens" => uncached_tokens = value()?.parse()?,
            other => bail!("unknown argument {other}"),
        }
    }
    let backend = backend.context("--backend flex|ndarray|wgpu")?;
    let device = backend.device()?;
    let vocab = Vocab::default();
    let config = AnchorModelConfig::tiny(vocab.size() as usize);
    let n_points = config.encoder.n_points;

    // Training: random sequences of valid ids (throughput does not depend on the values).
    let mut rng = ql_mesh::Rng::seed_from_u64(1);
    let examples: Vec<AnchorExample> = (0..BATCH)
        .map(|i| AnchorExample {
            name: format!("random-{i}"),
            points: (0..6 * n_points).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect(),
            tokens: (0..=SEQ).map(|_| rng.below(u64::from(vocab.n_coords())) as u32).collect(),
            topology: None,
        })
        .collect();
    let refs: Vec<&AnchorExample> = examples.iter().collect();
    let batch = TokenBatch::new(&refs, vocab);
    let mut trainer = AnchorTrainer::new(config.clone(), vocab, TrainConfig::new(train_steps + 1), &device.clone().autodiff());
    let params = trainer.model().num_params();
    let warm = Instant::now();
    trainer.step(&batch);
    let warmup_s = warm.elapsed().as_secs_f64();
    let start = Instant::now();
    let mut last_loss = 0.0;
    for _ in 0..train_steps {
        last_loss = trainer.step(&batch).loss;
    }
    let train_s = start.elapsed().as_secs_f64() / train_steps as f64;

    // Decoding.
    let model = trainer.model().valid();
    let points = Tensor::<3>::from_data(TensorData::new(examples[0].points.clone(), [1, n_points, 6]), &device);
    let context = model.context(points, None);
    let token = |id: u32, device: &Device| Tensor::<2, Int>::from_data(TensorData::new(vec![i64::from(id)], [1, 1]), device);
    let mut state = model.start(1, &device);
    // One untimed step (kernel compilation on wgpu).
    let _ = to_vec(model.decoder.step(token(vocab.bos(), &device), &context, &mut state));
    let mut state = model.start(1, &device);
    let start = Instant::now();
    for t in 0..decode_tokens {
        let id = if t == 0 { vocab.bos() } else { examples[0].tokens[t % SEQ] };
        let _ = to_vec(model.decoder.step(token(id, &device), &context, &mut state));
    }
    let cached_tps = decode_tokens as f64 / start.elapsed().as_secs_f64();
    let start = Instant::now();
    let mut prefix = vec![i64::from(vocab.bos())];
    for t in 0..uncached_tokens {
        let ids = Tensor::<2, Int>::from_data(TensorData::new(prefix.clone(), [1, prefix.len()]), &device);
        let logits = model.decoder.forward(ids, &context);
        let [_, len, v] = logits.dims();
        let _ = to_vec(logits.narrow(1, len - 1, 1).reshape([1, v]));
        prefix.push(i64::from(examples[0].tokens[(t + 1) % SEQ]));
    }
    let uncached_tps = uncached_tokens as f64 / start.elapsed().as_secs_f64();

    let json = serde_json::json!({
        "backend": backend.name(),
        "params": params,
        "batch": BATCH,
        "seq": SEQ,
        "n_points": n_points,
        "warmup_step_s": warmup_s,
        "train_steps": train_steps,
        "train_step_s": train_s,
        "train_tokens_per_s": (BATCH * SEQ) as f64 / train_s,
        "last_loss": last_loss,
        "decode_tokens": decode_tokens,
        "decode_cached_tokens_per_s": cached_tps,
        "uncached_tokens": uncached_tokens,
        "decode_uncached_tokens_per_s": uncached_tps,
    });
    println!("{json}");
    Ok(())
}
