//! `cargo xtask data artist | goldberg | primitives`: dataset folders for training and
//! evaluation, built by calling the `quadlink` binary.
//!
//! Every builder runs each mesh through the same curation, in parallel, and writes
//! `OUT/meshes/ID.obj`, `OUT/manifest.tsv` (one row per mesh: id, split, file, package, version,
//! source, license, author, counts, curation, fingerprint, params), `OUT/rejected.tsv` (every
//! source left out, with why) and `OUT/dataset.json` (the command, the filters and the counts).
//! The folder is built as `OUT.partial` and renamed into place at the end, so a failed or
//! interrupted build leaves no half dataset under `OUT`. Nothing depends on the thread count:
//! results are collected by source and de-duplicated in source order.
//!
//! Curation of one source:
//! 1. `quadlink clean --normalize --json` (read leniently: OBJ faces and AC3D polygons that
//!    cannot be faces are dropped and counted; weld, drop degenerate and duplicate faces and
//!    unused vertices; scale into `[-1, 1]^3`). The report carries the shape's fingerprint.
//! 2. Filters: face count in `[--min-faces, --max-faces]`, at most `--max-anchors` vertices +
//!    faces (the paper's "up to 10k points"), no non-manifold edge, a source bounding-box
//!    diagonal of at least `--min-diagonal` (in the source's units).
//! 3. Triangle-only meshes become quad-dominant through `quadlink tri2quad` (exact matching),
//!    as the paper curates its data; meshes that already have quads or n-gons keep them as
//!    authored.
//! 4. De-duplication by fingerprint, the first source in sorted order kept.
//! 5. The split: `test` when the fingerprint modulo 100 is below `--test-percent` (artist,
//!    primitives; a property of the shape, not of the run), the five unseen classes for Goldberg.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail, ensure};
use serde_json::Value;

use crate::bench::{build_quadlink, root};

pub(crate) const USAGE: &str = "usage: cargo xtask data artist [--packages P,Q] [--source PKG:PATH]... [--limit N] [--debs DIR] [--reserved FILE]
                        | data goldberg [--classes 100] [--test-classes 5] [--rotations 4] [--max-t 324]
                        | data primitives [--count 500]
       common: [--out DIR] [--force] [--jobs N] [--seed S] [--test-percent 5] [--min-faces 4] [--max-faces 5000]
               [--max-anchors 10000] [--min-diagonal 1e-3] [--allow-nonmanifold] [--quadlink BIN]";

/// The Debian packages `data artist` reads by default.
const ARTIST_PACKAGES: [&str; 4] = ["sweethome3d-furniture", "flightgear-data-base", "flightgear-data-models", "crrcsim-data"];

pub fn run(args: &[&str]) -> Result<()> {
    let (kind, rest) = args.split_first().context(USAGE)?;
    let opts = Options::parse(kind, rest)?;
    match *kind {
        "artist" => artist(&opts),
        "goldberg" => goldberg(&opts),
        "primitives" => primitives(&opts),
        _ => bail!("{USAGE}"),
    }
}

/// Command-line options of every builder (each uses the ones that apply to it).
#[derive(Clone, Debug)]
struct Options {
    command: String,
    out: PathBuf,
    force: bool,
    jobs: usize,
    seed: u64,
    filters: Filters,
    quadlink: Option<PathBuf>,
    packages: Vec<String>,
    sources: Vec<String>,
    limit: Option<usize>,
    debs: PathBuf,
    reserved: PathBuf,
    classes: usize,
    test_classes: usize,
    rotations: usize,
    /// Largest Goldberg `T` (324, the paper's range; smaller for sequences a tiny model takes).
    max_t: u32,
    count: usize,
}

#[derive(Clone, Debug, serde::Serialize)]
struct Filters {
    min_faces: usize,
    max_faces: usize,
    max_anchors: usize,
    min_diagonal: f64,
    allow_nonmanifold: bool,
    test_percent: u64,
}

impl Options {
    fn parse(kind: &str, args: &[&str]) -> Result<Self> {
        let mut o = Options {
            command: std::iter::once(format!("cargo xtask data {kind}")).chain(args.iter().map(|a| (*a).to_string())).collect::<Vec<_>>().join(" "),
            out: root().join("data").join(kind),
            force: false,
            jobs: std::thread::available_parallelism().map_or(2, usize::from),
            seed: 0,
            filters: Filters { min_faces: 4, max_faces: 5000, max_anchors: 10_000, min_diagonal: 1e-3, allow_nonmanifold: false, test_percent: 5 },
            quadlink: None,
            packages: ARTIST_PACKAGES.iter().map(|p| (*p).to_string()).collect(),
            sources: Vec::new(),
            limit: None,
            debs: root().join("data").join("debs"),
            reserved: root().join("../shared/data/reserved-eval.tsv"),
            classes: 100,
            test_classes: 5,
            rotations: 4,
            max_t: 324,
            count: 500,
        };
        let mut it = args.iter();
        while let Some(&flag) = it.next() {
            let mut value = || it.next().copied().with_context(|| format!("{flag} needs a value\n{USAGE}"));
            fn num<T: std::str::FromStr>(flag: &str, v: &str) -> Result<T> {
                v.parse().map_err(|_| anyhow::anyhow!("{flag}: `{v}` is not a valid number"))
            }
            match flag {
                "--out" => o.out = PathBuf::from(value()?),
                "--force" => o.force = true,
                "--jobs" => o.jobs = num(flag, value()?)?,
                "--seed" => o.seed = num(flag, value()?)?,
                "--test-percent" => o.filters.test_percent = num(flag, value()?)?,
                "--min-faces" => o.filters.min_faces = num(flag, value()?)?,
                "--max-faces" => o.filters.max_faces = num(flag, value()?)?,
                "--max-anchors" => o.filters.max_anchors = num(flag, value()?)?,
                "--min-diagonal" => o.filters.min_diagonal = num(flag, value()?)?,
                "--allow-nonmanifold" => o.filters.allow_nonmanifold = true,
                "--quadlink" => o.quadlink = Some(PathBuf::from(value()?)),
                "--packages" => o.packages = value()?.split(',').map(str::to_string).collect(),
                "--source" => o.sources.push(value()?.to_string()),
                "--limit" => o.limit = Some(num(flag, value()?)?),
                "--debs" => o.debs = PathBuf::from(value()?),
                "--reserved" => o.reserved = PathBuf::from(value()?),
                "--classes" => o.classes = num(flag, value()?)?,
                "--test-classes" => o.test_classes = num(flag, value()?)?,
                "--rotations" => o.rotations = num(flag, value()?)?,
                "--max-t" => o.max_t = num(flag, value()?)?,
                "--count" => o.count = num(flag, value()?)?,
                _ => bail!("unknown option `{flag}`\n{USAGE}"),
            }
        }
        ensure!(o.jobs >= 1, "--jobs must be at least 1");
        ensure!(o.filters.test_percent <= 100, "--test-percent must be at most 100");
        Ok(o)
    }

