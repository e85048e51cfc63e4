//! `train`: trains Stage I (anchors) or Stage II (links) on a dataset folder written by
//! `cargo xtask data …`. Run by `cargo xtask train`, which also plots the loss curve.
//!
//! ```text
//! train export --anchors RUN_A|MODEL/anchors --links RUN_L|MODEL/links --out MODEL2 [--full]
//! train score --run RUN --data DIR [--split train|test] [--greedy | --mismatched] [--masked] [--limit N]
//! train anchors|links --data DIR [--repeat K] [--hold-out N] [--data DIR2 …] --out RUN
//!       [--preset nano|tiny|paper] [--backend flex|ndarray|wgpu]
//!       [--epochs E | --steps N] [--batch B] [--lr X] [--warmup N] [--seed S]
//!       [--checkpoint-every K] [--topology] [--layout L] [--shared-vocab]
//!       [--bucket W] [--views K] [--init-from RUN0|MODEL/anchors] [--stop-below X] [--no-checkpoint]
//!       [--kind-init-std X]
//! ```
//!
//! `--data` may be given more than once: the run trains on the training splits of all of
//! them together. `--repeat K` after a `--data` takes each of that dataset's meshes `K` times
//! an epoch (default 1; a small dataset mixed into a large one), and `--hold-out N` leaves out
//! its first `N` training rows, a validation slice that `cargo xtask eval --split train
//! --limit N` reads.
//!
//! `--kind-init-std X` (Stage II) starts the link model's kind embedding from a normal of
//! standard deviation `X` instead of `ql_models::link::KIND_INIT_STD` (0.02); `1` is burn's
//! default, from which the shipped `models/nano` Stage II was trained.
//!
//! `--views K` (Stage I) draws `K` point clouds of each training mesh (seeded; default 1) and
//! feeds epoch `e` the cloud `e mod K`, so that the encoder cannot learn one fixed sample of a
//! shape in place of its surface.
//!
//! `--bucket W` (Stage I) batches sequences of similar length: the shuffled epoch is cut into
//! windows of `W` batches, each sorted by length, and the batches are shuffled again
//! (`ql_models::train::epoch_batches`), which saves the padding of datasets whose lengths vary.
//! `--init-from RUN0` starts this run from the last checkpoint of run `RUN0` (its weights and
//! optimiser state; the model configuration must be the one this command resolves) with this
//! command's own steps and learning-rate schedule, counted from 0: training on, or fine-tuning,
//! without touching `RUN0`, which `run.json` names with its step and data. `RUN0` may also be
//! an exported model's Stage I folder (`models/nano/anchors`): its weights, with a fresh
//! optimiser state (`"optimizer": "fresh"` in `run.json`).
//!
//! `--layout single|dual|dual-separate|single-separate` and `--shared-vocab` pick the anchor
//! vocabulary (the paper's tokenisation ablation; default: axis-aware `single-separate`).
//! `--stop-below X` ends Stage I training after the first epoch whose mean loss is at most
//! `X` and reports that epoch as `epochs_to_target` (with `--no-checkpoint`, nothing but
//! `run.json` and `loss.csv` is written: the ablation's runs).
//!
//! The learning rate warms up linearly over `--warmup` steps (default 100) to `--lr` (default
//! 1e-3 for the nano and tiny presets, as the overfitting tests use, 1e-4 for the paper's) and then
//! follows one cosine over the rest of the run down to a tenth.
//!
//! The run folder holds `run.json` (the command, the resolved model and training configuration,
//! the seed, the dataset's manifest hash, the examples used and, for Stage I, the tokens of an
//! epoch with and without the batches' padding), `skipped.tsv` (training meshes
//! left out, with why: too long for the preset's context, or no negatives for the link loss),
//! `loss.csv` (every step: loss, learning rate, items, seconds) and `checkpoint/` (weights,
//! optimiser state, step and log; see `ql_models::checkpoint`). A run folder that already has a
//! checkpoint is resumed from it, after checking that the dataset and configuration are the
//! same.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use ql_models::checkpoint::{ModelKind, StepRecord, read_meta};
use ql_models::data::{AnchorExample, LinkExample};
use ql_models::{AnchorTrainer, Backend, LinkTrainer, LrSchedule, Preset, Progress, TrainConfig, TripletSchedule};
use ql_token::Vocab;
use serde_json::{Value, json};

/// `T_max` of the paper's topology conditioning.
const T_MAX: f32 = 500.0;

/// One `--data` dataset with its `--repeat` and `--hold-out`.
struct Source {
    dir: PathBuf,
    repeat: usize,
    hold_out: usize,
}

