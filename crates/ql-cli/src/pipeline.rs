//! `quadlink generate`: a point cloud (or a mesh, sampled) to a quad-dominant mesh through
//! Stage I (anchors), Stage II (link embeddings) and Stage III (face assembly).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use ql_assembly::fit::{FitConfig, FitReport, fit_to_cloud};
use ql_assembly::{AssemblyConfig, AssemblyInput, CentroidTolerance, Retrieval, assemble};
use ql_mesh::clean::{CleanConfig, clean};
use ql_mesh::io::{PlyEncoding, write_atomic, write_ply_labeled_points};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::{Normalization, PolyMesh, SampleConfig, estimate_normals_at, farthest_point_sampling, mesh_stats, read_mesh, sample_surface};
use ql_models::checkpoint::CheckpointFiles;
use ql_models::{Backend, QuadLinkModel, SamplerConfig};
use rayon::prelude::*;
use serde_json::json;

use crate::bundled::BundledModel;
use crate::output::{refuse_overwrite, spinner, write_json, write_mesh};

/// `T_max` of the paper's topology conditioning.
const T_MAX: f32 = 500.0;

/// Arguments of `quadlink generate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A point cloud (.ply or .xyz, normals optional) or a mesh (.obj, .ply, .off, .ac), which
    /// is sampled. Or a directory of them (searched recursively), or a manifest: a text file
    /// listing one path per line, relative to it (`#` starts a comment); the model is then
    /// loaded once and the inputs run one after another.
    input: PathBuf,
    /// Output mesh (.obj, .ply, .off or .ac), in the input's frame. For a directory or
    /// manifest, the output directory: each input's mesh goes to its relative path there, as
    /// `.obj`.
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    options: Options,
    /// Write the report as JSON here (for a directory or manifest: one entry per input, with
    /// its `path`, and an `error` where it failed).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write Stage I's anchors here, in the input's frame: a PLY of points with the
    /// property `kind` (0 vertex, 1 face centroid), as `quadlink detokenize` writes them
    /// (single input only).
    #[arg(long)]
    anchors: Option<PathBuf>,
    /// Write the outputs even when Stage III assembles no face (an OBJ without faces, and
    /// the report); without it that is an error and nothing is written (in a batch, that
    /// input counts as failed).
    #[arg(long)]
    allow_empty: bool,
    /// For a directory or manifest, run only every n-th input in path order, starting at i
    /// (`i/n`, 0 ≤ i < n), to spread a batch over processes or machines.
    #[arg(long, value_parser = crate::tri2quad::parse_shard)]
    shard: Option<(usize, usize)>,
    /// For a directory or manifest, leave out the inputs whose output mesh is already there
    /// (outputs are written whole or not at all, so an interrupted batch resumes where it
    /// stopped).
    #[arg(long)]
    skip_existing: bool,
}

/// The model and sampling options `generate` and `demo` share.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// Model folder (`anchors/`, `links/` checkpoints); default: `$QUADLINK_MODEL`, else the
    /// model that ships with the repository (`models/nano`), which is compiled into this binary.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Seed of the surface sample and of the token draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Softmax temperature of the anchor tokens (0: greedy); default: the model's
    /// `decoding.json`, else 0.5.
    #[arg(long)]
    temperature: Option<f64>,
    /// Tokens kept by top-k filtering (0 keeps all).
    #[arg(long, default_value_t = 20)]
    top_k: usize,
    /// Nucleus mass of top-p filtering.
    #[arg(long, default_value_t = 0.95)]
    top_p: f64,
    /// Goldberg index T for a topology-conditioned model.
    #[arg(long)]
    topology: Option<u32>,
    /// Face arities in the order Stage III tries them (`6,5` for Goldberg polyhedra).
    #[arg(long, value_delimiter = ',', default_values_t = [4, 3])]
    arities: Vec<usize>,
    /// Factor on Stage III's centroid tolerances (the paper's 5e-3 for triangles and 2e-3 for
    /// larger faces, about one quantisation level): more than 1 admits faces from anchors
    /// that a small model places a few levels off, and more wrong ones. Default: the model's
    /// `decoding.json`, else 1.
    #[arg(long)]
    centroid_scale: Option<f64>,
    /// Draw this many anchor sequences (the first with `--seed`, the others with seeds drawn
    /// from it) and keep the mesh closest to the point cloud the model was given (Chamfer
    /// distance; a mesh without faces is never kept over one with faces). Needs a
    /// temperature above 0. Time grows with the count. Default: the model's `decoding.json`,
    /// else 1.
    #[arg(long)]
    candidates: Option<usize>,
    /// With several candidates, prefer a quad-dominant one (QR ≥ 0.7): keep the closest
    /// candidate of QR ≥ 0.7 whose distance to the cloud is at most (1 + F) times the
    /// smallest, else the closest. 0 keeps the closest. Not in the paper. Default: the
    /// model's `decoding.json`, else 0.
    #[arg(long)]
    quad_margin: Option<f64>,
    /// With several candidates, then weigh open edges (edges of one face only): among the
    /// candidates on the same side of QR 0.7 as the one the quad margin keeps, whose distance
    /// to the cloud is at most (1 + F) times its distance, keep the one with the fewest open
    /// edges (then the closest). 0 does not weigh them. Not in the paper. Default: the model's
    /// `decoding.json`, else 0.
    #[arg(long)]
    open_margin: Option<f64>,
    /// Keep each sampled vertex within this many quantisation levels (of 1024 across the
    /// model's [-1, 1]^3 frame), on every axis, of a point of the cloud the model was given;
    /// centroids stay free. 0 turns it off (the paper). Not in the paper: for a model whose
    /// vertices land off the surface. Default: the model's `decoding.json`, else 0.
    #[arg(long)]
    surface_radius: Option<u16>,
    /// Move each candidate's vertices (faces kept) to lower its distance to the cloud the
    /// model was given, each at most this many quantisation levels on every axis
    /// (`ql_assembly::fit`: matches pull along the cloud's normals); before the candidates are
    /// compared. 0 turns it off (the paper). Not in the paper. Default: the model's
    /// `decoding.json`, else 0.
    #[arg(long)]
    fit_radius: Option<u16>,
    /// Iterations of that fit's match-and-move (at least 1). Default: the model's
    /// `decoding.json`, else 10.
    #[arg(long)]
    fit_iterations: Option<u16>,
    /// Whether Stage III refuses a face that overlaps one it already admitted (they share
    /// three or more vertices, or two that are not an edge of both) and leaves its centroid
    /// without a face (`ql_assembly::AssemblyConfig::refuse_overlaps`). Not in the paper,
    /// whose Algorithm 1 admits it. Default: the model's `decoding.json`, else false.
    #[arg(long)]
    refuse_overlaps: Option<bool>,
    /// burn backend: flex (CPU), ndarray (CPU) or wgpu (GPU), as built.
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Threads (0: one per core): several candidates run side by side, one per thread, and
    /// the threads left over split one candidate's anchor decoding (it uses at most 2). The
    /// output is the same for every count; 1 suits runs of one process per core.
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// Where `generate`, `demo` and `reassemble --retrieval model` take the model from.
#[derive(Clone, Debug)]
pub enum ModelSource {
    /// A model folder (`anchors/` and `links/` checkpoints, optionally `decoding.json`).
    Dir(PathBuf),
    /// The model compiled into this binary ([`crate::bundled`]).
    Bundled(&'static BundledModel),
}

impl ModelSource {
    /// The folder `--model` names, or `$QUADLINK_MODEL`, or the model compiled into this
    /// binary.
    ///
    /// # Errors
    /// When neither is given and this binary was built without the model (its sources had no
    /// `models/nano` beside them).
    pub fn resolve(explicit: Option<&Path>) -> Result<Self> {
        if let Some(dir) = explicit {
            return Ok(Self::Dir(dir.to_path_buf()));
        }
        if let Some(dir) = std::env::var_os("QUADLINK_MODEL") {
            return Ok(Self::Dir(PathBuf::from(dir)));
        }
        match &crate::bundled::MODEL {
            Some(model) => Ok(Self::Bundled(model)),
            None => bail!(
                "this quadlink was built without the model that ships with the repository (its sources had no models/nano beside them); pass --model DIR or set QUADLINK_MODEL"
            ),
        }
    }

