//! Benchmark runs that time the real binary and record the figures in `docs/BENCHMARKS.md`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};

/// The workspace root (the folder above `xtask/`).
pub(crate) fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

pub(crate) fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root().join("target"), PathBuf::from)
}

/// Builds the release `quadlink` without the learned stages (no burn) and returns its path.
pub(crate) fn build_quadlink() -> Result<PathBuf> {
    build_release_quadlink(&["--no-default-features"])
}

/// Builds the release `quadlink` with `features` (cargo's feature arguments) and returns its
/// path.
pub(crate) fn build_release_quadlink(features: &[&str]) -> Result<PathBuf> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo).args(["build", "--release", "-p", "ql-cli", "--bin", "quadlink"]).args(features).current_dir(root()).status()?;
    ensure!(status.success(), "cargo build --release -p ql-cli failed");
    Ok(target_dir().join("release").join("quadlink"))
}

/// The options of the benchmarks that time a `quadlink` process: `--runs N` (default 3),
/// `--quadlink BIN` (a given binary instead of a build) and `--no-docs` (leave the page).
pub(crate) struct TimedRuns {
    pub runs: usize,
    pub bin: Option<PathBuf>,
    pub docs: bool,
}

impl TimedRuns {
    pub(crate) fn parse(args: &[&str], usage: &str) -> Result<Self> {
        let mut o = TimedRuns { runs: 3, bin: None, docs: true };
        let mut rest = args.iter();
        while let Some(&a) = rest.next() {
            match a {
                "--runs" => o.runs = rest.next().context(usage.to_string())?.parse().context("--runs takes a number")?,
                "--quadlink" => o.bin = Some(PathBuf::from(rest.next().context(usage.to_string())?)),
                "--no-docs" => o.docs = false,
                _ => bail!("{usage}"),
            }
        }
        ensure!(o.runs > 0, "--runs must be at least 1");
        Ok(o)
    }
}

/// `p` as the `&str` a command line takes.
pub(crate) fn path(p: &Path) -> Result<&str> {
    p.to_str().with_context(|| format!("{} is not UTF-8", p.display()))
}

pub(crate) fn quadlink(bin: &Path, args: &[&str]) -> Result<String> {
    let out = Command::new(bin).args(args).output().with_context(|| format!("running {}", bin.display()))?;
    if !out.status.success() {
        bail!("quadlink {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8(out.stdout)?)
}

pub(crate) const INFO_USAGE: &str = "usage: cargo xtask bench info [--runs N]";

/// `cargo xtask bench info [--runs N]`.
pub fn info(args: &[&str]) -> Result<()> {
    let runs = match args {
        [] => 5,
        ["--runs", n] => n.parse().context("--runs takes a number")?,
        _ => bail!(INFO_USAGE),
    };
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench");
    std::fs::create_dir_all(&dir)?;
    let mesh = dir.join("torus_1m.obj");
    if !mesh.exists() {
        quadlink(&bin, &["primitive", "torus", "--major-segments", "1000", "--minor-segments", "1000", "-o", mesh.to_str().unwrap()])?;
    }
    let size_mb = std::fs::metadata(&mesh)?.len() as f64 / 1e6;
    let mut seconds = Vec::with_capacity(runs);
    let mut faces = String::new();
    for _ in 0..runs {
        let start = Instant::now();
        let json = quadlink(&bin, &["info", mesh.to_str().unwrap(), "--json"])?;
        seconds.push(start.elapsed().as_secs_f64());
        faces = json
            .lines()
            .find_map(|l| l.trim().strip_prefix("\"faces\":"))
            .map(|v| v.trim().trim_end_matches(',').to_string())
            .unwrap_or_default();
    }
    seconds.sort_by(f64::total_cmp);
    let median = seconds[seconds.len() / 2];
    let table = format!(
        "| input | runs | min (s) | median (s) | max (s) |\n|---|---|---|---|---|\n| torus 1000×1000 quads, OBJ {size_mb:.0} MB, {faces} faces | {runs} | {:.3} | {median:.3} | {:.3} |\n\n\
         Command: `cargo xtask bench info --runs {runs}` (release build, wall time of the whole `quadlink info --json` process, file in the page cache). Machine: {}.\n",
        seconds[0],
        seconds[seconds.len() - 1],
        machine(),
    );
    println!("{table}");
    update_section("info", &table)
}

/// A one-line description of this machine.
pub(crate) fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, std::num::NonZero::get);
    format!("{cores} cores, {cpu}")
}

