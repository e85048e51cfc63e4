//! `cargo xtask bench tri2quad [--sizes 20k,200k,2m]`: the operator on an isotropic sphere and a
//! triangulated anisotropic quad grid, with per-phase times, quad ratio, OEP and recovery.

use std::collections::HashSet;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use crate::bench::{build_quadlink, machine, python_env, quadlink, target_dir, update_section};

/// Positions and faces of an OBJ (as written by `quadlink` or PyMeshLab).
struct Obj {
    positions: Vec<[f64; 3]>,
    faces: Vec<Vec<usize>>,
}

fn read_obj(path: &Path) -> Result<Obj> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut obj = Obj { positions: Vec::new(), faces: Vec::new() };
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("v ") {
            let c: Vec<f64> = rest.split_whitespace().take(3).filter_map(|t| t.parse().ok()).collect();
            if c.len() == 3 {
                obj.positions.push([c[0], c[1], c[2]]);
            }
        } else if let Some(rest) = line.strip_prefix("f ") {
            obj.faces.push(rest.split_whitespace().filter_map(|t| t.split('/').next()?.parse::<usize>().ok()).map(|i| i - 1).collect());
        }
    }
    Ok(obj)
}

impl Obj {
    /// Quads as sets of rounded corner positions, comparable across tools that renumber.
    fn quad_keys(&self) -> HashSet<Vec<[i64; 3]>> {
        self.faces
            .iter()
            .filter(|f| f.len() == 4)
            .map(|f| {
                let mut k: Vec<[i64; 3]> = f.iter().map(|&i| self.positions[i].map(|c| (c * 1e6).round() as i64)).collect();
                k.sort_unstable();
                k
            })
            .collect()
    }

    fn quad_ratio(&self) -> f64 {
        self.faces.iter().filter(|f| f.len() == 4).count() as f64 / self.faces.len().max(1) as f64
    }

    /// Mean over quads of the mean deviation of their corner angles from 90°, in degrees (0 for
    /// rectangles; a 60°/120° rhombus scores 30). Lower is better: the quad quality that
    /// opposite-edge parallelism cannot see (a parallelogram is parallel, not square).
    fn angle_deviation(&self) -> f64 {
        let (mut sum, mut n) = (0.0, 0);
        for f in self.faces.iter().filter(|f| f.len() == 4) {
            let p: Vec<[f64; 3]> = f.iter().map(|&i| self.positions[i]).collect();
            let mut dev = 0.0;
            for i in 0..4 {
                let (a, b) = ([0, 1, 2].map(|k| p[(i + 3) % 4][k] - p[i][k]), [0, 1, 2].map(|k| p[(i + 1) % 4][k] - p[i][k]));
                let dot: f64 = (0..3).map(|k| a[k] * b[k]).sum();
                let cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
                let angle = cross.iter().map(|x| x * x).sum::<f64>().sqrt().atan2(dot).to_degrees();
                dev += (angle - 90.0).abs() / 4.0;
            }
            sum += dev;
            n += 1;
        }
        sum / f64::from(n.max(1))
    }

    /// Opposite-edge parallelism, as `ql_mesh::opposite_edge_parallelism` defines it.
    fn oep(&self) -> f64 {
        let (mut sum, mut n) = (0.0, 0);
        for f in self.faces.iter().filter(|f| f.len() == 4) {
            let p: Vec<[f64; 3]> = f.iter().map(|&i| self.positions[i]).collect();
            let e: Vec<[f64; 3]> = (0..4).map(|i| [0, 1, 2].map(|a| p[(i + 1) % 4][a] - p[i][a])).collect();
            let cos = |a: [f64; 3], b: [f64; 3]| {
                let d = (a.iter().map(|x| x * x).sum::<f64>() * b.iter().map(|x| x * x).sum::<f64>()).sqrt();
                (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs() / d
            };
            sum += 0.5 * (cos(e[0], e[2]) + cos(e[1], e[3]));
            n += 1;
        }
        sum / f64::from(n.max(1))
    }
}


fn python(python: &Path, script: &str, args: &[&Path]) -> Result<String> {
    let script = crate::bench::root().join("benches/python").join(script);
    let out = std::process::Command::new(python).arg(&script).args(args).output()?;
    anyhow::ensure!(out.status.success(), "{} failed: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    Ok(String::from_utf8(out.stdout)?)
}

/// Faces of an OBJ written by `quadlink`, as sorted vertex-index sets.
fn face_sets(path: &Path, arity: usize) -> Result<HashSet<Vec<u64>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = HashSet::new();
    for line in text.lines().filter_map(|l| l.strip_prefix("f ")) {
        let mut f: Vec<u64> = line.split_whitespace().map(|t| t.split('/').next().unwrap_or("0").parse().unwrap_or(0)).collect();
        if f.len() == arity {
            f.sort_unstable();
            out.insert(f);
        }
    }
    Ok(out)
}

/// A number from the report JSON (`"key": value`), as text.
fn field<'a>(json: &'a str, key: &str) -> &'a str {
    let needle = format!("\"{key}\":");
    json.find(&needle)
        .map(|i| json[i + needle.len()..].trim_start())
        .map(|rest| rest.split([',', '\n', '}']).next().unwrap_or("").trim())
        .unwrap_or("")
}