    /// The folder, or what stands for it, in messages and reports.
    pub fn describe(&self) -> String {
        match self {
            Self::Dir(dir) => std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone()).display().to_string(),
            Self::Bundled(model) => model.label.to_owned(),
        }
    }

    /// The folder, or the label standing for it, that its files' paths start with.
    fn root(&self) -> &Path {
        match self {
            Self::Dir(dir) => dir,
            Self::Bundled(model) => Path::new(model.label),
        }
    }

    /// One stage's checkpoint (`anchors` or `links`); `dir` is its [`stage_dir`](Self::stage_dir).
    fn stage<'a>(&'a self, stage: &str, dir: &'a Path) -> CheckpointFiles<'a> {
        match self {
            Self::Dir(_) => CheckpointFiles::Dir(dir),
            Self::Bundled(model) => CheckpointFiles::Memory { label: dir, files: if stage == "anchors" { model.anchors } else { model.links } },
        }
    }

    /// The folder of one stage, or the label standing for it.
    fn stage_dir(&self, stage: &str) -> PathBuf {
        self.root().join(stage)
    }

    /// Fails, naming the folder, where it lacks either checkpoint.
    fn check(&self) -> Result<()> {
        if let Self::Dir(dir) = self
            && (!dir.join("anchors").is_dir() || !dir.join("links").is_dir())
        {
            bail!(
                "no model at {} (it needs `anchors/` and `links/` checkpoints); pass --model DIR, set QUADLINK_MODEL, or train one with `cargo xtask train`",
                dir.display()
            );
        }
        Ok(())
    }

    /// Its decoding settings: `decoding.json`, or the defaults where a folder has none.
    fn decoding(&self) -> Result<Decoding> {
        match self {
            Self::Dir(dir) => Decoding::of_model(dir),
            Self::Bundled(model) => Decoding::parse(model.decoding, &self.decoding_path()),
        }
    }

    /// Where its decoding settings come from, for messages.
    fn decoding_path(&self) -> PathBuf {
        self.root().join(DECODING_FILE)
    }

    /// Stages I and II onto `device`.
    pub fn load(&self, device: &ql_models::burn::tensor::Device) -> Result<QuadLinkModel> {
        let (anchors, links) = (self.stage_dir("anchors"), self.stage_dir("links"));
        QuadLinkModel::load_from(self.stage("anchors", &anchors), self.stage("links", &links), device)
            .with_context(|| format!("loading the model in {}", self.describe()))
    }

    /// Stage II alone onto `device`.
    pub fn load_links(&self, device: &ql_models::burn::tensor::Device) -> Result<(ql_models::LinkModel, ql_models::LinkModelConfig)> {
        let dir = self.stage_dir("links");
        let (links, config, _) = ql_models::load_link_model_from(self.stage("links", &dir), device)
            .with_context(|| format!("loading the link model in {}", dir.display()))?;
        Ok((links, config))
    }
}

/// What `generate` made, for `demo` and the report.
pub struct Output {
    /// The mesh in the input's frame.
    pub mesh: PolyMesh,
    /// The report (`--json`).
    pub report: serde_json::Value,
    /// Stage I's vertices then centroids, in the input's frame.
    pub anchors: Vec<Point3<f64>>,
    /// How many of `anchors` are vertices.
    pub n_vertices: usize,
}

pub fn run(a: &Args) -> Result<()> {
    let meta = std::fs::metadata(&a.input).with_context(|| format!("reading {}", a.input.display()))?;
    let is_manifest = meta.is_file() && ql_mesh::MeshFormat::from_path(&a.input).is_err();
    if meta.is_dir() || is_manifest {
        return run_batch(a, is_manifest);
    }
    ensure!(a.shard.is_none() && !a.skip_existing, "--shard and --skip-existing apply to a directory or manifest input");
    refuse_overwrite(&a.output, &[&a.input])?;
    for extra in [&a.json, &a.anchors].into_iter().flatten() {
        refuse_overwrite(extra, &[&a.input])?;
        ensure!(extra != &a.output, "{} is named both as the output mesh and as another output", extra.display());
    }
    let start = Instant::now();
    let input = read_mesh(&a.input)?;
    let seconds_read = start.elapsed().as_secs_f64();
    let mut out = generate(&input, &a.input.display().to_string(), &a.options)?;
    out.report["seconds_read"] = json!(seconds_read);
    ensure_faces(&out, &a.input, a.allow_empty)?;
    warn_if_empty(&out);
    write_mesh(&a.output, &out.mesh)?;
    if let Some(path) = &a.anchors {
        let kinds: Vec<u8> = (0..out.anchors.len()).map(|i| u8::from(i >= out.n_vertices)).collect();
        write_atomic(path, |w| write_ply_labeled_points(w, &out.anchors, "kind", &kinds, PlyEncoding::Ascii))
            .with_context(|| format!("writing the anchors to {}", path.display()))?;
    }
    print_report(&out.report);
    if let Some(j) = &a.json {
        write_json(j, &out.report, &[&a.input])?;
    }
    Ok(())
}

