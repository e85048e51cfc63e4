//! `cargo xtask bench token`: anchor sequence lengths against face-based serialisations.

use std::path::Path;

use anyhow::{Context, Result};

use crate::bench::{build_quadlink, quadlink, target_dir, update_section};

/// Every Goldberg class GP(m, n) with m ≥ n and T = m² + mn + n² ≤ 100.
fn goldberg_classes() -> Vec<(u32, u32, u32)> {
    let mut out = Vec::new();
    for m in 1..=10u32 {
        for n in 0..=m {
            let t = m * m + m * n + n * n;
            if t <= 100 {
                out.push((t, m, n));
            }
        }
    }
    out.sort_unstable();
    out
}

/// Corners per face of an OBJ written by `quadlink`.
fn face_arities(path: &Path) -> Result<Vec<usize>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text.lines().filter_map(|l| l.strip_prefix("f ")).map(|l| l.split_whitespace().count()).collect())
}

struct Row {
    name: String,
    arities: Vec<usize>,
    quadlink_tokens: usize,
}

impl Row {
    fn markdown(&self) -> String {
        let faces = self.arities.len();
        let count = |k: usize| self.arities.iter().filter(|&&a| a == k).count();
        let ngons = self.arities.iter().filter(|&&a| a > 4).count();
        // MeshGPT: each face triangulated (arity − 2 triangles), 9 tokens per triangle.
        let meshgpt: usize = self.arities.iter().map(|a| 9 * (a - 2)).sum();
        // QuadGPT: 12 tokens per face (4 vertices × 3), triangles padded; no n-gons.
        let quadgpt = (ngons == 0).then_some(12 * faces);
        let per = |n: usize| n as f64 / faces as f64;
        format!(
            "| {} | {faces} | {}/{}/{ngons} | {} | {:.2} | {meshgpt} | {:.2} | {} | {:.2} |\n",
            self.name,
            count(3),
            count(4),
            self.quadlink_tokens,
            per(self.quadlink_tokens),
            per(meshgpt),
            quadgpt.map_or("n/a".to_string(), |q| format!("{q} ({:.2})", per(q))),
            self.quadlink_tokens as f64 / meshgpt as f64,
        )
    }
}

pub(crate) const USAGE: &str = "usage: cargo xtask bench token";

pub fn run(args: &[&str]) -> Result<()> {
    anyhow::ensure!(args.is_empty(), USAGE);
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench/token");
    std::fs::create_dir_all(&dir)?;
    let mut jobs: Vec<(String, Vec<String>)> = [
        ("box 4×6×3", "box --size 1,1.5,0.75 --segments 4,6,3"),
        ("cylinder 16×4, fan caps", "cylinder --radial 16 --rings 4"),
        ("cone 16×4", "cone --radial 16 --rings 4"),
        ("torus 24×12", "torus --major-segments 24 --minor-segments 12"),
        ("lathe (vase), 16 segments", "lathe --segments 16"),
        ("extruded L, n-gon caps", "extrude --caps ngon"),
        ("extruded L, triangulated caps", "extrude --caps triangulated"),
    ]
    .into_iter()
    .map(|(name, args)| (name.to_string(), std::iter::once("primitive").chain(args.split(' ')).map(String::from).collect()))
    .collect();
    for (t, m, n) in goldberg_classes() {
        jobs.push((format!("Goldberg GP({m},{n}), T = {t}"), vec!["goldberg".into(), "--m".into(), m.to_string(), "--n".into(), n.to_string()]));
    }
    let mut rows = Vec::new();
    for (k, (name, args)) in jobs.iter().enumerate() {
        let mesh = dir.join(format!("mesh{k}.obj"));
        let mut a: Vec<&str> = args.iter().map(String::as_str).collect();
        a.extend(["-o", mesh.to_str().unwrap()]);
        quadlink(&bin, &a)?;
        let json = quadlink(&bin, &["tokenize", mesh.to_str().unwrap(), "--json"])?;
        // The token array is the only array in the report: count its commas.
        let list = json.split("\"tokens\":[").nth(1).and_then(|s| s.split(']').next()).context("no tokens in the report")?;
        let quadlink_tokens = if list.trim().is_empty() { 0 } else { list.matches(',').count() + 1 };
        rows.push(Row { name: name.clone(), arities: face_arities(&mesh)?, quadlink_tokens });
    }
    let mut table = String::from(
        "| mesh | faces | tri/quad/n-gon | QuadLink tokens | per face | MeshGPT tokens (9/triangle) | per face | QuadGPT tokens (12/face) | QuadLink / MeshGPT |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for row in &rows {
        table.push_str(&row.markdown());
    }
    let gp: Vec<&Row> = rows.iter().filter(|r| r.name.starts_with("Goldberg")).collect();
    let ratio = gp.iter().map(|r| r.quadlink_tokens as f64 / r.arities.iter().map(|a| 9 * (a - 2)).sum::<usize>() as f64).sum::<f64>() / gp.len() as f64;
    table.push_str(&format!(
        "\nQuadLink tokens are the axis-aware `single_separate` sequence (vertices, `<sep>`, centroids; 3 tokens per point, no `<bos>`/`<eos>`). \
         Over the {} Goldberg classes with T ≤ 100 the sequence is {:.1}% of MeshGPT's on average. \
         QuadGPT cannot hold n-gons (n/a). Command: `cargo xtask bench token`.\n",
        gp.len(),
        100.0 * ratio
    ));
    println!("{table}");
    update_section("token-lengths", &table)?;
    throughput()
}