struct Args {
    kind: ModelKind,
    data: Vec<Source>,
    out: PathBuf,
    preset: Preset,
    backend: Backend,
    epochs: usize,
    steps: Option<usize>,
    batch: usize,
    seed: u64,
    checkpoint_every: usize,
    topology: bool,
    lr: Option<f64>,
    warmup: usize,
    vocab: Vocab,
    stop_below: Option<f64>,
    no_checkpoint: bool,
    bucket: Option<usize>,
    init_from: Option<PathBuf>,
    views: usize,
    kind_init_std: Option<f64>,
}

/// Every form of this command and its options (`cargo xtask train --help` prints the same text).
const USAGE: &str = include_str!("train-usage.txt");

fn parse() -> Result<Args> {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    let (kind, rest) = raw.split_first().context(USAGE)?;
    let kind = match kind.as_str() {
        "anchors" => ModelKind::Anchors,
        "links" => ModelKind::Links,
        other => bail!("unknown stage `{other}`: anchors or links\n{USAGE}"),
    };
    let mut a = Args {
        kind,
        data: Vec::new(),
        out: PathBuf::new(),
        preset: Preset::Tiny,
        backend: Backend::Flex,
        epochs: 20,
        steps: None,
        batch: 4,
        seed: 42,
        checkpoint_every: 200,
        topology: false,
        lr: None,
        warmup: 100,
        vocab: Vocab::default(),
        stop_below: None,
        no_checkpoint: false,
        bucket: None,
        init_from: None,
        views: 1,
        kind_init_std: None,
    };
    let mut it = rest.iter();
    while let Some(flag) = it.next() {
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--data" => a.data.push(Source { dir: PathBuf::from(value()?), repeat: 1, hold_out: 0 }),
            "--repeat" | "--hold-out" => {
                let n: usize = value()?.parse().with_context(|| format!("{flag} needs a count"))?;
                let source = a.data.last_mut().with_context(|| format!("{flag} applies to the --data before it; give --data first"))?;
                if flag == "--repeat" {
                    ensure!(n >= 1, "--repeat must be at least 1");
                    source.repeat = n;
                } else {
                    source.hold_out = n;
                }
            }
            "--out" => a.out = PathBuf::from(value()?),
            "--preset" => a.preset = value()?.parse()?,
            "--backend" => a.backend = Backend::from_name(value()?)?,
            "--epochs" => a.epochs = value()?.parse().context("--epochs")?,
            "--steps" => a.steps = Some(value()?.parse().context("--steps")?),
            "--batch" => a.batch = value()?.parse().context("--batch")?,
            "--seed" => a.seed = value()?.parse().context("--seed")?,
            "--checkpoint-every" => a.checkpoint_every = value()?.parse().context("--checkpoint-every")?,
            "--topology" => a.topology = true,
            "--lr" => a.lr = Some(value()?.parse().context("--lr")?),
            "--warmup" => a.warmup = value()?.parse().context("--warmup")?,
            "--layout" => {
                let name = value()?;
                a.vocab.layout = ql_token::Layout::from_name(name).with_context(|| format!("unknown layout `{name}`: single, dual, dual-separate or single-separate"))?;
            }
            "--shared-vocab" => a.vocab.axis_aware = false,
            "--stop-below" => a.stop_below = Some(value()?.parse().context("--stop-below")?),
            "--no-checkpoint" => a.no_checkpoint = true,
            "--bucket" => a.bucket = Some(value()?.parse().context("--bucket")?),
            "--init-from" => a.init_from = Some(PathBuf::from(value()?)),
            "--views" => a.views = value()?.parse().context("--views")?,
            "--kind-init-std" => a.kind_init_std = Some(value()?.parse().context("--kind-init-std")?),
            other => bail!("unknown option `{other}`\n{USAGE}"),
        }
    }
    ensure!(!a.data.is_empty() && !a.out.as_os_str().is_empty(), "--data DIR and --out RUN are required");
    ensure!(a.batch >= 1, "--batch must be at least 1");
    ensure!(a.views >= 1, "--views must be at least 1");
    ensure!(a.views == 1 || a.kind == ModelKind::Anchors, "--views applies to Stage I (anchors) only");
    if let Some(std) = a.kind_init_std {
        ensure!(a.kind == ModelKind::Links, "--kind-init-std applies to Stage II (links) only");
        ensure!(std.is_finite() && std > 0.0, "--kind-init-std must be a finite number above 0, not {std}");
    }
    Ok(a)
}

/// One training row of `manifest.tsv`.
struct Row {
    id: String,
    file: PathBuf,
    topology: Option<f32>,
}

/// The manifest's training rows and its FNV-1a 64 hash (as `dataset.json` records it).
fn read_manifest(data: &Path) -> Result<(Vec<Row>, String)> {
    read_split(data, "train")
}

