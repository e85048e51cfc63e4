//! The model tests of issue #7: causality of the hourglass, KV-cache parity, overfitting of
//! both stages on four small generator meshes, and checkpoints. All on the default CPU backend
//! (flex), seeded. Backend parity lives in the workspace's `tests` crate, which builds this
//! crate with every backend.

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};

use ql_mesh::PolyMesh;
use ql_mesh::generators::{BoxParams, CylinderParams, TorusParams, box_mesh, cylinder, torus};
use ql_models::checkpoint::{CheckpointFiles, FORMAT_VERSION, read_meta, ModelKind};
use ql_models::data::{AnchorExample, LinkExample, TokenBatch, frame};
use ql_models::hourglass::HourglassConfig;
use ql_models::train::{anchor_loss, embed, epoch_order, masked_token_nll, token_nll};
use ql_models::{
    AnchorModelConfig, AnchorTrainer, Backend, DecodePath, HostHourglass, LinkModelConfig, LinkTrainer, LrSchedule, ModelError, PointEncoderConfig, SamplerConfig,
    TrainConfig, TripletSchedule, generate, init_seeded, load_anchor_model, to_vec, triplet,
};
use ql_token::Vocab;

fn device() -> Device {
    Backend::Flex.device().expect("flex is the default feature")
}

/// A small model for the structural tests: 1-1-1 blocks of width 32.
fn small_config(vocab: Vocab) -> AnchorModelConfig {
    let encoder = PointEncoderConfig::new(32, 8, 2, 64, 1, 64);
    let decoder = HourglassConfig::new(vocab.size() as usize, 32, 2, 64, [1, 2, 1], 32, 128);
    AnchorModelConfig::new(encoder, decoder)
}

fn random_tokens(n: usize, vocab: Vocab, seed: u64) -> Vec<i64> {
    let mut rng = ql_mesh::Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.below(u64::from(vocab.size())) as i64).collect()
}

fn random_points(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ql_mesh::Rng::seed_from_u64(seed);
    (0..6 * n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect()
}

fn tokens_tensor(ids: &[i64], device: &Device) -> Tensor<2, Int> {
    Tensor::from_data(TensorData::new(ids.to_vec(), [1, ids.len()]), device)
}

fn points_tensor(points: &[f32], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(points.to_vec(), [1, points.len() / 6, 6]), device)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn hourglass_is_causal_at_every_length_mod_3() {
    let device = device();
    let vocab = Vocab::default();
    let model = init_seeded(&device, 1, || small_config(vocab).init(&device));
    let points = random_points(64, 2);
    let context = model.context(points_tensor(&points, &device), None);
    let v = vocab.size() as usize;
    for len in [9usize, 10, 11] {
        let tokens = random_tokens(len, vocab, len as u64);
        let base = to_vec(model.decoder.forward(tokens_tensor(&tokens, &device), &context));
        for t in 0..len {
            let mut perturbed = tokens.clone();
            perturbed[t] = (perturbed[t] + 17) % i64::from(vocab.size());
            let out = to_vec(model.decoder.forward(tokens_tensor(&perturbed, &device), &context));
            let before = max_abs_diff(&base[..t * v], &out[..t * v]);
            assert!(before <= 1e-6, "length {len}: changing token {t} changed earlier logits by {before}");
            let at = max_abs_diff(&base[t * v..(t + 1) * v], &out[t * v..(t + 1) * v]);
            assert!(at > 1e-4, "length {len}: changing token {t} did not change its own row ({at})");
        }
    }
}

#[test]
fn kv_cached_decoding_matches_the_full_forward_pass() {
    let device = device();
    let vocab = Vocab::default();
    let model = init_seeded(&device, 3, || small_config(vocab).init(&device));
    let context = model.context(points_tensor(&random_points(64, 4), &device), None);
    let tokens = random_tokens(20, vocab, 5);
    let full = to_vec(model.decoder.forward(tokens_tensor(&tokens, &device), &context));
    let v = vocab.size() as usize;
    let mut state = model.start(1, &device);
    for (t, &id) in tokens.iter().enumerate() {
        let step = to_vec(model.decoder.step(tokens_tensor(&[id], &device), &context, &mut state));
        let diff = max_abs_diff(&step, &full[t * v..(t + 1) * v]);
        assert!(diff < 1e-4, "token {t}: cached logits differ from the full pass by {diff}");
    }
}

#[test]
fn host_decoding_matches_the_full_forward_pass() {
    let device = device();
    let vocab = Vocab::default();
    let model = init_seeded(&device, 3, || small_config(vocab).init(&device));
    let context = model.context(points_tensor(&random_points(64, 4), &device), None);
    // 23 tokens: past several short-level groups, ending mid-group.
    let tokens = random_tokens(23, vocab, 5);
    let full = to_vec(model.decoder.forward(tokens_tensor(&tokens, &device), &context));
    let v = vocab.size() as usize;
    let host = HostHourglass::new(&model.decoder);
    let mut state = host.start(&context).expect("a context of batch 1");
    // A second run asks only for the logits of one axis (as under the grammar's mask).
    let mut masked_state = host.start(&context).expect("a context of batch 1");
    for (t, &id) in tokens.iter().enumerate() {
        let step = host.step(id as u32, &mut state).expect("inside the vocabulary and the length").to_vec();
        let diff = max_abs_diff(&step, &full[t * v..(t + 1) * v]);
        assert!(diff < 1e-4, "token {t}: host logits differ from the full pass by {diff}");
        let mask: Vec<bool> = (0..v).map(|i| i / 1024 == t % 3 || i == v - 2).collect();
        let masked = host.step_masked(id as u32, Some(&mask), &mut masked_state).expect("a mask of the vocabulary's length");
        for (i, (&m, (&a, &b))) in mask.iter().zip(masked.iter().zip(&step)).enumerate() {
            if m {
                assert_eq!(a, b, "token {t}: masked logit {i} differs");
            } else {
                assert_eq!(a, f32::NEG_INFINITY, "token {t}: logit {i} is not masked");
            }
        }
    }
    assert!(host.step_masked(0, Some(&[true; 3]), &mut masked_state).is_err(), "a mask of the wrong length");
    assert_eq!(state.position(), tokens.len());
    // Bad input is an error, not a panic.
    assert!(host.step(vocab.size(), &mut state).is_err());
    let batch2 = model.context(points_tensor(&[random_points(64, 4), random_points(64, 5)].concat(), &device).reshape([2, 64, 6]), None);
    assert!(host.start(&batch2).is_err(), "host decoding takes one sequence");
}

#[test]
fn host_decoding_on_two_threads_is_bit_exact() {
    let device = device();
    let vocab = Vocab::default();
    let model = init_seeded(&device, 7, || small_config(vocab).init(&device));
    let context = model.context(points_tensor(&random_points(64, 8), &device), None);
    // 40 tokens: 14 short-level steps, ending mid-group.
    let tokens = random_tokens(40, vocab, 9);
    let v = vocab.size() as usize;
    let host = HostHourglass::new(&model.decoder);
    let mut one = host.start_threads(&context, 1).expect("a context of batch 1");
    let mut two = host.start_threads(&context, 2).expect("a helper thread");
    assert_eq!((one.threads(), two.threads()), (1, 2));
    for (t, &id) in tokens.iter().enumerate() {
        // Every third step masked to one axis, one step in seven fully masked (a forced <pad>).
        let mask: Vec<bool> = (0..v).map(|i| t % 7 != 6 && i / 1024 == t % 3).collect();
        let mask = (t % 2 == 1).then_some(mask.as_slice());
        let a = host.step_masked(id as u32, mask, &mut one).expect("a valid step").to_vec();
        let b = host.step_masked(id as u32, mask, &mut two).expect("a valid step");
        let same = a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "token {t}: two threads give other logits (max difference {})", max_abs_diff(&a, b));
    }
    // Bad input is an error on the threaded state too, and leaves it usable.
    assert!(host.step(vocab.size(), &mut two).is_err());
    assert!(host.step_masked(0, Some(&[true; 3]), &mut two).is_err());
    assert!(host.step(0, &mut two).is_ok());
    // A state dropped mid-sequence stops its helper (the test would hang otherwise).
    let mut dropped = host.start_threads(&context, 0).expect("one thread per core");
    host.step(1, &mut dropped).expect("a valid step");
    drop(dropped);

    // The context read to the host once starts sequences that step as one read for each does,
    // and one sequence's steps leave it unchanged for the next (its caches are the state's).
    let on_host = host.read_context(&context).expect("a context of batch 1");
    for threads in [1, 2, 1] {
        let (mut fresh, mut shared) = (host.start_threads(&context, threads).expect("starts"), host.start_from(&on_host, threads).expect("starts"));
        for &id in &tokens {
            let a = host.step(id as u32, &mut fresh).expect("a valid step").to_vec();
            let b = host.step(id as u32, &mut shared).expect("a valid step");
            assert!(a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()), "{threads} thread(s): max difference {}", max_abs_diff(&a, b));
        }
    }
    let other = HostHourglass::new(&model.decoder);
    assert!(matches!(other.start_from(&on_host, 1), Err(ModelError::Config(m)) if m.contains("another decoder")));
}

