//! `cargo xtask bench generate [--runs N] [--quadlink BIN] [--no-docs]`: times `quadlink
//! generate` with the shipped model and its decoding settings, end to end, on point clouds of
//! 10,000 to 1,000,000 points (PLY with normals, and XYZ without, whose normals are estimated)
//! and on meshes of 288 and 51,200 faces (sampled, and compared with the output at the end).
//! Wall time of the whole process, the median of N runs, and where it went (the report's
//! `seconds_*` figures of the median run), into `docs/BENCHMARKS.md`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use ql_mesh::{PolyMesh, read_mesh, write_mesh};

use crate::bench::{TimedRuns, build_release_quadlink, machine, path, quadlink, target_dir, update_section};

pub(crate) const USAGE: &str = "usage: cargo xtask bench generate [--runs N] [--quadlink BIN] [--no-docs]";

/// One input: what it is, and its file.
struct Case {
    label: String,
    input: PathBuf,
}

pub fn run(args: &[&str]) -> Result<()> {
    let TimedRuns { runs, bin, docs } = TimedRuns::parse(args, USAGE)?;
    let build = if bin.is_some() { "the binary given with `--quadlink`" } else { "release build" };
    let bin = match bin {
        Some(b) => b,
        // The default features: the learned stages, and so the compiled-in model.
        None => build_release_quadlink(&[])?,
    };
    let dir = target_dir().join("xtask-bench").join("generate");
    std::fs::create_dir_all(&dir)?;
    let cases = cases(&bin, &dir)?;

    let mut table = String::from(
        "| input | runs | min (s) | median (s) | max (s) | reading | model | point cloud | encoders | stages I–III (64 candidates) | comparing | rest |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for case in &cases {
        let (out, report) = (dir.join("out.obj"), dir.join("report.json"));
        let mut timed = Vec::with_capacity(runs);
        for _ in 0..runs {
            let start = Instant::now();
            quadlink(&bin, &["generate", path(&case.input)?, "-o", path(&out)?, "--json", path(&report)?])?;
            let wall = start.elapsed().as_secs_f64();
            let text = std::fs::read_to_string(&report).with_context(|| format!("reading {}", report.display()))?;
            let r: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{} is not JSON", report.display()))?;
            timed.push((wall, r));
        }
        timed.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (wall, r) = &timed[timed.len() / 2];
        let part = |key: &str| r[key].as_f64().with_context(|| format!("no `{key}` in quadlink generate's report {}", report.display()));
        let parts = [part("seconds_read")?, part("seconds_load")?, part("seconds_cloud")?, part("seconds_candidates")?, part("seconds_compare")?];
        // Reports from before the encoders ran once for all candidates have no `seconds_encode`
        // (their encoders are in the candidates' time).
        let encode = r["seconds_encode"].as_f64();
        let rest = wall - parts.iter().sum::<f64>() - encode.unwrap_or(0.0);
        let compare = if r["cd"].is_null() { "–".to_string() } else { format!("{:.3}", parts[4]) };
        let encode = encode.map_or("–".to_string(), |s| format!("{s:.3}"));
        let row = format!(
            "| {} | {runs} | {:.3} | {wall:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {encode} | {:.3} | {compare} | {rest:.3} |\n",
            case.label,
            timed[0].0,
            timed[timed.len() - 1].0,
            parts[0],
            parts[1],
            parts[2],
            parts[3],
        );
        print!("{row}");
        table.push_str(&row);
    }
    table.push_str(&format!(
        "\nCommand: `cargo xtask bench generate --runs {runs}` ({build}; wall time of the whole `quadlink generate INPUT -o OUT.obj --json REPORT` process with the compiled-in model and its `decoding.json`: 64 candidates, two at a time; the other columns are the median run's `seconds_*` figures: reading the file, loading the model, normalising and sampling the mesh or estimating normals and thinning the cloud to 2,048 points, both stages' encoders (once, shared by the candidates), the candidates' stages I–III, the CD/HD against a mesh input, and the rest: starting, choosing, writing). Machine: {}.\n",
        machine()
    ));
    if docs { update_section("generate", &table) } else { Ok(()) }
}

/// The inputs, written once into `dir`: the default torus of `quadlink primitive` (288 quads)
/// and a 320 × 160 one as meshes, and clouds of 10k, 100k and 1M points of the first (seed 0)
/// as PLY with normals and, for the two larger, as XYZ without.
fn cases(bin: &Path, dir: &Path) -> Result<Vec<Case>> {
    let mut cases = Vec::new();
    let torus = dir.join("torus.obj");
    if !torus.exists() {
        quadlink(bin, &["primitive", "torus", "-o", path(&torus)?])?;
    }
    for (points, name) in [(10_000usize, "10k"), (100_000, "100k"), (1_000_000, "1m")] {
        let ply = dir.join(format!("torus-{name}.ply"));
        if !ply.exists() {
            quadlink(bin, &["sample", path(&torus)?, "-o", path(&ply)?, "--points", &points.to_string()])?;
        }
        cases.push(Case { label: format!("cloud, {points} points with normals (PLY, `quadlink sample` of the torus)"), input: ply.clone() });
        if points >= 100_000 {
            let xyz = dir.join(format!("torus-{name}.xyz"));
            if !xyz.exists() {
                let cloud = read_mesh(&ply)?;
                write_mesh(&xyz, &PolyMesh::new(cloud.positions().to_vec(), Vec::new())?)?;
            }
            cases.push(Case { label: format!("cloud, {points} points without normals (XYZ; normals estimated)"), input: xyz });
        }
    }
    cases.push(Case { label: "mesh, `quadlink primitive torus` (288 quads)".into(), input: torus });
    let large = dir.join("torus-320x160.obj");
    if !large.exists() {
        quadlink(bin, &["primitive", "torus", "--major-segments", "320", "--minor-segments", "160", "-o", path(&large)?])?;
    }
    cases.push(Case { label: "mesh, `quadlink primitive torus --major-segments 320 --minor-segments 160` (51,200 quads)".into(), input: large });
    Ok(cases)
}