    fn quadlink(&self) -> Result<PathBuf> {
        match &self.quadlink {
            Some(bin) => Ok(bin.clone()),
            None => build_quadlink(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The reserved evaluation list.

/// `reserved-eval.tsv`: `package<TAB>path` rows (a catalog's model as `CATALOG.sh3f!INNER`),
/// plus its header's rule that any FlightGear `.ac` whose file name equals a listed one's is
/// reserved too.
#[derive(Debug)]
pub(crate) struct Reserved {
    file: PathBuf,
    /// (package, path) → line number.
    entries: HashMap<(String, String), usize>,
    /// File names of the FlightGear `.ac` entries → line number.
    flightgear_names: HashMap<String, usize>,
}

impl Reserved {
    pub(crate) fn read(file: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(file).with_context(|| {
            format!("reading the reserved evaluation list {} (pass --reserved FILE; the builders never run without it)", file.display())
        })?;
        Self::parse(&text, file)
    }

    pub(crate) fn parse(text: &str, file: &Path) -> Result<Self> {
        let mut entries = HashMap::new();
        let mut flightgear_names = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((package, path)) = line.split_once('\t') else {
                bail!("{}:{line_no}: expected `package<TAB>path`, found `{line}`", file.display());
            };
            let path = normalise_source(path.trim());
            ensure!(!package.trim().is_empty() && !path.is_empty(), "{}:{line_no}: empty package or path", file.display());
            if package.starts_with("flightgear-data-") && path.ends_with(".ac") {
                flightgear_names.entry(file_name(&path).to_string()).or_insert(line_no);
            }
            entries.insert((package.trim().to_string(), path), line_no);
        }
        ensure!(!entries.is_empty(), "{}: lists no reserved file", file.display());
        Ok(Self { file: file.to_path_buf(), entries, flightgear_names })
    }

    /// The line of the list that reserves `path` of `package`, if one does.
    pub(crate) fn line_of(&self, package: &str, path: &str) -> Option<usize> {
        let path = normalise_source(path);
        if let Some(&line) = self.entries.get(&(package.to_string(), path.clone())) {
            return Some(line);
        }
        let outer = path.split('!').next().unwrap_or(&path);
        if package.starts_with("flightgear-data-") && outer.ends_with(".ac") && !path.contains('!') {
            return self.flightgear_names.get(file_name(outer)).copied();
        }
        None
    }

    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }
}

/// A source path without a leading `./` or `/`.
fn normalise_source(path: &str) -> String {
    path.trim_start_matches("./").trim_start_matches('/').to_string()
}

fn file_name(path: &str) -> &str {
    path.rsplit('/').next().unwrap_or(path)
}

// ---------------------------------------------------------------------------------------------
// Curation of one mesh.

/// Where a mesh comes from and what is known of it before curation.
#[derive(Clone, Debug)]
struct Source {
    package: String,
    version: String,
    /// Path inside the package (`…/X.sh3f!inner.obj` for a catalog model), or the generator call.
    source: String,
    license: String,
    author: String,
    /// Generator parameters, `-` for artist meshes.
    params: String,
    /// What to read: a file (or `catalog!inner`), or `None` when `generate` makes it.
    input: Option<PathBuf>,
    /// `quadlink` arguments that write the mesh (`-o PATH` is appended).
    generate: Vec<String>,
    /// A fixed split (Goldberg's unseen classes); `None` splits by fingerprint.
    split: Option<&'static str>,
    /// Stem of the mesh's id.
    stem: String,
}

impl Source {
    /// A mesh the `quadlink` generators make (CC0), written by the arguments `generate`.
    fn generated(generate: Vec<String>, params: String, stem: String, split: Option<&'static str>) -> Self {
        Source {
            package: "generated".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            source: format!("quadlink {}", generate.join(" ")),
            license: "CC0-1.0".into(),
            author: "QuadLink-rs generators".into(),
            params,
            input: None,
            generate,
            split,
            stem,
        }
    }
}

#[derive(Clone, Debug)]
struct Curated {
    file: PathBuf,
    fingerprint: u64,
    vertices: u64,
    faces: u64,
    triangles: u64,
    quads: u64,
    ngons: u64,
    quad_ratio: f64,
    curation: &'static str,
    dropped_faces: u64,
}

fn field(v: &Value, key: &str) -> Result<u64> {
    v.get(key).and_then(Value::as_u64).with_context(|| format!("report lacks `{key}`"))
}

fn call(bin: &Path, args: &[&std::ffi::OsStr]) -> std::result::Result<String, String> {
    let out = Command::new(bin).args(args).stdin(Stdio::null()).output().map_err(|e| format!("running {}: {e}", bin.display()))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        let err = String::from_utf8_lossy(&out.stderr);
        let line = err.lines().find(|l| l.starts_with("error:")).or_else(|| err.trim().lines().last()).unwrap_or("failed");
        Err(line.trim_start_matches("error:").trim().to_string())
    }
}

/// Runs the curation of one source in `work`; `Ok(Err(reason))` when a filter or a reader
/// refuses it.
/// A refusal: a short code (counted in `dataset.json`) and the details (in `rejected.tsv`).
type Refusal = (&'static str, String);

/// What curating one source gave: a mesh, a refusal, or a failure of the tooling itself.
type Outcome = Result<std::result::Result<Curated, Refusal>>;

fn curate(bin: &Path, src: &Source, work: &Path, filters: &Filters) -> Outcome {
    let os = |s: &str| std::ffi::OsString::from(s);
    let input = match &src.input {
        Some(p) => p.clone(),
        None => {
            let raw = work.join("raw.obj");
            let mut args: Vec<std::ffi::OsString> = src.generate.iter().map(|a| os(a)).collect();
            args.extend([os("-o"), raw.clone().into_os_string()]);
            let refs: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsString::as_os_str).collect();
            if let Err(e) = call(bin, &refs) {
                bail!("`quadlink {}` failed: {e}", src.generate.join(" "));
            }
            raw
        }
    };
    let cleaned = work.join("clean.obj");
    let report = match call(bin, &[os("clean").as_os_str(), input.as_os_str(), os("-o").as_os_str(), cleaned.as_os_str(), os("--normalize").as_os_str(), os("--json").as_os_str()]) {
        Ok(json) => serde_json::from_str::<Value>(&json).context("parsing `quadlink clean --json`")?,
        Err(e) => return Ok(Err(("unreadable", e))),
    };
    let faces = field(&report, "faces")? as usize;
    let vertices = field(&report, "vertices")? as usize;
    let diagonal = report.get("bbox_diagonal").and_then(Value::as_f64).unwrap_or(0.0);
    if faces < filters.min_faces {
        return Ok(Err(("too-few-faces", format!("{faces} faces after cleaning (minimum {})", filters.min_faces))));
    }
    if faces > filters.max_faces {
        return Ok(Err(("too-many-faces", format!("{faces} faces after cleaning (maximum {})", filters.max_faces))));
    }
    if vertices + faces > filters.max_anchors {
        return Ok(Err(("too-many-anchors", format!("{} anchors (vertices + faces; maximum {})", vertices + faces, filters.max_anchors))));
    }
    if diagonal < filters.min_diagonal {
        return Ok(Err(("tiny-extent", format!("bounding-box diagonal {diagonal:.3e} (minimum {:.1e})", filters.min_diagonal))));
    }
    let Some(fingerprint) = report.get("fingerprint").and_then(Value::as_str).and_then(|h| u64::from_str_radix(h, 16).ok()) else {
        return Ok(Err(("no-fingerprint", "no faces or zero extent".into())));
    };
    let info = |file: &Path| -> Result<Value> {
        let json = call(bin, &[os("info").as_os_str(), file.as_os_str(), os("--json").as_os_str()]).map_err(|e| anyhow::anyhow!("quadlink info {}: {e}", file.display()))?;
        serde_json::from_str(&json).context("parsing `quadlink info --json`")
    };
    let stats = info(&cleaned)?;
    let nonmanifold = field(&stats, "nonmanifold_edges")?;
    if nonmanifold > 0 && !filters.allow_nonmanifold {
        return Ok(Err(("non-manifold", format!("{nonmanifold} non-manifold edges"))));
    }
    let triangle_only = field(&stats, "quads")? == 0 && field(&stats, "ngons")? == 0;
    let (file, stats, curation) = if triangle_only {
        let merged = work.join("final.obj");
        if let Err(e) = call(bin, &[os("tri2quad").as_os_str(), cleaned.as_os_str(), os("-o").as_os_str(), merged.as_os_str()]) {
            bail!("quadlink tri2quad on {} failed: {e}", src.source);
        }
        let stats = info(&merged)?;
        (merged, stats, "tri2quad")
    } else {
        (cleaned, stats, "as-authored")
    };
    Ok(Ok(Curated {
        file,
        fingerprint,
        vertices: field(&stats, "vertices")?,
        faces: field(&stats, "faces")?,
        triangles: field(&stats, "triangles")?,
        quads: field(&stats, "quads")?,
        ngons: field(&stats, "ngons")?,
        quad_ratio: stats.get("quad_ratio").and_then(Value::as_f64).unwrap_or(0.0),
        curation,
        dropped_faces: field(&report, "dropped_faces")?,
    }))
}

/// Curates every source on `jobs` threads and writes the dataset folder.
fn build(opts: &Options, kind: &str, sources: Vec<Source>, mut summary: serde_json::Map<String, Value>) -> Result<()> {
    let bin = opts.quadlink()?;
    let partial = opts.out.with_extension("partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial).with_context(|| format!("removing the stale {}", partial.display()))?;
    }
    let work_root = partial.join("work");
    std::fs::create_dir_all(partial.join("meshes")).with_context(|| format!("creating {}", partial.display()))?;

    let progress = indicatif::ProgressBar::new(sources.len() as u64)
        .with_style(indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} meshes, {per_sec}, ETA {eta}")?.progress_chars("=> "))
        .with_prefix(format!("data {kind}"));
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Outcome>>> = Mutex::new((0..sources.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.min(sources.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= sources.len() {
                        break;
                    }
                    let work = work_root.join(i.to_string());
                    let outcome = std::fs::create_dir_all(&work).map_err(anyhow::Error::from).and_then(|()| curate(&bin, &sources[i], &work, &opts.filters));
                    results.lock().unwrap()[i] = Some(outcome);
                    progress.inc(1);
                }
            });
        }
    });
    progress.finish_and_clear();
    let results = results.into_inner().unwrap();

    let mut manifest = String::from("id\tsplit\tfile\tpackage\tversion\tsource\tlicense\tauthor\tvertices\tfaces\ttriangles\tquads\tngons\tquad_ratio\tcuration\tfingerprint\tparams\n");
    let mut rejected = String::from("package\tsource\treason\tdetails\n");
    let mut seen: HashMap<u64, String> = HashMap::new();
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    let mut ids: HashSet<String> = HashSet::new();
    let (mut kept, mut test, mut curated_by_tri2quad, mut dropped_faces) = (0usize, 0usize, 0usize, 0u64);
    for (src, outcome) in sources.iter().zip(results) {
        let outcome = outcome.context("a worker stopped early")?.with_context(|| format!("curating {} of {}", src.source, src.package))?;
        let c = match outcome {
            Ok(c) => c,
            Err((code, details)) => {
                *reasons.entry(code.to_string()).or_default() += 1;
                writeln!(rejected, "{}\t{}\t{code}\t{}", tsv(&src.package), tsv(&src.source), tsv(&details))?;
                continue;
            }
        };
        if let Some(first) = seen.get(&c.fingerprint) {
            *reasons.entry("duplicate".into()).or_default() += 1;
            writeln!(rejected, "{}\t{}\tduplicate\tthe same shape as {first}", tsv(&src.package), tsv(&src.source))?;
            continue;
        }
        let mut id = format!("{}-{:08x}", sanitise(&src.stem), c.fingerprint >> 32);
        while !ids.insert(id.clone()) {
            id.push('x');
        }
        seen.insert(c.fingerprint, id.clone());
        let split = src.split.unwrap_or(if c.fingerprint % 100 < opts.filters.test_percent { "test" } else { "train" });
        let file = format!("meshes/{id}.obj");
        std::fs::rename(&c.file, partial.join(&file)).with_context(|| format!("moving {} into the dataset", c.file.display()))?;
        writeln!(
            manifest,
            "{id}\t{split}\t{file}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{:.4}\t{}\t{:016x}\t{}",
            tsv(&src.package),
            tsv(&src.version),
            tsv(&src.source),
            tsv(&src.license),
            tsv(&src.author),
            c.vertices,
            c.faces,
            c.triangles,
            c.quads,
            c.ngons,
            c.quad_ratio,
            c.curation,
            c.fingerprint,
            tsv(&src.params)
        )?;
        kept += 1;
        test += usize::from(split == "test");
        curated_by_tri2quad += usize::from(c.curation == "tri2quad");
        dropped_faces += c.dropped_faces;
    }
    std::fs::remove_dir_all(&work_root)?;
    std::fs::write(partial.join("manifest.tsv"), &manifest)?;
    std::fs::write(partial.join("rejected.tsv"), &rejected)?;
    summary.insert("kind".into(), kind.into());
    summary.insert("command".into(), opts.command.clone().into());
    summary.insert("filters".into(), serde_json::to_value(&opts.filters)?);
    summary.insert("sources".into(), sources.len().into());
    summary.insert("meshes".into(), kept.into());
    summary.insert("train".into(), (kept - test).into());
    summary.insert("test".into(), test.into());
    summary.insert("curated_by_tri2quad".into(), curated_by_tri2quad.into());
    summary.insert("unreadable_faces_dropped".into(), dropped_faces.into());
    summary.insert("rejected".into(), serde_json::to_value(&reasons)?);
    summary.insert("manifest_fnv1a64".into(), format!("{:016x}", fnv1a(manifest.as_bytes())).into());
    std::fs::write(partial.join("dataset.json"), serde_json::to_string_pretty(&Value::Object(summary.clone()))? + "\n")?;

    if opts.out.exists() {
        ensure!(opts.force, "{} exists; pass --force to replace it (the new dataset is complete in {})", opts.out.display(), partial.display());
        let old = opts.out.with_extension("old");
        if old.exists() {
            std::fs::remove_dir_all(&old)?;
        }
        std::fs::rename(&opts.out, &old)?;
        std::fs::rename(&partial, &opts.out)?;
        std::fs::remove_dir_all(&old)?;
    } else {
        if let Some(parent) = opts.out.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::rename(&partial, &opts.out)?;
    }
    println!("{}: {kept} meshes ({} train, {test} test) from {} sources; rejected: {reasons:?}", opts.out.display(), kept - test, sources.len());
    Ok(())
}