/// The four overfitting meshes: a cube, a 2×1×1 box, a hexagonal prism and a 6×3 torus, each
/// normalised to [-1, 1]^3.
fn four_meshes() -> Vec<(String, PolyMesh)> {
    let meshes = vec![
        ("cube", box_mesh(&BoxParams { size: [1.0; 3], segments: [1, 1, 1] })),
        ("box-2x1x1", box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [2, 1, 1] })),
        ("prism-6", cylinder(&CylinderParams { radius: 1.0, height: 1.5, radial: 6, rings: 1 })),
        ("torus-6x3", torus(&TorusParams { major_radius: 1.0, minor_radius: 0.35, major_segments: 6, minor_segments: 3 })),
    ];
    meshes.into_iter().map(|(n, m)| (n.to_owned(), ql_mesh::normalize(&m.expect("generator")).expect("normalise").0)).collect()
}

/// Points per cloud in the overfitting tests (the tiny preset's 2,048 would only slow them).
const TEST_POINTS: usize = 512;

#[test]
fn tiny_anchor_model_memorises_four_meshes_and_regenerates_them_greedily() {
    let vocab = Vocab::default();
    let device = device().autodiff();
    let model_config = AnchorModelConfig::tiny(vocab.size() as usize);
    let examples: Vec<AnchorExample> = four_meshes()
        .iter()
        .map(|(name, mesh)| AnchorExample::from_mesh(name, mesh, vocab, TEST_POINTS, 7, model_config.decoder.max_tokens).expect("example"))
        .collect();
    let lr = LrSchedule::new().with_lr(1e-3).with_warmup(10).with_cycle(10_000);
    let config = TrainConfig::new(600).with_lr(lr).with_seed(11);
    let mut trainer = AnchorTrainer::new(model_config, vocab, config, &device);
    let all: Vec<&AnchorExample> = examples.iter().collect();
    let batch = TokenBatch::new(&all, vocab);
    let mut loss = f64::INFINITY;
    while trainer.step < trainer.config.steps && loss >= 0.02 {
        loss = trainer.step(&batch).loss;
    }
    eprintln!("anchors: loss {loss:.4} after {} steps", trainer.step);
    assert!(loss < 0.05, "the tiny model did not memorise four sequences: loss {loss} after {} steps", trainer.step);
    let model = trainer.model().valid();
    let inner = device.clone().inner();
    for e in &examples {
        let out = generate(&model, &e.points, None, vocab, &SamplerConfig::greedy(), &inner).expect("decodes");
        assert!(out.finished, "{}: no <eos>", e.name);
        assert_eq!(out.tokens, e.tokens, "{}: greedy decoding did not regenerate the sequence", e.name);
    }
    // The device's KV-cached step and the cache-free reference decoder give the same sequence.
    let e = &examples[0];
    for path in [DecodePath::Device, DecodePath::Full] {
        let out = generate(&model, &e.points, None, vocab, &SamplerConfig::greedy().with_decoder(path), &inner).expect("decodes");
        assert_eq!(out.tokens, e.tokens, "{path:?}");
    }
}

/// Seeds 1, 2, 3 and 13 separate at steps 60–140 (`link::KIND_INIT_STD`); 800 is the bound.
#[test]
fn tiny_link_encoder_separates_the_faces_of_four_meshes() {
    let device = device().autodiff();
    let model_config = LinkModelConfig::tiny();
    let schedule = TripletSchedule::new().with_margin_warmup(20);
    let examples: Vec<LinkExample> =
        four_meshes().iter().map(|(name, mesh)| LinkExample::from_mesh(name, mesh, TEST_POINTS, 5, schedule.candidates).expect("example")).collect();
    let lr = LrSchedule::new().with_lr(1e-3).with_warmup(10).with_cycle(10_000);
    let mut trainer = LinkTrainer::new(model_config, TrainConfig::new(800).with_lr(lr).with_seed(13), &device);
    let inner = device.clone().inner();
    let separated = |trainer: &LinkTrainer| {
        let model = trainer.model().valid();
        examples
            .iter()
            .map(|e| triplet::separation(&embed(&model, e, &inner), model.embed_dim(), e.n_vertices, &e.faces))
            .fold(1.0f64, f64::min)
    };
    let mut worst = 0.0;
    while trainer.step < trainer.config.steps {
        let epoch = trainer.step / examples.len();
        let i = epoch_order(examples.len(), 13, epoch)[trainer.step % examples.len()];
        trainer.step(&examples[i], &schedule, epoch);
        if trainer.step % 20 == 0 {
            worst = separated(&trainer);
            eprintln!("step {}: {worst}", trainer.step);
            if worst == 1.0 {
                break;
            }
        }
    }
    eprintln!("links: separation {worst} after {} steps", trainer.step);
    assert_eq!(worst, 1.0, "after {} steps only {:.3} of the (centroid, vertex) pairs beat their hardest negative", trainer.step, worst);
}

