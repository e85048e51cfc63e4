//! `cargo xtask eval --model MODEL --data DIR [--split test|train] [--out OUT] [--skip N] [--limit N]
//! [--seed S] [--temperature T] [--centroid-scale F] [--candidates N] [--surface-radius R] [--quad-margin F] [--open-margin F] [--fit-radius R] [--fit-iterations N] [--refuse-overlaps true|false] [--section KEY] [--release | --quadlink BIN] [--no-docs]`: the paper's Table 1 columns for a
//! model on a dataset's test split (or, with `--split train`, on what it was trained on).
//!
//! For every row of the split of `DIR/manifest.tsv`, `quadlink generate` makes a mesh from the test
//! mesh (sampled as the model's encoder expects; Goldberg rows with their `T` and the
//! hexagon-first policy), then `quadlink eval --pairs` measures CD, HD, IoU, QR and EFR against
//! the test mesh (both normalised by its box, 100,000 samples, IoU on 128³), and the output's
//! open edges (edges of one face only, from generate's report). The per-shape table, the means and the failures (no face assembled) go to `OUT/table1.csv`,
//! `OUT/table1.md`, and unless `--no-docs` into the `results:table1-DATASET-SPLIT` section of
//! `docs/RESULTS.md` (`--section KEY` names another, `results:KEY`, so that a second model's
//! table on the same split does not replace the first's).
//!
//! With `--ablation`, the paper's Table 2 instead: Stage III on each shape's own (ground-truth)
//! anchors, retrieving in Euclidean space or in the model's learned link embedding, with the
//! geometric check off, the centroid tolerance off, or both on (`quadlink reassemble`):
//! recon_sec, recon_rate, face accuracy, CD, HD, into `results:table2-DATASET-SPLIT`
//! (`--refuse-overlaps true` turns on Stage III's overlap rule there too).
//!
//! With `--tokenisation [--target 0.1] [--max-epochs 200]` (no `--model`), the paper's
//! tokenisation ablation at tiny scale: Stage I trained from the same seed on the dataset's
//! training split once per sequence layout × vocabulary (the `train` example with
//! `--stop-below`), reporting the first epoch whose mean loss reaches the target, into
//! `results:tokenisation-DATASET`.
//!
//! The `quadlink` with `generate` is the one `cargo test --workspace --no-run` builds (no second
//! build of burn), or with `--release` a release build, or with `--quadlink BIN` that binary,
//! built by no one (a copy, so that an evaluation can run beside a rebuild of the workspace).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail, ensure};
use serde_json::Value;

use crate::bench::{machine, root, target_dir, update_doc_section};

/// The project's bar, shape by shape: QR ≥ `QUAD_DOMINANT` (the paper's quad-dominant) with
/// CD ≤ `CD_BAR`.
const QUAD_DOMINANT: f64 = 0.7;
const CD_BAR: f64 = 0.05;

pub(crate) const USAGE: &str = "usage: cargo xtask eval --model MODEL|--run MODEL --data DIR [--split test|train] [--out OUT] [--skip N] [--limit N] [--seed S] [--temperature T] [--centroid-scale F] [--candidates N] [--surface-radius R] [--quad-margin F] [--open-margin F] [--fit-radius R] [--fit-iterations N] [--refuse-overlaps true|false] [--section KEY] [--ablation] [--release | --quadlink BIN] [--no-docs]\n       cargo xtask eval --tokenisation --data DIR [--target 0.1] [--max-epochs 200] [--no-docs]";