/// Fails, with nothing written, when Stage III made no face, unless `allow_empty`.
fn ensure_faces(out: &Output, input: &Path, allow_empty: bool) -> Result<()> {
    ensure!(
        allow_empty || out.mesh.n_faces() > 0,
        "{}: stage III assembled no face from {} vertices and {} centroids, so nothing was written (--allow-empty writes the empty mesh and the report)",
        input.display(),
        out.n_vertices,
        out.anchors.len() - out.n_vertices
    );
    Ok(())
}

/// `generate` over a directory or manifest: the model loaded once, the inputs in path order
/// one after another (each uses every thread for its candidates), a failed input reported and
/// the rest run, and an error at the end if any failed.
fn run_batch(a: &Args, is_manifest: bool) -> Result<()> {
    ensure!(a.anchors.is_none(), "--anchors applies to a single input");
    let (root, mut files) = if is_manifest { crate::tri2quad::read_manifest(&a.input)? } else { (a.input.clone(), crate::tri2quad::list_meshes(&a.input)?) };
    files.sort();
    if let Some((i, n)) = a.shard {
        files = files.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, f)| f).collect();
    }
    ensure!(!files.is_empty(), "{}: no point cloud or mesh to generate from", a.input.display());
    // Each input's mesh, as OBJ under its relative path; two inputs that differ only in
    // their extension would write the same file.
    let outputs: Vec<PathBuf> = files.iter().map(|rel| rel.with_extension("obj")).collect();
    let mut seen = std::collections::BTreeMap::new();
    for (rel, out) in files.iter().zip(&outputs) {
        if let Some(other) = seen.insert(out, rel) {
            bail!("{} and {} would both be written to {}", other.display(), rel.display(), a.output.join(out).display());
        }
    }
    std::fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    if !is_manifest && a.output.canonicalize()? == a.input.canonicalize()? {
        bail!("refusing to write into the input directory {}", a.input.display());
    }
    if let Some(path) = &a.json {
        refuse_overwrite(path, &[&a.input])?;
    }
    let model = load(&a.options)?;
    let mut seconds_load = model.seconds_load;
    let mut entries = Vec::with_capacity(files.len());
    let (mut failures, mut skipped) = (0, 0);
    for (k, (rel, out_rel)) in files.iter().zip(&outputs).enumerate() {
        let (input, output) = (root.join(rel), a.output.join(out_rel));
        let label = format!("[{}/{}] {}", k + 1, files.len(), rel.display());
        if a.skip_existing && output.exists() {
            skipped += 1;
            eprintln!("{label}: {} is there, skipped", output.display());
            entries.push(json!({ "path": rel.to_string_lossy(), "output": out_rel.to_string_lossy(), "skipped": true }));
            continue;
        }
        let result = (|| -> Result<serde_json::Value> {
            refuse_overwrite(&output, &[&input])?;
            if let Some(parent) = output.parent() {
                std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
            }
            let start = Instant::now();
            let mesh = read_mesh(&input)?;
            let seconds_read = start.elapsed().as_secs_f64();
            let mut out = generate_with(&model, &mesh, &input.display().to_string(), &a.options)?;
            out.report["seconds_read"] = json!(seconds_read);
            // The one load, counted with the first input.
            out.report["seconds_load"] = json!(std::mem::take(&mut seconds_load));
            ensure_faces(&out, &input, a.allow_empty)?;
            warn_if_empty(&out);
            ql_mesh::write_mesh(&output, &out.mesh).with_context(|| format!("writing {}", output.display()))?;
            Ok(out.report)
        })();
        match result {
            Ok(mut report) => {
                let f = |key: &str| report[key].as_f64().map_or("-".to_string(), |v| format!("{v:.4}"));
                eprintln!("{label}: {} faces, QR {}, CD {} → {}", report["faces"], f("quad_ratio"), f("cd"), output.display());
                report["path"] = json!(rel.to_string_lossy());
                report["output"] = json!(out_rel.to_string_lossy());
                entries.push(report);
            }
            Err(e) => {
                failures += 1;
                eprintln!("{label}: error: {e:#}");
                entries.push(json!({ "path": rel.to_string_lossy(), "error": format!("{e:#}") }));
            }
        }
    }
    let skipped_note = if skipped > 0 { format!(" ({skipped} skipped: already there)") } else { String::new() };
    eprintln!("generated {} of {} meshes into {}{skipped_note}", entries.len() - failures - skipped, entries.len(), a.output.display());
    if let Some(path) = &a.json {
        write_json(path, &serde_json::Value::Array(entries), &[&a.input])?;
    }
    ensure!(failures == 0, "{failures} of {} inputs failed", files.len());
    Ok(())
}

fn warn_if_empty(out: &Output) {
    if out.mesh.n_faces() == 0 {
        eprintln!("warning: stage III assembled no face from {} vertices and {} centroids", out.n_vertices, out.anchors.len() - out.n_vertices);
    }
}