#[test]
fn checkpoints_round_trip_bit_exactly_and_resume_or_continue_the_same_run() {
    let vocab = Vocab::default();
    let device = device().autodiff();
    let dir = tempfile::tempdir().expect("temp dir");
    let meshes = four_meshes();
    let config = small_config(vocab);
    let examples: Vec<AnchorExample> =
        meshes.iter().map(|(n, m)| AnchorExample::from_mesh(n, m, vocab, 64, 1, 128).expect("example")).collect();
    let train = TrainConfig::new(4).with_batch_size(2).with_lr(LrSchedule::new().with_lr(1e-3).with_warmup(2));

    let mut straight = AnchorTrainer::new(config.clone(), vocab, train.clone(), &device);
    straight.train(&examples, vocab, None, &mut |_| {}).expect("train");

    let mut first = AnchorTrainer::new(config, vocab, TrainConfig { steps: 2, ..train.clone() }, &device);
    let ckpt = dir.path().join("run");
    // The run checkpoints at its end.
    first.train(&examples, vocab, Some(&ckpt), &mut |_| {}).expect("train and checkpoint");

    // Weights: loading gives the same logits bit for bit, and saving again the same bytes.
    let inner = device.clone().inner();
    let (loaded, _, loaded_vocab, meta) = load_anchor_model(&ckpt, &inner).expect("load");
    assert_eq!((loaded_vocab, meta.step, meta.format_version), (vocab, 2, FORMAT_VERSION));
    let e = &examples[0];
    let ids: Vec<i64> = e.tokens.iter().map(|&t| i64::from(t)).collect();
    let logits = |m: &ql_models::AnchorModel| to_vec(m.forward(points_tensor(&e.points, &inner), None, tokens_tensor(&ids, &inner)));
    assert_eq!(logits(&loaded), logits(&first.model().valid()), "reloaded weights give other logits");
    loaded.clone().save_file(dir.path().join("again.bpk")).expect("save again");
    assert_eq!(std::fs::read(ckpt.join("model.bpk")).unwrap(), std::fs::read(dir.path().join("again.bpk")).unwrap());

    // The per-position loss `train score` reports: zero where the weights are, and its mean
    // over the targets is the training loss.
    let batch = TokenBatch::new(&[&examples[0], &examples[1]], vocab);
    let nll = to_vec(token_nll(&loaded, &batch, &inner));
    assert_eq!(nll.len(), batch.batch * batch.len);
    assert!(nll.iter().zip(&batch.weights).all(|(&l, &w)| if w == 0.0 { l == 0.0 } else { l > 0.0 }), "zero exactly on the unweighted positions");
    let mean = nll.iter().map(|&x| f64::from(x)).sum::<f64>() / batch.n_targets() as f64;
    let loss = f64::from(anchor_loss(&loaded, &batch, &inner).into_scalar::<f32>());
    assert!((mean - loss).abs() < 1e-5 * loss, "mean of token_nll {mean} vs anchor_loss {loss}");

    // `train score --masked`: each target's loss with the softmax over the grammar's allowed
    // tokens only. Against the reference (the full softmax's probabilities renormalised over
    // the allowed set): one value per target, none above the unmasked loss, and lower in sum.
    let one = TokenBatch::new(&[&examples[0]], vocab);
    let masked = masked_token_nll(&loaded, &one, vocab, &inner).expect("masked");
    let plain: Vec<f64> = to_vec(token_nll(&loaded, &one, &inner)).iter().zip(&one.weights).filter(|&(_, &w)| w > 0.0).map(|(&l, _)| f64::from(l)).collect();
    let full = to_vec(loaded.forward(points_tensor(&e.points, &inner), None, tokens_tensor(&one.inputs, &inner)));
    let v = vocab.size() as usize;
    let mut grammar = ql_token::Grammar::new(vocab, 1000);
    let mut allowed = vec![false; v];
    let mut reference = Vec::new();
    for (j, (&t, &w)) in one.targets.iter().zip(&one.weights).enumerate() {
        if w > 0.0 {
            grammar.mask(&mut allowed);
            let p: Vec<f64> = full[j * v..(j + 1) * v].iter().map(|&x| f64::from(x).exp()).collect();
            let kept: f64 = p.iter().zip(&allowed).filter(|&(_, &a)| a).map(|(x, _)| x).sum();
            reference.push(-(p[t as usize] / kept).ln());
            grammar.push(t as u32).unwrap();
        }
    }
    assert_eq!((masked.len(), plain.len()), (one.n_targets(), one.n_targets()));
    assert!(masked.iter().zip(&reference).all(|(m, r)| (m - r).abs() < 1e-3), "{masked:?} against the reference {reference:?}");
    assert!(masked.iter().zip(&plain).all(|(&m, &p)| m >= 0.0 && m <= p + 1e-4), "{masked:?} against {plain:?}");
    assert!(masked.iter().sum::<f64>() < plain.iter().sum::<f64>() - 1e-3);
    assert!(matches!(masked_token_nll(&loaded, &batch, vocab, &inner), Err(ModelError::Example { .. })), "one sequence at a time");

    // Resuming continues the same run: the same losses as training straight through.
    let (mut resumed, _) = AnchorTrainer::resume(&ckpt, &device).expect("resume");
    resumed.config.steps = 4;
    resumed.train(&examples, vocab, None, &mut |_| {}).expect("train");
    for (a, b) in resumed.log.iter().zip(&straight.log) {
        assert!((a.loss - b.loss).abs() < 1e-5, "step {}: resumed loss {} vs {}", a.step, a.loss, b.loss);
    }
    assert_eq!(resumed.log.len(), 4);

    // Continuing into a new run (`--init-from`) carries the weights and the optimiser state over
    // and counts steps and the schedule from 0. Given the learning rates and the batches the
    // straight run had at its steps 2 and 3, it takes the same steps. Its epoch 0 must see the
    // straight run's epoch 1, so the examples are laid out for that.
    let (e0, e1) = (epoch_order(4, train.seed, 0), epoch_order(4, train.seed, 1));
    let mut laid_out = examples.clone();
    for j in 0..4 {
        laid_out[e0[j]] = examples[e1[j]].clone();
    }
    let next = TrainConfig::new(2).with_batch_size(2).with_lr(LrSchedule::new().with_lr(1e-3).with_warmup(0));
    assert_eq!((next.lr.at(0), next.lr.at(1)), (train.lr.at(2), train.lr.at(3)));
    let before = std::fs::read(ckpt.join("optimizer.bpk")).unwrap();
    let (mut continued, continued_vocab) = AnchorTrainer::continue_from(&ckpt, next, &device).expect("continue");
    assert_eq!((continued.step, continued_vocab), (0, vocab));
    continued.train(&laid_out, vocab, None, &mut |_| {}).expect("train");
    assert_eq!(continued.log.len(), 2);
    for (a, b) in continued.log.iter().zip(&straight.log[2..]) {
        assert!((a.loss - b.loss).abs() < 1e-5, "continued step {}: loss {} vs the straight run's {} at step {}", a.step, a.loss, b.loss, b.step);
    }
    assert_eq!(std::fs::read(ckpt.join("optimizer.bpk")).unwrap(), before, "the parent run is only read");

    // Another format version is refused, with how to regenerate it.
    let meta_path = ckpt.join("checkpoint.json");
    let text = std::fs::read_to_string(&meta_path).unwrap();
    std::fs::write(&meta_path, text.replace(&format!("\"format_version\": {FORMAT_VERSION}"), "\"format_version\": 0")).unwrap();
    let err = read_meta(&ckpt, ModelKind::Anchors).unwrap_err();
    assert!(matches!(err, ModelError::FormatVersion { found: 0, .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains("checkpoint.json") && message.contains("regenerate") && message.contains("cargo xtask train"), "{message}");
    let err = load_anchor_model(&ckpt, &inner).unwrap_err();
    assert!(matches!(err, ModelError::FormatVersion { .. }), "{err}");
}

#[test]
fn extra_point_cloud_views_cycle_by_epoch_through_training() {
    let vocab = Vocab::default();
    let meshes = four_meshes();
    let build = |views| -> Vec<AnchorExample> {
        meshes.iter().map(|(n, m)| AnchorExample::from_mesh_views(n, m, vocab, 64, 1, 128, views).expect("example")).collect()
    };
    let (one, three) = (build(1), build(3));
    let e = &three[0];
    assert_eq!(one[0], AnchorExample::from_mesh(&meshes[0].0, &meshes[0].1, vocab, 64, 1, 128).expect("example"));
    assert_eq!((e.extra_views.len(), e.points.clone(), e.tokens.clone()), (2, one[0].points.clone(), one[0].tokens.clone()));
    assert_ne!(e.view(1), e.view(0), "another seed draws another cloud");
    assert_ne!(e.view(2), e.view(1));
    assert_eq!((e.view(3), e.view(4)), (e.view(0), e.view(1)), "views cycle with the epoch");
    assert_eq!(TokenBatch::at_epoch(&[e], vocab, 2).points, e.extra_views[1]);
    assert_eq!(TokenBatch::at_epoch(&[e], vocab, 0), TokenBatch::new(&[e], vocab));

    // Four examples in batches of two: steps 0 and 1 are epoch 0 (the same clouds with one view
    // or two), steps 2 and 3 epoch 1 (other clouds with two views).
    let device = device().autodiff();
    let train = TrainConfig::new(4).with_batch_size(2).with_lr(LrSchedule::new().with_lr(1e-3).with_warmup(2));
    let losses = |examples: &[AnchorExample]| {
        let mut t = AnchorTrainer::new(small_config(vocab), vocab, train.clone(), &device);
        t.train(examples, vocab, None, &mut |_| {}).expect("train");
        t.log.iter().map(|r| r.loss).collect::<Vec<_>>()
    };
    let (a, b) = (losses(&one), losses(&build(2)));
    assert_eq!(a[..2], b[..2], "epoch 0 reads view 0 either way");
    assert!(a[2..].iter().zip(&b[2..]).all(|(x, y)| x != y), "epoch 1 must read the second views: {a:?} vs {b:?}");
}

/// Loading a checkpoint draws from burn's global generator (each fresh parameter, before the
/// record replaces it). A load in another thread must not change the weights a seeded
/// initialisation gets: CI once saw a resumed run's step 0 differ from a straight run's because
/// another test loaded a model while this one initialised.
#[test]
fn seeded_initialisation_is_unchanged_by_loads_in_other_threads() {
    let vocab = Vocab::default();
    let device = device();
    let dir = tempfile::tempdir().expect("temp dir");
    let run = dir.path().join("run");
    AnchorTrainer::new(small_config(vocab), vocab, TrainConfig::new(1), &device.clone().autodiff()).save(&run, vocab).expect("save");
    let (points, ids) = (random_points(64, 6), random_tokens(12, vocab, 6));
    let logits = |m: &ql_models::AnchorModel| to_vec(m.forward(points_tensor(&points, &device), None, tokens_tensor(&ids, &device)));
    let reference = logits(&init_seeded(&device, 5, || small_config(vocab).init(&device)));
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (diffs, loads) = std::thread::scope(|scope| {
        let loader = scope.spawn(|| {
            let mut loads = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                load_anchor_model(&run, &device).expect("load");
                loads += 1;
            }
            loads
        });
        // Compared after the loader stops, so a failure cannot leave it running.
        let diffs: Vec<f32> =
            (0..20).map(|_| max_abs_diff(&logits(&init_seeded(&device, 5, || small_config(vocab).init(&device))), &reference)).collect();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        (diffs, loader.join().expect("loader"))
    });
    assert!(loads > 0, "the loader ran");
    assert!(diffs.iter().all(|&d| d == 0.0), "the same seed gave other weights while {loads} loads ran: max logit differences {diffs:?}");
}

#[test]
fn sampling_obeys_the_grammar_and_the_seed() {
    let vocab = Vocab::default();
    let device = device();
    let model = init_seeded(&device, 9, || small_config(vocab).init(&device));
    let points = random_points(64, 8);
    let config = SamplerConfig::new().with_seed(4).with_max_tokens(Some(60));
    let a = generate(&model, &points, None, vocab, &config, &device).expect("an untrained model still decodes");
    let b = generate(&model, &points, None, vocab, &config, &device).expect("decodes");
    assert_eq!(a, Generated { seconds: a.seconds, ..b });
    assert!(a.tokens.len() <= 60 && a.finished, "the point limit closes the sequence in time: {} tokens", a.tokens.len());
    assert_eq!(frame(&a.ids, vocab), a.tokens);
    for path in [DecodePath::Device, DecodePath::Full] {
        let other = generate(&model, &points, None, vocab, &config.clone().with_decoder(path), &device).expect("decodes");
        assert_eq!(a.tokens, other.tokens, "the host decoder and {path:?} draw the same tokens");
    }
}

use ql_models::Generated;

#[test]
fn the_surface_guide_keeps_sampled_vertices_near_the_cloud() {
    let vocab = Vocab::default();
    let device = device();
    let model = init_seeded(&device, 9, || small_config(vocab).init(&device));
    let points = random_points(64, 8);
    let radius = 8;
    let cloud: Vec<[u16; 3]> = points.chunks_exact(6).map(|p| {
        let q = |v: f32| ql_mesh::quantize(f64::from(v), ql_token::LEVELS) as u16;
        [q(p[2]), q(p[1]), q(p[0])]
    }).collect();
    let far = |g: &Generated| g.anchors.vertices.iter().filter(|v| !cloud.iter().any(|c| c.iter().zip(v.zyx()).all(|(&a, b)| a.abs_diff(b) <= radius))).count();
    let config = SamplerConfig::new().with_seed(4).with_max_tokens(Some(200));
    let free = generate(&model, &points, None, vocab, &config, &device).expect("decodes");
    let guided = generate(&model, &points, None, vocab, &config.clone().with_surface_radius(Some(radius)), &device).expect("decodes");
    assert!(free.anchors.vertices.len() >= 5 && far(&free) > free.anchors.vertices.len() / 2, "unguided, an untrained model's vertices are anywhere: {} of {} far", far(&free), free.anchors.vertices.len());
    assert!(guided.anchors.vertices.len() >= 5 && guided.finished, "{} vertices", guided.anchors.vertices.len());
    // A fallback draw can leave at most its own vertex off the cloud.
    assert!(far(&guided) <= guided.guide_fallbacks, "{} far vertices, {} fallbacks", far(&guided), guided.guide_fallbacks);
    assert_eq!(free.guide_fallbacks, 0);
    let again = generate(&model, &points, None, vocab, &config.clone().with_surface_radius(Some(radius)), &device).expect("decodes");
    assert_eq!(guided, Generated { seconds: guided.seconds, ..again });
}

#[test]
fn topology_conditioning_and_sampled_queries_shape_the_context() {
    let vocab = Vocab::default();
    let device = device();
    let config = AnchorModelConfig { topology: true, ..small_config(vocab) };
    let model = init_seeded(&device, 17, || config.init(&device));
    let points = points_tensor(&random_points(64, 3), &device);
    let tokens = tokens_tensor(&random_tokens(9, vocab, 1), &device);
    let t = |v: f32| Tensor::<2>::from_data(TensorData::new(vec![v], [1, 1]), &device);
    let a = to_vec(model.forward(points.clone(), Some(t(12.0 / 500.0)), tokens.clone()));
    let b = to_vec(model.forward(points.clone(), Some(t(300.0 / 500.0)), tokens));
    assert!(max_abs_diff(&a, &b) > 1e-5, "the topology input must reach the logits");
    // Sampling refuses a missing T for this model, and a T for a model without conditioning.
    let cloud = random_points(64, 3);
    let sampler = SamplerConfig::greedy().with_max_tokens(Some(12));
    let missing = generate(&model, &cloud, None, vocab, &sampler, &device);
    assert!(matches!(&missing, Err(ModelError::Config(m)) if m.contains("needs a Goldberg index")), "{missing:?}");
    assert!(generate(&model, &cloud, Some(12.0 / 500.0), vocab, &sampler, &device).is_ok());
    let plain = init_seeded(&device, 17, || small_config(vocab).init(&device));
    let extra = generate(&plain, &cloud, Some(12.0 / 500.0), vocab, &sampler, &device);
    assert!(matches!(&extra, Err(ModelError::Config(m)) if m.contains("no topology conditioning")), "{extra:?}");

    // The adaptive encoder: one output token per given query index.
    let encoder = init_seeded(&device, 18, || PointEncoderConfig::new(32, 8, 2, 64, 1, 64).with_queries(ql_models::QueryMode::Sampled).init(&device));
    let index = Tensor::<2, Int>::from_data(TensorData::new(vec![0i64, 5, 9, 40, 63], [1, 5]), &device);
    assert_eq!(encoder.forward(points, Some(index)).dims(), [1, 5, 32]);
}

/// A model folder of freshly initialised small stages (16-d link embeddings).
fn small_model_folder(device: &Device) -> tempfile::TempDir {
    let vocab = Vocab::default();
    let dir = tempfile::tempdir().expect("temp dir");
    AnchorTrainer::new(small_config(vocab), vocab, TrainConfig::new(1), device).save(&dir.path().join("anchors"), vocab).expect("save anchors");
    let link_config = LinkModelConfig::new(PointEncoderConfig::new(32, 8, 2, 64, 1, 64), 32, 2, 64, 1, 16);
    LinkTrainer::new(link_config, TrainConfig::new(1), device).save(&dir.path().join("links")).expect("save links");
    dir
}

#[test]
fn one_encoded_cloud_serves_every_draw_as_its_own_encoding_does() {
    let device = device().autodiff();
    let dir = small_model_folder(&device);
    let model = ql_models::QuadLinkModel::load(dir.path(), &device.clone().inner()).expect("load");
    let points = random_points(64, 3);
    let sampler = |seed: u64| SamplerConfig::new().with_seed(seed).with_max_tokens(Some(90)).with_threads(1);
    let encoded = model.prepare(&points, None).expect("encodes");
    let key = |p: &ql_models::Prediction| (p.generated.tokens.clone(), p.vertex_embeddings.clone(), p.centroid_embeddings.clone());
    // The reference: each draw encodes the cloud again. The shared encoding gives the same
    // bits, in either order (a draw leaves nothing behind in it), on two decoding threads and
    // with the surface guide.
    let reference: Vec<_> = (0..4).map(|seed| key(&model.predict(&points, None, &sampler(seed)).expect("predicts"))).collect();
    assert!(reference.windows(2).any(|w| w[0].0 != w[1].0), "the seeds draw different sequences");
    assert!(reference.iter().all(|(_, v, c)| !v.is_empty() && !c.is_empty()), "each draw has vertices and centroids to embed");
    for seed in (0..4).chain((0..4).rev()) {
        assert_eq!(key(&model.predict_from(&encoded, &sampler(seed)).expect("predicts")), reference[seed as usize], "seed {seed}");
    }
    for config in [sampler(2).with_threads(2), sampler(2).with_surface_radius(Some(8))] {
        assert_eq!(key(&model.predict_from(&encoded, &config).expect("predicts")), key(&model.predict(&points, None, &config).expect("predicts")));
    }
    // Draws on several threads share one encoding, as the candidates of `quadlink generate` do.
    let parallel: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4).map(|seed| s.spawn({
            let (model, encoded) = (&model, &encoded);
            move || key(&model.predict_from(encoded, &sampler(seed)).expect("predicts"))
        })).collect();
        handles.into_iter().map(|h| h.join().expect("no panic")).collect()
    });
    assert_eq!(parallel, reference);
    assert!(model.prepare(&points, None).expect("encodes").seconds().iter().all(|&s| s >= 0.0));
    assert!(matches!(model.prepare(&points[..7], None), Err(ModelError::Example { .. })));
    assert!(matches!(model.prepare(&[], None), Err(ModelError::Example { .. })));
    assert!(matches!(model.prepare(&points, Some(0.1)), Err(ModelError::Config(m)) if m.contains("no topology conditioning")));
}