/// The rows of one split of `manifest.tsv` and the manifest's FNV-1a 64 hash.
fn read_split(data: &Path, wanted: &str) -> Result<(Vec<Row>, String)> {
    let path = data.join("manifest.tsv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {} (make one with `cargo xtask data …`)", path.display()))?;
    let hash = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().with_context(|| format!("{}: empty", path.display()))?;
    let columns: Vec<&str> = header.split('\t').collect();
    let col = |name: &str| columns.iter().position(|c| *c == name).with_context(|| format!("{}: no `{name}` column", path.display()));
    let (id, split, file, params) = (col("id")?, col("split")?, col("file")?, col("params")?);
    let mut rows = Vec::new();
    for (i, line) in lines {
        let f: Vec<&str> = line.split('\t').collect();
        ensure!(f.len() == columns.len(), "{}:{}: {} fields, the header has {}", path.display(), i + 1, f.len(), columns.len());
        if f[split] != wanted {
            continue;
        }
        // Goldberg rows carry `T=…` in their parameters.
        let topology = f[params].split_whitespace().find_map(|p| p.strip_prefix("T=")).map(|t| t.parse::<f32>().map(|t| t / T_MAX));
        let topology = topology.transpose().with_context(|| format!("{}:{}: a `T=` that is not a number", path.display(), i + 1))?;
        rows.push(Row { id: f[id].to_string(), file: data.join(f[file]), topology });
    }
    ensure!(!rows.is_empty(), "{}: no `{wanted}` rows", path.display());
    Ok((rows, format!("{hash:016x}")))
}