pub fn print_report(r: &serde_json::Value) {
    let f = |k: &str| r[k].as_f64().map_or("-".to_string(), |v| format!("{v:.4}"));
    println!(
        "anchors: {} vertices, {} centroids ({} tokens{})",
        r["vertices"],
        r["centroids"],
        r["tokens"],
        if r["finished"] == true { "" } else { ", stopped at the length limit" }
    );
    println!("faces: {} ({} quads, {} triangles, {} other); QR {}; centroids assembled {}", r["faces"], r["quads"], r["triangles"], r["ngons"], f("quad_ratio"), f("recon_rate"));
    if let Some(g) = r["goldberg"].as_object() {
        println!(
            "Goldberg T = {}: {} pentagons (12 expected), {} hexagons ({} expected), {} other faces; {}; {}",
            g["t"],
            g["pentagons"],
            g["hexagons"],
            g["hexagons_expected"],
            g["other_faces"],
            if g["closed_sphere"] == true { "closed, manifold, one component" } else { "not a closed manifold sphere" },
            if g["valid"] == true { "a valid Goldberg polyhedron" } else { "not a valid Goldberg polyhedron" }
        );
    }
    if r["candidates"].as_u64().is_some_and(|n| n > 1) {
        let d = r["candidate_cloud_cd"].as_array().and_then(|v| v.get(r["chosen"].as_u64()? as usize)?.as_f64());
        println!(
            "kept candidate {} of {} (seed {}): CD {} to the model's point cloud{}",
            r["chosen"].as_u64().map_or(0, |c| c + 1),
            r["candidates"],
            r["chosen_seed"],
            d.map_or("- (no candidate has a face)".to_string(), |d| format!("{d:.4}")),
            {
                let n = |k: &str| r[k].as_u64().map_or(0, |c| c + 1);
                // Reports written before the open-edge margin have no quad choice: the kept one.
                let quad_choice = if r["quad_choice"].is_null() { &r["chosen"] } else { &r["quad_choice"] };
                let quad = if quad_choice == &r["closest"] {
                    String::new()
                } else {
                    format!("the closest quad-dominant one (candidate {} is closer, within the quad margin {})", n("closest"), r["quad_margin"])
                };
                match (quad.is_empty(), quad_choice == &r["chosen"]) {
                    (true, true) => String::new(),
                    (false, true) => format!(", {quad}"),
                    (q, false) => format!(
                        ", the one with the fewest open edges within the open margin {} of candidate {}{}",
                        r["open_margin"],
                        n("quad_choice"),
                        if q { String::new() } else { format!(", {quad}") }
                    ),
                }
            }
        );
    }
    if let Some(fit) = r["fit"].as_object() {
        let g = |k: &str| fit.get(k).and_then(serde_json::Value::as_f64).map_or("-".into(), |x| format!("{x:.4}"));
        println!(
            "fitted to the model's point cloud (at most {} levels, {} iterations): mean distance {} → {}, vertices moved {} on average, {} at most",
            r["fit_radius"],
            r["fit_iterations"],
            g("mean_distance_before"),
            g("mean_distance_after"),
            g("mean_move"),
            g("largest_move")
        );
    }
    if !r["cd"].is_null() {
        println!("against the input (normalised to [-1, 1]^3): CD {}, HD {}", f("cd"), f("hd"));
    }
    let parts = [
        ("reading", "seconds_read"),
        ("model", "seconds_load"),
        ("point cloud", "seconds_cloud"),
        ("encoders", "seconds_encode"),
        ("stage I", "seconds_stage_1"),
        ("stage II", "seconds_stage_2"),
        ("stage III", "seconds_stage_3"),
        ("comparing", "seconds_compare"),
    ];
    // Reports of earlier versions, and the demo's (no file read), lack some of them.
    let parts: Vec<String> = parts.iter().filter(|(_, k)| r[*k].is_number()).map(|(label, k)| format!("{label} {}", f(k))).collect();
    println!("seconds: {}", parts.join(", "));
    if r["candidate_workers"].as_u64().is_some_and(|w| w > 1) {
        println!("(summed over the candidates, which ran {} at a time in {} s)", r["candidate_workers"], f("seconds_candidates"));
    }
}

/// Stages I–III on `input` (a mesh, sampled; or a cloud); `name` names it in errors.
/// The model `generate` draws from, loaded once, with its decoding settings (the model's,
/// overridden by the options).
#[derive(Debug)]
pub struct Loaded {
    source: ModelSource,
    decoding: Decoding,
    model: QuadLinkModel,
    seconds_load: f64,
}

/// Resolves, checks and loads the model the options name.
pub fn load(a: &Options) -> Result<Loaded> {
    let source = ModelSource::resolve(a.model.as_deref())?;
    source.check()?;
    let decoding = source.decoding()?.overridden(a);
    decoding.check().map_err(|e| anyhow::anyhow!("{e} (from the options or {})", source.decoding_path().display()))?;
    let backend = Backend::from_name(&a.backend)?;
    let device = backend.device()?;
    let bar = spinner("loading the model")?;
    let start = Instant::now();
    let model = source.load(&device)?;
    let seconds_load = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    Ok(Loaded { source, decoding, model, seconds_load })
}

/// Stages I–III on `input` with the model the options name, loaded for this one input.
pub fn generate(input: &PolyMesh, name: &str, a: &Options) -> Result<Output> {
    generate_with(&load(a)?, input, name, a)
}