#[test]
fn a_model_folder_loads_and_predicts_anchors_with_unit_embeddings() {
    let device = device().autodiff();
    let dir = small_model_folder(&device);

    let inner = device.clone().inner();
    let model = ql_models::QuadLinkModel::load(dir.path(), &inner).expect("load");
    let points = random_points(64, 3);
    let sampler = SamplerConfig::new().with_seed(5).with_max_tokens(Some(60));
    let p = model.predict(&points, None, &sampler).expect("predict");
    assert_eq!(p.generated.anchors.vertices.len(), p.vertices.len());
    assert_eq!((p.vertex_embeddings.len(), p.centroid_embeddings.len()), (p.vertices.len() * 16, p.centroids.len() * 16));
    assert!(p.vertices.iter().chain(&p.centroids).all(|q| q.coords.iter().all(|c| c.abs() < 1.0)));
    for row in p.vertex_embeddings.chunks(16).chain(p.centroid_embeddings.chunks(16)) {
        let norm: f32 = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "{norm}");
    }
    // Same seed, same prediction; a ragged cloud is an error.
    let again = model.predict(&points, None, &sampler).expect("predict");
    assert_eq!((again.generated.tokens, again.vertex_embeddings), (p.generated.tokens, p.vertex_embeddings));
    assert!(matches!(model.predict(&points[..7], None, &sampler), Err(ModelError::Example { .. })));
    // The same files held in memory (as `quadlink` holds the shipped model) load the same
    // model; a file missing from memory is named with the label standing for the folder.
    let read = |stage: &str| -> Vec<(String, Vec<u8>)> {
        ["checkpoint.json", "config.json", "model.bpk"].iter().map(|f| (f.to_string(), std::fs::read(dir.path().join(stage).join(f)).unwrap())).collect()
    };
    let (anchor_files, link_files) = (read("anchors"), read("links"));
    fn as_slices(files: &[(String, Vec<u8>)]) -> Vec<(&str, &[u8])> {
        files.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect()
    }
    let (a, l) = (as_slices(&anchor_files), as_slices(&link_files));
    fn memory<'a>(label: &'a str, files: &'a [(&'a str, &'a [u8])]) -> CheckpointFiles<'a> {
        CheckpointFiles::Memory { label: std::path::Path::new(label), files }
    }
    let held = ql_models::QuadLinkModel::load_from(memory("bundled/anchors", &a), memory("bundled/links", &l), &inner).expect("load from memory");
    let (from_memory, from_dir) = (held.predict(&points, None, &sampler).expect("predict"), model.predict(&points, None, &sampler).expect("predict"));
    assert_eq!((from_memory.generated.tokens, from_memory.vertex_embeddings), (from_dir.generated.tokens, from_dir.vertex_embeddings));
    let err = ql_models::QuadLinkModel::load_from(memory("bundled/anchors", &a), memory("bundled/links", &l[..2]), &inner).unwrap_err().to_string();
    assert!(err.contains("bundled/links/model.bpk"), "{err}");
    // A folder without a links checkpoint names what is missing.
    std::fs::remove_dir_all(dir.path().join("links")).unwrap();
    let err = ql_models::QuadLinkModel::load(dir.path(), &inner).unwrap_err().to_string();
    assert!(err.contains("links"), "{err}");
}