pub fn run(args: &[&str]) -> Result<()> {
    let (mut model, mut data, mut out, mut limit, mut seed, mut temperature, mut release, mut docs) = (None, None, None, None, 0u64, None, false, true);
    let mut split = "test".to_string();
    let mut ablation = false;
    let mut section = None;
    // Decoding settings given here override the model's `decoding.json`.
    let (mut centroid_scale, mut candidates, mut surface_radius, mut quad_margin, mut fit_radius, mut fit_iterations) = (None, None, None, None, None, None);
    let mut open_margin = None;
    let mut skip = 0usize;
    let mut refuse_overlaps = None;
    let mut quadlink = None;
    let (mut tokenisation, mut target, mut max_epochs) = (false, 0.1f64, 200usize);
    let mut it = args.iter();
    while let Some(&flag) = it.next() {
        let mut value = || it.next().copied().with_context(|| format!("{flag} needs a value\n{USAGE}"));
        match flag {
            // `--run` as the issue names it: the model folder a run was exported to.
            "--model" | "--run" => model = Some(PathBuf::from(value()?)),
            "--data" => data = Some(PathBuf::from(value()?)),
            "--out" => out = Some(PathBuf::from(value()?)),
            "--limit" => limit = Some(value()?.parse::<usize>().context("--limit")?),
            "--skip" => skip = value()?.parse().context("--skip")?,
            "--seed" => seed = value()?.parse().context("--seed")?,
            "--temperature" => temperature = Some(value()?.to_string()),
            "--centroid-scale" => centroid_scale = Some(value()?.to_string()),
            "--candidates" => candidates = Some(value()?.to_string()),
            "--surface-radius" => surface_radius = Some(value()?.to_string()),
            "--quad-margin" => quad_margin = Some(value()?.to_string()),
            "--open-margin" => open_margin = Some(value()?.to_string()),
            "--fit-radius" => fit_radius = Some(value()?.to_string()),
            "--fit-iterations" => fit_iterations = Some(value()?.to_string()),
            "--refuse-overlaps" => refuse_overlaps = Some(value()?.parse::<bool>().context("--refuse-overlaps is true or false")?.to_string()),
            "--release" => release = true,
            "--quadlink" => quadlink = Some(PathBuf::from(value()?)),
            "--split" => split = value()?.to_string(),
            "--ablation" => ablation = true,
            "--tokenisation" => tokenisation = true,
            "--target" => target = value()?.parse().context("--target")?,
            "--max-epochs" => max_epochs = value()?.parse().context("--max-epochs")?,
            "--no-docs" => docs = false,
            "--section" => section = Some(value()?.to_string()),
            _ => bail!("unknown option `{flag}`\n{USAGE}"),
        }
    }
    ensure!(section.is_none() || !(tokenisation || ablation), "--section names a Table 1 section; --ablation and --tokenisation write their own");
    if tokenisation {
        let data = data.context(USAGE)?;
        return tokenisation_ablation(&data, target, max_epochs, docs, &recorded_command(args));
    }
    let (model, data) = (model.context(USAGE)?, data.context(USAGE)?);
    let name = data.file_name().map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
    ensure!(split == "test" || split == "train", "--split is test or train, not `{split}`");
    let out = out.unwrap_or_else(|| root().join("runs/eval").join(format!("{name}-{split}")));
    let rows = split_rows(&data, &split)?;
    let rows: Vec<_> = rows.into_iter().skip(skip).take(limit.unwrap_or(usize::MAX)).collect();
    ensure!(!rows.is_empty(), "{}: no `{split}` rows", data.display());
    // A model folder without decoding settings is decoded greedily, as this command always did.
    if temperature.is_none() && !model.join("decoding.json").exists() {
        temperature = Some("0".into());
    }

    let bin = match quadlink {
        Some(bin) => {
            ensure!(!release, "--quadlink names the binary to run; --release would build another");
            ensure!(bin.is_file(), "--quadlink {}: no such file", bin.display());
            bin
        }
        None => {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let build: &[&str] = if release { &["build", "--release", "-p", "ql-cli", "--bin", "quadlink"] } else { &["test", "--workspace", "--no-run"] };
            ensure!(Command::new(&cargo).args(build).current_dir(root()).status()?.success(), "building quadlink failed");
            target_dir().join(if release { "release" } else { "debug" }).join("quadlink")
        }
    };

    if ablation {
        return table2(&bin, &model, &data, &name, &split, &rows, &out, refuse_overlaps.as_deref() == Some("true"), docs, &recorded_command(args));
    }
    // A shape it makes no face of is a failure the table counts, not a reason to stop; a
    // binary from before `--allow-empty` wrote such meshes without being asked.
    let help = Command::new(&bin).args(["generate", "--help"]).output().with_context(|| format!("running {}", bin.display()))?;
    let allow_empty = String::from_utf8_lossy(&help.stdout).contains("--allow-empty");
    let pred_dir = out.join("pred");
    std::fs::create_dir_all(&pred_dir).with_context(|| format!("creating {}", pred_dir.display()))?;
    let mut pairs = String::from("method,pred,gt\n");
    let mut reports = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let pred = pred_dir.join(format!("{}.obj", row.id));
        let report = pred_dir.join(format!("{}.json", row.id));
        for stale in [&pred, &report] {
            if stale.exists() {
                std::fs::remove_file(stale)?;
            }
        }
        let mut cmd = Command::new(&bin);
        cmd.arg("generate").arg(&row.file).arg("-o").arg(&pred).arg("--model").arg(&model);
        cmd.args(["--seed", &seed.to_string()]).arg("--json").arg(&report);
        if allow_empty {
            cmd.arg("--allow-empty");
        }
        for (flag, v) in [("--temperature", &temperature), ("--centroid-scale", &centroid_scale), ("--candidates", &candidates), ("--surface-radius", &surface_radius), ("--quad-margin", &quad_margin), ("--open-margin", &open_margin), ("--fit-radius", &fit_radius), ("--fit-iterations", &fit_iterations), ("--refuse-overlaps", &refuse_overlaps)] {
            if let Some(v) = v {
                cmd.args([flag, v]);
            }
        }
        if let Some(t) = row.topology {
            cmd.args(["--topology", &t.to_string(), "--arities", "6,5"]);
        }
        eprintln!("[{}/{}] {}", i + 1, rows.len(), row.id);
        let run = cmd.output()?;
        ensure!(run.status.success(), "quadlink generate on {} failed: {}", row.id, String::from_utf8_lossy(&run.stderr));
        let r: Value = serde_json::from_str(&std::fs::read_to_string(&report)?)?;
        if r["faces"].as_u64().unwrap_or(0) > 0 {
            writeln!(pairs, "quadlink,pred/{}.obj,{}", row.id, row.file.display())?;
        }
        reports.push(r);
    }
    let pairs_path = out.join("pairs.csv");
    std::fs::write(&pairs_path, &pairs)?;
    let metrics = out.join("metrics");
    let mut by_id: std::collections::HashMap<String, Vec<String>> = std::collections::HashMap::new();
    if pairs.lines().count() > 1 {
        let run = Command::new(&bin).arg("eval").arg("--pairs").arg(&pairs_path).arg("--out").arg(&metrics).output()?;
        let summary = std::fs::read_to_string(metrics.join("summary.csv"))
            .with_context(|| format!("quadlink eval --pairs wrote no summary: {}", String::from_utf8_lossy(&run.stderr)))?;
        for line in summary.lines().skip(1) {
            let f: Vec<String> = line.split(',').map(str::to_string).collect();
            let id = Path::new(&f[1]).file_stem().map_or(String::new(), |s| s.to_string_lossy().into_owned());
            by_id.insert(id, f);
        }
    }

    // Per shape: CD, HD, IoU, QR, EFR (summary columns 3..8), then the generation report.
    let mut csv = String::from("id,cd,hd,iou,qr,efr,faces,quads,triangles,anchors_vertices,anchors_centroids,tokens,finished,recon_rate,reference_qr,boundary_edges\n");
    let mut md = String::from(
        "| shape | CD ↓ | HD ↓ | IoU ↑ | QR ↑ | EFR ↑ | faces (quads / triangles) | open edges | anchors (vertices + centroids) | reference QR |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut sums = [0.0f64; 5];
    let mut counted = 0usize;
    // Shapes with QR ≥ 0.7 and CD ≤ 0.05 together (the project's bar, shape by shape).
    let mut at_bar = 0usize;
    // EFR is undefined for a reference without feature lines (a Goldberg polyhedron's corners
    // are all alike), IoU when neither mesh encloses a voxel (an open sheet): their means are
    // over the shapes that have them.
    let (mut efr_counted, mut iou_counted) = (0usize, 0usize);
    let mut open_edges: Vec<u64> = Vec::new();
    for (row, r) in rows.iter().zip(&reports) {
        let cells = by_id.get(&row.id).map(|f| (3..8).map(|k| f.get(k).cloned().unwrap_or_default()).collect::<Vec<_>>()).unwrap_or_else(|| vec![String::new(); 5]);
        let values: Vec<Option<f64>> = cells.iter().map(|c| c.parse().ok()).collect();
        // CD, HD and QR exist for every output with a face.
        if [0, 1, 3].iter().all(|&k| values[k].is_some()) {
            counted += 1;
            for (s, v) in sums.iter_mut().zip(&values) {
                *s += v.unwrap_or(0.0);
            }
            iou_counted += usize::from(values[2].is_some());
            efr_counted += usize::from(values[4].is_some());
            at_bar += usize::from(values[3].is_some_and(|qr| qr >= QUAD_DOMINANT) && values[0].is_some_and(|cd| cd <= CD_BAR));
        }
        let u = |k: &str| r[k].to_string();
        let reference_qr = row.reference_qr.map_or(String::new(), |q| format!("{q:.4}"));
        // Edges of one face only; reports written before it was recorded have none.
        let open = r["boundary_edges"].as_u64();
        if let Some(n) = open.filter(|_| r["faces"].as_u64().unwrap_or(0) > 0) {
            open_edges.push(n);
        }
        let open = open.map_or(String::new(), |n| n.to_string());
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{reference_qr},{open}",
            row.id,
            cells.join(","),
            u("faces"),
            u("quads"),
            u("triangles"),
            u("vertices"),
            u("centroids"),
            u("tokens"),
            u("finished"),
            u("recon_rate")
        )?;
        let f = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} ({} / {}) | {} | {} + {} | {} |",
            row.id,
            f(values[0]),
            f(values[1]),
            f(values[2]),
            f(values[3]),
            f(values[4]),
            u("faces"),
            u("quads"),
            u("triangles"),
            if open.is_empty() { "–" } else { &open },
            u("vertices"),
            u("centroids"),
            f(row.reference_qr)
        )?;
    }
    let mean = |k: usize| {
        let n = match k {
            2 => iou_counted,
            4 => efr_counted,
            _ => counted,
        };
        if n > 0 { format!("{:.4}", sums[k] / n as f64) } else { "–".into() }
    };
    let failed = rows.len() - counted;
    let no_iou = if iou_counted < counted {
        format!(" {} with faces have no IoU (neither mesh encloses a voxel; its mean is over the {iou_counted} that have one);", counted - iou_counted)
    } else {
        String::new()
    };
    let quad_dominant = by_id.values().filter(|f| f.get(6).and_then(|v| v.parse::<f64>().ok()).is_some_and(|qr| qr >= QUAD_DOMINANT)).count();
    // The references' own quad ratios, over every row (a failure has a reference too).
    let references: Vec<f64> = rows.iter().filter_map(|r| r.reference_qr).collect();
    let (reference_mean, reference_note) = if references.len() == rows.len() {
        let dominant = references.iter().filter(|&&q| q >= QUAD_DOMINANT).count();
        (format!("{:.4}", references.iter().sum::<f64>() / references.len() as f64), format!(" (of the reference meshes themselves, {dominant} do)"))
    } else {
        ("–".into(), String::new())
    };
    writeln!(
        md,
        "| **mean over the {counted} shapes with faces** | **{}** | **{}** | **{}** | **{}** | **{}** | | {} | | {reference_mean} (all {}) |",
        mean(0),
        mean(1),
        mean(2),
        mean(3),
        mean(4),
        if open_edges.is_empty() { "–".to_string() } else { format!("{:.1}", open_edges.iter().sum::<u64>() as f64 / open_edges.len() as f64) },
        rows.len()
    )?;
    std::fs::write(out.join("table1.csv"), &csv)?;
    // The Goldberg experiment: per output, its arities and whether it is a valid polyhedron.
    let goldberg: Vec<(&Row, &Value)> = rows.iter().zip(&reports).filter(|(row, _)| row.topology.is_some()).collect();
    let mut goldberg_md = String::new();
    if !goldberg.is_empty() {
        let valid = goldberg.iter().filter(|(_, r)| r["goldberg"]["valid"] == true).count();
        let closed = goldberg.iter().filter(|(_, r)| r["goldberg"]["closed_sphere"] == true).count();
        writeln!(
            goldberg_md,
            "\n**Goldberg:** {valid} of {} outputs are valid Goldberg polyhedra of their T (12 pentagons, 10T − 10 hexagons, nothing else, closed, manifold, one component); \
             {closed} are closed manifold spheres. Stage III used the hexagon-first, pentagon-next policy (`--arities 6,5`).\n",
            goldberg.len()
        )?;
        goldberg_md.push_str("\n| shape | T | pentagons (12) | hexagons (10T − 10) | other faces | boundary edges | closed sphere | valid |\n|---|---|---|---|---|---|---|---|\n");
        for (row, r) in &goldberg {
            let g = &r["goldberg"];
            writeln!(
                goldberg_md,
                "| {} | {} | {} | {} ({}) | {} | {} | {} | {} |",
                row.id, g["t"], g["pentagons"], g["hexagons"], g["hexagons_expected"], g["other_faces"], g["boundary_edges"], g["closed_sphere"], g["valid"]
            )?;
        }
    }
    let command = recorded_command(args);
    // As `generate` resolved them (options, else the model's `decoding.json`), from its report.
    let r0 = &reports[0];
    let decoding = format!(
        "temperature {}, {} candidate(s) kept by Chamfer distance to the encoder's cloud{}{}, centroid tolerance ×{}{}{}{}",
        r0["temperature"],
        r0["candidates"],
        match r0["quad_margin"].as_f64() {
            Some(m) if m > 0.0 => format!(" (the closest quad-dominant one when within {:.0}% of the closest)", m * 100.0),
            _ => String::new(),
        },
        // Reports written before the open-edge margin have no such field.
        match r0["open_margin"].as_f64() {
            Some(m) if m > 0.0 => format!(", then the one with the fewest open edges within {:.0}% of that", m * 100.0),
            _ => String::new(),
        },
        r0["centroid_scale"],
        match r0["surface_radius"].as_u64() {
            Some(r) if r > 0 => format!(", vertices kept within {r} levels of the cloud (surface guide)"),
            _ => String::new(),
        },
        match (r0["fit_radius"].as_u64(), r0["fit_iterations"].as_u64()) {
            (Some(r), Some(n)) if r > 0 => format!(", each candidate's vertices fitted to the cloud, at most {r} levels, {n} iterations"),
            // Reports written before the iteration count was a setting: always ten.
            (Some(r), None) if r > 0 => format!(", each candidate's vertices fitted to the cloud, at most {r} levels"),
            _ => String::new(),
        },
        // Reports written before Stage III refused overlapping faces have no such field.
        if r0["refuse_overlaps"].as_bool() == Some(true) { ", Stage III refusing faces that overlap an admitted face" } else { "" },
    );
    let body = format!(
        "Model `{}`, {split} split of `{}` ({} shapes{}). {failed} of {} outputs had no face (no CD, HD, IoU for them; they count as failures, not as zeros);{no_iou} \
         {quad_dominant} of {} reach QR ≥ 0.7{reference_note}, and {at_bar} have both QR ≥ 0.7 and CD ≤ 0.05. Metrics in each reference mesh's [-1, 1]^3 frame, 100,000 samples, IoU on 128³ (`quadlink eval`). \
         Decoding: seed {seed}, {decoding}. Machine: {}. Command: {command}.\n\n{md}{goldberg_md}\n",
        model.display(),
        data.display(),
        rows.len(),
        if limit.is_some() { ", limited" } else { "" },
        rows.len(),
        rows.len(),
        machine(),
    );
    std::fs::write(out.join("table1.md"), &body)?;
    println!("{body}");
    if docs {
        let key = section.unwrap_or_else(|| format!("table1-{name}-{split}"));
        update_doc_section("docs/RESULTS.md", "results", &key, &body)?;
    }
    Ok(())
}