/// 64-bit FNV-1a, the manifest's content hash (recorded in training runs).
pub(crate) fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// A TSV field: tabs and line breaks become spaces.
fn tsv(s: &str) -> String {
    s.replace(['\t', '\n', '\r'], " ")
}

/// An id stem: ASCII letters, digits, `-` and `_`, at most 40 characters.
fn sanitise(s: &str) -> String {
    let t: String = s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).take(40).collect();
    if t.is_empty() { "mesh".into() } else { t }
}

// ---------------------------------------------------------------------------------------------
// Artist meshes from Debian packages.

fn artist(opts: &Options) -> Result<()> {
    let reserved = Reserved::read(&opts.reserved)?;
    // Refuse reserved sources before downloading anything.
    let mut wanted: Vec<(String, String)> = Vec::new();
    for s in &opts.sources {
        let (package, path) = s.split_once(':').with_context(|| format!("--source takes PACKAGE:PATH, not `{s}`"))?;
        if let Some(line) = reserved.line_of(package, path) {
            bail!(
                "{package}:{path} is reserved for independent evaluation ({} line {line}); the dataset builder never includes it",
                reserved.file.display()
            );
        }
        wanted.push((package.to_string(), normalise_source(path)));
    }
    let packages: Vec<String> = if wanted.is_empty() {
        opts.packages.clone()
    } else {
        let mut p: Vec<String> = wanted.iter().map(|(p, _)| p.clone()).collect();
        p.dedup();
        p
    };
    let bin = opts.quadlink()?;
    let mut sources = Vec::new();
    let mut reserved_skipped = 0usize;
    let mut package_info = serde_json::Map::new();
    for package in &packages {
        let (dir, version) = fetch_package(&opts.debs, package)?;
        let copyright = package_copyright(&dir, package);
        let (license, author) = parse_copyright(&copyright, "");
        package_info.insert(package.clone(), serde_json::json!({ "version": version, "license": license, "author": author }));
        let mut files = Vec::new();
        walk(&dir, &mut files)?;
        files.sort();
        for file in files {
            let rel = normalise_source(&file.strip_prefix(&dir)?.to_string_lossy());
            let stem = file.file_stem().map_or(String::new(), |s| s.to_string_lossy().into_owned());
            let (license, author) = if rel.ends_with(".sh3f") { parse_copyright(&copyright, &stem) } else { (license.clone(), author.clone()) };
            let base = Source {
                package: package.clone(),
                version: version.clone(),
                source: rel.clone(),
                license,
                author,
                params: "-".into(),
                input: Some(file.clone()),
                generate: Vec::new(),
                split: None,
                stem: file.file_stem().map_or("mesh".into(), |s| s.to_string_lossy().into_owned()),
            };
            if rel.ends_with(".ac") {
                if reserved.line_of(package, &rel).is_some() {
                    reserved_skipped += 1;
                } else {
                    sources.push(base);
                }
            } else if rel.ends_with(".sh3f") {
                let json = call(&bin, &["catalog".as_ref(), file.as_os_str(), "--json".as_ref()])
                    .map_err(|e| anyhow::anyhow!("listing {}: {e}", file.display()))?;
                let catalog: Value = serde_json::from_str(&json)?;
                for piece in catalog["pieces"].as_array().context("catalog JSON lacks `pieces`")? {
                    let model = piece["model"].as_str().context("piece without `model`")?;
                    let source = format!("{rel}!{model}");
                    if reserved.line_of(package, &source).is_some() {
                        reserved_skipped += 1;
                        continue;
                    }
                    let mut s = base.clone();
                    s.input = Some(PathBuf::from(format!("{}!{model}", file.display())));
                    s.source = source;
                    s.stem = Path::new(model).file_stem().map_or("mesh".into(), |s| s.to_string_lossy().into_owned());
                    if let Some(l) = piece["license"].as_str() {
                        s.license = l.to_string();
                    }
                    if let Some(a) = piece["creator"].as_str() {
                        s.author = a.to_string();
                    }
                    sources.push(s);
                }
            }
        }
    }
    if !wanted.is_empty() {
        let known: HashSet<(String, String)> = sources.iter().map(|s| (s.package.clone(), s.source.clone())).collect();
        for w in &wanted {
            ensure!(known.contains(w), "--source {}:{} is not a mesh of that package", w.0, w.1);
        }
        sources.retain(|s| wanted.contains(&(s.package.clone(), s.source.clone())));
    }
    if let Some(limit) = opts.limit {
        // A spread over every package rather than the first files: order by a hash of the source.
        sources.sort_by_key(|s| fnv1a(format!("{}:{}:{}", opts.seed, s.package, s.source).as_bytes()));
        sources.truncate(limit);
        sources.sort_by(|a, b| (&a.package, &a.source).cmp(&(&b.package, &b.source)));
    }
    let mut summary = serde_json::Map::new();
    summary.insert("packages".into(), Value::Object(package_info));
    summary.insert("reserved_list".into(), opts.reserved.display().to_string().into());
    summary.insert("reserved_entries".into(), reserved.len().into());
    summary.insert("reserved_skipped".into(), reserved_skipped.into());
    build(opts, "artist", sources, summary)
}