/// Replaces the text between `<!-- bench:NAME -->` and `<!-- /bench:NAME -->` in
/// `docs/BENCHMARKS.md`, writing the file atomically.
pub(crate) fn update_section(name: &str, body: &str) -> Result<()> {
    update_doc_section("docs/BENCHMARKS.md", "bench", name, body)
}

/// Replaces the text between `<!-- TAG:NAME -->` and `<!-- /TAG:NAME -->` in the workspace
/// file `doc`, writing it atomically.
pub(crate) fn update_doc_section(doc: &str, tag: &str, name: &str, body: &str) -> Result<()> {
    let path = root().join(doc);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let (open, close) = (format!("<!-- {tag}:{name} -->"), format!("<!-- /{tag}:{name} -->"));
    let (Some(start), Some(end)) = (text.find(&open), text.find(&close)) else {
        bail!("{} has no `{open}` … `{close}` section", path.display());
    };
    let updated = format!("{}{open}\n{body}{}", &text[..start], &text[end..]);
    let tmp = path.with_extension("md.tmp");
    std::fs::write(&tmp, updated)?;
    std::fs::rename(&tmp, &path)?;
    println!("updated {}", path.display());
    Ok(())
}

/// A number from a flat JSON object (`"key": value`), the first occurrence.
pub(crate) fn json_number(json: &str, key: &str) -> Option<f64> {
    let needle = format!("\"{key}\":");
    let i = json.find(&needle)?;
    json[i + needle.len()..].trim_start().split([',', '\n', '}']).next()?.trim().parse().ok()
}

/// Runs `cargo bench -p ql-benches --bench NAME` and returns each benchmark of group `NAME`
/// with its median time in seconds (the middle figure of criterion's `time: [lo mid hi]`; the
/// first after each name, as a "change:" block follows with lines alike).
pub(crate) fn criterion_medians(name: &str) -> Result<Vec<(String, f64)>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["bench", "-p", "ql-benches", "--bench", name])
        .current_dir(root())
        .output()
        .with_context(|| format!("running the criterion {name} bench"))?;
    anyhow::ensure!(out.status.success(), "cargo bench failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let prefix = format!("{name}/");
    let mut rows = Vec::new();
    let mut bench = String::new();
    for line in text.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix(&prefix) {
            bench = rest.split_whitespace().next().unwrap_or("").to_string();
        }
        if let Some(rest) = t.split("time:").nth(1) {
            let v: Vec<&str> = rest.trim().trim_start_matches('[').split_whitespace().collect();
            if !bench.is_empty() && v.len() >= 4 {
                let scale = match v[3] {
                    "s" => 1.0,
                    "ms" => 1e-3,
                    "µs" | "us" => 1e-6,
                    _ => 1e-9,
                };
                rows.push((std::mem::take(&mut bench), v[2].parse::<f64>()? * scale));
            }
        }
    }
    Ok(rows)
}

/// A Python virtual environment `target/NAME` with `packages` installed (created once, on
/// first use): the benchmark anchors never touch the system Python.
pub(crate) fn python_env(name: &str, packages: &[&str]) -> Result<PathBuf> {
    let venv = target_dir().join(name);
    let python = venv.join("bin/python");
    if !python.exists() {
        let ok = Command::new("python3").args(["-m", "venv"]).arg(&venv).status()?.success();
        ensure!(ok, "python3 -m venv {} failed", venv.display());
        let ok = Command::new(venv.join("bin/pip")).args(["install", "-q"]).args(packages).status()?.success();
        ensure!(ok, "installing {} failed", packages.join(", "));
    }
    Ok(python)
}