/// Table 2: retrieval space × checks on ground-truth anchors.
#[allow(clippy::too_many_arguments)]
fn table2(bin: &Path, model: &Path, data: &Path, name: &str, split: &str, rows: &[Row], out: &Path, refuse_overlaps: bool, docs: bool, command: &str) -> Result<()> {
    let dir = out.join("ablation");
    std::fs::create_dir_all(&dir)?;
    let variants: [(&str, &[&str]); 3] = [("w/o geometry", &["--no-geometry"]), ("w/o centroid", &["--no-centroid"]), ("both checks", &[])];
    let mut md = String::from("| retrieval | variant | recon_sec (mean) | recon_rate | face accuracy | CD | HD |\n|---|---|---|---|---|---|---|\n");
    for retrieval in ["euclidean", "model"] {
        for (k, (variant, flags)) in variants.iter().enumerate() {
            let (mut sums, mut empty) = ([0.0f64; 5], 0usize);
            for row in rows {
                let (mesh, report, eval) = (dir.join(format!("{}-{retrieval}-{k}.obj", row.id)), dir.join(format!("{}-{retrieval}-{k}.json", row.id)), dir.join(format!("{}-{retrieval}-{k}-eval.json", row.id)));
                for f in [&mesh, &report, &eval] {
                    if f.exists() {
                        std::fs::remove_file(f)?;
                    }
                }
                let mut cmd = Command::new(bin);
                cmd.arg("reassemble").arg(&row.file).arg("-o").arg(&mesh).args(["--retrieval", retrieval]).arg("--json").arg(&report).args(*flags);
                if retrieval == "model" {
                    cmd.arg("--model").arg(model);
                }
                if refuse_overlaps {
                    cmd.arg("--refuse-overlaps");
                }
                if row.topology.is_some() {
                    cmd.args(["--arities", "6,5"]);
                }
                let run = cmd.output()?;
                ensure!(run.status.success(), "quadlink reassemble {} failed: {}", row.id, String::from_utf8_lossy(&run.stderr));
                let r: Value = serde_json::from_str(&std::fs::read_to_string(&report)?)?;
                for (i, v) in [&r["seconds"], &r["recon_rate"], &r["face_accuracy"]].into_iter().enumerate() {
                    sums[i] += v.as_f64().unwrap_or(f64::NAN);
                }
                // No face passed: recon_rate and face accuracy count it as 0; CD and HD have
                // nothing to measure, so their means are over the shapes with faces.
                if r["faces"].as_u64() == Some(0) {
                    empty += 1;
                    continue;
                }
                let run = Command::new(bin).arg("eval").arg(&mesh).arg("--gt").arg(&row.file).args(["--iou-res", "32", "--json"]).arg(&eval).output()?;
                ensure!(run.status.success(), "quadlink eval {} failed: {}", row.id, String::from_utf8_lossy(&run.stderr));
                let e: Value = serde_json::from_str(&std::fs::read_to_string(&eval)?)?;
                for (i, v) in [&e["cd"], &e["hd"]].into_iter().enumerate() {
                    sums[3 + i] += v.as_f64().unwrap_or(f64::NAN);
                }
            }
            let n = rows.len() as f64;
            let with_faces = (rows.len() - empty) as f64;
            let note = if empty > 0 { format!(" ({empty} without a face)") } else { String::new() };
            writeln!(
                md,
                "| {retrieval} | {variant} | {:.4} | {:.4} | {:.4} | {:.5}{note} | {:.5} |",
                sums[0] / n,
                sums[1] / n,
                sums[2] / n,
                sums[3] / with_faces,
                sums[4] / with_faces
            )?;
        }
    }
    let body = format!(
        "Means over the {} shapes of the {split} split of `{}`. Anchors are each shape's own vertices and face centroids in its [-1, 1]^3 frame; \
         \"model\" retrieves in the learned Stage II embedding of `{}` (its link encoder sees a seeded surface sample of the shape, as many points as it was trained with), \
         \"euclidean\" by position{}. CD / HD against the shape with 100k samples, over the shapes with at least one face. Machine: {}. Command: {command}.\n\n{md}\n",
        rows.len(),
        data.display(),
        model.display(),
        if refuse_overlaps { ". Faces that overlap an admitted face are refused (`--refuse-overlaps`)" } else { "" },
        machine()
    );
    std::fs::write(out.join("table2.md"), &body)?;
    println!("{body}");
    if docs {
        update_doc_section("docs/RESULTS.md", "results", &format!("table2-{name}-{split}"), &body)?;
    }
    Ok(())
}

