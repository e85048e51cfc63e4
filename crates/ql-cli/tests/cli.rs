//! End-to-end tests: the real `quadlink` binary on real files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// The `quadlink` binary cargo built for these tests (with the workspace's features, so no
/// second build of its dependencies).
fn quadlink() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_quadlink"))
}

fn run(args: &[&str]) -> Output {
    Command::new(quadlink()).args(args).output().unwrap()
}

fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(out.status.success(), "quadlink {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn info_json(path: &Path) -> Value {
    serde_json::from_str(&run_ok(&["info", path.to_str().unwrap(), "--json"])).unwrap()
}

#[test]
fn info_json_has_exactly_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let gp = dir.path().join("gp.obj");
    run_ok(&["goldberg", "--m", "2", "--n", "1", "-o", gp.to_str().unwrap()]);
    let v = info_json(&gp);
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "bbox_max", "bbox_min", "boundary_edges", "components", "faces", "ngons", "nonmanifold_edges", "quad_ratio",
            "quads", "triangles", "vertices"
        ]
    );
    // GP(2, 1): T = 7, V = 140, F = 72 (12 pentagons and 60 hexagons).
    assert_eq!(v["vertices"], 140);
    assert_eq!(v["faces"], 72);
    assert_eq!(v["ngons"], 72);
    assert_eq!(v["quads"], 0);
    assert_eq!(v["boundary_edges"], 0);
    assert_eq!(v["components"], 1);
    let lo = v["bbox_min"].as_array().unwrap();
    assert!(lo.iter().all(|c| c.as_f64().unwrap() > -1.0 - 1e-12));
}

#[test]
fn primitives_round_trip_through_every_format() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["obj", "ply", "off"] {
        let out = dir.path().join(format!("box.{ext}"));
        run_ok(&["primitive", "box", "--size", "1,2,3", "--segments", "2,3,4", "-o", out.to_str().unwrap()]);
        let v = info_json(&out);
        assert_eq!(v["quads"], 2 * (2 * 3 + 3 * 4 + 4 * 2), "{ext}");
        assert_eq!(v["quad_ratio"], 1.0);
        assert_eq!(v["bbox_max"], serde_json::json!([0.5, 1.0, 1.5]));
    }
    let cyl = dir.path().join("cyl.obj");
    run_ok(&["primitive", "cylinder", "--radial", "10", "--rings", "3", "-o", cyl.to_str().unwrap()]);
    let v = info_json(&cyl);
    assert_eq!((v["quads"].as_u64(), v["triangles"].as_u64()), (Some(30), Some(20)));
    for kind in [&["cone"][..], &["torus"], &["lathe", "--segments", "7"], &["extrude", "--caps", "triangulated"]] {
        let out = dir.path().join(format!("{}.obj", kind[0]));
        let mut args = vec!["primitive"];
        args.extend_from_slice(kind);
        args.extend_from_slice(&["-o", out.to_str().unwrap()]);
        run_ok(&args);
        assert_eq!(info_json(&out)["boundary_edges"], 0, "{kind:?}");
    }
    // Only the outputs are left: atomic writes leave no temporary files behind.
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn primitive_jitter_keeps_the_grid_and_the_split() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, tri) = (dir.path().join("truth.obj"), dir.path().join("tri.obj"));
    let grid = ["primitive", "grid", "--size", "4,1", "--segments", "8,4", "--jitter", "0.15", "--jitter-seed", "3"];
    run_ok(&[&grid[..], &["-o", truth.to_str().unwrap()]].concat());
    run_ok(&[&grid[..], &["--split-seed", "1", "-o", tri.to_str().unwrap()]].concat());
    let (a, b) = (info_json(&truth), info_json(&tri));
    assert_eq!((a["quads"].as_u64(), b["triangles"].as_u64()), (Some(32), Some(64)));
    // The same jitter before the split: both files hold the same moved vertices, still flat.
    assert_eq!(a["bbox_min"], b["bbox_min"]);
    assert_eq!(a["bbox_max"][2], 0.0);
    assert_ne!(a["bbox_max"], serde_json::json!([2.0, 0.5, 0.0]), "nothing moved");
    let bad = run(&["primitive", "grid", "--jitter=-1", "-o", dir.path().join("bad.obj").to_str().unwrap()]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("jitter"));
}