/// The seed of the point cloud of the `i`-th mesh of a split, for a run of seed `seed` (training
/// and `score` draw the same clouds).
fn example_seed(seed: u64, i: usize) -> u64 {
    seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// The checkpoint a folder names: a run folder's `checkpoint/`, or the folder itself where it
/// is one (an exported model's stage folder, such as `models/nano/anchors`); `true` where it
/// holds weights only, no optimiser state.
fn checkpoint_of(folder: &Path) -> Result<(PathBuf, bool)> {
    let dir = if folder.join("checkpoint/checkpoint.json").exists() { folder.join("checkpoint") } else { folder.to_path_buf() };
    ensure!(
        dir.join("checkpoint.json").exists(),
        "{}: neither a run folder (with `checkpoint/`) nor an exported model's stage folder (such as `models/nano/anchors`)",
        folder.display()
    );
    let weights_only = !dir.join("optimizer.bpk").exists();
    Ok((dir, weights_only))
}

/// What `run.json` records of the run `--init-from` names, after checking that its last
/// checkpoint is of this stage, this model configuration and (Stage I) this tokenizer.
fn parent_run(parent: &Path, kind: ModelKind, model_json: &Value, vocab: Vocab) -> Result<Value> {
    let (checkpoint, weights_only) = checkpoint_of(parent)?;
    ensure!(!weights_only || kind == ModelKind::Anchors, "--init-from {}: a Stage II run starts from a run folder's checkpoint only", parent.display());
    let meta = read_meta(&checkpoint, kind).with_context(|| format!("--init-from {}: no checkpoint of this stage to start from", parent.display()))?;
    let config_path = checkpoint.join("config.json");
    let config: Value = serde_json::from_str(&std::fs::read_to_string(&config_path).with_context(|| format!("reading {}", config_path.display()))?)
        .with_context(|| format!("parsing {}", config_path.display()))?;
    ensure!(
        without_nulls(&config) == without_nulls(model_json),
        "--init-from {}: its model ({config_path:?}) is not the one this command builds ({config} there, {model_json} here); pass the same --preset and --topology",
        parent.display()
    );
    if kind == ModelKind::Anchors {
        let mode = meta.tokenizer.as_ref().and_then(ql_models::checkpoint::TokenizerMode::vocab);
        ensure!(mode == Some(vocab), "--init-from {}: it was trained with another tokenizer; pass the same --layout and --shared-vocab", parent.display());
    }
    let parent_json: Value = std::fs::read_to_string(parent.join("run.json")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or(Value::Null);
    Ok(json!({
        "run": parent.display().to_string(),
        "step": meta.step,
        "data": parent_json["data"],
        "manifest_fnv1a64": parent_json["manifest_fnv1a64"],
        // Null (left out when runs are compared) where the optimiser state carries over.
        "optimizer": weights_only.then_some("fresh"),
    }))
}

/// `value` with every `null` member of its objects left out, so that a field added as an
/// `Option` since a run was written (and `None` now) compares equal to its absence.
fn without_nulls(value: &Value) -> Value {
    match value {
        Value::Object(map) => Value::Object(map.iter().filter(|(_, v)| !v.is_null()).map(|(k, v)| (k.clone(), without_nulls(v))).collect()),
        Value::Array(items) => Value::Array(items.iter().map(without_nulls).collect()),
        other => other.clone(),
    }
}

fn write_atomically(path: &Path, contents: &str) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

fn loss_csv(log: &[StepRecord]) -> String {
    let mut s = String::from("step,loss,lr,items,seconds\n");
    for r in log {
        let _ = writeln!(s, "{},{:.6},{:.6e},{},{:.4}", r.step, r.loss, r.lr, r.items, r.seconds);
    }
    s
}

/// `train export`: the model folder `quadlink generate --model` reads (`anchors/`, `links/`),
/// from two runs' checkpoints, weights in half precision unless `--full`.
fn export(rest: &[String]) -> Result<()> {
    let (mut anchors, mut links, mut out, mut half) = (None, None, None, true);
    // The decoding settings `quadlink generate` takes from the model folder (`decoding.json`).
    let mut decoding = serde_json::Map::new();
    let mut it = rest.iter();
    while let Some(flag) = it.next() {
        let mut value = || it.next().map(PathBuf::from).with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--anchors" => anchors = Some(value()?),
            "--links" => links = Some(value()?),
            "--out" => out = Some(value()?),
            "--full" => half = false,
            "--temperature" | "--centroid-scale" | "--quad-margin" | "--open-margin" => {
                let v = value()?;
                let x: f64 = v.to_string_lossy().parse().with_context(|| format!("{flag} {}", v.display()))?;
                decoding.insert(flag[2..].replace('-', "_"), json!(x));
            }
            "--candidates" => {
                let v = value()?;
                let n: usize = v.to_string_lossy().parse().with_context(|| format!("--candidates {}", v.display()))?;
                decoding.insert("candidates".into(), json!(n));
            }
            "--surface-radius" | "--fit-radius" => {
                let v = value()?;
                let r: u16 = v.to_string_lossy().parse().with_context(|| format!("{flag} {}", v.display()))?;
                ensure!(u32::from(r) < ql_token::LEVELS, "{flag} must be below {} levels, not {r}", ql_token::LEVELS);
                decoding.insert(flag[2..].replace('-', "_"), json!(r));
            }
            "--refuse-overlaps" => {
                let v = value()?;
                let b: bool = v.to_string_lossy().parse().with_context(|| format!("--refuse-overlaps is true or false, not {}", v.display()))?;
                decoding.insert("refuse_overlaps".into(), json!(b));
            }
            "--fit-iterations" => {
                let v = value()?;
                let n: u16 = v.to_string_lossy().parse().with_context(|| format!("--fit-iterations {}", v.display()))?;
                ensure!(n >= 1, "--fit-iterations must be at least 1 (--fit-radius 0 turns the fit off)");
                decoding.insert("fit_iterations".into(), json!(n));
            }
            other => bail!("unknown option `{other}`\n{USAGE}"),
        }
    }
    // The rules `quadlink generate` applies to these settings (`Decoding::check`), so that an
    // export never writes a `decoding.json` that generate refuses.
    let get = |k: &str| decoding.get(k).and_then(Value::as_f64);
    let (temperature, candidates, scale) = (get("temperature").unwrap_or(0.5), get("candidates").unwrap_or(1.0), get("centroid_scale").unwrap_or(1.0));
    ensure!(temperature.is_finite() && temperature >= 0.0, "--temperature must be a finite number ≥ 0, not {temperature}");
    ensure!(candidates >= 1.0, "--candidates must be at least 1");
    ensure!(candidates == 1.0 || temperature > 0.0, "--candidates {candidates} needs a temperature above 0 (greedy decoding draws the same sequence every time)");
    ensure!(scale.is_finite() && scale > 0.0, "--centroid-scale must be a positive number, not {scale}");
    let margin = get("quad_margin").unwrap_or(0.0);
    ensure!(margin.is_finite() && margin >= 0.0, "--quad-margin must be a finite number ≥ 0, not {margin}");
    let open = get("open_margin").unwrap_or(0.0);
    ensure!(open.is_finite() && open >= 0.0, "--open-margin must be a finite number ≥ 0, not {open}");
    let (anchors, links, out) = (anchors.context(USAGE)?, links.context(USAGE)?, out.context(USAGE)?);
    let device = Backend::Flex.device()?;
    let stages = [(&anchors, ModelKind::Anchors, "anchors"), (&links, ModelKind::Links, "links")];
    // Each stage from a run's last checkpoint, or an exported stage again (another model's
    // Stage II beside a new Stage I; half-precision weights survive the round trip through f32
    // unchanged), checked before anything is written: `--out` may not be a folder read from.
    let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
    let mut sources = Vec::new();
    for (run, _, name) in stages {
        let src = checkpoint_of(run)?.0;
        for (_, _, other) in stages {
            let dst = out.join(other);
            ensure!(!same(&src, &dst) && !same(run, &dst), "--out {}: its `{other}/` is the folder the {name} are read from; export into another folder", out.display());
        }
        sources.push(src);
    }
    for ((run, kind, name), src) in stages.into_iter().zip(sources) {
        ql_models::export_model(&src, &out.join(name), kind, half, &device)?;
        for file in ["run.json", "loss.csv"] {
            if run.join(file).exists() {
                std::fs::copy(run.join(file), out.join(name).join(file)).with_context(|| format!("copying {}", run.join(file).display()))?;
            }
        }
        // The per-step log is `loss.csv` beside it; kept in `checkpoint.json` as well it would
        // double a long run's export (4 MB of JSON for 29,000 steps).
        let meta_path = out.join(name).join("checkpoint.json");
        if out.join(name).join("loss.csv").exists() {
            let mut meta: Value = serde_json::from_str(&std::fs::read_to_string(&meta_path)?).with_context(|| format!("reading {}", meta_path.display()))?;
            meta["log"] = json!([]);
            write_atomically(&meta_path, &serde_json::to_string(&meta)?)?;
        }
    }
    let decoding_path = out.join("decoding.json");
    if decoding.is_empty() {
        if decoding_path.exists() {
            std::fs::remove_file(&decoding_path).with_context(|| format!("removing the old {}", decoding_path.display()))?;
        }
    } else {
        write_atomically(&decoding_path, &format!("{}\n", serde_json::to_string_pretty(&decoding)?))?;
    }
    println!("{}", json!({ "model": out.display().to_string(), "half_precision": half, "decoding": decoding }));
    Ok(())
}

fn main() -> Result<()> {
    let raw: Vec<String> = std::env::args().skip(1).collect();
    if raw.iter().any(|a| a == "--help" || a == "-h") {
        println!("{USAGE}");
        return Ok(());
    }
    if raw.first().is_some_and(|a| a == "export") {
        return export(&raw[1..]);
    }
    if raw.first().is_some_and(|a| a == "score") {
        return score(&raw[1..]);
    }
    let args = parse()?;
    // Every dataset's training rows (less its held-out ones), each with its dataset's repeat
    // count and the index that seeds its point cloud: its place in the training split, after
    // the earlier datasets' splits, so a held-out slice does not move the other rows' clouds.
    let mut rows: Vec<(Row, usize, usize)> = Vec::new();
    let mut sources = Vec::new();
    let mut offset = 0;
    for source in &args.data {
        let (split, hash) = read_manifest(&source.dir)?;
        let n = split.len();
        ensure!(source.hold_out < n, "--hold-out {} leaves none of the {n} training rows of {}", source.hold_out, source.dir.display());
        rows.extend(split.into_iter().enumerate().skip(source.hold_out).map(|(i, row)| (row, source.repeat, offset + i)));
        offset += n;
        sources.push(json!({ "data": source.dir.display().to_string(), "manifest_fnv1a64": hash, "repeat": source.repeat, "hold_out": source.hold_out, "rows": n - source.hold_out }));
    }
    // One dataset taken as it is is recorded as runs before `--repeat` recorded theirs.
    let (data_json, manifest_hash) = match (&args.data[..], &sources[..]) {
        ([one], [s]) if one.repeat == 1 && one.hold_out == 0 => (json!(one.dir.display().to_string()), s["manifest_fnv1a64"].clone()),
        _ => (Value::Array(sources.clone()), Value::Array(sources.iter().map(|s| s["manifest_fnv1a64"].clone()).collect())),
    };
    let vocab = args.vocab;
    ensure!(args.stop_below.is_none() || args.kind == ModelKind::Anchors, "--stop-below is for Stage I");
    ensure!(args.bucket.is_none() || args.kind == ModelKind::Anchors, "--bucket is for Stage I (Stage II takes one mesh per step)");
    ensure!(args.stop_below.is_none() || args.init_from.is_none(), "--stop-below runs start afresh; leave out --init-from");
    let device = args.backend.device()?;
    let checkpoint = args.out.join("checkpoint");
    let resuming = checkpoint.join("checkpoint.json").exists();
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;

    let anchor_config = {
        let c = args.preset.anchors(vocab.size() as usize);
        c.with_topology(args.topology)
    };
    let link_config = args.preset.links().with_kind_init_std(args.kind_init_std);
    let schedule = TripletSchedule::new();
    let n_points = match args.kind {
        ModelKind::Anchors => anchor_config.encoder.n_points,
        ModelKind::Links => link_config.encoder.n_points,
    };

    // Examples: every training mesh that fits; the rest are listed with why.
    let mut skipped = String::from("id\treason\n");
    let mut anchors = Vec::new();
    let mut links = Vec::new();
    for (row, repeat, i) in &rows {
        let mesh = ql_mesh::read_mesh(&row.file)?;
        let seed = example_seed(args.seed, *i);
        let built = match args.kind {
            ModelKind::Anchors => AnchorExample::from_mesh_views(&row.id, &mesh, vocab, n_points, seed, anchor_config.decoder.max_tokens, args.views).map(|mut e| {
                e.topology = row.topology.filter(|_| args.topology);
                anchors.extend(std::iter::repeat_n(e, *repeat));
            }),
            ModelKind::Links => LinkExample::from_mesh(&row.id, &mesh, n_points, seed, schedule.candidates).map(|e| links.extend(std::iter::repeat_n(e, *repeat))),
        };
        if let Err(e) = built {
            writeln!(skipped, "{}\t{e}", row.id)?;
        }
    }
    let n_examples = anchors.len() + links.len();
    ensure!(n_examples > 0, "no training mesh fits the preset (see {})", args.out.join("skipped.tsv").display());
    write_atomically(&args.out.join("skipped.tsv"), &skipped)?;
    let steps = args.steps.unwrap_or_else(|| match args.kind {
        ModelKind::Anchors => args.epochs * n_examples.div_ceil(args.batch),
        ModelKind::Links => args.epochs * n_examples,
    });
    let lr = LrSchedule::new()
        .with_lr(args.lr.unwrap_or(args.preset.lr()))
        .with_warmup(args.warmup)
        .with_cycle(steps.saturating_sub(args.warmup).max(1));
    let train_config = TrainConfig::new(steps)
        .with_batch_size(args.batch)
        .with_seed(args.seed)
        .with_checkpoint_every(args.checkpoint_every)
        .with_lr(lr)
        .with_bucket(args.bucket);
    let model_json: Value = match args.kind {
        ModelKind::Anchors => serde_json::from_str(&anchor_config.to_string())?,
        ModelKind::Links => serde_json::from_str(&link_config.to_string())?,
    };
    let init_from = match &args.init_from {
        Some(parent) => Some(parent_run(parent, args.kind, &model_json, vocab)?),
        None => None,
    };
    // What batching costs: the tokens of the first epoch's batches with and without padding.
    let epoch_tokens = (args.kind == ModelKind::Anchors).then(|| {
        let lengths: Vec<usize> = anchors.iter().map(|e| e.tokens.len() - 1).collect();
        let batches = ql_models::train::epoch_batches(&lengths, args.batch, args.bucket, args.seed, 0);
        json!({ "real": lengths.iter().sum::<usize>(), "padded": ql_models::train::padded_tokens(&lengths, &batches) })
    });
    let run = json!({
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "stage": match args.kind { ModelKind::Anchors => "anchors", ModelKind::Links => "links" },
        "preset": args.preset.name(),
        "layout": vocab.layout.name(),
        "axis_aware": vocab.axis_aware,
        "backend": args.backend.name(),
        "seed": args.seed,
        "data": data_json,
        "manifest_fnv1a64": manifest_hash,
        "training_rows": rows.len(),
        "examples": n_examples,
        "tokens_or_pairs": anchors.iter().map(|e| e.tokens.len()).sum::<usize>() + links.iter().map(|e| e.pairs.len()).sum::<usize>(),
        "model": model_json,
        "train": serde_json::from_str::<Value>(&train_config.to_string())?,
        "triplet": serde_json::from_str::<Value>(&schedule.to_string())?,
        "init_from": init_from,
        // Null for the one fixed cloud per mesh, as runs written before `--views` read.
        "views": (args.views > 1).then_some(args.views),
        "epoch_tokens": epoch_tokens,
    });
    let run_path = args.out.join("run.json");
    if resuming {
        let before: Value = serde_json::from_str(&std::fs::read_to_string(&run_path).with_context(|| format!("reading {}", run_path.display()))?)?;
        for key in ["stage", "preset", "layout", "axis_aware", "seed", "manifest_fnv1a64", "examples", "model", "train", "init_from", "views"] {
            ensure!(without_nulls(&before[key]) == without_nulls(&run[key]), "{} was made with another `{key}` ({} then, {} now); use a new --out to start afresh", run_path.display(), before[key], run[key]);
        }
    } else {
        write_atomically(&run_path, &(serde_json::to_string_pretty(&run)? + "\n"))?;
    }

    let autodiff = device.clone().autodiff();
    let mut log: Vec<StepRecord> = if resuming { read_meta(&checkpoint, args.kind)?.log } else { Vec::new() };
    let done = log.len();
    let progress = Progress::new(steps, done, if args.kind == ModelKind::Anchors { "tokens" } else { "pairs" });
    eprintln!(
        "{} {} on {}: {n_examples} examples, {steps} steps{}",
        run["stage"].as_str().unwrap_or_default(),
        run["preset"].as_str().unwrap_or_default(),
        args.backend.name(),
        if resuming { format!(", resuming at step {done}") } else { String::new() }
    );
    if let (Some(real), Some(padded)) = (run["epoch_tokens"]["real"].as_u64(), run["epoch_tokens"]["padded"].as_u64()) {
        eprintln!("an epoch: {real} tokens in batches of {padded} with padding ({:.0}% padding{})", 100.0 * (1.0 - real as f64 / padded.max(1) as f64), if args.bucket.is_some() { ", length-bucketed" } else { "" });
    }
    let loss_path = args.out.join("loss.csv");
    let mut observe = |r: &StepRecord| {
        progress.observe(r);
        log.push(r.clone());
        if args.checkpoint_every > 0 && log.len() % args.checkpoint_every == 0 {
            let _ = write_atomically(&loss_path, &loss_csv(&log));
        }
    };
    let mut epochs_to_target = None;
    match args.kind {
        ModelKind::Anchors if args.stop_below.is_some() => {
            // The ablation's loop: `train`'s batching, stopping after the first epoch whose mean
            // loss reaches the target.
            ensure!(!resuming, "--stop-below runs start afresh; {} has a checkpoint", checkpoint.display());
            let target = args.stop_below.unwrap_or_default();
            let mut trainer = AnchorTrainer::new(anchor_config, vocab, train_config, &autodiff);
            let per_epoch = anchors.len().div_ceil(args.batch);
            let lengths: Vec<usize> = anchors.iter().map(|e| e.tokens.len()).collect();
            let mut taken = 0usize;
            'epochs: for epoch in 0..steps.div_ceil(per_epoch) {
                let (mut sum, mut n) = (0.0, 0usize);
                for chunk in ql_models::train::epoch_batches(&lengths, args.batch, args.bucket, args.seed, epoch) {
                    if taken >= steps {
                        break 'epochs;
                    }
                    taken += 1;
                    let chosen: Vec<&AnchorExample> = chunk.iter().map(|&i| &anchors[i]).collect();
                    let r = trainer.step(&ql_models::data::TokenBatch::at_epoch(&chosen, vocab, epoch));
                    sum += r.loss;
                    n += 1;
                    observe(&r);
                }
                if n > 0 && sum / n as f64 <= target {
                    epochs_to_target = Some(epoch + 1);
                    break;
                }
            }
            if !args.no_checkpoint {
                trainer.save(&checkpoint, vocab)?;
            }
        }
        ModelKind::Anchors => {
            let mut trainer = match &args.init_from {
                _ if resuming => AnchorTrainer::resume(&checkpoint, &autodiff)?.0,
                Some(parent) => match checkpoint_of(parent)? {
                    (dir, true) => AnchorTrainer::fine_tune(&dir, train_config, &autodiff)?.0,
                    (dir, false) => AnchorTrainer::continue_from(&dir, train_config, &autodiff)?.0,
                },
                None => AnchorTrainer::new(anchor_config, vocab, train_config, &autodiff),
            };
            trainer.train(&anchors, vocab, Some(&checkpoint), &mut observe)?;
        }
        ModelKind::Links => {
            let mut trainer = match &args.init_from {
                _ if resuming => LinkTrainer::resume(&checkpoint, &autodiff)?,
                Some(parent) => LinkTrainer::continue_from(&parent.join("checkpoint"), train_config, &autodiff)?,
                None => LinkTrainer::new(link_config, train_config, &autodiff),
            };
            trainer.train(&links, &schedule, Some(&checkpoint), &mut observe)?;
        }
    }
    progress.finish();
    write_atomically(&loss_path, &loss_csv(&log))?;
    // `None` (null) for a run of no steps.
    let last = (!log.is_empty()).then(|| log.iter().rev().take(20).map(|r| r.loss).sum::<f64>() / log.len().min(20) as f64);
    let epoch_len = match args.kind {
        ModelKind::Anchors => n_examples.div_ceil(args.batch),
        ModelKind::Links => n_examples,
    };
    println!(
        "{}",
        json!({
            "run": args.out.display().to_string(),
            "layout": vocab.layout.name(),
            "axis_aware": vocab.axis_aware,
            "steps": log.len(),
            "epochs": log.len().div_ceil(epoch_len),
            // From 0.0: an empty `sum` of floats is -0.0.
            "seconds": log.iter().fold(0.0, |t, r| t + r.seconds),
            "final_loss_mean20": last,
            "epochs_to_target": epochs_to_target,
        })
    );
    Ok(())
}