/// The tokenisation ablation: one Stage I run per layout × vocabulary, to a loss target.
fn tokenisation_ablation(data: &Path, target: f64, max_epochs: usize, docs: bool, command: &str) -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    ensure!(Command::new(&cargo).args(["test", "--workspace", "--no-run"]).current_dir(root()).status()?.success(), "building the train example failed");
    let bin = target_dir().join("debug/examples/train");
    let name = data.file_name().map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
    let mut md = String::from(
        "| layout | vocabulary | coordinate + separator ids | tokens per shape (mean) | epochs to loss ≤ target | steps | seconds |\n|---|---|---|---|---|---|---|\n",
    );
    // The paper's table order: single, dual, dual-separate, single-separate; shared, then per-axis.
    for layout in ["single", "dual", "dual-separate", "single-separate"] {
        for axis_aware in [false, true] {
            let run = root().join("runs/tokenisation").join(&name).join(format!("{layout}-{}", if axis_aware { "per-axis" } else { "shared" }));
            if run.exists() {
                std::fs::remove_dir_all(&run)?;
            }
            let mut cmd = Command::new(&bin);
            cmd.arg("anchors").arg("--data").arg(data).arg("--out").arg(&run);
            cmd.args(["--layout", layout, "--epochs", &max_epochs.to_string(), "--warmup", "50", "--stop-below", &target.to_string(), "--no-checkpoint"]);
            if !axis_aware {
                cmd.arg("--shared-vocab");
            }
            eprintln!("tokenisation ablation: {layout}, {}", if axis_aware { "per-axis" } else { "shared" });
            let out = cmd.env("CUBECL_AUTOTUNE_LEVEL", "minimal").output()?;
            ensure!(out.status.success(), "training {layout} failed: {}", String::from_utf8_lossy(&out.stderr));
            let r: Value = serde_json::from_str(String::from_utf8(out.stdout)?.trim().lines().last().unwrap_or("{}"))?;
            let run_json: Value = serde_json::from_str(&std::fs::read_to_string(run.join("run.json"))?)?;
            let tokens = run_json["tokens_or_pairs"].as_f64().unwrap_or(0.0) / run_json["examples"].as_f64().unwrap_or(1.0);
            let vocab = run_json["model"]["decoder"]["vocab_size"].as_u64().unwrap_or(0).saturating_sub(3);
            let epochs = r["epochs_to_target"].as_u64().map_or(format!("not within {max_epochs}"), |e| e.to_string());
            writeln!(
                md,
                "| {layout} | {} | {vocab} | {tokens:.0} | {epochs} | {} | {:.0} |",
                if axis_aware { "per-axis" } else { "shared" },
                r["steps"],
                r["seconds"].as_f64().unwrap_or(0.0)
            )?;
        }
    }
    let body = format!(
        "Stage I of the tiny preset trained from the same seed (42), batch 4, learning rate 10⁻³ after 50 warm-up steps, on the {} \
         training shapes of `{}`; an epoch counts once its mean loss is ≤ {target}. Tokens per shape include `<bos>`, `<eos>` and the \
         pads after `<sep>`; `single` has no centroids, so its sequences are shorter and its task smaller. Machine: {}. Command: {command}.\n\n{md}\n",
        split_rows(data, "train")?.len(),
        data.display(),
        machine()
    );
    println!("{body}");
    if docs {
        update_doc_section("docs/RESULTS.md", "results", &format!("tokenisation-{name}"), &body)?;
    }
    Ok(())
}