#[test]
fn half_precision_exports_load_and_give_nearly_the_same_logits() {
    let vocab = Vocab::default();
    let device = device().autodiff();
    let dir = tempfile::tempdir().expect("temp dir");
    let (run, export) = (dir.path().join("run"), dir.path().join("export"));
    AnchorTrainer::new(small_config(vocab), vocab, TrainConfig::new(1), &device).save(&run, vocab).expect("save");
    let inner = device.clone().inner();
    ql_models::export_model(&run, &export, ModelKind::Anchors, true, &inner).expect("export");
    assert!(!export.join("optimizer.bpk").exists(), "an export holds no optimiser state");
    let full = std::fs::metadata(run.join("model.bpk")).unwrap().len();
    let half = std::fs::metadata(export.join("model.bpk")).unwrap().len();
    assert!(half * 10 < full * 6, "half-precision weights: {half} bytes against {full}");
    let (a, ..) = load_anchor_model(&run, &inner).expect("load run");
    let (b, _, b_vocab, meta) = load_anchor_model(&export, &inner).expect("load export");
    assert_eq!((b_vocab, meta.step), (vocab, 0));
    let points = random_points(32, 1);
    let ids = random_tokens(30, vocab, 2);
    let logits = |m: &ql_models::AnchorModel| to_vec(m.forward(points_tensor(&points, &inner), None, tokens_tensor(&ids, &inner)));
    let (la, lb) = (logits(&a), logits(&b));
    let diff = max_abs_diff(&la, &lb);
    assert!(diff > 0.0 && diff < 0.05, "f16 weights moved the logits by {diff}");

    // Fine-tuning from the export (`train anchors --init-from MODEL/anchors`): its weights, a
    // fresh optimiser. The first step's loss is the export's own loss on the batch, training
    // lowers it, and the folder is only read.
    let examples: Vec<AnchorExample> = four_meshes().iter().map(|(n, m)| AnchorExample::from_mesh(n, m, vocab, 64, 1, 128).expect("example")).collect();
    let batch = TokenBatch::new(&[&examples[0], &examples[1]], vocab);
    let expected = f64::from(anchor_loss(&b, &batch, &inner).into_scalar::<f32>());
    let weights = std::fs::read(export.join("model.bpk")).unwrap();
    let config = TrainConfig::new(3).with_lr(LrSchedule::new().with_lr(1e-3).with_warmup(0));
    let (mut tuned, tuned_vocab) = AnchorTrainer::fine_tune(&export, config, &device).expect("fine-tune from the export");
    assert_eq!((tuned.step, tuned_vocab), (0, vocab));
    let losses: Vec<f64> = (0..3).map(|_| tuned.step(&batch).loss).collect();
    assert!((losses[0] - expected).abs() < 1e-4 * expected, "first fine-tuning loss {} against the export's {expected}", losses[0]);
    assert!(losses[2] < losses[0], "three steps on one batch did not lower its loss: {losses:?}");
    assert_eq!(std::fs::read(export.join("model.bpk")).unwrap(), weights, "the exported folder is only read");
}