pub fn run(args: &[&str]) -> Result<()> {
    let with_python = args.contains(&"--python");
    let mut only: Option<&str> = None;
    let mut sizes: Vec<String> = vec!["20k".into(), "200k".into()];
    let mut rest = args.iter().copied().filter(|a| *a != "--python");
    while let Some(a) = rest.next() {
        match (a, rest.next()) {
            ("--sizes", Some(list)) => sizes = list.split(',').map(String::from).collect(),
            ("--only", Some(kind @ ("sphere" | "grid"))) => only = Some(kind),
            _ => bail!("usage: cargo xtask bench tri2quad [--sizes 20k,200k,2m] [--only sphere|grid] [--python]"),
        }
    }
    let py = if with_python { Some(python_env("xtask-venv", &["pymeshlab", "networkx", "numpy"])?) } else { None };
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench/tri2quad");
    std::fs::create_dir_all(&dir)?;
    let mut table = String::from(
        "| input | triangles | valid / candidates | candidates (s) | weights (s) | matching (s) | output (s) | operator (s) | process wall (s) | quad ratio | OEP | angle dev. (°) | recovery | certified optimal |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for size in &sizes {
        let (frequency, grid) = match size.as_str() {
            "20k" => (32, "100,100"),
            "200k" => (100, "316,316"),
            "2m" => (316, "1000,1000"),
            other => bail!("unknown size `{other}` (20k, 200k or 2m)"),
        };
        let cases = [
            (format!("geodesic sphere F={frequency}"), vec!["geosphere".to_string(), "--frequency".into(), frequency.to_string()], false),
            (format!("grid of {grid} 4:1 quads, random diagonals"), vec!["grid".into(), "--size".into(), "4,1".into(), "--segments".into(), grid.into()], true),
        ];
        for (k, (name, prim, has_truth)) in cases.iter().enumerate() {
            if only.is_some_and(|o| (o == "grid") != *has_truth) {
                continue;
            }
            let truth = dir.join(format!("{size}-{k}-truth.obj"));
            let input = dir.join(format!("{size}-{k}-tri.obj"));
            let output = dir.join(format!("{size}-{k}-quad.obj"));
            let report = dir.join(format!("{size}-{k}.json"));
            let mut a: Vec<&str> = std::iter::once("primitive").chain(prim.iter().map(String::as_str)).collect();
            if *has_truth {
                let mut t = a.clone();
                t.extend(["-o", truth.to_str().unwrap()]);
                quadlink(&bin, &t)?;
                a.extend(["--split-seed", "1"]);
            }
            a.extend(["-o", input.to_str().unwrap()]);
            quadlink(&bin, &a)?;
            let graph = dir.join(format!("{size}-{k}.edge"));
            let start = Instant::now();
            let mut run = vec!["tri2quad", input.to_str().unwrap(), "-o", output.to_str().unwrap(), "--json", report.to_str().unwrap()];
            if py.is_some() && size == "20k" {
                run.extend(["--dump-graph", graph.to_str().unwrap()]);
            }
            quadlink(&bin, &run)?;
            let wall = start.elapsed().as_secs_f64();
            let json = std::fs::read_to_string(&report)?;
            let num = |key: &str| field(&json, key).parse::<f64>().unwrap_or(f64::NAN);
            // Phase times live under "phase_seconds" (whose "candidates" differs from the count).
            let phases = &json[json.find("\"phase_seconds\"").unwrap_or(0)..];
            let phase = |key: &str| field(phases, key).parse::<f64>().unwrap_or(f64::NAN);
            let recovery = if *has_truth {
                let (gt, got) = (face_sets(&truth, 4)?, face_sets(&output, 4)?);
                format!("{:.4}", gt.intersection(&got).count() as f64 / gt.len() as f64)
            } else {
                "–".into()
            };
            let ours = read_obj(&output)?;
            let row = format!(
                "| {name} | {} | {} / {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {wall:.2} | {:.4} | {:.4} | {:.2} | {recovery} | {} |\n",
                field(&json, "input_triangles"),
                field(&json, "valid_candidates"),
                field(&json, "candidates"),
                phase("candidates"),
                phase("weights"),
                phase("matching"),
                phase("output"),
                phase("candidates") + phase("weights") + phase("matching") + phase("output"),
                num("quad_ratio"),
                num("oep"),
                ours.angle_deviation(),
                field(&json, "optimal"),
            );
            print!("{row}");
            table.push_str(&row);
            if let Some(py) = &py {
                let pm_out = dir.join(format!("{size}-{k}-pymeshlab.obj"));
                let start = Instant::now();
                let json = python(py, "pymeshlab_tri2quad.py", &[&input, &pm_out])?;
                let wall = start.elapsed().as_secs_f64();
                let obj = read_obj(&pm_out)?;
                let recovery = if *has_truth {
                    // PyMeshLab keeps the input's vertices in order (it writes them with seven
                    // decimals): then its quads compare by vertex index, as ours do. Only if
                    // it renumbered are quads compared by rounded corner positions.
                    let input_obj = read_obj(&input)?;
                    let same_vertices = input_obj.positions.len() == obj.positions.len()
                        && input_obj.positions.iter().zip(&obj.positions).all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6));
                    if same_vertices {
                        let (gt, got) = (face_sets(&truth, 4)?, face_sets(&pm_out, 4)?);
                        format!("{:.4}", gt.intersection(&got).count() as f64 / gt.len() as f64)
                    } else {
                        let gt = read_obj(&truth)?.quad_keys();
                        format!("{:.4} (by position)", gt.intersection(&obj.quad_keys()).count() as f64 / gt.len() as f64)
                    }
                } else {
                    "–".into()
                };
                let row = format!(
                    "| ↳ PyMeshLab `meshing_tri_to_quad_dominant(level=2)` | | | | | | | {} (filter) | {wall:.2} | {:.4} | {:.4} | {:.2} | {recovery} | no (greedy) |\n",
                    field(&json, "seconds").parse::<f64>().map_or("?".into(), |s| format!("{s:.3}")),
                    obj.quad_ratio(),
                    obj.oep(),
                    obj.angle_deviation(),
                );
                print!("{row}");
                table.push_str(&row);
                if size == "20k" {
                    let json = python(py, "networkx_matching.py", &[&graph])?;
                    let same = field(&json, "weight") == field(&std::fs::read_to_string(&report)?, "objective_int");
                    let row = format!(
                        "| ↳ networkx `max_weight_matching`, same graph | | | | | {} (matching) | | | | | | | | objective {} ours |\n",
                        field(&json, "seconds").parse::<f64>().map_or("?".into(), |s| format!("{s:.1}")),
                        if same { "identical to" } else { "DIFFERENT from" },
                    );
                    print!("{row}");
                    table.push_str(&row);
                }
            }
        }
    }
    if py.is_none() {
        table.push_str("\nRun with `--python` to add PyMeshLab and networkx (on the 20k inputs) beside these rows.\n");
    }
    table.push_str(&format!(
        "\nCommand: `cargo xtask bench tri2quad --sizes {}{}{}` (release build; phase times from the report, wall time of the whole process including reading and writing OBJ). Machine: {}.\n",
        sizes.join(","),
        only.map_or(String::new(), |o| format!(" --only {o}")),
        if py.is_some() { " --python" } else { "" },
        machine()
    ));
    // The 2M rows take long; they get their own section so other runs do not erase them.
    update_section(if sizes == ["2m"] { "tri2quad-2m" } else { "tri2quad" }, &table)
}