/// Meshes of a package: `.ac` files and `.sh3f` catalogs.
fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let path = entry?.path();
        if path.is_dir() {
            walk(&path, out)?;
        } else if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("ac") || e.eq_ignore_ascii_case("sh3f")) {
            out.push(path);
        }
    }
    Ok(())
}

/// Downloads `package` with `apt-get download` into `debs` (unless a `.deb` of it, or an
/// unpacked tree from an earlier run, is there) and unpacks its meshes and copyright file with
/// `dpkg-deb` + `tar` (never installing it). Returns the unpacked folder and the package
/// version.
fn fetch_package(debs: &Path, package: &str) -> Result<(PathBuf, String)> {
    std::fs::create_dir_all(debs)?;
    let find = || -> Result<Option<PathBuf>> {
        let prefix = format!("{package}_");
        let mut found: Vec<PathBuf> = std::fs::read_dir(debs)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "deb") && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&prefix)))
            .collect();
        found.sort();
        Ok(found.pop())
    };
    let dir = debs.join(package);
    let marker = dir.join(".unpacked");
    let deb = match find()? {
        Some(deb) => deb,
        // An unpacked tree without its .deb (deleted to save space) is used as it is.
        None if marker.is_file() => {
            let version = std::fs::read_to_string(&marker)?.trim().to_string();
            eprintln!("{package}: using the unpacked {version} in {} (no .deb there; delete that folder to fetch the package again)", dir.display());
            return Ok((dir, version));
        }
        None => {
            eprintln!("apt-get download {package}");
            let ok = Command::new("apt-get").args(["download", package]).current_dir(debs).status().context("running apt-get download")?.success();
            ensure!(ok, "apt-get download {package} failed");
            find()?.with_context(|| format!("apt-get download {package} left no .deb in {}", debs.display()))?
        }
    };
    let version = String::from_utf8(Command::new("dpkg-deb").args(["-f".as_ref(), deb.as_os_str(), "Version".as_ref()]).output()?.stdout)?.trim().to_string();
    ensure!(!version.is_empty(), "dpkg-deb -f {} Version gave nothing", deb.display());
    if std::fs::read_to_string(&marker).ok().as_deref() != Some(version.as_str()) {
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        std::fs::create_dir_all(&dir)?;
        eprintln!("unpacking {}", deb.display());
        // tar fails on a pattern that matches nothing, so list the members first and name the
        // wanted ones exactly.
        let tar_of = |args: &[&str], stdout: Stdio| -> Result<std::process::Output> {
            let mut dpkg = Command::new("dpkg-deb").arg("--fsys-tarfile").arg(&deb).stdout(Stdio::piped()).spawn()?;
            let out = Command::new("tar").args(args).current_dir(&dir).stdin(dpkg.stdout.take().context("dpkg-deb stdout")?).stdout(stdout).output()?;
            ensure!(dpkg.wait()?.success() && out.status.success(), "tar {args:?} of {} failed: {}", deb.display(), String::from_utf8_lossy(&out.stderr));
            Ok(out)
        };
        let listing = String::from_utf8(tar_of(&["-t"], Stdio::piped())?.stdout)?;
        let wanted: Vec<&str> = listing
            .lines()
            .filter(|m| {
                let lower = m.to_ascii_lowercase();
                lower.ends_with(".ac") || lower.ends_with(".sh3f") || (m.contains("/usr/share/doc/") && m.ends_with("/copyright"))
            })
            .collect();
        let list = dir.join(".members");
        std::fs::write(&list, wanted.join("\n") + "\n")?;
        tar_of(&["-x", "--no-recursion", "-T", ".members"], Stdio::null())?;
        std::fs::write(&marker, &version)?;
    }
    Ok((dir, version))
}