/// Stages I–III on `input` with a loaded model.
pub fn generate_with(loaded: &Loaded, input: &PolyMesh, name: &str, a: &Options) -> Result<Output> {
    let Loaded { source, decoding: d, model, seconds_load } = loaded;
    let (d, seconds_load) = (*d, *seconds_load);
    let n_points = model.n_points();

    let start = Instant::now();

    // The model's frame: the input's bounding box scaled into [-1, 1]^3.
    let frame = Normalization::of_points(input.positions()).with_context(|| format!("{name}: no extent to normalise"))?;
    // A mesh input in the model's frame: sampled for the encoder, and compared at the end.
    let unit_input = if input.n_faces() > 0 { Some(frame.apply_mesh(input)?) } else { None };
    let (positions, normals): (Vec<Point3<f64>>, Vec<Vector3<f64>>) = if let Some(unit) = &unit_input {
        let s = sample_surface(unit, &SampleConfig { n_points, seed: a.seed })?;
        (s.points, s.normals)
    } else {
        let points: Vec<Point3<f64>> = input.positions().iter().map(|&p| frame.apply(p)).collect();
        let keep: Vec<usize> = if points.len() <= n_points { (0..points.len()).collect() } else { farthest_point_sampling(&points, n_points, 0)? };
        // Normals the file lacks are estimated at the kept points only, from the whole cloud.
        let normals = match input.normals() {
            Some(n) => keep.iter().map(|&i| n[i]).collect(),
            None => estimate_normals_at(&points, &keep, 16),
        };
        (keep.iter().map(|&i| points[i]).collect(), normals)
    };
    let cloud: Vec<f32> = positions.iter().zip(&normals).flat_map(|(p, n)| [p.x, p.y, p.z, n.x, n.y, n.z].map(|v| v as f32)).collect();
    // Normalising, and sampling the mesh or estimating normals and thinning the cloud.
    let seconds_cloud = start.elapsed().as_secs_f64();

    let config = AssemblyConfig {
        arities: a.arities.clone(),
        tolerance: CentroidTolerance::default().scaled(d.centroid_scale),
        refuse_overlaps: d.refuse_overlaps,
        ..AssemblyConfig::default()
    };
    let seeds = candidate_seeds(a.seed, d.candidates);
    // Both encoders depend on the cloud alone: they run once, and every candidate draws from
    // what they made.
    let bar = spinner("encoding the point cloud")?;
    let encoded = model.prepare(&cloud, a.topology.map(|t| t as f32 / T_MAX))?;
    bar.finish_and_clear();
    // Stages I–III of one candidate; it depends on nothing but its seed.
    let run = |seed: u64, decode_threads: usize| -> Result<Candidate> {
        let sampler = SamplerConfig::new().with_seed(seed).with_temperature(d.temperature).with_top_k(a.top_k).with_top_p(a.top_p).with_threads(decode_threads)
            .with_surface_radius((d.surface_radius > 0).then_some(d.surface_radius));
        let prediction = model.predict_from(&encoded, &sampler)?;
        let start = Instant::now();
        let p = &prediction;
        let retrieval = Retrieval::Embeddings { vertices: &p.vertex_embeddings, centroids: &p.centroid_embeddings, dim: p.dim };
        let assembly = assemble(&AssemblyInput { vertices: &p.vertices, centroids: &p.centroids, retrieval }, &config)?;
        // Predicted vertices no face uses are dropped (with exact duplicates; nothing is welded).
        let (unit_mesh, _) = clean(&assembly.mesh, &CleanConfig { weld_tolerance: 0.0 });
        let (unit_mesh, fit) = match d.fit_config() {
            Some(config) => {
                let (fitted, report) = fit_to_cloud(&unit_mesh, &positions, &normals, &config)
                    .with_context(|| format!("{name}: fitting a candidate to the point cloud (--fit-radius 0 leaves it out)"))?;
                (fitted, Some(report))
            }
            None => (unit_mesh, None),
        };
        let stats = mesh_stats(&unit_mesh);
        let (quad_ratio, open_edges) = (stats.quad_ratio, stats.boundary_edges);
        let score = if seeds.len() > 1 { cloud_distance(&unit_mesh, &positions, a.seed)? } else { None };
        let stage_3 = start.elapsed().as_secs_f64();
        Ok(Candidate { prediction, assembly, unit_mesh, score, quad_ratio, open_edges, stage_3, fit })
    };
    let start = Instant::now();
    let (workers, decode_threads) = candidate_workers(a.threads, seeds.len());
    let candidates = if workers == 1 {
        let mut out = Vec::with_capacity(seeds.len());
        for (i, &seed) in seeds.iter().enumerate() {
            let which = if seeds.len() > 1 { format!(" (candidate {} of {})", i + 1, seeds.len()) } else { String::new() };
            let bar = spinner(&format!("stages I–III: anchors, links and faces{which}"))?;
            out.push(run(seed, decode_threads)?);
            bar.finish_and_clear();
        }
        out
    } else {
        let bar = indicatif::ProgressBar::new(seeds.len() as u64)
            .with_style(indicatif::ProgressStyle::with_template(&format!("{{bar:40}} {{pos}}/{{len}} candidates (stages I–III, {workers} at a time), {{elapsed}}"))?);
        let out = run_parallel(&seeds, workers, |seed| run(seed, decode_threads), &bar)?;
        bar.finish_and_clear();
        out
    };
    let seconds_candidates = start.elapsed().as_secs_f64();
    let scores: Vec<Option<f64>> = candidates.iter().map(|c| c.score).collect();
    let quad_ratios: Vec<f64> = candidates.iter().map(|c| c.quad_ratio).collect();
    let open_edges: Vec<usize> = candidates.iter().map(|c| c.open_edges).collect();
    let seconds = candidates.iter().fold([0.0; 3], |s, c| [s[0] + c.prediction.seconds[0], s[1] + c.prediction.seconds[1], s[2] + c.stage_3]);
    let Choice { chosen, quad_choice, closest } = choose_candidate(&scores, &quad_ratios, &open_edges, d.quad_margin, d.open_margin);
    let Candidate { prediction: p, assembly, unit_mesh, fit, .. } = candidates.into_iter().nth(chosen).expect("choose_candidate picks one of the candidates");

    let start = Instant::now();
    let (cd, hd) = if let Some(unit) = unit_input.as_ref().filter(|_| unit_mesh.n_faces() > 0) {
        let bar = spinner("comparing with the input")?;
        let d = ql_eval::chamfer_hausdorff(&unit_mesh, unit, &ql_eval::ChamferConfig::default())?;
        bar.finish_and_clear();
        (Some(d.cd), Some(d.hd))
    } else {
        (None, None)
    };
    let seconds_compare = start.elapsed().as_secs_f64();
    let s = mesh_stats(&unit_mesh);
    // The Goldberg experiment's verdict, for a topology-conditioned run.
    let goldberg = a.topology.map(|t| {
        let g = ql_eval::goldberg_check(&unit_mesh);
        json!({
            "t": t,
            "valid": g.is_goldberg(t),
            "closed_sphere": g.is_closed_sphere(),
            "pentagons": g.pentagons,
            "hexagons": g.hexagons,
            "hexagons_expected": (10 * u64::from(t)).saturating_sub(10),
            "other_faces": g.other_faces,
            "boundary_edges": g.boundary_edges,
            "nonmanifold": g.nonmanifold,
            "components": g.components,
        })
    });
    let mut report = json!({
        "input": name,
        "model": source.describe(),
        "seed": a.seed,
        "temperature": d.temperature,
        "centroid_scale": d.centroid_scale,
        "surface_radius": d.surface_radius,
        "fit_radius": d.fit_radius,
        "fit_iterations": d.fit_iterations,
        // In the model's [-1, 1]^3 frame: the mean distance from the cloud to the kept mesh
        // before and after the fit, and how far its vertices moved.
        "fit": fit.as_ref().map(crate::fit::report_json),
        "guide_fallbacks": p.generated.guide_fallbacks,
        "tokens": p.generated.tokens.len(),
        "finished": p.generated.finished,
        "vertices": p.vertices.len(),
        "centroids": p.centroids.len(),
        "faces": s.faces,
        "quads": s.quads,
        "triangles": s.triangles,
        "ngons": s.ngons,
        "quad_ratio": s.quad_ratio,
        "recon_rate": assembly.recon_rate,
        "refuse_overlaps": d.refuse_overlaps,
        "overlapping_faces_refused": assembly.conflicts.overlapping_faces,
        "boundary_edges": s.boundary_edges,
        "cd": cd,
        "hd": hd,
        "candidates": seeds.len(),
        "chosen": chosen,
        "closest": closest,
        "quad_margin": d.quad_margin,
        "quad_choice": quad_choice,
        "open_margin": d.open_margin,
        "chosen_seed": seeds[chosen],
        "candidate_cloud_cd": scores,
        "candidate_quad_ratio": quad_ratios,
        "candidate_open_edges": open_edges,
        "seconds_stage_1": seconds[0],
        "seconds_stage_2": seconds[1],
        "seconds_stage_3": seconds[2],
        "seconds_candidates": seconds_candidates,
        "candidate_workers": workers,
        "goldberg": goldberg,
    });
    // Where the rest of the time went (beside json!'s literal, which is at its recursion limit).
    let seconds_encode = encoded.seconds().iter().sum::<f64>();
    for (key, seconds) in [("seconds_load", seconds_load), ("seconds_cloud", seconds_cloud), ("seconds_encode", seconds_encode), ("seconds_compare", seconds_compare)] {
        report[key] = json!(seconds);
    }
    let anchors = p.vertices.iter().chain(&p.centroids).map(|&q| frame.invert(q)).collect();
    Ok(Output { mesh: frame.invert_mesh(&unit_mesh)?, report, anchors, n_vertices: p.vertices.len() })
}

