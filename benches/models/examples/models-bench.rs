//! `models-bench`: training and decoding throughput of the tiny preset on one backend, as JSON
//! on stdout. Run by `cargo xtask bench models`, which builds it in release mode (or, with
//! `--dev`, takes the copy `cargo test --workspace` builds: dependencies at opt-level 2).
//!
//! ```text
//! models-bench --backend flex|ndarray|wgpu [--train-steps N] [--decode-tokens N] [--long-tokens N] [--uncached-tokens N]
//! ```
//!
//! - Training: the tiny [`AnchorModelConfig`] (2,048 points per cloud), batch 4 × 512 tokens,
//!   one untimed warm-up step (on wgpu it compiles the kernels), then `N` timed AdamW steps.
//! - Decoding, batch 1: `--decode-tokens` steps through the host decoder ([`HostHourglass`],
//!   sampling's default; with all logits, and with only one axis's logits as under the
//!   grammar's mask) and through the KV-cached tensor step on the device, `--long-tokens`
//!   masked host steps (a whole tiny-preset sequence), the masked runs again with each step
//!   split over two threads, and `--uncached-tokens` steps by a full
//!   forward pass over the prefix; each reads the logits back to the host as sampling does (the
//!   tokens fed are fixed, so the figure is the model's).

use std::time::Instant;

use anyhow::{Context, Result, bail};
use ql_models::burn::module::Module;
use ql_models::burn::tensor::{Device, Int, Tensor, TensorData};
use ql_models::data::TokenBatch;
use ql_models::data::AnchorExample;
use ql_models::{AnchorModelConfig, AnchorTrainer, Backend, HostHourglass, TrainConfig, to_vec};
use ql_token::Vocab;

const BATCH: usize = 4;
const SEQ: usize = 512;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut backend = None;
    let (mut train_steps, mut decode_tokens, mut long_tokens, mut uncached_tokens) = (3usize, 512usize, 3000usize, 128usize);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || it.next().context("a flag without its value");
        match a.as_str() {
            "--backend" => backend = Some(Backend::from_name(value()?)?),
            "--train-steps" => train_steps = value()?.parse()?,
            "--decode-tokens" => decode_tokens = value()?.parse()?,
            "--long-tokens" => long_tokens = value()?.parse()?,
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
            extra_views: Vec::new(),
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
    let host_start = Instant::now();
    let host = HostHourglass::new(&model.decoder);
    let host_setup_s = host_start.elapsed().as_secs_f64();
    // `masked`: as sampling runs it, only the logits the grammar allows, here one axis's 1,024
    // coordinate ids in turn (what it allows inside a point).
    let v = vocab.size() as usize;
    let masks: Vec<Vec<bool>> = (0..3).map(|axis| (0..v).map(|id| id / 1024 == axis).collect()).collect();
    let host_run = |n: usize, masked: bool, threads: usize| -> Result<f64> {
        let mut state = host.start_threads(&context, threads)?;
        let start = Instant::now();
        for t in 0..n {
            let id = if t == 0 { vocab.bos() } else { examples[0].tokens[t % SEQ] };
            let _ = host.step_masked(id, masked.then(|| masks[t % 3].as_slice()), &mut state)?;
        }
        Ok(n as f64 / start.elapsed().as_secs_f64())
    };
    let long = long_tokens.min(host.max_tokens());
    let host_tps = host_run(decode_tokens, false, 1)?;
    let host_masked_tps = host_run(decode_tokens, true, 1)?;
    let host_long_tps = host_run(long, true, 1)?;
    // One sequence with its step split over two threads (the same logits).
    let host_threads_masked_tps = host_run(decode_tokens, true, 2)?;
    let host_threads_long_tps = host_run(long, true, 2)?;
    // Two sequences at once, one per thread, each on one thread.
    let two = std::thread::scope(|s| {
        let a = s.spawn(|| host_run(decode_tokens, true, 1));
        let b = s.spawn(|| host_run(decode_tokens, true, 1));
        (a.join(), b.join())
    });
    let host_two_tps = match two {
        (Ok(Ok(a)), Ok(Ok(b))) => a + b,
        _ => bail!("a decoding thread failed"),
    };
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
        "decode_host_tokens_per_s": host_tps,
        "decode_host_masked_tokens_per_s": host_masked_tps,
        "decode_host_two_sequences_tokens_per_s": host_two_tps,
        "host_setup_s": host_setup_s,
        "long_tokens": long,
        "decode_host_long_tokens_per_s": host_long_tps,
        "decode_host_two_threads_masked_tokens_per_s": host_threads_masked_tps,
        "decode_host_two_threads_long_tokens_per_s": host_threads_long_tps,
        "uncached_tokens": uncached_tokens,
        "decode_uncached_tokens_per_s": uncached_tps,
    });
    println!("{json}");
    Ok(())
}
