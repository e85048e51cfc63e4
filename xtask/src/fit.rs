//! `cargo xtask bench fit [--runs N] [--quadlink BIN] [--no-docs]`: times `quadlink fit` (the
//! vertex fit `generate --fit-radius` runs on its candidates) on meshes whose vertices were
//! moved off their surface, fitted back to 20,000 points of the original: two jittered tori
//! (1,152 and 51,200 quads, from `quadlink primitive --jitter`) and, where `data/artist` has been
//! built, its two largest training meshes, each vertex moved up to 0.01 on every axis (seeded).
//! Wall time of the whole process, the median of N runs, into `docs/BENCHMARKS.md`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use ql_mesh::nalgebra::Vector3;
use ql_mesh::{PolyMesh, Rng, read_mesh, write_mesh};

use crate::bench::{TimedRuns, build_quadlink, json_number, machine, path, quadlink, root, target_dir, update_section};

/// How far, on each axis, an artist mesh's vertices are moved before the fit: about five of the
/// 1,024 quantisation levels of its [-1, 1]^3 frame.
const ARTIST_JITTER: f64 = 0.01;

/// One mesh to fit: what it is, the moved mesh, the mesh it is fitted to, its face count.
struct Case {
    label: String,
    moved: PathBuf,
    reference: PathBuf,
    faces: usize,
}

pub(crate) const USAGE: &str = "usage: cargo xtask bench fit [--runs N] [--quadlink BIN] [--no-docs]";

pub fn run(args: &[&str]) -> Result<()> {
    let TimedRuns { runs, bin, docs } = TimedRuns::parse(args, USAGE)?;
    let bin = match bin {
        Some(b) => b,
        None => build_quadlink()?,
    };
    let dir = target_dir().join("xtask-bench").join("fit");
    std::fs::create_dir_all(&dir)?;
    let mut cases = Vec::new();
    for (major, minor) in [(48, 24), (320, 160)] {
        cases.push(torus_case(&bin, &dir, major, minor)?);
    }
    cases.extend(artist_cases(&dir, 2)?);

    let mut table = String::from("| mesh | faces | runs | min (s) | median (s) | max (s) | mean distance before → after |\n|---|---|---|---|---|---|---|\n");
    for case in &cases {
        let out = dir.join("fitted.obj");
        let mut seconds = Vec::with_capacity(runs);
        let mut report = String::new();
        for _ in 0..runs {
            let start = Instant::now();
            report = quadlink(&bin, &["fit", path(&case.moved)?, "--to", path(&case.reference)?, "-o", path(&out)?, "--json"])?;
            seconds.push(start.elapsed().as_secs_f64());
        }
        seconds.sort_by(f64::total_cmp);
        let distance = |key| json_number(&report, key).with_context(|| format!("no {key} in quadlink fit's report: {report}"));
        let row = format!(
            "| {} | {} | {runs} | {:.3} | {:.3} | {:.3} | {:.6} → {:.6} |\n",
            case.label,
            case.faces,
            seconds[0],
            seconds[seconds.len() / 2],
            seconds[seconds.len() - 1],
            distance("mean_distance_before")?,
            distance("mean_distance_after")?,
        );
        print!("{row}");
        table.push_str(&row);
    }
    table.push_str(&format!(
        "\nCommand: `cargo xtask bench fit --runs {runs}` (release build; wall time of the whole `quadlink fit MOVED --to ORIGINAL -o OUT --json` process: reading both meshes, sampling 20,000 points of the original, ten rounds, writing). Machine: {}.\n",
        machine()
    ));
    if docs { update_section("fit", &table) } else { Ok(()) }
}

/// A `major × minor` torus and the same torus with every vertex moved by up to 0.3 of the mean
/// edge length (seed 1).
fn torus_case(bin: &Path, dir: &Path, major: usize, minor: usize) -> Result<Case> {
    let reference = dir.join(format!("torus-{major}x{minor}.obj"));
    let moved = dir.join(format!("torus-{major}x{minor}-jitter.obj"));
    let (major_s, minor_s) = (major.to_string(), minor.to_string());
    let shape = ["torus", "--major-segments", major_s.as_str(), "--minor-segments", minor_s.as_str()];
    if !reference.exists() {
        quadlink(bin, &[&["primitive", "-o", path(&reference)?], &shape[..]].concat())?;
    }
    if !moved.exists() {
        quadlink(bin, &[&["primitive", "-o", path(&moved)?, "--jitter", "0.3", "--jitter-seed", "1"], &shape[..]].concat())?;
    }
    let label = format!("`quadlink primitive torus --major-segments {major} --minor-segments {minor}`, `--jitter 0.3 --jitter-seed 1`");
    Ok(Case { label, moved, reference, faces: major * minor })
}

/// The `count` largest training meshes of `data/artist` (by faces, then id), each with its
/// vertices moved by up to [`ARTIST_JITTER`] on every axis (seed 1); none when the dataset has
/// not been built.
fn artist_cases(dir: &Path, count: usize) -> Result<Vec<Case>> {
    let data = root().join("data/artist");
    let manifest = data.join("manifest.tsv");
    if !manifest.exists() {
        println!("no {}: the artist meshes are left out (`cargo xtask data artist` builds them)", manifest.display());
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&manifest).with_context(|| format!("reading {}", manifest.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty manifest")?.split('\t').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("{} has no `{name}` column", manifest.display()));
    let (id, split, file, faces) = (column("id")?, column("split")?, column("file")?, column("faces")?);
    let mut rows: Vec<(usize, &str, &str)> = Vec::new();
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split('\t').collect();
        ensure!(f.len() == header.len(), "{} line {}: {} fields, the header has {}", manifest.display(), n + 2, f.len(), header.len());
        if f[split] == "train" {
            let count = f[faces].parse().with_context(|| format!("{} line {}: faces `{}` is not a count", manifest.display(), n + 2, f[faces]))?;
            rows.push((count, f[id], f[file]));
        }
    }
    rows.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(b.1)));
    let mut cases = Vec::new();
    for &(faces, id, file) in rows.iter().take(count) {
        let reference = data.join(file);
        let moved = dir.join(format!("{id}-jitter.obj"));
        let mesh = read_mesh(&reference)?;
        let mut rng = Rng::seed_from_u64(1);
        let mut offset = || ARTIST_JITTER * (2.0 * rng.next_f64() - 1.0);
        let positions = mesh.positions().iter().map(|p| p + Vector3::new(offset(), offset(), offset())).collect();
        write_mesh(&moved, &PolyMesh::new(positions, mesh.faces().map(<[u32]>::to_vec).collect())?)?;
        cases.push(Case { label: format!("`data/artist` {id} (train split), vertices moved up to {ARTIST_JITTER}"), moved, reference, faces });
    }
    Ok(cases)
}