/// The file in a model folder with the decoding settings the model was evaluated with.
pub const DECODING_FILE: &str = "decoding.json";

/// Decoding settings: the built-in defaults, a model folder's `decoding.json`, and the
/// command-line options, each overriding the one before.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Decoding {
    /// Softmax temperature of the anchor tokens (0: greedy).
    pub temperature: f64,
    /// Anchor sequences drawn; the mesh closest to the encoder's cloud is kept.
    pub candidates: usize,
    /// Factor on Stage III's centroid tolerances.
    pub centroid_scale: f64,
    /// Radius of the surface guide in quantisation levels; 0: no guide.
    pub surface_radius: u16,
    /// How much farther from the cloud than the closest candidate a quad-dominant one may be
    /// and still be kept over it (relative); 0: the closest is kept.
    pub quad_margin: f64,
    /// How much farther from the cloud than the quad margin's choice a candidate (on the same
    /// side of QR 0.7) with fewer open edges may be and still be kept over it (relative); 0:
    /// open edges are not weighed (where a `decoding.json` does not say).
    pub open_margin: f64,
    /// How far (quantisation levels, each axis) the vertices may move to fit the cloud; 0: no fit.
    pub fit_radius: u16,
    /// Iterations of the fit (10 where a `decoding.json` does not say).
    pub fit_iterations: u16,
    /// Stage III refuses faces that overlap admitted ones (false where a `decoding.json` does
    /// not say).
    pub refuse_overlaps: bool,
}

impl Default for Decoding {
    fn default() -> Self {
        Self { temperature: 0.5, candidates: 1, centroid_scale: 1.0, surface_radius: 0, quad_margin: 0.0, open_margin: 0.0, fit_radius: 0, fit_iterations: 10, refuse_overlaps: false }
    }
}

impl Decoding {
    /// The settings of the model in `dir`: its `decoding.json`, or the defaults without one.
    pub fn of_model(dir: &Path) -> Result<Self> {
        let path = dir.join(DECODING_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => Self::parse(&bytes, &path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
        }
    }

    /// The settings in the JSON `bytes` of a `decoding.json`; `path` names it in errors.
    fn parse(bytes: &[u8], path: &Path) -> Result<Self> {
        serde_json::from_slice(bytes).with_context(|| format!("{}: not a decoding file", path.display()))
    }

    fn overridden(mut self, a: &Options) -> Self {
        self.temperature = a.temperature.unwrap_or(self.temperature);
        self.candidates = a.candidates.unwrap_or(self.candidates);
        self.centroid_scale = a.centroid_scale.unwrap_or(self.centroid_scale);
        self.surface_radius = a.surface_radius.unwrap_or(self.surface_radius);
        self.quad_margin = a.quad_margin.unwrap_or(self.quad_margin);
        self.open_margin = a.open_margin.unwrap_or(self.open_margin);
        self.fit_radius = a.fit_radius.unwrap_or(self.fit_radius);
        self.fit_iterations = a.fit_iterations.unwrap_or(self.fit_iterations);
        self.refuse_overlaps = a.refuse_overlaps.unwrap_or(self.refuse_overlaps);
        self
    }

    /// The fit these settings ask for, in the model's frame (a level is 2 / 1024): matches up
    /// to twice the radius apart. `None` for no fit.
    fn fit_config(&self) -> Option<FitConfig> {
        let within = FitConfig::within(f64::from(self.fit_radius) * 2.0 / f64::from(ql_mesh::LEVELS));
        (self.fit_radius > 0).then_some(FitConfig { iterations: usize::from(self.fit_iterations), ..within })
    }

    /// Why these settings cannot be used, if they cannot.
    pub fn check(&self) -> Result<(), String> {
        if !(self.temperature >= 0.0 && self.temperature.is_finite()) {
            return Err(format!("the temperature must be a finite number ≥ 0, not {}", self.temperature));
        }
        if self.candidates == 0 {
            return Err("--candidates must be at least 1".into());
        }
        if self.candidates > 1 && self.temperature == 0.0 {
            return Err(format!("--candidates {} needs a temperature above 0 (greedy decoding draws the same sequence every time)", self.candidates));
        }
        if !(self.centroid_scale > 0.0 && self.centroid_scale.is_finite()) {
            return Err(format!("--centroid-scale must be a positive number, not {}", self.centroid_scale));
        }
        if !(self.quad_margin >= 0.0 && self.quad_margin.is_finite()) {
            return Err(format!("--quad-margin must be a finite number ≥ 0, not {}", self.quad_margin));
        }
        if !(self.open_margin >= 0.0 && self.open_margin.is_finite()) {
            return Err(format!("--open-margin must be a finite number ≥ 0, not {}", self.open_margin));
        }
        if u32::from(self.surface_radius) >= ql_mesh::LEVELS {
            return Err(format!("--surface-radius must be below {} levels, not {}", ql_mesh::LEVELS, self.surface_radius));
        }
        if u32::from(self.fit_radius) >= ql_mesh::LEVELS {
            return Err(format!("--fit-radius must be below {} levels, not {}", ql_mesh::LEVELS, self.fit_radius));
        }
        if self.fit_iterations == 0 {
            return Err("--fit-iterations must be at least 1 (--fit-radius 0 turns the fit off)".into());
        }
        Ok(())
    }
}

/// The sampler seeds of `n` candidates: `seed` itself first (so one candidate is the plain
/// run), then a stream drawn from it.
fn candidate_seeds(seed: u64, n: usize) -> Vec<u64> {
    let mut rng = ql_mesh::Rng::seed_from_u64(seed);
    std::iter::once(seed).chain(std::iter::repeat_with(|| rng.next_u64())).take(n).collect()
}

/// The quad ratio from which a mesh counts as quad-dominant (the paper's and ql-eval's).
const QUAD_DOMINANT: f64 = 0.7;

/// Which candidate [`choose_candidate`] keeps, and the ones its rules started from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Choice {
    /// The candidate kept.
    chosen: usize,
    /// The quad margin's choice, before the open-edge margin.
    quad_choice: usize,
    /// The closest to the cloud.
    closest: usize,
}