#[test]
fn fused_attention_matches_the_composed_reference() {
    use ql_models::fused::{has_fused_ops, sdpa, sdpa_reference};
    let device = device().autodiff();
    assert!(has_fused_ops(&device) && has_fused_ops(&device.clone().inner()));
    let mut rng = ql_mesh::Rng::seed_from_u64(23);
    let mut random = |shape: [usize; 4]| {
        let n = shape.iter().product();
        let data: Vec<f32> = (0..n).map(|_| (rng.next_f64() * 4.0 - 2.0) as f32).collect();
        TensorData::new(data, shape)
    };
    // Causal self-attention (in one block of queries, and in three, the last one short) and
    // cross-attention with more keys than queries, all with enough query rows for the host
    // path (`HOST_MIN_ROWS`), and one query (burn's path).
    assert!(2 * 3 * 22 >= ql_models::fused::HOST_MIN_ROWS);
    for (tq, tk, causal) in [(24, 24, true), (300, 300, true), (22, 31, false), (1, 5, false)] {
        let (q, k, v) = (random([2, 3, tq, 8]), random([2, 3, tk, 8]), random([2, 3, tk, 8]));
        let w = random([2, 3, tq, 8]);
        let run = |f: &dyn Fn(Tensor<4>, Tensor<4>, Tensor<4>) -> Tensor<4>| {
            let input = |d: &TensorData| Tensor::<4>::from_data(d.clone(), &device).require_grad();
            let (q, k, v) = (input(&q), input(&k), input(&v));
            let out = f(q.clone(), k.clone(), v.clone());
            let grads = (out.clone() * Tensor::from_data(w.clone(), &device)).sum().backward();
            let grad = |t: &Tensor<4>| to_vec(t.grad(&grads).expect("an input requires its gradient"));
            (to_vec(out.detach()), [grad(&q), grad(&k), grad(&v)])
        };
        let (out, grads) = run(&|q, k, v| sdpa(q, k, v, causal));
        let (out_ref, grads_ref) = run(&|q, k, v| sdpa_reference(q, k, v, causal));
        assert!(max_abs_diff(&out, &out_ref) < 1e-6, "{tq}x{tk}: values differ by {}", max_abs_diff(&out, &out_ref));
        for (name, (g, g_ref)) in ["q", "k", "v"].iter().zip(grads.iter().zip(&grads_ref)) {
            let diff = max_abs_diff(g, g_ref);
            assert!(diff < 1e-5, "{tq}x{tk}, causal {causal}: d{name} differs by {diff}");
            assert!(g.iter().any(|x| x.abs() > 1e-3), "d{name}: a gradient this small tests nothing");
        }
        // Untracked inputs on an autodiff device and on the plain device give the same value.
        for d in [device.clone(), device.clone().inner()] {
            let t = |x: &TensorData| Tensor::<4>::from_data(x.clone(), &d);
            assert!(max_abs_diff(&to_vec(sdpa(t(&q), t(&k), t(&v), causal)), &out_ref) < 1e-6);
        }
        if causal {
            // Query 0 sees key 0 only: its output is v's first row, whatever the other keys hold.
            let first = &out[..8];
            let v0 = v.clone().try_into_vec::<f32>().expect("f32 data")[..8].to_vec();
            assert!(max_abs_diff(first, &v0) < 1e-6, "the causal mask leaks later keys into query 0");
        }
        // One thread or three: bit for bit the same value and gradients.
        let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
        let fused = |q, k, v| sdpa(q, k, v, causal);
        let (one, three) = (pool(1).install(|| run(&fused)), pool(3).install(|| run(&fused)));
        assert!(one == three && one == (out.clone(), grads.clone()), "{tq}x{tk}: attention depends on the thread count");
    }
}

#[test]
fn host_adamw_matches_burns_adamw_step_by_step() {
    use burn::optim::Optimizer;
    use ql_models::optim::HostAdamW;
    let device = device();
    let mut rng = ql_mesh::Rng::seed_from_u64(31);
    let mut random = |n: usize, scale: f64| (0..n).map(|_| ((rng.next_f64() * 2.0 - 1.0) * scale) as f32).collect::<Vec<f32>>();
    // 40,000 values: several tasks of the host pass.
    let shape = [200, 200];
    let optim = HostAdamW::new(0.9, 0.95, 1e-2);
    let weights = TensorData::new(random(40_000, 1.0), shape);
    let grads: Vec<TensorData> = (0..5).map(|_| TensorData::new(random(40_000, 0.1), shape)).collect();
    let run = |host: bool| {
        let mut w = Tensor::<2>::from_data(weights.clone(), &device);
        let mut state = None;
        for (step, g) in grads.iter().enumerate() {
            let g = Tensor::<2>::from_data(g.clone(), &device);
            let lr = 1e-2 * (step + 1) as f64;
            (w, state) = if host { optim.step(lr, w, g, state) } else { optim.reference().step(lr, w, g, state) };
        }
        let state = state.expect("AdamW keeps its moments");
        (to_vec(w), to_vec(state.momentum.moment_1), to_vec(state.momentum.moment_2), state.momentum.time)
    };
    let (w, m1, m2, time) = run(true);
    let (w_ref, m1_ref, m2_ref, time_ref) = run(false);
    assert_eq!(time, time_ref);
    for (name, a, b) in [("weights", &w, &w_ref), ("first moment", &m1, &m1_ref), ("second moment", &m2, &m2_ref)] {
        assert!(max_abs_diff(a, b) < 1e-6, "{name}: the host update differs from burn's by {}", max_abs_diff(a, b));
    }
    assert!(max_abs_diff(&w, &weights.clone().try_into_vec::<f32>().expect("f32 data")) > 1e-3, "five steps that move nothing test nothing");
}

