//! `cargo xtask bench tri2quad [--sizes 20k,200k,2m]`: the operator on an isotropic sphere, a
//! triangulated anisotropic quad grid and the same grid jittered, with per-phase times, quad
//! ratio, OEP and recovery.

use std::collections::HashSet;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};

use ql_mesh::verify::corner_angles;
use ql_mesh::{PolyMesh, opposite_edge_parallelism, read_mesh};

use crate::bench::{build_quadlink, machine, python_env, quadlink, target_dir, update_section};

/// An OBJ written by `quadlink` or PyMeshLab, read once by ql-mesh's reader.
fn read_obj(path: &Path) -> Result<PolyMesh> {
    read_mesh(path).with_context(|| format!("reading {}", path.display()))
}

/// Quads as sets of rounded corner positions, comparable across tools that renumber.
fn quad_keys(mesh: &PolyMesh) -> HashSet<Vec<[i64; 3]>> {
    mesh.faces()
        .filter(|f| f.len() == 4)
        .map(|f| {
            let mut k: Vec<[i64; 3]> = f.iter().map(|&i| { let p = mesh.position(i); [p.x, p.y, p.z].map(|c| (c * 1e6).round() as i64) }).collect();
            k.sort_unstable();
            k
        })
        .collect()
}

/// Quads as sorted vertex-index sets (for meshes that share the input's vertex numbering).
fn quad_sets(mesh: &PolyMesh) -> HashSet<Vec<u32>> {
    mesh.faces()
        .filter(|f| f.len() == 4)
        .map(|f| {
            let mut f = f.to_vec();
            f.sort_unstable();
            f
        })
        .collect()
}

fn quad_ratio(mesh: &PolyMesh) -> f64 {
    mesh.faces().filter(|f| f.len() == 4).count() as f64 / mesh.n_faces().max(1) as f64
}

/// Mean over quads of the mean deviation of their corner angles from 90°, in degrees (0 for
/// rectangles; a 60°/120° rhombus scores 30). Lower is better: the quad quality that
/// opposite-edge parallelism cannot see (a parallelogram is parallel, not square).
fn angle_deviation(mesh: &PolyMesh) -> f64 {
    let devs: Vec<f64> = (0..mesh.n_faces())
        .filter(|&f| mesh.face_arity(f) == 4)
        .map(|f| corner_angles(&mesh.face_positions(f)).iter().map(|a| (a.to_degrees() - 90.0).abs()).sum::<f64>() / 4.0)
        .collect();
    devs.iter().sum::<f64>() / devs.len().max(1) as f64
}

fn python(python: &Path, script: &str, args: &[&Path]) -> Result<String> {
    let script = crate::bench::root().join("benches/python").join(script);
    let out = std::process::Command::new(python).arg(&script).args(args).output()?;
    anyhow::ensure!(out.status.success(), "{} failed: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    Ok(String::from_utf8(out.stdout)?)
}

/// A number from the report JSON (`"key": value`), as text.
fn field<'a>(json: &'a str, key: &str) -> &'a str {
    let needle = format!("\"{key}\":");
    json.find(&needle)
        .map(|i| json[i + needle.len()..].trim_start())
        .map(|rest| rest.split([',', '\n', '}']).next().unwrap_or("").trim())
        .unwrap_or("")
}

/// The operator's time in a report: the sum of its four phases.
fn operator_seconds(json: &str) -> f64 {
    let phases = &json[json.find("\"phase_seconds\"").unwrap_or(0)..];
    ["candidates", "weights", "matching", "output"].iter().map(|k| field(phases, k).parse::<f64>().unwrap_or(f64::NAN)).sum()
}

pub(crate) const USAGE: &str = "usage: cargo xtask bench tri2quad [--sizes 20k,200k,2m] [--only sphere|grid] [--runs N] [--python]";
pub(crate) const MATCHING_USAGE: &str = "usage: cargo xtask bench matching";

