//! `quadlink tri2quad`: one mesh, or a directory or manifest of meshes in parallel.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use ql_mesh::read_mesh;
use ql_mesh::verify::PolygonCheck;
use ql_tri2quad::{Report, Strategy, Tri2QuadConfig, tri_to_quad};
use rayon::prelude::*;
use serde_json::{Value, json};

use crate::output::{refuse_overwrite, write_json, write_mesh};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A mesh, a directory of meshes (searched recursively), or a manifest: a text file listing
    /// one mesh path per line (relative to the manifest; `#` starts a comment).
    input: PathBuf,
    /// Output mesh, or output directory for a directory or manifest input.
    #[arg(short, long)]
    output: PathBuf,
    /// Greedy matching (heaviest first) instead of the exact global matching.
    #[arg(long)]
    greedy: bool,
    /// Smallest corner angle of a merged quad, degrees.
    #[arg(long, default_value_t = 30.0)]
    angle_min: f64,
    /// Largest corner angle of a merged quad, degrees.
    #[arg(long, default_value_t = 140.0)]
    angle_max: f64,
    /// Largest fold across either diagonal of a merged quad, degrees.
    #[arg(long, default_value_t = 45.0)]
    dihedral_max: f64,
    /// Weight of the angle quality term.
    #[arg(long, default_value_t = 0.8)]
    alpha_angle: f64,
    /// Weight of the alignment term.
    #[arg(long, default_value_t = 0.2)]
    alpha_align: f64,
    /// Write the report as JSON here (for a batch: one entry per mesh).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the matching graph (one vertex per face, integer weights) in the `p edge` format,
    /// for reference solvers (single-file input only).
    #[arg(long)]
    dump_graph: Option<PathBuf>,
    /// Process only every n-th input, starting at i (`i/n`, 0 ≤ i < n), to spread a batch over
    /// machines.
    #[arg(long, value_parser = parse_shard)]
    shard: Option<(usize, usize)>,
    /// For a directory or manifest, leave out the meshes whose output is already there
    /// (outputs are written whole or not at all, so an interrupted batch resumes where it
    /// stopped).
    #[arg(long)]
    skip_existing: bool,
}

pub(crate) fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("expected i/n")?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| "bad i")?, n.parse().map_err(|_| "bad n")?);
    if n == 0 || i >= n {
        return Err(format!("need 0 ≤ i < n, got {i}/{n}"));
    }
    Ok((i, n))
}

fn config(a: &Args) -> Tri2QuadConfig {
    Tri2QuadConfig {
        check: PolygonCheck { angle_min_deg: a.angle_min, angle_max_deg: a.angle_max, dihedral_max_deg: a.dihedral_max, ..PolygonCheck::default() },
        alpha_angle: a.alpha_angle,
        alpha_align: a.alpha_align,
        strategy: if a.greedy { Strategy::Greedy } else { Strategy::Global },
        certify: true,
    }
}

/// The JSON report of one mesh.
fn report_json(r: &Report, n_faces: usize, quads: usize, triangles: usize, oep: Option<f64>) -> Value {
    json!({
        "oep": oep,
        "faces": n_faces,
        "quads": quads,
        "triangles": triangles,
        "quad_ratio": if n_faces == 0 { 0.0 } else { quads as f64 / n_faces as f64 },
        "merged": r.merged,
        "input_triangles": r.input_triangles,
        "candidates": r.candidates,
        "valid_candidates": r.valid,
        "rejected": {
            "normals": r.rejected.normals,
            "degenerate": r.rejected.degenerate,
            "angle": r.rejected.angle,
            "convexity": r.rejected.convexity,
            "dihedral": r.rejected.dihedral,
        },
        "flipped": r.flipped,
        "objective": r.objective,
        "objective_int": r.objective_int,
        "optimal": r.optimal,
        "seconds": r.seconds.total,
        "phase_seconds": {
            "candidates": r.seconds.candidates,
            "weights": r.seconds.weights,
            "matching": r.seconds.matching,
            "output": r.seconds.output,
        },
    })
}

/// Converts one file and returns its JSON report.
fn convert(input: &Path, output: &Path, config: &Tri2QuadConfig, quiet: bool, dump_graph: Option<&Path>) -> Result<Value> {
    refuse_overwrite(output, &[input])?;
    let mesh = read_mesh(input)?;
    let out = tri_to_quad(&mesh, config).with_context(|| format!("converting {}", input.display()))?;
    if let Some(path) = dump_graph {
        refuse_overwrite(path, &[input])?;
        ql_mesh::io::write_atomic(path, |w| {
            use std::io::Write;
            writeln!(w, "p edge {} {}", out.graph.n_vertices(), out.graph.edges().len())?;
            for &(u, v, weight) in out.graph.edges() {
                writeln!(w, "e {} {} {weight}", u + 1, v + 1)?;
            }
            Ok(())
        })?;
    }
    let count = |k: usize| out.mesh.faces().filter(|f| f.len() == k).count();
    let (quads, triangles) = (count(4), count(3));
    if quiet {
        ql_mesh::write_mesh(output, &out.mesh).with_context(|| format!("writing {}", output.display()))?;
    } else {
        write_mesh(output, &out.mesh)?;
    }
    Ok(report_json(&out.report, out.mesh.n_faces(), quads, triangles, ql_mesh::opposite_edge_parallelism(&out.mesh)))
}