/// Which candidate to keep, from each candidate's distance (`None`: no face), quad ratio and
/// open edges (edges of one face only). The closest is the first of the smallest distance (a
/// candidate without faces only when none has any). With `quad_margin` > 0, the closest
/// quad-dominant candidate whose distance is at most `(1 + quad_margin)` times that is
/// preferred, when there is one. With `open_margin` > 0, the candidate with the fewest open
/// edges (then the closest) is kept among those on the same side of the
/// quad-dominance line as that choice whose distance is at most `(1 + open_margin)` times its
/// distance.
fn choose_candidate(scores: &[Option<f64>], quad_ratios: &[f64], open_edges: &[usize], quad_margin: f64, open_margin: f64) -> Choice {
    let closest_among = |admit: &dyn Fn(usize) -> bool| {
        let mut best: Option<(f64, usize)> = None;
        for (i, s) in scores.iter().enumerate() {
            if let Some(s) = *s
                && admit(i)
                && best.is_none_or(|(b, _)| s < b)
            {
                best = Some((s, i));
            }
        }
        best
    };
    let Some((nearest, closest)) = closest_among(&|_| true) else {
        return Choice { chosen: 0, quad_choice: 0, closest: 0 };
    };
    let dominant = |i: usize| quad_ratios[i] >= QUAD_DOMINANT;
    let quad_choice = if quad_margin == 0.0 {
        closest
    } else {
        let limit = nearest * (1.0 + quad_margin);
        closest_among(&|i| dominant(i) && scores[i].is_some_and(|s| s <= limit)).map_or(closest, |(_, i)| i)
    };
    let mut chosen = quad_choice;
    if open_margin > 0.0 {
        let limit = scores[quad_choice].expect("the quad choice has a distance") * (1.0 + open_margin);
        for (i, s) in scores.iter().enumerate() {
            if let Some(s) = *s
                && s <= limit
                && dominant(i) == dominant(quad_choice)
                && (open_edges[i], s) < (open_edges[chosen], scores[chosen].expect("the kept candidate has a distance"))
            {
                chosen = i;
            }
        }
    }
    Choice { chosen, quad_choice, closest }
}

/// Chamfer distance between a candidate mesh (20,000 seeded surface samples) and the points
/// the encoder was given, both in the model's frame; `None` for a mesh without faces.
fn cloud_distance(mesh: &PolyMesh, cloud: &[Point3<f64>], seed: u64) -> Result<Option<f64>> {
    if mesh.n_faces() == 0 {
        return Ok(None);
    }
    let samples = sample_surface(mesh, &SampleConfig { n_points: 20_000, seed }).context("sampling a candidate mesh")?;
    Ok(Some(ql_eval::point_cloud_distance(&samples.points, cloud)?.cd))
}

/// One candidate's Stages I–III.
struct Candidate {
    prediction: ql_models::Prediction,
    assembly: ql_assembly::Assembly,
    unit_mesh: PolyMesh,
    /// Chamfer distance to the encoder's cloud (`None` with one candidate or without faces).
    score: Option<f64>,
    quad_ratio: f64,
    /// Edges of one face only (for the report, so that other choices can be replayed).
    open_edges: usize,
    /// Stage III, the fit and the score, in seconds.
    stage_3: f64,
    /// What the fit did (`None` without one).
    fit: Option<FitReport>,
}

/// How `n` candidates share `threads` (0: one per core): candidates run side by side, one
/// per worker, and the threads left over split each one's anchor decoding (which gives the
/// same logits on any count). The nano preset's decoding and Stage III scale worse over
/// threads than independent candidates do.
fn candidate_workers(threads: usize, n: usize) -> (usize, usize) {
    let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get) } else { threads };
    let workers = threads.min(n).max(1);
    (workers, if workers == 1 { threads } else { (threads / workers).max(1) })
}

/// `run` over `seeds` on a pool of `workers` threads, the results in the seeds' order (so the
/// choice among them does not depend on the count); the first error in that order is returned.
fn run_parallel<T: Send>(seeds: &[u64], workers: usize, run: impl Fn(u64) -> Result<T> + Sync, bar: &indicatif::ProgressBar) -> Result<Vec<T>> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(workers).build().context("starting the candidates' threads")?;
    let results: Vec<Result<T>> = pool.install(|| {
        seeds
            .par_iter()
            .map(|&seed| {
                let r = run(seed);
                bar.inc(1);
                r
            })
            .collect()
    });
    results.into_iter().enumerate().map(|(i, r)| r.with_context(|| format!("candidate {} of {}", i + 1, seeds.len()))).collect()
}

/// The demo's shape, bundled in the binary: a cylinder with quad sides and triangle-fan caps
/// (CC0), one of the 47,476 training shapes of the shipped model (`docs/MODEL.md`).
/// `docs/RESULTS.md` measures the model on shapes it has not seen.
const DEMO_SHAPE: &str = include_str!("../assets/demo.obj");

/// Arguments of `quadlink demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Folder for `input.obj`, `input.png`, `output.obj`, `output.png` and `report.json`
    /// (created; the demo's own files in it are replaced).
    #[arg(short, long, default_value = "quadlink-demo")]
    output: PathBuf,
    #[command(flatten)]
    options: Options,
}