/// `cargo xtask bench matching`: the exact matching on every shared test graph, against its
/// known optimum.
pub fn matching(args: &[&str]) -> Result<()> {
    anyhow::ensure!(args.is_empty(), "usage: cargo xtask bench matching");
    let bin = build_quadlink()?;
    let dir = crate::bench::root().join("../shared/data/matching-graphs");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "edge"))
        .collect();
    names.sort();
    let mut table = String::from("| graph | vertices | edges | weight | known optimum | certified | seconds |\n|---|---|---|---|---|---|---|\n");
    for path in names {
        let json = quadlink(&bin, &["matching", path.to_str().unwrap()])?;
        let known = std::fs::read_to_string(path.with_extension("out"))?;
        let known = known.lines().find_map(|l| l.strip_prefix("s ")).unwrap_or("?").trim().to_string();
        let row = format!(
            "| {} | {} | {} | {} | {known} | {} | {} |\n",
            path.file_stem().unwrap().to_string_lossy(),
            field(&json, "vertices"),
            field(&json, "edges"),
            field(&json, "weight"),
            field(&json, "optimal"),
            field(&json, "seconds").parse::<f64>().map_or("?".into(), |s| format!("{s:.3}")),
        );
        print!("{row}");
        table.push_str(&row);
    }
    table.push_str(&format!("\nCommand: `cargo xtask bench matching` (release build; solve and certificate, excluding file parsing). Machine: {}.\n", machine()));
    update_section("matching", &table)
}