#[test]
fn info_table_is_readable() {
    let dir = tempfile::tempdir().unwrap();
    let t = dir.path().join("torus.ply");
    run_ok(&["primitive", "torus", "--major-segments", "8", "--minor-segments", "4", "-o", t.to_str().unwrap()]);
    let table = run_ok(&["info", t.to_str().unwrap()]);
    for needle in ["quads                      32", "quad ratio", "euler (V-E+F)                 0"] {
        assert!(table.contains(needle), "missing `{needle}` in\n{table}");
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    let out = run(&["info", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.obj: line 4: corner 2: v index 9 is out of range"), "{err}");
    let out = run(&["info", dir.path().join("missing.obj").to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("missing.obj"), "{err}");
    // The operating system's reason once, not again as the error's source.
    assert_eq!(err.matches("(os error 2)").count(), 1, "{err}");
    let out = run(&["goldberg", "--m", "1", "--n", "3", "-o", dir.path().join("x.obj").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("m ≥ n"));
    assert!(!dir.path().join("x.obj").exists());
}

#[test]
fn tokenize_json_and_detokenize_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let gp = dir.path().join("gp.obj");
    run_ok(&["goldberg", "--m", "2", "--n", "0", "-o", gp.to_str().unwrap()]);
    for (mode, shared, vocab_size, has_centroids) in [
        ("single-separate", false, 3073, true),
        ("single-separate", true, 1025, true),
        ("single", false, 3072, false),
        ("dual", false, 6144, true),
        ("dual-separate", true, 2048, true),
    ] {
        let mut args = vec!["tokenize", gp.to_str().unwrap(), "--json", "--mode", mode];
        if shared {
            args.push("--shared-vocab");
        }
        let text = run_ok(&args);
        let v: Value = serde_json::from_str(&text).unwrap();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(keys, ["collapsed", "mode", "n_centroids", "n_vertices", "tokens", "vocab_size"]);
        assert_eq!(v["mode"], mode);
        assert_eq!(v["vocab_size"], vocab_size);
        // GP(2, 0): T = 4, 80 vertices, 42 faces.
        assert_eq!(v["n_vertices"], 80);
        let n_centroids = if has_centroids { 42 } else { 0 };
        assert_eq!(v["n_centroids"], n_centroids);
        let n_tokens = 3 * (80 + n_centroids) + usize::from(mode == "single-separate");
        assert_eq!(v["tokens"].as_array().unwrap().len(), n_tokens, "{mode}");

        let json_path = dir.path().join(format!("{mode}-{shared}.json"));
        std::fs::write(&json_path, &text).unwrap();
        let ply = dir.path().join(format!("{mode}-{shared}.ply"));
        run_ok(&["detokenize", json_path.to_str().unwrap(), "-o", ply.to_str().unwrap()]);
        let body = std::fs::read_to_string(&ply).unwrap();
        assert!(body.contains("property uchar kind"));
        let rows: Vec<&str> = body.split("end_header\n").nth(1).unwrap().lines().collect();
        assert_eq!(rows.len(), 80 + n_centroids);
        assert_eq!(rows.iter().filter(|r| r.ends_with(" 1")).count(), n_centroids);
    }
    // The human-readable form prints the statistics and the sequence.
    let table = run_ok(&["tokenize", gp.to_str().unwrap()]);
    assert!(table.contains("anchors: 80 vertices, 42 centroids"), "{table}");
    assert!(table.contains("<sep> 3072"), "{table}");
}

#[test]
fn detokenize_reports_bad_sequences_and_never_overwrites() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"mode": "single-separate", "vocab_size": 3073, "tokens": [0, 2048, 1024, 3072]}"#).unwrap();
    let out = run(&["detokenize", bad.to_str().unwrap(), "-o", dir.path().join("x.ply").to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("token 1: expected a Y coordinate, got a X coordinate"), "{err}");
    assert!(!dir.path().join("x.ply").exists());
    let out = run(&["detokenize", bad.to_str().unwrap(), "-o", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to write"));
    assert!(std::fs::read_to_string(&bad).unwrap().contains("3072"), "the input is intact");
}

/// A torus of 24 × 8 quads split along alternating diagonals, written as OBJ.
fn triangulated_torus(path: &Path) {
    use ql_mesh::generators::{TorusParams, torus};
    let quads = torus(&TorusParams { major_radius: 2.0, minor_radius: 0.6, major_segments: 24, minor_segments: 8 }).unwrap();
    let mut tris = Vec::new();
    for (k, f) in quads.faces().enumerate() {
        let [a, b, c, d] = [f[0], f[1], f[2], f[3]];
        if k % 2 == 0 {
            tris.extend([[a, b, c], [a, c, d]]);
        } else {
            tris.extend([[a, b, d], [b, c, d]]);
        }
    }
    let mesh = ql_mesh::PolyMesh::from_triangles(quads.positions().to_vec(), &tris).unwrap();
    ql_mesh::write_mesh(path, &mesh).unwrap();
}

#[test]
fn tri2quad_converts_and_reports() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("torus_tri.obj");
    triangulated_torus(&input);
    let before = std::fs::read(&input).unwrap();
    let out = dir.path().join("torus_quad.ply");
    let report = dir.path().join("report.json");
    run_ok(&["tri2quad", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--json", report.to_str().unwrap()]);
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    for key in ["quads", "triangles", "quad_ratio", "objective", "optimal", "seconds"] {
        assert!(r.get(key).is_some(), "missing `{key}` in {r}");
    }
    assert_eq!((r["quads"].as_u64(), r["triangles"].as_u64(), r["optimal"].as_bool()), (Some(192), Some(0), Some(true)));
    assert_eq!(info_json(&out)["quads"], 192);
    assert_eq!(std::fs::read(&input).unwrap(), before, "the input is never touched");
    // Greedy gives an objective no higher than the global one.
    let greedy_report = dir.path().join("greedy.json");
    run_ok(&["tri2quad", input.to_str().unwrap(), "-o", dir.path().join("g.obj").to_str().unwrap(), "--greedy", "--json", greedy_report.to_str().unwrap()]);
    let g: Value = serde_json::from_str(&std::fs::read_to_string(&greedy_report).unwrap()).unwrap();
    assert!(g["objective_int"].as_i64() <= r["objective_int"].as_i64());
    assert_eq!(g["optimal"], Value::Null);
    // Writing over the input is refused.
    let refused = run(&["tri2quad", input.to_str().unwrap(), "-o", input.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("refusing to write"));
}

#[test]
fn tri2quad_batches_directories_manifests_and_shards() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in");
    std::fs::create_dir_all(input.join("nested")).unwrap();
    for name in ["a.obj", "b.off", "nested/c.ply", "nested/d.obj"] {
        triangulated_torus(&input.join(name));
    }
    std::fs::write(input.join("notes.txt"), "not a mesh").unwrap();
    let out = dir.path().join("out");
    let report = dir.path().join("batch.json");
    run_ok(&["tri2quad", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--json", report.to_str().unwrap()]);
    let entries: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(entries.as_array().unwrap().len(), 4);
    for name in ["a.obj", "b.off", "nested/c.ply", "nested/d.obj"] {
        assert_eq!(info_json(&out.join(name))["quads"], 192, "{name}");
    }
    // Shards 0/2 and 1/2 split the sorted list between them.
    let (s0, s1) = (dir.path().join("s0"), dir.path().join("s1"));
    run_ok(&["tri2quad", input.to_str().unwrap(), "-o", s0.to_str().unwrap(), "--shard", "0/2"]);
    run_ok(&["tri2quad", input.to_str().unwrap(), "-o", s1.to_str().unwrap(), "--shard", "1/2"]);
    assert!(s0.join("a.obj").exists() && s0.join("nested/c.ply").exists());
    assert!(s1.join("b.off").exists() && s1.join("nested/d.obj").exists());
    assert!(!s0.join("b.off").exists() && !s1.join("a.obj").exists());
    // A manifest lists files relative to itself; a bad file fails the batch but not the others.
    std::fs::write(input.join("bad.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let manifest = input.join("list.txt");
    std::fs::write(&manifest, "# two meshes\na.obj\nbad.obj\n").unwrap();
    let m_out = dir.path().join("m");
    let failed = run(&["tri2quad", manifest.to_str().unwrap(), "-o", m_out.to_str().unwrap()]);
    assert!(!failed.status.success());
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(err.contains("bad.obj") && err.contains("line 2") && err.contains("1 meshes failed"), "{err}");
    assert!(m_out.join("a.obj").exists());
    // Never into the input directory.
    assert!(!run(&["tri2quad", input.to_str().unwrap(), "-o", input.to_str().unwrap()]).status.success());
    // Resuming: with --skip-existing only the mesh whose output is missing is converted.
    std::fs::remove_file(out.join("nested/c.ply")).unwrap();
    let before = std::fs::metadata(out.join("a.obj")).unwrap().modified().unwrap();
    let resumed = run(&["tri2quad", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--skip-existing", "--json", report.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&resumed.stderr);
    // bad.obj is new in the folder, so it is tried, and fails.
    assert!(!resumed.status.success() && err.contains("3 of 5 meshes have their output") && err.contains("converted 1 of 2"), "{err}");
    assert_eq!(info_json(&out.join("nested/c.ply"))["quads"], 192);
    assert_eq!(std::fs::metadata(out.join("a.obj")).unwrap().modified().unwrap(), before, "a.obj was left alone");
}

#[test]
fn eval_json_keys_table_and_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    run_ok(&["primitive", "box", "--size", "2,1,1", "--segments", "8,4,4", "-o", &p("gt.obj")]);
    run_ok(&["primitive", "box", "--size", "2,1,1", "--segments", "8,4,4", "--split-seed", "3", "-o", &p("tri.obj")]);
    // Against itself: CD = HD = 0, IoU = QR = EFR = 1.
    let table = run_ok(&["eval", &p("gt.obj"), "--gt", &p("gt.obj"), "--samples", "5000", "--iou-res", "32", "--json", &p("self.json")]);
    assert!(table.lines().any(|l| l.split_whitespace().collect::<Vec<_>>() == ["cd", "0.000000"]), "{table}");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(p("self.json")).unwrap()).unwrap();
    for key in ["cd", "hd", "iou", "qr", "efr", "oep", "efc", "quality"] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!((v["cd"].as_f64(), v["hd"].as_f64(), v["iou"].as_f64()), (Some(0.0), Some(0.0), Some(1.0)));
    assert!((v["efr"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert_eq!(v["quality"]["watertight"], true);
    // Without a ground truth the fidelity keys are null, the topology ones are not.
    run_ok(&["eval", &p("tri.obj"), "--json", &p("alone.json")]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(p("alone.json")).unwrap()).unwrap();
    assert!(v["cd"].is_null() && v["hd"].is_null() && v["iou"].is_null() && v["efr"].is_null());
    assert_eq!(v["qr"].as_f64(), Some(0.0));
    // Never over an input.
    let out = run(&["eval", &p("tri.obj"), "--json", &p("tri.obj")]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("refusing to write"));
    // Pairs: a summary CSV with one row per pair, a plot, and a clear error for a bad row.
    std::fs::write(p("pairs.csv"), "method,pred,gt\ntris,tri.obj,gt.obj\nquads,gt.obj,gt.obj\n").unwrap();
    run_ok(&["eval", "--pairs", &p("pairs.csv"), "--out", &p("out"), "--samples", "2000", "--iou-res", "24"]);
    let csv = std::fs::read_to_string(dir.path().join("out/summary.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    assert!(csv.starts_with("method,pred,gt,cd,hd,iou,qr,efr,oep,efc,error\n"));
    let svg = std::fs::read_to_string(dir.path().join("out/summary.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains(">EFR<") && svg.contains(">tris<"));
    std::fs::write(p("bad.csv"), "method,pred,gt\nx,gt.obj\n").unwrap();
    let out = run(&["eval", "--pairs", &p("bad.csv"), "--out", &p("out2")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("bad.csv: line 2: expected 3 fields, found 2"), "{err}");
}

#[test]
fn reassemble_reports_and_reproduces() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    run_ok(&["goldberg", "--m", "3", "--n", "1", "-o", &p("gp.obj")]);
    for retrieval in ["euclidean", "oracle"] {
        let out = run_ok(&["reassemble", &p("gp.obj"), "-o", &p("re.obj"), "--retrieval", retrieval, "--arities", "6,5", "--json", &p("r.json")]);
        assert!(out.starts_with("recon_rate 1.0000 face_accuracy 1.0000 conflicts 0"), "{out}");
        let v: Value = serde_json::from_str(&std::fs::read_to_string(p("r.json")).unwrap()).unwrap();
        for key in ["recon_rate", "face_accuracy", "conflicts", "seconds"] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["faces_by_arity"]["5"], 12);
        // The output keeps the input's vertices exactly.
        assert_eq!(info_json(Path::new(&p("re.obj")))["vertices"], info_json(Path::new(&p("gp.obj")))["vertices"]);
        std::fs::remove_file(p("re.obj")).unwrap();
    }
    // Quad-first on a hexagonal mesh makes quads that are not the original faces.
    run_ok(&["reassemble", &p("gp.obj"), "-o", &p("q.obj"), "--no-centroid", "--json", &p("q.json")]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(p("q.json")).unwrap()).unwrap();
    assert_eq!(v["face_accuracy"].as_f64(), Some(0.0));
    // Never over its input.
    let out = run(&["reassemble", &p("gp.obj"), "-o", &p("gp.obj")]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("refusing to write"));
}

/// Two AC3D objects whose quads share an edge through separate vertex copies, a two-sided
/// (doubled) quad, a polygon that names a vertex twice, and a line surface.
const TWO_QUADS_AC: &str = "AC3Db
MATERIAL \"m\" rgb 1 1 1  amb 0.2 0.2 0.2  emis 0 0 0  spec 0.5 0.5 0.5  shi 10  trans 0
OBJECT world
kids 2
OBJECT poly
numvert 4
0 0 0
1 0 0
1 1 0
0 1 0
numsurf 3
SURF 0x20
refs 4
0 0 0
1 0 0
2 0 0
3 0 0
SURF 0x20
refs 4
3 0 0
2 0 0
1 0 0
0 0 0
SURF 0x0
refs 3
0 0 0
1 0 0
0 0 0
kids 0
OBJECT poly
loc 1 0 0
numvert 4
0 0 0
1 0 0
1 1 0
0 1 0
numsurf 2
SURF 0x0
refs 4
0 0 0
1 0 0
2 0 0
3 0 0
SURF 0x2
refs 2
0 0 0
2 0 0
kids 0
";

#[test]
fn clean_welds_an_ac3d_file_and_reports_every_change() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("two.ac");
    std::fs::write(&input, TWO_QUADS_AC).unwrap();
    // The strict reader refuses the pinched polygon instead of dropping it silently.
    let strict = run(&["info", input.to_str().unwrap()]);
    assert!(!strict.status.success());
    assert!(String::from_utf8_lossy(&strict.stderr).contains("line 24"), "{}", String::from_utf8_lossy(&strict.stderr));
    let out = dir.path().join("clean.obj");
    let v: Value = serde_json::from_str(&run_ok(&["clean", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(v["dropped_faces"], 1);
    assert_eq!(v["input_faces"], 3);
    assert_eq!(v["welded_vertices"], 2);
    assert_eq!(v["duplicate_faces"], 1);
    assert_eq!(v["faces"], 2);
    assert_eq!(v["vertices"], 6);
    let info = info_json(&out);
    assert_eq!(info["quads"], 2);
    assert_eq!(info["components"], 1, "the shared edge is welded");
    assert_eq!(info["boundary_edges"], 6);
    // Never over the input.
    let before = std::fs::read(&input).unwrap();
    let refused = run(&["clean", input.to_str().unwrap(), "-o", input.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert_eq!(std::fs::read(&input).unwrap(), before);
}

#[test]
fn clean_normalize_fingerprints_the_shape_not_its_placement() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    run_ok(&["goldberg", "--m", "2", "--n", "1", "-o", &p("g.obj")]);
    run_ok(&["goldberg", "--m", "2", "--n", "1", "--rotation-seed", "5", "-o", &p("r.obj")]);
    run_ok(&["goldberg", "--m", "2", "--n", "1", "--rotation-seed", "5", "-o", &p("r2.ply")]);
    let clean = |input: &str, out: &str| -> Value {
        serde_json::from_str(&run_ok(&["clean", &p(input), "-o", &p(out), "--normalize", "--json"])).unwrap()
    };
    let (g, r, r2) = (clean("g.obj", "g1.obj"), clean("r.obj", "r1.obj"), clean("r2.ply", "r3.obj"));
    let fp = g["fingerprint"].as_str().unwrap();
    assert_eq!(fp.len(), 16);
    assert_ne!(fp, r["fingerprint"].as_str().unwrap(), "a rotated copy is another shape");
    assert_eq!(r["fingerprint"], r2["fingerprint"], "the same rotation through another format");
    // The rotated Goldberg polyhedron keeps its topology; the output lies in [-1, 1]^3 and
    // touches it on its longest side.
    let info = info_json(&dir.path().join("r1.obj"));
    assert_eq!((info["faces"].as_u64(), info["ngons"].as_u64()), (Some(72), Some(72)));
    let (lo, hi) = (info["bbox_min"].as_array().unwrap(), info["bbox_max"].as_array().unwrap());
    let extent = (0..3).map(|i| hi[i].as_f64().unwrap() - lo[i].as_f64().unwrap()).fold(0.0, f64::max);
    assert!((extent - 2.0).abs() < 1e-9, "{extent}");
    assert!(lo.iter().chain(hi).all(|v| v.as_f64().unwrap().abs() <= 1.0 + 1e-12));
}

#[test]
fn catalog_lists_the_models_of_a_sweet_home_3d_catalog() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ql-mesh/tests/fixtures/cube.sh3f");
    let v: Value = serde_json::from_str(&run_ok(&["catalog", fixture.to_str().unwrap(), "--json"])).unwrap();
    let pieces = v["pieces"].as_array().unwrap();
    assert_eq!(pieces.len(), 1);
    assert_eq!(pieces[0]["model"], "cube/cube.obj");
    assert_eq!(pieces[0]["creator"], "QuadLink-rs");
    let inner = format!("{}!{}", fixture.display(), pieces[0]["model"].as_str().unwrap());
    assert_eq!(info_json(Path::new(&inner))["faces"], 6);
    let bad = run(&["catalog", Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml").to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("Cargo.toml"), "{}", String::from_utf8_lossy(&bad.stderr));
}

#[test]
fn render_writes_a_png_of_the_mesh_and_never_over_its_input() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = dir.path().join("cyl.obj");
    run_ok(&["primitive", "cylinder", "--radial", "8", "-o", mesh.to_str().unwrap()]);
    let png = dir.path().join("cyl.png");
    run_ok(&["render", mesh.to_str().unwrap(), "-o", png.to_str().unwrap(), "--size", "160,120"]);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 160);
    assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 120);
    let refused = run(&["render", mesh.to_str().unwrap(), "-o", mesh.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert!(ql_mesh::read_mesh(&mesh).is_ok(), "the input is intact");
    let bad = run(&["render", mesh.to_str().unwrap(), "-o", png.to_str().unwrap(), "--size", "0,10"]);
    assert!(!bad.status.success());
}

#[test]
fn fit_brings_a_jittered_box_back_onto_the_box_and_keeps_its_faces() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, jittered, fitted) = (dir.path().join("truth.obj"), dir.path().join("jittered.obj"), dir.path().join("fitted.obj"));
    let shape = ["primitive", "box", "--size", "2,1.2,0.8", "--segments", "4,3,2"];
    run_ok(&[&shape[..], &["-o", truth.to_str().unwrap()]].concat());
    run_ok(&[&shape[..], &["--jitter", "0.1", "--jitter-seed", "2", "-o", jittered.to_str().unwrap()]].concat());
    let out = run_ok(&["fit", jittered.to_str().unwrap(), "--to", truth.to_str().unwrap(), "-o", fitted.to_str().unwrap(), "--radius", "16", "--json"]);
    let r: Value = serde_json::from_str(&out).unwrap();
    let (before, after) = (r["mean_distance_before"].as_f64().unwrap(), r["mean_distance_after"].as_f64().unwrap());
    assert!(before > 0.003 && after < 0.3 * before, "{r}");
    // 16 levels of the box's frame (its longest side, 2, spans 1024 levels) on each axis.
    assert!((r["max_move"].as_f64().unwrap() - 16.0 * 2.0 / 1024.0).abs() < 1e-12, "{r}");
    assert!(r["largest_move"].as_f64().unwrap() <= 16.0 * 2.0 / 1024.0 * 3f64.sqrt() + 1e-12, "{r}");
    let faces = |p: &Path| ql_mesh::read_mesh(p).unwrap().faces().map(<[u32]>::to_vec).collect::<Vec<_>>();
    assert_eq!(faces(&fitted), faces(&jittered));
    // Never over an input; a radius of 0 levels is refused.
    let over = run(&["fit", jittered.to_str().unwrap(), "--to", truth.to_str().unwrap(), "-o", jittered.to_str().unwrap()]);
    assert!(!over.status.success());
    let zero = run(&["fit", jittered.to_str().unwrap(), "--to", truth.to_str().unwrap(), "-o", dir.path().join("z.obj").to_str().unwrap(), "--radius", "0"]);
    assert!(!zero.status.success() && String::from_utf8_lossy(&zero.stderr).contains("--radius must be between 1 and 1023 levels"), "{}", String::from_utf8_lossy(&zero.stderr));
    assert!(!dir.path().join("z.obj").exists());
}