/// The package's DEP-5 copyright file (empty when it has none).
fn package_copyright(dir: &Path, package: &str) -> String {
    std::fs::read_to_string(dir.join("usr/share/doc").join(package).join("copyright")).unwrap_or_default()
}

/// The `License` and first `Copyright` line that a DEP-5 copyright file gives the file whose
/// name starts with `hint` (a catalog's stem, matched against `Files: NAME/*` stanzas), else
/// those of its `Files: *` stanza.
pub(crate) fn parse_copyright(text: &str, hint: &str) -> (String, String) {
    let mut generic = None;
    for stanza in text.split("\n\n") {
        let Some(files) = stanza.lines().find_map(|l| l.strip_prefix("Files:")) else { continue };
        let value = |key: &str| stanza.lines().find_map(|l| l.strip_prefix(key)).map(|v| v.trim().to_string());
        let entry = (value("License:").unwrap_or_else(|| "unknown".into()), value("Copyright:").unwrap_or_else(|| "unknown".into()));
        for pattern in files.split_whitespace() {
            if pattern == "*" {
                generic.get_or_insert(entry.clone());
            } else if let Some(dir) = pattern.strip_suffix("/*")
                && !hint.is_empty()
                && hint == dir
            {
                return entry;
            }
        }
    }
    generic.unwrap_or_else(|| ("unknown".into(), "unknown".into()))
}

