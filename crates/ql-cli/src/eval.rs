//! `quadlink eval`: the paper's metrics for one prediction, or many (method, pred, gt) pairs
//! in parallel with a summary CSV and box plots.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use ql_eval::{ChamferConfig, EfrConfig, Estimator, EvalConfig, Evaluation, IouConfig, Normalize, Summary, evaluate};
use ql_mesh::read_mesh;
use rayon::prelude::*;
use serde_json::{Value, json};

use crate::output::{write_json, write_text};

/// Arguments of `quadlink eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The predicted mesh (omit with --pairs).
    #[arg(required_unless_present = "pairs")]
    pred: Option<PathBuf>,
    /// The ground-truth mesh; without it only QR, OEP, EFC and the quality figures are computed.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// Write the full result as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Surface samples per mesh for CD and HD.
    #[arg(long, default_value_t = 100_000)]
    samples: usize,
    /// Sampling seed (the same on both meshes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// IoU voxel grid cells per axis over the union box.
    #[arg(long, default_value_t = 128)]
    iou_res: usize,
    /// CD / HD by exact point-to-surface distance instead of nearest samples.
    #[arg(long)]
    exact: bool,
    /// Frame of the geometric metrics.
    #[arg(long, value_enum, default_value_t = Frame::Gt)]
    normalize: Frame,
    /// A CSV of `method,pred,gt` rows (header first; paths relative to the CSV's folder).
    #[arg(long, conflicts_with_all = ["pred", "gt", "json"], requires = "out")]
    pairs: Option<PathBuf>,
    /// Folder for `summary.csv`, `summary.svg` and `results.json` (with --pairs).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The `--normalize` choices.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Frame {
    /// Both meshes by the ground truth's box to [-1, 1]^3 (the paper).
    Gt,
    /// Each mesh by its own box.
    Each,
    /// As given.
    None,
}

const METRICS: [&str; 7] = ["cd", "hd", "iou", "qr", "efr", "oep", "efc"];

fn config(a: &Args) -> EvalConfig {
    EvalConfig {
        normalize: match a.normalize {
            Frame::Gt => Normalize::GroundTruth,
            Frame::Each => Normalize::Each,
            Frame::None => Normalize::None,
        },
        chamfer: ChamferConfig {
            n_samples: a.samples,
            seed: a.seed,
            estimator: if a.exact { Estimator::PointToSurface } else { Estimator::PointToPoint },
        },
        iou: IouConfig { resolution: a.iou_res, ..Default::default() },
        efr: EfrConfig::default(),
    }
}

pub fn run(a: &Args) -> Result<()> {
    let config = config(a);
    if let Some(pairs) = &a.pairs {
        let out = a.out.as_deref().context("--pairs needs --out DIR")?;
        return run_pairs(pairs, out, &config);
    }
    let pred = a.pred.as_deref().context("give a predicted mesh or --pairs")?;
    let value = eval_one(pred, a.gt.as_deref(), &config)?;
    print_table(&value);
    if let Some(path) = &a.json {
        let mut inputs = vec![pred];
        inputs.extend(a.gt.as_deref());
        write_json(path, &value, &inputs)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn eval_one(pred: &Path, gt: Option<&Path>, config: &EvalConfig) -> Result<Value> {
    let p = read_mesh(pred)?;
    let g = gt.map(read_mesh).transpose()?;
    let e = evaluate(&p, g.as_ref(), config).with_context(|| format!("evaluating {}", pred.display()))?;
    Ok(to_json(&e))
}

fn summary(s: &Option<Summary>) -> Value {
    match s {
        Some(s) => json!({ "min": s.min, "mean": s.mean, "median": s.median, "p95": s.p95, "max": s.max }),
        None => Value::Null,
    }
}

/// JSON with the paper's keys at the top (null where a ground truth was needed and missing).
fn to_json(e: &Evaluation) -> Value {
    let q = &e.quality;
    json!({
        "cd": e.cd, "hd": e.hd, "iou": e.iou, "qr": e.qr, "efr": e.efr, "oep": e.oep, "efc": e.efc,
        "efc_cross": e.edge_flow.efc_cross,
        "surface": e.surface.map(|s| json!({
            "cd_squared": s.cd_squared,
            "pred_to_gt": { "mean": s.a_to_b.mean, "mean_squared": s.a_to_b.mean_squared, "max": s.a_to_b.max },
            "gt_to_pred": { "mean": s.b_to_a.mean, "mean_squared": s.b_to_a.mean_squared, "max": s.b_to_a.max },
        })),
        "volume": e.volume.map(|v| json!({
            "resolution": v.resolution, "intersection": v.intersection, "union": v.union,
            "inside_pred": v.inside_pred, "inside_gt": v.inside_gt,
        })),
        "feature_lines": e.edge_flow_ratio.as_ref().map(|f| json!({
            "long": f.n_long, "loop": f.n_loop,
            "unmatched": f.features.iter().filter(|s| s.distance.is_none()).count(),
        })),
        "quality": {
            "faces": q.n_faces, "vertices": q.n_vertices, "triangles": q.triangles, "quads": q.quads, "ngons": q.ngons,
            "valence_histogram": q.valence_histogram,
            "singular_interior": q.singular_interior, "singular_boundary": q.singular_boundary,
            "min_angle_deg": q.min_angle_deg, "max_angle_deg": q.max_angle_deg,
            "aspect_ratio": summary(&q.aspect_ratio), "planarity": summary(&q.planarity),
            "flipped_faces": q.flipped_faces, "boundary_edges": q.boundary_edges,
            "nonmanifold_edges": q.nonmanifold_edges, "nonmanifold_vertices": q.nonmanifold_vertices,
            "watertight": q.watertight, "manifold": q.manifold,
        },
        "seconds": {
            "chamfer": e.seconds.chamfer, "iou": e.seconds.iou, "efr": e.seconds.efr,
            "topology": e.seconds.topology, "normalize": e.seconds.normalize,
        },
    })
}

fn fmt(v: &Value) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.6}"),
        None => "-".into(),
    }
}