pub fn demo(a: &DemoArgs) -> Result<()> {
    let input = ql_mesh::io::read_obj(DEMO_SHAPE.as_bytes(), Path::new("demo.obj"))?.mesh;
    // A missing model is reported before anything is said about the shape.
    ModelSource::resolve(a.options.model.as_deref())?.check()?;
    eprintln!("the demo shape is one of the shipped model's training shapes (see docs/MODEL.md)");
    let out = generate(&input, "the bundled demo shape", &a.options)?;
    warn_if_empty(&out);
    std::fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    let config = ql_mesh::RenderConfig::default();
    let file = |name: &str| a.output.join(name);
    write_mesh(&file("input.obj"), &input)?;
    ql_mesh::render(&input, &config).write_png(&file("input.png"))?;
    write_mesh(&file("output.obj"), &out.mesh)?;
    ql_mesh::render(&out.mesh, &config).write_png(&file("output.png"))?;
    write_json(&file("report.json"), &out.report, &[])?;
    print_report(&out.report);
    println!("wrote input.obj, input.png (the shape), output.obj, output.png (the generated mesh: quads blue, triangles orange) and report.json in {}", a.output.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_run_side_by_side_and_leftover_threads_split_their_decoding() {
        assert_eq!(candidate_workers(1, 16), (1, 1));
        assert_eq!(candidate_workers(2, 16), (2, 1));
        assert_eq!(candidate_workers(2, 1), (1, 2));
        assert_eq!(candidate_workers(8, 3), (3, 2));
        assert!(candidate_workers(0, 4).0 >= 1);
    }

    #[test]
    fn parallel_candidates_come_back_in_order_and_the_first_failure_in_order_is_reported() {
        let bar = indicatif::ProgressBar::hidden();
        let seeds: Vec<u64> = (0..9).collect();
        // Later seeds finish first, so the order is the slots', not the finishing order.
        let slow_first = |s: u64| -> Result<u64> {
            std::thread::sleep(std::time::Duration::from_millis(2 * (9 - s)));
            Ok(s * 10)
        };
        assert_eq!(run_parallel(&seeds, 3, slow_first, &bar).unwrap(), (0..9).map(|s| s * 10).collect::<Vec<_>>());
        let fails = |s: u64| -> Result<u64> { if s == 4 || s == 6 { bail!("seed {s} failed") } else { Ok(s) } };
        let e = format!("{:#}", run_parallel(&seeds, 2, fails, &bar).unwrap_err());
        assert!(e.contains("candidate 5 of 9") && e.contains("seed 4 failed"), "{e}");
    }

    #[test]
    fn the_fit_radius_is_in_levels_of_the_models_frame_and_zero_turns_it_off() {
        assert_eq!(Decoding::default().fit_config(), None);
        let c = Decoding { fit_radius: 32, ..Decoding::default() }.fit_config().unwrap();
        assert_eq!((c.iterations, c.max_move, c.reject_distance), (10, 0.0625, 0.125));
        assert!(Decoding { fit_radius: 1024, ..Decoding::default() }.check().unwrap_err().contains("--fit-radius"));
        let c = Decoding { fit_radius: 32, fit_iterations: 30, ..Decoding::default() }.fit_config().unwrap();
        assert_eq!((c.iterations, c.max_move), (30, 0.0625));
        assert!(Decoding { fit_radius: 32, fit_iterations: 0, ..Decoding::default() }.check().unwrap_err().contains("--fit-iterations"));
        // A decoding file written before the setting existed fits ten times, as it was made with.
        let old: Decoding = serde_json::from_str(r#"{"temperature": 0.5, "candidates": 64, "fit_radius": 32}"#).unwrap();
        assert_eq!(old.fit_config().unwrap().iterations, 10);
        // Nor does it refuse overlapping faces, which it was made without.
        assert!(!old.refuse_overlaps);
    }

    /// The kept and the closest candidate without the open-edge margin.
    fn pick(scores: &[Option<f64>], quad_ratios: &[f64], margin: f64) -> (usize, usize) {
        let c = choose_candidate(scores, quad_ratios, &vec![0; scores.len()], margin, 0.0);
        assert_eq!(c.chosen, c.quad_choice, "no open-edge margin: the quad margin's choice is kept");
        (c.chosen, c.closest)
    }

    #[test]
    fn the_closest_candidate_is_kept_without_a_margin() {
        let scores = [Some(0.05), Some(0.04), None, Some(0.04)];
        let qr = [1.0, 0.5, 1.0, 1.0];
        // The first of the smallest distance, quad-dominant or not.
        assert_eq!(pick(&scores, &qr, 0.0), (1, 1));
        // A candidate without faces is kept only when every candidate is without.
        assert_eq!(pick(&[None, Some(0.2)], &[1.0, 0.0], 0.0), (1, 1));
        assert_eq!(pick(&[None, None], &[0.0, 0.0], 0.5), (0, 0));
        // One candidate: its distance is not computed.
        assert_eq!(pick(&[None], &[0.2], 0.1), (0, 0));
    }

    #[test]
    fn a_quad_dominant_candidate_within_the_margin_is_preferred() {
        let scores = [Some(0.050), Some(0.040), Some(0.043), Some(0.041)];
        let qr = [1.0, 0.5, 0.9, 0.69];
        // 0.043 ≤ 0.040 × 1.1; candidate 3 is closer but not quad-dominant.
        assert_eq!(pick(&scores, &qr, 0.1), (2, 1));
        // Out of reach at 5%: the closest stays.
        assert_eq!(pick(&scores, &qr, 0.05), (1, 1));
        // At 30% both quad-dominant ones are in reach: the closer of them.
        assert_eq!(pick(&scores, &qr, 0.3), (2, 1));
        // No quad-dominant candidate at all: the closest.
        assert_eq!(pick(&scores, &[0.1; 4], 10.0), (1, 1));
        // The closest is quad-dominant: it stays, whatever the margin.
        assert_eq!(pick(&scores, &[0.0, 0.7, 1.0, 1.0], 10.0), (1, 1));
        // A faceless candidate is never preferred.
        assert_eq!(pick(&[Some(0.04), None], &[0.2, 1.0], 10.0), (0, 0));
    }

    #[test]
    fn fewer_open_edges_win_within_the_open_margin_on_the_same_side_of_the_quad_line() {
        let scores = [Some(0.050), Some(0.040), Some(0.043), Some(0.041), Some(0.046), None];
        let qr = [1.0, 0.5, 0.9, 0.69, 0.8, 1.0];
        let open = [0, 30, 20, 5, 10, 0];
        let choose = |quad: f64, open_margin: f64| {
            let c = choose_candidate(&scores, &qr, &open, quad, open_margin);
            (c.chosen, c.quad_choice, c.closest)
        };
        // No open margin: the quad margin's choice (2, at 0.043 within 10% of 0.040).
        assert_eq!(choose(0.1, 0.0), (2, 2, 1));
        // Within 10% of 0.043 (≤ 0.0473): candidate 4 has fewer open edges and is quad-dominant;
        // 3 has fewer still but is not; 0 is closed but too far; the faceless 5 never counts.
        assert_eq!(choose(0.1, 0.1), (4, 2, 1));
        // 5%: 0.046 is out of reach (0.04515), so candidate 2 stays.
        assert_eq!(choose(0.1, 0.05), (2, 2, 1));
        // Wide enough for candidate 0: closed, quad-dominant.
        assert_eq!(choose(0.1, 0.2), (0, 2, 1));
        // Without the quad margin the closest (1, not quad-dominant) is the start: only 3 is on
        // its side within 10% and has fewer open edges.
        assert_eq!(choose(0.0, 0.1), (3, 1, 1));
        // Ties in open edges go to the closer.
        let c = choose_candidate(&[Some(0.04), Some(0.041), Some(0.0405)], &[1.0; 3], &[7, 3, 3], 0.0, 0.1);
        assert_eq!((c.chosen, c.quad_choice, c.closest), (2, 0, 0));
        assert!(Decoding { open_margin: -1.0, ..Decoding::default() }.check().unwrap_err().contains("--open-margin"));
        assert!(Decoding { open_margin: f64::NAN, ..Decoding::default() }.check().unwrap_err().contains("--open-margin"));
    }
}