// ---------------------------------------------------------------------------------------------
// Goldberg polyhedra.

/// The paper's classes: distinct `T = m² + mn + n²` in `[1, max_t]` (the paper: 324), the pair
/// with the smallest `m` for each; `count` of them spread evenly by rank, always with the
/// smallest and largest.
pub(crate) fn goldberg_classes(count: usize, max_t: u32) -> Vec<(u32, u32, u32)> {
    let mut by_t: BTreeMap<u32, (u32, u32)> = BTreeMap::new();
    for m in 1..=18u32 {
        for n in 0..=m {
            let t = m * m + m * n + n * n;
            if t <= max_t.min(324) {
                by_t.entry(t).or_insert((m, n));
            }
        }
    }
    let all: Vec<(u32, u32, u32)> = by_t.into_iter().map(|(t, (m, n))| (t, m, n)).collect();
    if count >= all.len() {
        return all;
    }
    if count <= 1 {
        return all.into_iter().take(count).collect();
    }
    (0..count).map(|i| all[(i * (all.len() - 1) + (count - 1) / 2) / (count - 1)]).collect()
}

/// `k` of the classes' indices, seeded, never the smallest or the largest class (so the
/// unseen classes lie inside the trained range).
pub(crate) fn unseen_classes(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut pool: Vec<usize> = (1..n.saturating_sub(1)).collect();
    let mut state = seed ^ 0x006f_6c64_6265_7267;
    let mut out = Vec::new();
    while out.len() < k && !pool.is_empty() {
        state = splitmix(state);
        out.push(pool.swap_remove((state % pool.len() as u64) as usize));
    }
    out.sort_unstable();
    out
}

fn goldberg(opts: &Options) -> Result<()> {
    let classes = goldberg_classes(opts.classes, opts.max_t);
    ensure!(classes.len() == opts.classes, "only {} distinct T exist in [1, {}], not {}", classes.len(), opts.max_t.min(324), opts.classes);
    let unseen = unseen_classes(classes.len(), opts.test_classes, opts.seed);
    let mut sources = Vec::new();
    for (i, &(t, m, n)) in classes.iter().enumerate() {
        for r in 0..=opts.rotations {
            // One canonical mesh and `rotations` randomly rotated copies (the paper: 5 per class).
            let rotation = (r > 0).then(|| splitmix(opts.seed ^ (u64::from(t) << 8) ^ r as u64));
            let mut generate = vec!["goldberg".to_string(), "--m".into(), m.to_string(), "--n".into(), n.to_string()];
            if let Some(s) = rotation {
                generate.extend(["--rotation-seed".into(), s.to_string()]);
            }
            let params = format!("T={t} m={m} n={n} rotation={}", rotation.map_or("none".into(), |s| s.to_string()));
            let split = if unseen.contains(&i) { "test" } else { "train" };
            sources.push(Source::generated(generate, params, format!("goldberg-T{t}-r{r}"), Some(split)));
        }
    }
    let mut summary = serde_json::Map::new();
    summary.insert("classes".into(), classes.len().into());
    summary.insert("unseen_T".into(), unseen.iter().map(|&i| classes[i].0).collect::<Vec<_>>().into());
    summary.insert("rotations_per_class".into(), opts.rotations.into());
    let mut opts = opts.clone();
    // Goldberg meshes are n-gon meshes by design: the face filters must not drop the large classes.
    opts.filters.max_faces = opts.filters.max_faces.max(3242);
    build(&opts, "goldberg", sources, summary)
}