fn print_table(v: &Value) {
    for key in METRICS {
        println!("{key:<8} {}", fmt(&v[key]));
    }
    let q = &v["quality"];
    println!(
        "faces {} (tri {}, quad {}, ngon {}), singular {} interior / {} boundary, flipped {}, watertight {}, manifold {}",
        q["faces"], q["triangles"], q["quads"], q["ngons"], q["singular_interior"], q["singular_boundary"],
        q["flipped_faces"], q["watertight"], q["manifold"]
    );
}

/// One row of the pairs CSV.
#[derive(Clone, Debug)]
struct Pair {
    method: String,
    pred: PathBuf,
    gt: Option<PathBuf>,
}

fn read_pairs(path: &Path) -> Result<Vec<Pair>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let root = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else { bail!("{}: the file is empty", path.display()) };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    ensure!(
        columns == ["method", "pred", "gt"],
        "{}: line 1: the header must be `method,pred,gt`, found `{header}`",
        path.display()
    );
    let mut out = Vec::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        ensure!(fields.len() == 3, "{}: line {}: expected 3 fields, found {}", path.display(), i + 1, fields.len());
        ensure!(!fields[0].is_empty() && !fields[1].is_empty(), "{}: line {}: empty method or pred", path.display(), i + 1);
        out.push(Pair {
            method: fields[0].to_string(),
            pred: root.join(fields[1]),
            gt: (!fields[2].is_empty()).then(|| root.join(fields[2])),
        });
    }
    ensure!(!out.is_empty(), "{}: no pairs after the header", path.display());
    Ok(out)
}