#[test]
fn fused_loss_matches_log_softmax() {
    use ql_models::fused::{target_nll, target_nll_reference};
    let device = device().autodiff();
    // 40 rows: several tasks of the host kernel.
    let (b, t, v) = (2, 20, 11);
    let mut rng = ql_mesh::Rng::seed_from_u64(29);
    // Spread logits, one row far apart (where a softmax underflows), and a row of ties.
    let mut logits: Vec<f32> = (0..b * t * v).map(|_| (rng.next_f64() * 10.0 - 5.0) as f32).collect();
    logits[v..2 * v].iter_mut().enumerate().for_each(|(i, x)| *x = if i == 3 { 60.0 } else { -60.0 });
    logits[2 * v..3 * v].iter_mut().for_each(|x| *x = 1.5);
    let targets: Vec<i64> = (0..b * t).map(|i| if i == 1 { 4 } else { rng.below(v as u64) as i64 }).collect();
    let weights: Vec<f32> = (0..b * t).map(|_| rng.next_f64() as f32).collect();
    let run = |f: &dyn Fn(Tensor<3>, Tensor<3, Int>) -> Tensor<3>| {
        let x = Tensor::<3>::from_data(TensorData::new(logits.clone(), [b, t, v]), &device).require_grad();
        let y = Tensor::<3, Int>::from_data(TensorData::new(targets.clone(), [b, t, 1]), &device);
        let nll = f(x.clone(), y);
        let w = Tensor::<3>::from_data(TensorData::new(weights.clone(), [b, t, 1]), &device);
        let grads = (nll.clone() * w).sum().backward();
        (to_vec(nll.detach()), to_vec(x.grad(&grads).expect("the logits require their gradient")))
    };
    let (nll, g) = run(&|x, y| target_nll(x, y));
    let (nll_ref, g_ref) = run(&|x, y| target_nll_reference(x, y));
    assert!(max_abs_diff(&nll, &nll_ref) < 1e-5, "losses differ by {}", max_abs_diff(&nll, &nll_ref));
    assert!(max_abs_diff(&g, &g_ref) < 1e-6, "gradients differ by {}", max_abs_diff(&g, &g_ref));
    // The far-apart row: target 4 against a winner 120 nats ahead, a loss no softmax keeps.
    assert!((nll[1] - 120.0).abs() < 1e-3, "the underflowing row's loss is {}", nll[1]);
    assert!((nll[2] - (v as f32).ln()).abs() < 1e-5, "a row of ties costs ln(vocab), not {}", nll[2]);
    // Without autodiff, the same value.
    let plain = device.clone().inner();
    let x = Tensor::<3>::from_data(TensorData::new(logits.clone(), [b, t, v]), &plain);
    let y = Tensor::<3, Int>::from_data(TensorData::new(targets.clone(), [b, t, 1]), &plain);
    assert!(max_abs_diff(&to_vec(target_nll(x, y)), &nll_ref) < 1e-5);
}

#[test]
fn fused_norm_and_gelu_match_burn_and_do_not_depend_on_the_thread_count() {
    use burn::module::Param;
    use ql_models::fused::{gelu, layer_norm, layer_norm_reference};
    let device = device().autodiff();
    // 200 rows of 40,000 values: several tasks of the row-wise and of the element-wise kernels.
    let (b, t, d) = (2, 100, 200);
    let n = b * t * d;
    let mut rng = ql_mesh::Rng::seed_from_u64(31);
    let mut random = |n: usize, scale: f64, offset: f64| -> Vec<f32> { (0..n).map(|_| ((rng.next_f64() * 2.0 - 1.0) * scale + offset) as f32).collect() };
    let (x, weights) = (random(n, 3.0, 0.5), random(n, 1.0, 0.0));
    let (gamma, beta) = (random(d, 0.5, 1.0), random(d, 0.5, 0.0));
    let mut norm = ql_models::layers::norm(d, &device);
    norm.gamma = Param::from_tensor(Tensor::from_data(TensorData::new(gamma, [d]), &device));
    norm.beta = Some(Param::from_tensor(Tensor::from_data(TensorData::new(beta, [d]), &device)));
    // The value, the input's gradient and the norm's parameter gradients of Σ w ⊙ f(x).
    let run = |f: &dyn Fn(Tensor<3>) -> Tensor<3>| {
        let input = Tensor::<3>::from_data(TensorData::new(x.clone(), [b, t, d]), &device).require_grad();
        let out = f(input.clone());
        let grads = (out.clone() * Tensor::from_data(TensorData::new(weights.clone(), [b, t, d]), &device)).sum().backward();
        let param = |p: &Param<Tensor<1>>| p.val().grad(&grads).map(to_vec).unwrap_or_default();
        let beta = norm.beta.as_ref().expect("a shift");
        (to_vec(out.detach()), to_vec(input.grad(&grads).expect("the input requires its gradient")), param(&norm.gamma), param(beta))
    };
    let norm_fused = |x| layer_norm(&norm, x);
    let (y, dx, dg, db) = run(&norm_fused);
    let (y_ref, dx_ref, dg_ref, db_ref) = run(&|x| layer_norm_reference(&norm, x));
    for (name, a, r, tol) in [("value", &y, &y_ref, 1e-5), ("dx", &dx, &dx_ref, 1e-5), ("dgamma", &dg, &dg_ref, 1e-4), ("dbeta", &db, &db_ref, 1e-4)] {
        assert_eq!(a.len(), r.len(), "layer norm {name}: lengths");
        let diff = max_abs_diff(a, r);
        assert!(diff < tol, "layer norm {name} differs from burn's by {diff}");
        assert!(a.iter().any(|v| v.abs() > 1e-2), "layer norm {name}: values this small test nothing");
    }
    let (g, dgx, ..) = run(&|x| gelu(x));
    let (g_ref, dgx_ref, ..) = run(&|x| burn::tensor::activation::gelu(x));
    assert!(max_abs_diff(&g, &g_ref) < 1e-5, "gelu differs from burn's by {}", max_abs_diff(&g, &g_ref));
    assert!(max_abs_diff(&dgx, &dgx_ref) < 1e-5, "gelu's gradient differs from burn's by {}", max_abs_diff(&dgx, &dgx_ref));

    // Untracked, on the autodiff and the plain device: the same values.
    for (norm, dev) in [(norm.clone(), device.clone()), (norm.valid(), device.clone().inner())] {
        let input = Tensor::<3>::from_data(TensorData::new(x.clone(), [b, t, d]), &dev);
        assert_eq!(to_vec(layer_norm(&norm, input.clone())), y, "untracked layer norm");
        assert_eq!(to_vec(gelu(input)), g, "untracked gelu");
    }

    // One thread or three: bit for bit the same values and gradients.
    let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
    let (one, three) = (pool(1).install(|| run(&norm_fused)), pool(3).install(|| run(&norm_fused)));
    assert!(one == three && one == (y.clone(), dx.clone(), dg.clone(), db.clone()), "layer norm depends on the thread count");
    let gelu_fused = |x| gelu(x);
    assert!(pool(1).install(|| run(&gelu_fused)).1 == pool(3).install(|| run(&gelu_fused)).1, "gelu's gradient depends on the thread count");
}