// ---------------------------------------------------------------------------------------------
// Procedural primitives.

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seeded stream of uniform numbers for the primitives' parameters.
struct Draw(u64);

impl Draw {
    fn unit(&mut self) -> f64 {
        self.0 = splitmix(self.0);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn int(&mut self, lo: u32, hi: u32) -> u32 {
        lo + ((self.unit() * f64::from(hi - lo + 1)) as u32).min(hi - lo)
    }
}

/// The `quadlink primitive` arguments of the `i`-th procedural mesh: a family and its
/// parameters drawn with `seed`, and for half of them a random rotation.
pub(crate) fn primitive_args(i: usize, seed: u64) -> Vec<String> {
    let mut d = Draw(splitmix(seed) ^ (i as u64).wrapping_mul(0xA24B_AED4_963E_E407));
    let f = |x: f64| format!("{x:.3}");
    let mut a: Vec<String> = vec!["primitive".into()];
    match i % 6 {
        0 => a.extend([
            "box".into(),
            "--size".into(),
            format!("{},{},{}", f(d.range(0.3, 2.0)), f(d.range(0.3, 2.0)), f(d.range(0.3, 2.0))),
            "--segments".into(),
            format!("{},{},{}", d.int(1, 4), d.int(1, 4), d.int(1, 4)),
        ]),
        k @ (1 | 2) => a.extend([
            if k == 1 { "cylinder" } else { "cone" }.into(),
            "--radius".into(),
            f(d.range(0.2, 1.0)),
            "--height".into(),
            f(d.range(0.3, 2.0)),
            "--radial".into(),
            d.int(6, 16).to_string(),
            "--rings".into(),
            d.int(1, 4).to_string(),
        ]),
        3 => {
            let major = d.range(0.6, 1.2);
            a.extend([
                "torus".into(),
                "--major-radius".into(),
                f(major),
                "--minor-radius".into(),
                f(major * d.range(0.15, 0.45)),
                "--major-segments".into(),
                d.int(8, 20).to_string(),
                "--minor-segments".into(),
                d.int(4, 10).to_string(),
            ]);
        }
        4 => {
            // A closed profile from pole to pole with 2–5 interior points, z increasing.
            let k = d.int(2, 5);
            let mut profile = vec!["0,-0.5".to_string()];
            for j in 1..=k {
                let z = -0.5 + f64::from(j) / f64::from(k + 1);
                profile.push(format!("{},{}", f(d.range(0.15, 0.6)), f(z)));
            }
            profile.push("0,0.5".into());
            a.extend(["lathe".into(), format!("--profile={}", profile.join(";")), "--segments".into(), d.int(8, 16).to_string()]);
        }
        _ => {
            // A star-shaped outline, counter-clockwise: sorted angles, random radii.
            let k = d.int(3, 8);
            let mut angles: Vec<f64> = (0..k).map(|j| (f64::from(j) + d.range(0.1, 0.9)) * std::f64::consts::TAU / f64::from(k)).collect();
            angles.sort_by(f64::total_cmp);
            let outline: Vec<String> = angles
                .iter()
                .map(|&t| {
                    let r = d.range(0.4, 1.0);
                    format!("{},{}", f(r * t.cos()), f(r * t.sin()))
                })
                .collect();
            a.extend([
                "extrude".into(),
                // `=`: the outline may start with a minus sign.
                format!("--polygon={}", outline.join(";")),
                "--height".into(),
                f(d.range(0.2, 1.5)),
                "--rings".into(),
                d.int(1, 3).to_string(),
            ]);
        }
    }
    if d.unit() < 0.5 {
        a.extend(["--rotation-seed".into(), (splitmix(d.0) >> 16).to_string()]);
    }
    a
}

fn primitives(opts: &Options) -> Result<()> {
    let sources = (0..opts.count)
        .map(|i| {
            let generate = primitive_args(i, opts.seed);
            let (params, stem) = (generate[1..].join(" "), format!("{}-{i}", generate[1]));
            Source::generated(generate, params, stem, None)
        })
        .collect();
    build(opts, "primitives", sources, serde_json::Map::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIST: &str = "# header\n# more\nflightgear-data-base\tusr/share/games/flightgear/Models/a/dolphin.ac\n\
        sweethome3d-furniture\tusr/share/sweethome3d/furniture/X.sh3f!x/chair/chair.obj\n";

    #[test]
    fn reserved_entries_match_exactly_and_by_flightgear_name() {
        let r = Reserved::parse(LIST, Path::new("list.tsv")).unwrap();
        assert_eq!(r.line_of("flightgear-data-base", "usr/share/games/flightgear/Models/a/dolphin.ac"), Some(3));
        assert_eq!(r.line_of("flightgear-data-base", "./usr/share/games/flightgear/Models/a/dolphin.ac"), Some(3));
        // The header's rule: the same file name anywhere in any flightgear-data-* package.
        assert_eq!(r.line_of("flightgear-data-models", "usr/share/games/flightgear/Other/dolphin.ac"), Some(3));
        assert_eq!(r.line_of("crrcsim-data", "usr/share/games/crrcsim/dolphin.ac"), None);
        assert_eq!(r.line_of("flightgear-data-base", "usr/share/games/flightgear/Models/a/whale.ac"), None);
        // Catalog models match by their whole inner path, not by file name.
        assert_eq!(r.line_of("sweethome3d-furniture", "usr/share/sweethome3d/furniture/X.sh3f!x/chair/chair.obj"), Some(4));
        assert_eq!(r.line_of("sweethome3d-furniture", "usr/share/sweethome3d/furniture/X.sh3f!y/chair/chair.obj"), None);
        assert_eq!(r.len(), 2);
    }

    #[test]
    fn reserved_list_errors_name_the_line() {
        let e = Reserved::parse("# c\nno-tab-here\n", Path::new("r.tsv")).unwrap_err().to_string();
        assert!(e.contains("r.tsv:2"), "{e}");
        assert!(Reserved::parse("# only comments\n", Path::new("r.tsv")).is_err());
    }

    #[test]
    fn the_shared_reserved_list_parses() {
        let file = root().join("../shared/data/reserved-eval.tsv");
        let r = Reserved::read(&file).unwrap();
        assert!(r.len() >= 60, "{}", r.len());
        assert!(r.line_of("sweethome3d-furniture", "usr/share/sweethome3d/furniture/BlendSwap-CC-0.sh3f!blendswap-cc-0/chicken/chicken.obj").is_some());
    }

    #[test]
    fn asking_for_a_reserved_source_fails_before_any_download() {
        let dir = tempdir();
        let list = dir.join("r.tsv");
        std::fs::write(&list, LIST).unwrap();
        let debs = dir.join("never-created");
        let args = [
            "--reserved",
            list.to_str().unwrap(),
            "--debs",
            debs.to_str().unwrap(),
            "--source",
            "flightgear-data-models:usr/share/games/flightgear/B/dolphin.ac",
        ];
        let e = artist(&Options::parse("artist", &args).unwrap()).unwrap_err().to_string();
        assert!(e.contains("reserved for independent evaluation") && e.contains("line 3"), "{e}");
        assert!(!dir.join("never-created").exists());
        // Without the list the builder does not run at all.
        let e = artist(&Options::parse("artist", &["--reserved", dir.join("missing.tsv").to_str().unwrap()]).unwrap()).unwrap_err();
        assert!(format!("{e:#}").contains("reserved evaluation list"), "{e:#}");
    }

    /// A fresh folder for one test, removed when the test ends (pass or fail).
    struct TempDir(PathBuf);

    impl std::ops::Deref for TempDir {
        type Target = Path;
        fn deref(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn tempdir() -> TempDir {
        let d = std::env::temp_dir().join(format!("xtask-data-test-{}-{:?}", std::process::id(), std::thread::current().id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        TempDir(d)
    }

    #[test]
    fn copyright_stanza() {
        let text = "Format: x\n\nFiles: *\nCopyright: 1999 Someone <a@b>\n and others\nLicense: GPL-2+\n\nFiles: debian/*\nLicense: MIT\n";
        assert_eq!(parse_copyright(text, ""), ("GPL-2+".to_string(), "1999 Someone <a@b>".to_string()));
        assert_eq!(parse_copyright(text, "debian"), ("MIT".to_string(), "unknown".to_string()));
        assert_eq!(parse_copyright("", ""), ("unknown".to_string(), "unknown".to_string()));
        let catalogs = "Files: Scopia/*\nCopyright: 2010, Scopia\nLicense: CC-BY-3.0\n\nFiles: BlendSwap-CC-0/*\nLicense: CC0\n";
        assert_eq!(parse_copyright(catalogs, "BlendSwap-CC-0").0, "CC0");
        assert_eq!(parse_copyright(catalogs, "Scopia").1, "2010, Scopia");
        assert_eq!(parse_copyright(catalogs, "Other").0, "unknown");
    }

    #[test]
    fn goldberg_classes_are_the_papers() {
        let all = goldberg_classes(usize::MAX, 324);
        assert!(all.len() >= 100, "{} distinct T", all.len());
        assert!(all.iter().all(|&(t, m, n)| t == m * m + m * n + n * n && n <= m && (1..=324).contains(&t)));
        let c = goldberg_classes(100, 324);
        assert_eq!(c.len(), 100);
        assert_eq!((c[0].0, c[99].0), (1, 324));
        assert!(c.windows(2).all(|w| w[0].0 < w[1].0), "distinct and sorted");
        // The small range a tiny model's context holds: every T up to 28.
        let small: Vec<u32> = goldberg_classes(usize::MAX, 28).iter().map(|c| c.0).collect();
        assert_eq!(small, [1, 3, 4, 7, 9, 12, 13, 16, 19, 21, 25, 27, 28]);
        let unseen = unseen_classes(100, 5, 0);
        assert_eq!(unseen.len(), 5);
        assert!(unseen.iter().all(|&i| i > 0 && i < 99));
        assert_eq!(unseen, unseen_classes(100, 5, 0));
        assert_ne!(unseen, unseen_classes(100, 5, 1));
    }

    #[test]
    fn primitive_parameters_are_seeded() {
        assert_eq!(primitive_args(7, 3), primitive_args(7, 3));
        assert_ne!(primitive_args(7, 3), primitive_args(7, 4));
        let families: HashSet<String> = (0..6).map(|i| primitive_args(i, 0)[1].clone()).collect();
        assert_eq!(families.len(), 6);
    }

    #[test]
    fn fnv_and_fields() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(tsv("a\tb\nc"), "a b c");
        assert_eq!(sanitise("chair (1).obj"), "chair__1__obj");
    }
}