struct Row {
    id: String,
    file: PathBuf,
    topology: Option<u32>,
    /// The reference mesh's own quad ratio (`quad_ratio` of the manifest), when recorded.
    reference_qr: Option<f64>,
}

fn split_rows(data: &Path, wanted: &str) -> Result<Vec<Row>> {
    let path = data.join("manifest.tsv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty manifest")?.split('\t').collect();
    let col = |n: &str| header.iter().position(|c| *c == n).with_context(|| format!("{}: no `{n}` column", path.display()));
    let (id, split, file, params) = (col("id")?, col("split")?, col("file")?, col("params")?);
    let quad_ratio = col("quad_ratio").ok();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split('\t').collect();
        ensure!(f.len() == header.len(), "{}:{}: {} fields, the header has {}", path.display(), i + 2, f.len(), header.len());
        if f[split] == wanted {
            let topology = f[params].split_whitespace().find_map(|p| p.strip_prefix("T=")).and_then(|t| t.parse().ok());
            let file = data.join(f[file]);
            // Absolute: `quadlink eval --pairs` reads paths relative to the pairs file.
            let file = std::fs::canonicalize(&file).with_context(|| format!("{}:{}: {}", path.display(), i + 2, file.display()))?;
            let reference_qr = match quad_ratio {
                Some(k) => Some(f[k].parse::<f64>().with_context(|| format!("{}:{}: quad_ratio `{}` is not a number", path.display(), i + 2, f[k]))?),
                None => None,
            };
            rows.push(Row { id: f[id].to_string(), file, topology, reference_qr });
        }
    }
    Ok(rows)
}