/// Runs the criterion `token` bench on one core (`taskset -c 0` where available) and tabulates
/// its throughput lines.
fn throughput() -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let pinned = std::process::Command::new("taskset").arg("--version").output().is_ok_and(|o| o.status.success());
    let mut cmd = if pinned {
        let mut c = std::process::Command::new("taskset");
        c.args(["-c", "0"]).arg(&cargo);
        c
    } else {
        std::process::Command::new(&cargo)
    };
    let out = cmd
        .args(["bench", "-p", "ql-benches", "--bench", "token"])
        .current_dir(crate::bench::root())
        .output()
        .context("running the criterion token bench")?;
    anyhow::ensure!(out.status.success(), "cargo bench failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    // Criterion prints `token/MESH/BENCH` then `time: [lo mid hi]` and `thrpt: [lo mid hi]`.
    let mut rows = String::from("| mesh | benchmark | median time | median throughput |\n|---|---|---|---|\n");
    let mut name = String::new();
    let mut time = String::new();
    // Criterion follows each result with a "change:" block (against the previous run) whose
    // lines look alike; only the first time/thrpt pair after a name is the measurement.
    let mut done = true;
    for line in text.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("token/") {
            name = rest.split_whitespace().next().unwrap_or("").to_string();
            done = false;
        }
        if done || t.starts_with("change:") {
            done = true;
            continue;
        }
        let middle = |s: &str| -> String {
            let inner = s.split('[').nth(1).and_then(|s| s.split(']').next()).unwrap_or("");
            let parts: Vec<&str> = inner.split_whitespace().collect();
            if parts.len() >= 4 { format!("{} {}", parts[2], parts[3]) } else { "?".into() }
        };
        if t.contains("time:") {
            time = middle(t);
        }
        if t.contains("thrpt:") {
            let (mesh, bench) = name.split_once('/').unwrap_or((&name, ""));
            rows.push_str(&format!("| {mesh} | {bench} | {time} | {} tokens/s |\n", middle(t).replace("Melem/s", "M").replace("Kelem/s", "k")));
            done = true;
        }
    }
    rows.push_str(&format!(
        "\nCommand: `cargo xtask bench token` (runs `{}cargo bench -p ql-benches --bench token`; axis-aware `single_separate`; \
         encode includes centroids, quantisation and the radix sort; the grammar row fills the full 3,076-entry mask before every token). Machine: {}.\n",
        if pinned { "taskset -c 0 " } else { "" },
        crate::bench::machine()
    ));
    println!("{rows}");
    update_section("token-throughput", &rows)
}