#[test]
fn fused_linear_matches_burn_and_does_not_depend_on_the_thread_count() {
    use burn::module::Param;
    use burn::nn::LinearConfig;
    use ql_models::fused::{linear, linear_reference};
    let device = device().autodiff();
    // 150 rows (tasks of 64, the last one short), 70 inputs, 45 outputs.
    let (b, t, d_in, d_out) = (3, 50, 70, 45);
    let mut rng = ql_mesh::Rng::seed_from_u64(43);
    let mut random = |n: usize| -> Vec<f32> { (0..n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect() };
    let (x, weights) = (random(b * t * d_in), random(b * t * d_out));
    let mut layer = LinearConfig::new(d_in, d_out).init(&device);
    layer.bias = Some(Param::from_tensor(Tensor::from_data(TensorData::new(random(d_out), [d_out]), &device)));
    // The value and the gradients of x, W and b of Σ w ⊙ f(x).
    let run = |f: &dyn Fn(Tensor<3>) -> Tensor<3>| {
        let input = Tensor::<3>::from_data(TensorData::new(x.clone(), [b, t, d_in]), &device).require_grad();
        let out = f(input.clone());
        let grads = (out.clone() * Tensor::from_data(TensorData::new(weights.clone(), [b, t, d_out]), &device)).sum().backward();
        let bias = layer.bias.as_ref().expect("a bias");
        let (dw, db) = (layer.weight.val().grad(&grads).map(to_vec), bias.val().grad(&grads).map(to_vec));
        let dx = to_vec(input.grad(&grads).expect("the input requires its gradient"));
        (to_vec(out.detach()), dx, dw.expect("the weight's gradient"), db.expect("the bias's gradient"))
    };
    let fused = |x| linear(&layer, x);
    let (y, dx, dw, db) = run(&fused);
    let (y_ref, dx_ref, dw_ref, db_ref) = run(&|x| linear_reference(&layer, x));
    for (name, a, r) in [("value", &y, &y_ref), ("dx", &dx, &dx_ref), ("dW", &dw, &dw_ref), ("db", &db, &db_ref)] {
        assert_eq!(a.len(), r.len(), "linear {name}: lengths");
        let diff = max_abs_diff(a, r);
        assert!(diff < 1e-4, "linear {name} differs from burn's by {diff}");
        assert!(a.iter().any(|v| v.abs() > 1e-1), "linear {name}: values this small test nothing");
    }
    // Untracked, on the autodiff and the plain device: the same values.
    for (layer, dev) in [(layer.clone(), device.clone()), (layer.valid(), device.clone().inner())] {
        assert_eq!(to_vec(linear(&layer, Tensor::<3>::from_data(TensorData::new(x.clone(), [b, t, d_in]), &dev))), y, "untracked linear");
    }
    // One thread or three: bit for bit the same values and gradients.
    let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
    let (one, three) = (pool(1).install(|| run(&fused)), pool(3).install(|| run(&fused)));
    assert!(one == three && one == (y, dx, dw, db), "the linear layer depends on the thread count");
}

#[test]
fn fused_rotation_matches_the_composed_reference() {
    use ql_models::fused::{rotate, rotate_reference};
    use ql_models::layers::Rope;
    let device = device().autodiff();
    // 240 rows: several tasks of the row-wise kernel.
    let (b, h, t, dh) = (2, 3, 40, 16);
    let n = b * h * t * dh;
    let mut rng = ql_mesh::Rng::seed_from_u64(37);
    let mut random = |n: usize| -> Vec<f32> { (0..n).map(|_| (rng.next_f64() * 4.0 - 2.0) as f32).collect() };
    let (x, weights) = (random(n), random(n));
    let (cos, sin) = Rope::tables(1e6, dh, 0..t);
    let table = |v: Vec<f32>| Tensor::<4>::from_data(TensorData::new(v, [1, 1, t, dh]), &device);
    let (cos, sin) = (table(cos), table(sin));
    let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
        let input = Tensor::<4>::from_data(TensorData::new(x.clone(), [b, h, t, dh]), &device).require_grad();
        let out = f(input.clone());
        let grads = (out.clone() * Tensor::from_data(TensorData::new(weights.clone(), [b, h, t, dh]), &device)).sum().backward();
        (to_vec(out.detach()), to_vec(input.grad(&grads).expect("the input requires its gradient")))
    };
    let fused = |x| rotate(x, &cos, &sin);
    let (y, dx) = run(&fused);
    let (y_ref, dx_ref) = run(&|x| rotate_reference(x, &cos, &sin));
    assert!(y == y_ref, "the rotation differs from the composed one by {}", max_abs_diff(&y, &y_ref));
    assert!(max_abs_diff(&dx, &dx_ref) < 1e-6, "its gradient differs by {}", max_abs_diff(&dx, &dx_ref));
    assert!(max_abs_diff(&dx, &weights) > 1e-2, "a gradient equal to the weights tests no rotation");
    // A strided input, as attention's heads are (a swapped view of `[batch, tokens, heads, d]`).
    let strided = Tensor::<4>::from_data(TensorData::new(x.clone(), [b, t, h, dh]), &device).swap_dims(1, 2);
    assert!(to_vec(rotate(strided.clone(), &cos, &sin)) == to_vec(rotate_reference(strided, &cos, &sin)), "a strided input");
    // One thread or three: bit for bit the same.
    let pool = |threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
    assert!(pool(1).install(|| run(&fused)) == pool(3).install(|| run(&fused)), "the rotation depends on the thread count");
}

#[test]
fn softmax_last_matches_burns_softmax_in_value_and_gradient() {
    use burn::tensor::activation::softmax;
    use ql_models::layers::softmax_last;
    let shape = [2, 3, 5, 7];
    let n: usize = shape.iter().product();
    let mut rng = ql_mesh::Rng::seed_from_u64(17);
    // Scores as attention makes them, some masked (the finite mask value), one row fully.
    let mut scores: Vec<f32> = (0..n).map(|_| (rng.next_f64() * 8.0 - 4.0) as f32).collect();
    for (i, s) in scores.iter_mut().enumerate() {
        if i % 7 > 4 || i / 7 == 3 {
            *s = -1.0e9;
        }
    }
    let weights: Vec<f32> = (0..n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect();
    let device = device().autodiff();
    let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
        let x = Tensor::<4>::from_data(TensorData::new(scores.clone(), shape), &device).require_grad();
        let w = Tensor::<4>::from_data(TensorData::new(weights.clone(), shape), &device);
        let y = f(x.clone());
        let grads = (y.clone() * w).sum().backward();
        (to_vec(y.detach()), to_vec(x.grad(&grads).expect("x requires its gradient")))
    };
    let (y, g) = run(&|x| softmax_last(x));
    let (y_ref, g_ref) = run(&|x| softmax(x, 3));
    assert!(max_abs_diff(&y, &y_ref) < 1e-6, "values differ by {}", max_abs_diff(&y, &y_ref));
    assert!(max_abs_diff(&g, &g_ref) < 1e-6, "gradients differ by {}", max_abs_diff(&g, &g_ref));
    assert!(g.iter().any(|v| v.abs() > 1e-3), "a gradient this small tests nothing");
    // Without autodiff it is burn's softmax itself.
    let plain = Tensor::<4>::from_data(TensorData::new(scores.clone(), shape), &device.clone().inner());
    assert_eq!(to_vec(softmax_last(plain.clone())), to_vec(softmax(plain, 3)));
}

#[test]
fn presets_are_ordered_by_size_and_nano_ships_in_a_few_megabytes() {
    // Half-precision files hold two bytes a parameter; the nano preset is the shipped model's.
    let device = device();
    let vocab = Vocab::default();
    let sizes: Vec<(usize, usize)> = [ql_models::Preset::Nano, ql_models::Preset::Tiny]
        .into_iter()
        .map(|p| (p.anchors(vocab.size() as usize).init(&device).num_params(), p.links().init(&device).num_params()))
        .collect();
    let (nano, tiny) = (sizes[0], sizes[1]);
    assert!(nano.0 < tiny.0 && nano.1 < tiny.1, "nano {nano:?} must be smaller than tiny {tiny:?}");
    let nano_bytes = 2 * (nano.0 + nano.1);
    assert!(nano_bytes < 8_000_000, "the nano preset's half-precision weights take {nano_bytes} bytes");
    // The tiny preset as documented (12.85 M and 6.69 M parameters).
    assert_eq!((tiny.0 / 10_000, tiny.1 / 10_000), (1285, 669), "tiny preset: {tiny:?}");
    eprintln!("nano: {nano:?} parameters, {nano_bytes} bytes in half precision");
}