/// The command line a results section names, as Markdown code: the arguments as given,
/// except `--quadlink PATH`, a prebuilt copy of this revision's binary that a reader's machine
/// does not have. The command without it builds the same binary and gives the same table (the
/// outputs do not depend on the build); the note says the figures came from such a copy.
fn recorded_command(args: &[&str]) -> String {
    let mut kept = Vec::with_capacity(args.len());
    let mut copy = false;
    let mut it = args.iter();
    while let Some(&a) = it.next() {
        if a == "--quadlink" {
            copy = true;
            it.next();
        } else {
            kept.push(a);
        }
    }
    let command = format!("`cargo xtask eval {}`", kept.join(" "));
    if copy { format!("{command} (run with `--quadlink`, a prebuilt copy of this revision's `quadlink`)") } else { command }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorded_command_leaves_out_a_prebuilt_binary_and_says_so() {
        assert_eq!(recorded_command(&["--model", "M", "--data", "D"]), "`cargo xtask eval --model M --data D`");
        assert_eq!(
            recorded_command(&["--model", "M", "--quadlink", "/tmp/copy/quadlink", "--no-docs"]),
            "`cargo xtask eval --model M --no-docs` (run with `--quadlink`, a prebuilt copy of this revision's `quadlink`)"
        );
    }

    fn manifest_dir(name: &str, manifest: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("xtask-eval-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("meshes")).unwrap();
        for f in ["a", "b"] {
            std::fs::write(dir.join(format!("meshes/{f}.obj")), "v 0 0 0\n").unwrap();
        }
        std::fs::write(dir.join("manifest.tsv"), manifest).unwrap();
        dir
    }

    #[test]
    fn split_rows_read_the_reference_quad_ratio_and_topology() {
        let dir = manifest_dir(
            "ok",
            "id\tsplit\tfile\tquad_ratio\tparams\na\ttest\tmeshes/a.obj\t0.3333\tcone --radial 6\nb\ttrain\tmeshes/b.obj\t1.0000\tgoldberg T=13\n",
        );
        let test = split_rows(&dir, "test").unwrap();
        assert_eq!(test.len(), 1);
        assert_eq!((test[0].id.as_str(), test[0].reference_qr, test[0].topology), ("a", Some(0.3333), None));
        let train = split_rows(&dir, "train").unwrap();
        assert_eq!((train[0].reference_qr, train[0].topology), (Some(1.0), Some(13)));

        // An older manifest without the column still evaluates, with no reference QR.
        let old = manifest_dir("old", "id\tsplit\tfile\tparams\na\ttest\tmeshes/a.obj\tbox\n");
        assert_eq!(split_rows(&old, "test").unwrap()[0].reference_qr, None);

        let bad = manifest_dir("bad", "id\tsplit\tfile\tquad_ratio\tparams\na\ttest\tmeshes/a.obj\t0.5\tbox\nb\ttest\tmeshes/b.obj\thalf\tbox\n");
        let e = split_rows(&bad, "test").err().unwrap().to_string();
        assert!(e.contains("manifest.tsv:3") && e.contains("`half`"), "{e}");
        for d in [dir, old, bad] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}