pub fn run(args: &[&str]) -> Result<()> {
    let with_python = args.contains(&"--python");
    let mut only: Option<&str> = None;
    let mut runs = 3usize;
    let mut sizes: Vec<String> = vec!["20k".into(), "200k".into()];
    let mut rest = args.iter().copied().filter(|a| *a != "--python");
    while let Some(a) = rest.next() {
        match (a, rest.next()) {
            ("--sizes", Some(list)) => sizes = list.split(',').map(String::from).collect(),
            ("--only", Some(kind @ ("sphere" | "grid"))) => only = Some(kind),
            ("--runs", Some(n)) => runs = n.parse().ok().filter(|&n| n >= 1).with_context(|| format!("--runs {n}: expected a count of at least 1"))?,
            _ => bail!(USAGE),
        }
    }
    let py = if with_python { Some(python_env("xtask-venv", &["pymeshlab", "networkx", "numpy"])?) } else { None };
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench/tri2quad");
    std::fs::create_dir_all(&dir)?;
    let mut table = String::from(
        "| input | triangles | valid / candidates | candidates (s) | weights (s) | matching (s) | output (s) | operator (s) | process wall (s) | quad ratio | OEP | angle dev. (°) | recovery | certified optimal | × PyMeshLab |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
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
            // The same grid made irregular: each vertex moved in the plane by up to 0.15 of the
            // mean edge length per coordinate, so quads are no longer rectangles and merges
            // compete (the ground truth is the jittered grid before the split).
            (
                "the same grid, vertices jittered by 0.15".to_string(),
                ["grid", "--size", "4,1", "--segments", grid, "--jitter", "0.15", "--jitter-seed", "1"].map(String::from).to_vec(),
                true,
            ),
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
            let mut run = vec!["tri2quad", input.to_str().unwrap(), "-o", output.to_str().unwrap(), "--json", report.to_str().unwrap()];
            if py.is_some() && size == "20k" {
                run.extend(["--dump-graph", graph.to_str().unwrap()]);
            }
            let pm_out = dir.join(format!("{size}-{k}-pymeshlab.obj"));
            // `runs` runs of each tool, alternating, so both see the same state of this shared
            // machine; each keeps its fastest (our report with the smallest operator time).
            let (mut json, mut wall) = (String::new(), f64::INFINITY);
            let mut pm: Option<(f64, f64)> = None;
            for _ in 0..runs {
                let start = Instant::now();
                quadlink(&bin, &run)?;
                let this_wall = start.elapsed().as_secs_f64();
                let this = std::fs::read_to_string(&report)?;
                if json.is_empty() || operator_seconds(&this) < operator_seconds(&json) {
                    json = this;
                }
                wall = wall.min(this_wall);
                if let Some(py) = &py {
                    let start = Instant::now();
                    let out = python(py, "pymeshlab_tri2quad.py", &[&input, &pm_out])?;
                    let this_wall = start.elapsed().as_secs_f64();
                    let filter = field(&out, "seconds").parse::<f64>().unwrap_or(f64::NAN);
                    pm = Some(pm.map_or((filter, this_wall), |(f, w)| (f.min(filter), w.min(this_wall))));
                }
            }
            let num = |key: &str| field(&json, key).parse::<f64>().unwrap_or(f64::NAN);
            // Phase times live under "phase_seconds" (whose "candidates" differs from the count).
            let phases = &json[json.find("\"phase_seconds\"").unwrap_or(0)..];
            let phase = |key: &str| field(phases, key).parse::<f64>().unwrap_or(f64::NAN);
            // Each OBJ is read once: the ground truth, the input and our output.
            let truth_mesh = if *has_truth { Some(read_obj(&truth)?) } else { None };
            let ours = read_obj(&output)?;
            let recovery = match &truth_mesh {
                Some(t) => {
                    let gt = quad_sets(t);
                    format!("{:.4}", gt.intersection(&quad_sets(&ours)).count() as f64 / gt.len() as f64)
                }
                None => "–".into(),
            };
            let row = format!(
                "| {name} | {} | {} / {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {wall:.2} | {:.4} | {:.4} | {:.2} | {recovery} | {} | {} |\n",
                field(&json, "input_triangles"),
                field(&json, "valid_candidates"),
                field(&json, "candidates"),
                phase("candidates"),
                phase("weights"),
                phase("matching"),
                phase("output"),
                operator_seconds(&json),
                num("quad_ratio"),
                num("oep"),
                angle_deviation(&ours),
                field(&json, "optimal"),
                pm.map_or("–".into(), |(filter, _)| format!("{:.2}", operator_seconds(&json) / filter)),
            );
            print!("{row}");
            table.push_str(&row);
            if let (Some(py), Some((filter, wall))) = (&py, pm) {
                let obj = read_obj(&pm_out)?;
                let recovery = match &truth_mesh {
                    Some(t) => {
                        // PyMeshLab keeps the input's vertices in order (it writes them with
                        // seven decimals): then its quads compare by vertex index, as ours do.
                        // Only if it renumbered are quads compared by rounded corner positions.
                        let same_vertices = ours.n_vertices() == obj.n_vertices()
                            && ours.positions().iter().zip(obj.positions()).all(|(a, b)| (a - b).amax() < 1e-6);
                        if same_vertices {
                            let gt = quad_sets(t);
                            format!("{:.4}", gt.intersection(&quad_sets(&obj)).count() as f64 / gt.len() as f64)
                        } else {
                            let gt = quad_keys(t);
                            format!("{:.4} (by position)", gt.intersection(&quad_keys(&obj)).count() as f64 / gt.len() as f64)
                        }
                    }
                    None => "–".into(),
                };
                let row = format!(
                    "| ↳ PyMeshLab `meshing_tri_to_quad_dominant(level=2)` | | | | | | | {filter:.3} (filter) | {wall:.2} | {:.4} | {:.4} | {:.2} | {recovery} | no (greedy) | |\n",
                    quad_ratio(&obj),
                    opposite_edge_parallelism(&obj).unwrap_or(f64::NAN),
                    angle_deviation(&obj),
                );
                print!("{row}");
                table.push_str(&row);
                if size == "20k" {
                    let json = python(py, "networkx_matching.py", &[&graph])?;
                    let same = field(&json, "weight") == field(&std::fs::read_to_string(&report)?, "objective_int");
                    let row = format!(
                        "| ↳ networkx `max_weight_matching`, same graph | | | | | {} (matching) | | | | | | | | objective {} ours | |\n",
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
        "\nCommand: `cargo xtask bench tri2quad --sizes {}{}{}{}` (release build; {runs} runs of each tool, alternating, the fastest of each kept: our phase times from the report of the run with the smallest operator time, PyMeshLab's filter time as its script measures it; wall time of the whole process including reading and writing OBJ; × PyMeshLab is our operator time over PyMeshLab's filter time). Machine: {}.\n",
        sizes.join(","),
        only.map_or(String::new(), |o| format!(" --only {o}")),
        if runs == 3 { String::new() } else { format!(" --runs {runs}") },
        if py.is_some() { " --python" } else { "" },
        machine()
    ));
    // The 2M rows take long; they get their own section so other runs do not erase them.
    update_section(if sizes == ["2m"] { "tri2quad-2m" } else { "tri2quad" }, &table)
}

/// `cargo xtask bench matching`: the exact matching on every shared test graph, against its
/// known optimum.
pub fn matching(args: &[&str]) -> Result<()> {
    anyhow::ensure!(args.is_empty(), MATCHING_USAGE);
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