/// `train score`: the teacher-forced loss of a Stage I checkpoint on one split of a dataset,
/// per mesh, with each mesh's point cloud drawn as training draws it (so on the `train` split
/// these are the very clouds the run trained on): the mean over its targets, the sum over the
/// first three (the first vertex) and the largest, and with `--greedy` how many leading tokens
/// greedy decoding of that cloud shares with the true sequence. A validation loss, and the
/// check of whether a model that fits its sequences under teacher forcing also regenerates them.
///
/// With `--mismatched`, each sequence is scored with the point cloud of the next scored mesh of
/// the split (cyclically): the rise of the loss over the matched score is what the point
/// cloud tells the model.
///
/// With `--masked`, each target's loss is also taken over the tokens the grammar allows at its
/// position only (`masked_mean_nll`), as constrained decoding renormalises them: the loss
/// that compares models of different vocabularies (a per-axis model spends probability on the
/// other axes' ids, which decoding never draws).
fn score(rest: &[String]) -> Result<()> {
    let (mut run, mut data, mut split, mut greedy, mut limit) = (None, None, "test".to_string(), false, usize::MAX);
    let (mut mismatched, mut masked) = (false, false);
    let mut it = rest.iter();
    while let Some(flag) = it.next() {
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--run" => run = Some(PathBuf::from(value()?)),
            "--data" => data = Some(PathBuf::from(value()?)),
            "--split" => split = value()?.clone(),
            "--greedy" => greedy = true,
            "--mismatched" => mismatched = true,
            "--masked" => masked = true,
            "--limit" => limit = value()?.parse().context("--limit")?,
            other => bail!("unknown option `{other}`\n{USAGE}"),
        }
    }
    let (run, data) = (run.context(USAGE)?, data.context(USAGE)?);
    ensure!(!(greedy && mismatched), "--greedy decodes a mesh's own cloud; it does not go with --mismatched");
    let run_json: Value = serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).with_context(|| format!("reading {}", run.join("run.json").display()))?)?;
    let seed = run_json["seed"].as_u64().context("run.json has no seed")?;
    let device = Backend::Flex.device()?;
    // A run folder keeps its checkpoint in `checkpoint/`; an exported model's `anchors/` is one.
    let (checkpoint, _) = checkpoint_of(&run)?;
    let (model, config, vocab, meta) = ql_models::load_anchor_model(&checkpoint, &device)?;
    let (rows, _) = read_split(&data, &split)?;
    println!(
        "id\ttargets\tmean_nll\tfirst_point_nll\tmax_nll\tmax_at{}{}",
        if masked { "\tmasked_mean_nll" } else { "" },
        if greedy { "\tgreedy_agrees\tgreedy_tokens\ttrue_tokens" } else { "" }
    );
    let mut examples = Vec::new();
    for (i, row) in rows.iter().enumerate().take(limit) {
        let mesh = ql_mesh::read_mesh(&row.file)?;
        match AnchorExample::from_mesh(&row.id, &mesh, vocab, config.encoder.n_points, example_seed(seed, i), config.decoder.max_tokens) {
            Ok(mut e) => {
                e.topology = row.topology.filter(|_| config.topology);
                examples.push(e);
            }
            Err(err) => eprintln!("{}: skipped ({err})", row.id),
        }
    }
    if mismatched {
        let mut clouds: Vec<Vec<f32>> = examples.iter_mut().map(|e| std::mem::take(&mut e.points)).collect();
        if !clouds.is_empty() {
            clouds.rotate_left(1);
        }
        for (e, cloud) in examples.iter_mut().zip(clouds) {
            e.points = cloud;
        }
    }
    let (mut total, mut targets, mut exact, mut scored, mut masked_total) = (0.0f64, 0usize, 0usize, 0usize, 0.0f64);
    for e in &examples {
        let batch = ql_models::data::TokenBatch::new(&[e], vocab);
        let nll = ql_models::to_vec(ql_models::train::token_nll(&model, &batch, &device));
        let n = batch.n_targets();
        let sum: f64 = nll.iter().map(|&x| f64::from(x)).sum();
        let (at, max) = nll.iter().copied().enumerate().fold((0, 0.0f32), |best, (j, x)| if x > best.1 { (j, x) } else { best });
        // The first three targets: the first vertex's coordinates, from which the rest follows.
        let first: f32 = nll.iter().take(3).sum();
        let mut line = format!("{}\t{n}\t{:.5}\t{first:.4}\t{max:.4}\t{at}", e.name, sum / n.max(1) as f64);
        if masked {
            let m: f64 = ql_models::train::masked_token_nll(&model, &batch, vocab, &device).with_context(|| format!("{}: masked scoring", e.name))?.iter().sum();
            masked_total += m;
            let _ = write!(line, "\t{:.5}", m / n.max(1) as f64);
        }
        if greedy {
            let g = ql_models::generate(&model, &e.points, e.topology, vocab, &ql_models::SamplerConfig::greedy(), &device)?;
            let agree = g.tokens.iter().zip(&e.tokens).take_while(|(a, b)| a == b).count();
            exact += usize::from(g.tokens == e.tokens);
            let _ = write!(line, "\t{agree}\t{}\t{}", g.tokens.len(), e.tokens.len());
        }
        println!("{line}");
        (total, targets, scored) = (total + sum, targets + n, scored + 1);
    }
    eprintln!(
        "{}",
        json!({
            "run": run.display().to_string(),
            "step": meta.step,
            "data": data.display().to_string(),
            "split": split,
            "meshes": scored,
            "mean_nll": total / targets.max(1) as f64,
            "greedy_exact": greedy.then_some(exact),
            "mismatched": mismatched,
            "masked_mean_nll": masked.then(|| masked_total / targets.max(1) as f64),
        })
    );
    Ok(())
}