fn run_pairs(pairs_path: &Path, out: &Path, config: &EvalConfig) -> Result<()> {
    let pairs = read_pairs(pairs_path)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let bar = ProgressBar::new(pairs.len() as u64)
        .with_style(ProgressStyle::with_template("{bar:40} {pos}/{len} pairs, {elapsed} elapsed, ETA {eta}")?);
    let results: Vec<Result<Value>> = pairs
        .par_iter()
        .map(|p| {
            let r = eval_one(&p.pred, p.gt.as_deref(), config);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let mut csv = String::from("method,pred,gt,cd,hd,iou,qr,efr,oep,efc,error\n");
    let mut entries = Vec::new();
    let mut failures = 0;
    for (p, r) in pairs.iter().zip(&results) {
        let gt = p.gt.as_ref().map(|g| g.display().to_string()).unwrap_or_default();
        match r {
            Ok(v) => {
                let cells: Vec<String> =
                    METRICS.iter().map(|k| v[*k].as_f64().map(|x| format!("{x:.9}")).unwrap_or_default()).collect();
                csv += &format!("{},{},{},{},\n", p.method, p.pred.display(), gt, cells.join(","));
                let mut v = v.clone();
                v["method"] = json!(p.method);
                v["pred"] = json!(p.pred.display().to_string());
                v["gt"] = json!(gt);
                entries.push(v);
            }
            Err(e) => {
                failures += 1;
                let msg = format!("{e:#}").replace([',', '\n'], ";");
                eprintln!("error: {}: {e:#}", p.pred.display());
                csv += &format!("{},{},{},,,,,,,,{msg}\n", p.method, p.pred.display(), gt);
                entries.push(json!({ "method": p.method, "pred": p.pred.display().to_string(), "error": msg }));
            }
        }
    }
    write_text(&out.join("summary.csv"), &csv, &[pairs_path])?;
    write_json(&out.join("results.json"), &Value::Array(entries.clone()), &[pairs_path])?;
    write_text(&out.join("summary.svg"), &box_plots(&pairs, &results), &[pairs_path])?;
    eprintln!("evaluated {} of {} pairs; wrote summary.csv, summary.svg and results.json in {}", pairs.len() - failures, pairs.len(), out.display());
    ensure!(failures == 0, "{failures} pairs failed");
    Ok(())
}

/// Quartiles by linear interpolation between order statistics.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < sorted.len() { sorted[i] * (1.0 - f) + sorted[i + 1] * f } else { sorted[i] }
}

/// One panel per metric, one box per method: the box spans the quartiles, the line is the
/// median, the whiskers reach the minimum and maximum.
fn box_plots(pairs: &[Pair], results: &[Result<Value>]) -> String {
    let mut methods: Vec<&str> = pairs.iter().map(|p| p.method.as_str()).collect();
    methods.sort_unstable();
    methods.dedup();
    let (pw, ph, margin) = (60.0 + 70.0 * methods.len() as f64, 260.0, 50.0);
    let width = pw * METRICS.len() as f64;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
        ph + 40.0
    );
    for (m, key) in METRICS.iter().enumerate() {
        let x0 = m as f64 * pw;
        let per_method: Vec<Vec<f64>> = methods
            .iter()
            .map(|name| {
                let mut v: Vec<f64> = pairs
                    .iter()
                    .zip(results)
                    .filter(|(p, _)| p.method == *name)
                    .filter_map(|(_, r)| r.as_ref().ok().and_then(|v| v[*key].as_f64()))
                    .filter(|x| x.is_finite())
                    .collect();
                v.sort_unstable_by(f64::total_cmp);
                v
            })
            .collect();
        let all: Vec<f64> = per_method.iter().flatten().copied().collect();
        svg += &format!("<text x=\"{}\" y=\"16\" font-weight=\"bold\">{}</text>\n", x0 + margin, key.to_uppercase());
        if all.is_empty() {
            svg += &format!("<text x=\"{}\" y=\"{}\">no values</text>\n", x0 + margin, ph / 2.0);
            continue;
        }
        let (mut lo, mut hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        if hi - lo < 1e-12 {
            (lo, hi) = (lo - 0.5 * lo.abs().max(1e-3), hi + 0.5 * hi.abs().max(1e-3));
        }
        let y = |v: f64| 30.0 + (ph - 40.0) * (1.0 - (v - lo) / (hi - lo));
        svg += &format!(
            "<line x1=\"{0}\" y1=\"30\" x2=\"{0}\" y2=\"{1}\" stroke=\"black\"/>\n<text x=\"{2}\" y=\"{3}\" text-anchor=\"end\">{4:.4}</text>\n<text x=\"{2}\" y=\"34\" text-anchor=\"end\">{5:.4}</text>\n",
            x0 + margin - 4.0, ph - 10.0, x0 + margin - 6.0, ph - 10.0, lo, hi
        );
        for (k, (name, v)) in methods.iter().zip(&per_method).enumerate() {
            let cx = x0 + margin + 20.0 + 70.0 * k as f64;
            svg += &format!("<text x=\"{cx}\" y=\"{}\" text-anchor=\"middle\">{name}</text>\n", ph + 8.0);
            if v.is_empty() {
                continue;
            }
            let (q1, q2, q3) = (quantile(v, 0.25), quantile(v, 0.5), quantile(v, 0.75));
            let (vmin, vmax) = (v[0], v[v.len() - 1]);
            svg += &format!(
                "<line x1=\"{cx}\" y1=\"{}\" x2=\"{cx}\" y2=\"{}\" stroke=\"black\"/>\n<rect x=\"{}\" y=\"{}\" width=\"36\" height=\"{}\" fill=\"#9ecae1\" stroke=\"black\"/>\n<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"black\" stroke-width=\"2\"/>\n",
                y(vmax), y(vmin), cx - 18.0, y(q3), (y(q1) - y(q3)).max(1.0), cx - 18.0, y(q2), cx + 18.0, y(q2)
            );
            svg += &format!("<text x=\"{cx}\" y=\"{}\" text-anchor=\"middle\" font-size=\"9\">n={}</text>\n", ph + 22.0, v.len());
        }
    }
    svg += "</svg>\n";
    svg
}