pub fn run(a: &Args) -> Result<()> {
    let config = config(a);
    let meta = std::fs::metadata(&a.input).with_context(|| format!("reading {}", a.input.display()))?;
    let is_manifest = meta.is_file() && ql_mesh::MeshFormat::from_path(&a.input).is_err();
    if meta.is_file() && !is_manifest {
        ensure!(a.shard.is_none() && !a.skip_existing, "--shard and --skip-existing apply to a directory or manifest input");
        let report = convert(&a.input, &a.output, &config, false, a.dump_graph.as_deref())?;
        print_summary(&report);
        if let Some(path) = &a.json {
            write_json(path, &report, &[&a.input])?;
        }
        return Ok(());
    }
    ensure!(a.dump_graph.is_none(), "--dump-graph applies to a single mesh");
    let (root, mut files) = if is_manifest { read_manifest(&a.input)? } else { (a.input.clone(), list_meshes(&a.input)?) };
    files.sort();
    if let Some((i, n)) = a.shard {
        files = files.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, f)| f).collect();
    }
    let listed = files.len();
    if a.skip_existing {
        files.retain(|rel| !a.output.join(rel).exists());
        if files.len() < listed {
            eprintln!("{} of {listed} meshes have their output in {} already; skipped", listed - files.len(), a.output.display());
        }
    }
    std::fs::create_dir_all(&a.output).with_context(|| format!("creating {}", a.output.display()))?;
    if !is_manifest && a.output.canonicalize()? == a.input.canonicalize()? {
        bail!("refusing to write into the input directory {}", a.input.display());
    }
    let bar = ProgressBar::new(files.len() as u64)
        .with_style(ProgressStyle::with_template("{bar:40} {pos}/{len} meshes, {elapsed} elapsed, ETA {eta}")?);
    let results: Vec<(PathBuf, Result<Value>)> = files
        .par_iter()
        .map(|rel| {
            let input = root.join(rel);
            let output = a.output.join(rel);
            let result = output
                .parent()
                .map_or(Ok(()), std::fs::create_dir_all)
                .map_err(anyhow::Error::from)
                .and_then(|()| convert(&input, &output, &config, true, None));
            bar.inc(1);
            (rel.clone(), result)
        })
        .collect();
    bar.finish_and_clear();
    let mut entries = Vec::with_capacity(results.len());
    let mut failures = 0;
    for (rel, result) in results {
        match result {
            Ok(mut report) => {
                report["path"] = json!(rel.to_string_lossy());
                entries.push(report);
            }
            Err(e) => {
                failures += 1;
                eprintln!("error: {}: {e:#}", rel.display());
                entries.push(json!({ "path": rel.to_string_lossy(), "error": format!("{e:#}") }));
            }
        }
    }
    eprintln!("converted {} of {} meshes into {}", entries.len() - failures, entries.len(), a.output.display());
    if let Some(path) = &a.json {
        write_json(path, &Value::Array(entries), &[&a.input])?;
    }
    ensure!(failures == 0, "{failures} meshes failed");
    Ok(())
}

fn print_summary(r: &Value) {
    println!(
        "quads {} triangles {} quad_ratio {:.4} objective {:.6} optimal {} seconds {:.3}",
        r["quads"], r["triangles"], r["quad_ratio"].as_f64().unwrap_or(0.0), r["objective"].as_f64().unwrap_or(0.0), r["optimal"], r["seconds"].as_f64().unwrap_or(0.0)
    );
}

/// Mesh files under `dir`, recursively, as paths relative to it.
pub(crate) fn list_meshes(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        for entry in std::fs::read_dir(dir.join(&rel)).with_context(|| format!("listing {}", dir.join(&rel).display()))? {
            let entry = entry?;
            let path = rel.join(entry.file_name());
            if entry.file_type()?.is_dir() {
                stack.push(path);
            } else if ql_mesh::MeshFormat::from_path(&path).is_ok() {
                out.push(path);
            }
        }
    }
    Ok(out)
}

/// The manifest's folder and its listed paths.
pub(crate) fn read_manifest(path: &Path) -> Result<(PathBuf, Vec<PathBuf>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let root = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut files = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let p = PathBuf::from(line);
        ql_mesh::MeshFormat::from_path(&p).with_context(|| format!("{}: line {}", path.display(), i + 1))?;
        ensure!(p.is_relative(), "{}: line {}: manifest paths are relative to the manifest", path.display(), i + 1);
        files.push(p);
    }
    Ok((root, files))
}

/// `quadlink matching GRAPH`: the exact maximum-weight matching of a graph file
/// (`p edge N M`, then `e U V W` lines, 1-based), with its certificate.
pub fn matching(path: &Path, greedy: bool) -> Result<()> {
    use ql_tri2quad::matching::{Graph, greedy_matching, max_weight_matching, verify_optimal};
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let graph = Graph::parse_edge_format(&text).with_context(|| format!("parsing {}", path.display()))?;
    let start = std::time::Instant::now();
    let (weight, optimal) = if greedy {
        (greedy_matching(&graph).weight, None)
    } else {
        let (m, duals) = max_weight_matching(&graph);
        (m.weight, Some(verify_optimal(&graph, &m, &duals).is_ok()))
    };
    let seconds = start.elapsed().as_secs_f64();
    println!("{}", json!({ "vertices": graph.n_vertices(), "edges": graph.edges().len(), "weight": weight, "optimal": optimal, "seconds": seconds }));
    Ok(())
}
