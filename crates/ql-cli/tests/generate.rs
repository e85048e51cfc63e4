//! End to end: `quadlink generate` with a model folder trained here to memorise one mesh
//! regenerates that mesh (Stage I anchors, Stage II links, Stage III faces), in the input's
//! frame, with the report's QR and CD/HD.
#![cfg(feature = "models")]

use std::path::Path;
use std::process::Command;

use ql_mesh::generators::{BoxParams, box_mesh};
use ql_models::data::{AnchorExample, LinkExample, TokenBatch};
use ql_models::hourglass::HourglassConfig;
use ql_models::{AnchorModelConfig, AnchorTrainer, Backend, LinkModelConfig, LinkTrainer, LrSchedule, PointEncoderConfig, TrainConfig, TripletSchedule};
use ql_token::Vocab;
use serde_json::Value;

/// Points per cloud: `quadlink generate` samples as many as the model's encoder is configured for.
const POINTS: usize = 256;

fn train_model_folder(dir: &Path, mesh: &ql_mesh::PolyMesh) {
    let vocab = Vocab::default();
    let device = Backend::Flex.device().unwrap().autodiff();
    let encoder = || PointEncoderConfig::new(32, 8, 2, 64, 1, POINTS);
    let decoder = HourglassConfig::new(vocab.size() as usize, 64, 4, 128, [1, 1, 1], 32, 128);
    let anchor_config = AnchorModelConfig::new(encoder(), decoder);
    let lr = || LrSchedule::new().with_lr(2e-3).with_warmup(10).with_cycle(100_000);
    let example = AnchorExample::from_mesh("box", mesh, vocab, POINTS, 3, 128).unwrap();
    let mut anchors = AnchorTrainer::new(anchor_config, vocab, TrainConfig::new(1500).with_lr(lr()).with_seed(1), &device);
    let batch = TokenBatch::new(&[&example], vocab);
    let mut loss = f64::INFINITY;
    while anchors.step < anchors.config.steps && loss > 0.01 {
        loss = anchors.step(&batch).loss;
    }
    assert!(loss <= 0.01, "Stage I did not memorise the box: loss {loss} after {} steps", anchors.step);
    anchors.save(&dir.join("anchors"), vocab).unwrap();

    let schedule = TripletSchedule::new().with_margin_warmup(10);
    let link_config = LinkModelConfig::new(encoder(), 32, 2, 64, 1, 16);
    let links_example = LinkExample::from_mesh("box", mesh, POINTS, 3, schedule.candidates).unwrap();
    let mut links = LinkTrainer::new(link_config, TrainConfig::new(400).with_lr(lr()).with_seed(2), &device);
    links.train(std::slice::from_ref(&links_example), &schedule, None, &mut |_| {}).unwrap();
    links.save(&dir.join("links")).unwrap();
}

#[test]
fn generate_regenerates_a_memorised_mesh_in_the_input_frame() {
    let dir = tempfile::tempdir().unwrap();
    // A 2×1×1 box of two quads per long side: 12 vertices, 10 quads.
    let unit = box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [2, 1, 1] }).unwrap();
    train_model_folder(&dir.path().join("model"), &ql_mesh::normalize(&unit).unwrap().0);

    // The input lives elsewhere and at another scale; the output comes back in its frame.
    let input = unit.map_positions(|p| p * 3.0 + ql_mesh::nalgebra::Vector3::new(10.0, -4.0, 2.0)).unwrap();
    let input_path = dir.path().join("input.obj");
    ql_mesh::write_mesh(&input_path, &input).unwrap();
    let (out, report) = (dir.path().join("out.obj"), dir.path().join("report.json"));
    let model = dir.path().join("model");
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", out.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "0", "--json", report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!((r["vertices"].as_u64(), r["centroids"].as_u64(), r["finished"].as_bool()), (Some(12), Some(10), Some(true)), "{r}");
    assert_eq!((r["faces"].as_u64(), r["quads"].as_u64(), r["quad_ratio"].as_f64()), (Some(10), Some(10), Some(1.0)), "{r}");
    // Quantisation to 1024 levels is all that separates the two (CD and HD are in the
    // normalised frame, from 100,000 samples per side, so HD carries the samples' spacing).
    assert!(r["cd"].as_f64().unwrap() < 0.01 && r["hd"].as_f64().unwrap() < 0.05, "{r}");
    // Where the time went: each part of the run, none negative, the comparison with the input
    // included (it was a mesh).
    let parts = ["seconds_read", "seconds_load", "seconds_cloud", "seconds_encode", "seconds_stage_1", "seconds_stage_2", "seconds_stage_3", "seconds_candidates", "seconds_compare"];
    for key in parts {
        assert!(r[key].as_f64().is_some_and(|t| t >= 0.0), "{key} in {r}");
    }
    assert!(r["seconds_compare"].as_f64().unwrap() > 0.0, "{r}");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("QR 1.0000"), "{stdout}");
    assert!(stdout.contains("seconds: reading ") && stdout.contains(", encoders ") && stdout.contains(", comparing "), "{stdout}");
    let mesh = ql_mesh::read_mesh(&out).unwrap();
    let (lo, hi) = mesh.bounding_box().unwrap();
    let (ilo, ihi) = input.bounding_box().unwrap();
    assert!((lo - ilo).norm() < 0.05 && (hi - ihi).norm() < 0.05, "output {lo:?}–{hi:?} against input {ilo:?}–{ihi:?}");

    // `--anchors` writes Stage I's 12 vertices and 10 centroids, in the input's frame, beside
    // the same mesh.
    let (again, anchors) = (dir.path().join("again.obj"), dir.path().join("anchors.ply"));
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", again.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "0", "--anchors", anchors.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&out).unwrap(), "asking for the anchors changed the mesh");
    let ply = std::fs::read_to_string(&anchors).unwrap();
    let rows: Vec<Vec<f64>> = ply.split("end_header\n").nth(1).unwrap().lines().map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 22, "{ply}");
    assert_eq!(rows.iter().filter(|r| r[3] == 1.0).count(), 10, "centroids have kind 1");
    assert!(rows.iter().all(|r| (0..3).all(|k| r[k] >= ilo[k] - 0.05 && r[k] <= ihi[k] + 0.05)), "anchors outside the input's box: {rows:?}");
    let same = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", again.to_str().unwrap(), "--model", model.to_str().unwrap(), "--anchors", again.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!same.status.success() && String::from_utf8_lossy(&same.stderr).contains("named both"), "{}", String::from_utf8_lossy(&same.stderr));

    // A point cloud without normals works too (normals estimated), and never over its input.
    let cloud = dir.path().join("cloud.xyz");
    let s = ql_mesh::sample_surface(&input, &ql_mesh::SampleConfig { n_points: 2000, seed: 4 }).unwrap();
    std::fs::write(&cloud, s.points.iter().map(|p| format!("{} {} {}\n", p.x, p.y, p.z)).collect::<String>()).unwrap();
    let from_cloud = dir.path().join("from-cloud.obj");
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", cloud.to_str().unwrap(), "-o", from_cloud.to_str().unwrap(), "--model", model.to_str().unwrap(), "--temperature", "0"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(ql_mesh::read_mesh(&from_cloud).unwrap().n_faces() > 0);
    // Sampled (not greedy) decoding gives the same mesh on one thread and on two.
    let on = |threads: &str| {
        let out = dir.path().join(format!("threads-{threads}.obj"));
        let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
            .args(["generate", cloud.to_str().unwrap(), "-o", out.to_str().unwrap(), "--model", model.to_str().unwrap()])
            .args(["--seed", "3", "--threads", threads])
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        std::fs::read(&out).unwrap()
    };
    assert_eq!(on("1"), on("2"), "the output depends on the thread count");
    let refused = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", cloud.to_str().unwrap(), "-o", cloud.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let missing = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", cloud.to_str().unwrap(), "-o", dir.path().join("x.obj").to_str().unwrap(), "--model", dir.path().join("nothing").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no model at"), "{}", String::from_utf8_lossy(&missing.stderr));
    // A looser centroid tolerance still gives the memorised box (its anchors are exact); a
    // factor that is not positive is refused before the model is run.
    let (loose, loose_report) = (dir.path().join("loose.obj"), dir.path().join("loose.json"));
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", loose.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "0", "--centroid-scale", "4", "--json", loose_report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&loose_report).unwrap()).unwrap();
    assert_eq!((r["quads"].as_u64(), r["centroid_scale"].as_f64()), (Some(10), Some(4.0)), "{r}");
    let bad = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", dir.path().join("y.obj").to_str().unwrap(), "--model", model.to_str().unwrap(), "--centroid-scale", "0"])
        .output()
        .unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--centroid-scale must be a positive number, not 0"), "{}", String::from_utf8_lossy(&bad.stderr));
    assert!(!dir.path().join("y.obj").exists());

    // The fit keeps the faces and brings the mesh no farther from the cloud; each vertex
    // moves at most 8 levels (8 · 2 / 1024 on each axis, in the model's frame).
    let (fitted, fit_report) = (dir.path().join("fitted.obj"), dir.path().join("fitted.json"));
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", fitted.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "0", "--fit-radius", "8", "--json", fit_report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(String::from_utf8_lossy(&run.stdout).contains("fitted to the model's point cloud (at most 8 levels, 10 iterations)"), "{}", String::from_utf8_lossy(&run.stdout));
    let f: Value = serde_json::from_str(&std::fs::read_to_string(&fit_report).unwrap()).unwrap();
    let plain: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert!(plain["fit"].is_null() && plain["fit_radius"].as_u64() == Some(0), "{plain}");
    assert_eq!((f["fit_radius"].as_u64(), f["fit_iterations"].as_u64(), f["quads"].as_u64(), f["faces"].as_u64()), (Some(8), Some(10), Some(10), Some(10)), "{f}");
    let (before, after) = (f["fit"]["mean_distance_before"].as_f64().unwrap(), f["fit"]["mean_distance_after"].as_f64().unwrap());
    assert!(after <= before + 1e-12, "{f}");
    assert!(f["fit"]["largest_move"].as_f64().unwrap() <= 8.0 * 2.0 / 1024.0 * 3f64.sqrt() + 1e-12, "{f}");
    assert!(f["cd"].as_f64().unwrap() < 0.01, "{f}");
    let faces = |m: &ql_mesh::PolyMesh| m.faces().map(<[u32]>::to_vec).collect::<Vec<_>>();
    assert_eq!(faces(&ql_mesh::read_mesh(&fitted).unwrap()), faces(&ql_mesh::read_mesh(&out).unwrap()));

    // Three sampled candidates: the one kept is the first closest to the model's cloud, and
    // its seed is reported; greedy decoding refuses more than one.
    let (best, best_report) = (dir.path().join("best.obj"), dir.path().join("best.json"));
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", best.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "1", "--seed", "5", "--candidates", "3", "--threads", "3", "--json", best_report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&best_report).unwrap()).unwrap();
    // The three ran side by side; one after another (the reference) they give the same bytes.
    let (one, one_report) = (dir.path().join("one.obj"), dir.path().join("one.json"));
    let run_one = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", one.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "1", "--seed", "5", "--candidates", "3", "--threads", "1", "--json", one_report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run_one.status.success(), "{}", String::from_utf8_lossy(&run_one.stderr));
    let o: Value = serde_json::from_str(&std::fs::read_to_string(&one_report).unwrap()).unwrap();
    assert_eq!((r["candidate_workers"].as_u64(), o["candidate_workers"].as_u64()), (Some(3), Some(1)), "{r}\n{o}");
    assert_eq!((&r["candidate_cloud_cd"], &r["candidate_quad_ratio"], &r["chosen"]), (&o["candidate_cloud_cd"], &o["candidate_quad_ratio"], &o["chosen"]));
    assert_eq!(std::fs::read(&best).unwrap(), std::fs::read(&one).unwrap());
    let scores: Vec<f64> = r["candidate_cloud_cd"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap_or(f64::INFINITY)).collect();
    assert_eq!((r["candidates"].as_u64(), scores.len()), (Some(3), 3), "{r}");
    let chosen = r["chosen"].as_u64().unwrap() as usize;
    assert!(scores.iter().position(|&d| d <= scores[chosen]) == Some(chosen) && scores[chosen].is_finite(), "{r}");
    assert_eq!(r["chosen_seed"].as_u64() == Some(5), chosen == 0, "{r}");
    // Each candidate's open edges, for replaying other choices; the kept one's are the mesh's.
    assert_eq!((r["candidate_open_edges"].as_array().map(Vec::len), &r["candidate_open_edges"]), (Some(3), &o["candidate_open_edges"]), "{r}");
    assert_eq!(r["candidate_open_edges"][chosen], r["boundary_edges"], "{r}");
    assert!(String::from_utf8_lossy(&run.stdout).contains(&format!("kept candidate {} of 3", chosen + 1)));
    assert_eq!((r["closest"].as_u64(), r["quad_margin"].as_f64()), (Some(chosen as u64), Some(0.0)), "{r}");
    // With a wide quad margin the same three candidates are drawn, and the closest
    // quad-dominant one is kept, if there is one.
    // The same three candidates, with one margin set wide; its report.
    let with_margin = |name: &str, flag: &str| -> Value {
        let report = dir.path().join(format!("{name}.json"));
        let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
            .args(["generate", input_path.to_str().unwrap(), "-o", dir.path().join(format!("{name}.obj")).to_str().unwrap(), "--model", model.to_str().unwrap()])
            .args(["--temperature", "1", "--seed", "5", "--candidates", "3", flag, "100", "--json", report.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap()
    };
    let q = with_margin("quad", "--quad-margin");
    assert_eq!((&q["candidate_cloud_cd"], q["closest"].as_u64()), (&r["candidate_cloud_cd"], Some(chosen as u64)), "{q}");
    let ratios: Vec<f64> = q["candidate_quad_ratio"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let quad_dominant: Vec<usize> = (0..3).filter(|&i| ratios[i] >= 0.7 && scores[i].is_finite()).collect();
    let expected = quad_dominant.iter().copied().min_by(|&a, &b| scores[a].total_cmp(&scores[b])).unwrap_or(chosen);
    assert_eq!(q["chosen"].as_u64(), Some(expected as u64), "{q}");
    assert_eq!(q["quad_ratio"].as_f64(), Some(ratios[expected]), "{q}");
    // With a wide open margin, the candidate with the fewest open edges on the same side of QR
    // 0.7 as the closest (no quad margin) is kept.
    let e = with_margin("open", "--open-margin");
    assert_eq!((&e["candidate_open_edges"], e["quad_choice"].as_u64(), e["open_margin"].as_f64()), (&r["candidate_open_edges"], Some(chosen as u64), Some(100.0)), "{e}");
    let open: Vec<u64> = e["candidate_open_edges"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let side: Vec<usize> = (0..3).filter(|&i| scores[i].is_finite() && (ratios[i] >= 0.7) == (ratios[chosen] >= 0.7)).collect();
    let fewest = side.iter().copied().min_by(|&a, &b| open[a].cmp(&open[b]).then(scores[a].total_cmp(&scores[b]))).unwrap();
    assert_eq!((e["chosen"].as_u64(), e["boundary_edges"].as_u64()), (Some(fewest as u64), Some(open[fewest])), "{e}");
    let greedy = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["generate", input_path.to_str().unwrap(), "-o", dir.path().join("z.obj").to_str().unwrap(), "--model", model.to_str().unwrap()])
        .args(["--temperature", "0", "--candidates", "2"])
        .output()
        .unwrap();
    assert!(!greedy.status.success() && String::from_utf8_lossy(&greedy.stderr).contains("needs a temperature above 0"), "{}", String::from_utf8_lossy(&greedy.stderr));

    // The model folder's `decoding.json` sets what the options leave out; a bad one is an
    // error naming the file.
    let decoding = model.join("decoding.json");
    let with_file = |contents: &str, extra: &[&str]| {
        std::fs::write(&decoding, contents).unwrap();
        let report = dir.path().join("decoding-report.json");
        let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
            .args(["generate", input_path.to_str().unwrap(), "-o", dir.path().join("decoded.obj").to_str().unwrap(), "--model", model.to_str().unwrap()])
            .arg("--json")
            .arg(&report)
            .args(extra)
            .output()
            .unwrap();
        let r: Option<Value> = run.status.success().then(|| serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap());
        (r, String::from_utf8_lossy(&run.stderr).into_owned())
    };
    let (r, err) = with_file(r#"{"temperature": 0, "centroid_scale": 2}"#, &[]);
    let r = r.unwrap_or_else(|| panic!("{err}"));
    assert_eq!((r["temperature"].as_f64(), r["candidates"].as_u64(), r["centroid_scale"].as_f64(), r["quads"].as_u64()), (Some(0.0), Some(1), Some(2.0), Some(10)), "{r}");
    let (r, err) = with_file(r#"{"temperature": 0, "centroid_scale": 2}"#, &["--centroid-scale", "3"]);
    assert_eq!(r.unwrap_or_else(|| panic!("{err}"))["centroid_scale"].as_f64(), Some(3.0));
    let (r, err) = with_file(r#"{"temperature": 0, "surface_radius": 40}"#, &[]);
    let r = r.unwrap_or_else(|| panic!("{err}"));
    assert!(r["surface_radius"].as_u64() == Some(40) && r["guide_fallbacks"].is_u64(), "{r}");
    let (r, err) = with_file(r#"{"temperature": 0, "surface_radius": 40}"#, &["--surface-radius", "0"]);
    assert_eq!(r.unwrap_or_else(|| panic!("{err}"))["guide_fallbacks"].as_u64(), Some(0));
    let (r, err) = with_file(r#"{"surface_radius": 1024}"#, &[]);
    assert!(r.is_none() && err.contains("--surface-radius must be below 1024 levels, not 1024") && err.contains("decoding.json"), "{err}");
    let (r, err) = with_file(r#"{"fit_radius": 1024}"#, &[]);
    assert!(r.is_none() && err.contains("--fit-radius must be below 1024 levels, not 1024") && err.contains("decoding.json"), "{err}");
    let (r, err) = with_file(r#"{"temperature": 0, "fit_radius": 4}"#, &[]);
    let r = r.unwrap_or_else(|| panic!("{err}"));
    assert!(r["fit_radius"].as_u64() == Some(4) && r["fit"]["mean_move"].is_f64(), "{r}");
    let (r, err) = with_file(r#"{"temperature": 0, "refuse_overlaps": true}"#, &[]);
    let r = r.unwrap_or_else(|| panic!("{err}"));
    assert!(r["refuse_overlaps"] == true && r["overlapping_faces_refused"].is_u64() && r["boundary_edges"].is_u64(), "{r}");
    let (r, err) = with_file(r#"{"temperature": 0, "refuse_overlaps": true}"#, &["--refuse-overlaps", "false"]);
    assert_eq!(r.unwrap_or_else(|| panic!("{err}"))["refuse_overlaps"], false);
    let (r, err) = with_file(r#"{"temperature": 0, "open_margin": 0.2}"#, &[]);
    assert_eq!(r.unwrap_or_else(|| panic!("{err}"))["open_margin"].as_f64(), Some(0.2));
    let (r, err) = with_file(r#"{"open_margin": -1}"#, &[]);
    assert!(r.is_none() && err.contains("--open-margin must be a finite number ≥ 0, not -1") && err.contains("decoding.json"), "{err}");
    let (r, err) = with_file(r#"{"quad_margin": -0.1}"#, &[]);
    assert!(r.is_none() && err.contains("--quad-margin must be a finite number ≥ 0, not -0.1") && err.contains("decoding.json"), "{err}");
    let (r, err) = with_file(r#"{"candidates": 0}"#, &[]);
    assert!(r.is_none() && err.contains("--candidates must be at least 1") && err.contains("decoding.json"), "{err}");
    let (r, err) = with_file(r#"{"temperatur": 0.5}"#, &[]);
    assert!(r.is_none() && err.contains("decoding.json: not a decoding file"), "{err}");
    std::fs::remove_file(&decoding).unwrap();
}

#[test]
fn demo_writes_meshes_and_pictures_with_the_shipped_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink")).args(["demo", "-o", out.to_str().unwrap()]).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    for name in ["input.obj", "input.png", "output.obj", "output.png", "report.json"] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    for png in ["input.png", "output.png"] {
        assert_eq!(&std::fs::read(out.join(png)).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    }
    // The demo shape (a 6-sided cylinder of 18 side quads and 12 cap triangles, QR 0.6) is one
    // of the shipped model's 47,476 training shapes (docs/MODEL.md). With the model's own
    // decoding settings (`models/nano/decoding.json`: 64 candidates, the centroid tolerance
    // ×100, the surface guide at 32 levels, the quad margin 0.1, the fit at 32 levels) it
    // comes back close to the input as a simpler cylinder, not face for face (measured:
    // candidate 10 of 64, the closest quad-dominant one within the margin, 12 quads and 4
    // triangles, QR 0.75, CD 0.0127; with the Stage I before it, candidate 21, QR 0.75, CD 0.0161).
    let r: Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let settings = (r["candidates"].as_u64(), r["centroid_scale"].as_f64(), r["surface_radius"].as_u64(), r["quad_margin"].as_f64(), r["fit_radius"].as_u64());
    assert_eq!(settings, (Some(64), Some(100.0), Some(32), Some(0.1), Some(32)), "{r}");
    // Quad-dominant and closer than the unfitted demo's mesh (8 quads and 9 triangles, QR 0.47,
    // CD 0.0168, against the bounds of 0.4 and 0.025 then).
    assert!(r["quad_ratio"].as_f64().unwrap() >= 0.7 && r["cd"].as_f64().unwrap() < 0.02, "{r}");
    let mesh = ql_mesh::read_mesh(&out.join("output.obj")).unwrap();
    assert_eq!(mesh.n_faces() as u64, r["faces"].as_u64().unwrap());
}

#[test]
fn the_default_model_is_the_shipped_folder_compiled_in() {
    // Without `--model` or `$QUADLINK_MODEL`, `generate` runs the copy of `models/nano`
    // compiled into the binary (build.rs), so it works wherever the binary is installed; it
    // gives the same mesh, byte for byte, as the folder itself.
    let dir = tempfile::tempdir().unwrap();
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/demo.obj");
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/nano");
    let run = |name: &str, model: Option<&Path>| -> (Vec<u8>, Value) {
        let (out, json) = (dir.path().join(format!("{name}.obj")), dir.path().join(format!("{name}.json")));
        let mut command = Command::new(env!("CARGO_BIN_EXE_quadlink"));
        command.env_remove("QUADLINK_MODEL").current_dir(dir.path());
        command.args(["generate", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--candidates", "2", "--json", json.to_str().unwrap()]);
        if let Some(m) = model {
            command.args(["--model", m.to_str().unwrap()]);
        }
        let r = command.output().unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        (std::fs::read(out).unwrap(), serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap())
    };
    let (bundled, bundled_report) = run("bundled", None);
    let (from_folder, folder_report) = run("folder", Some(&folder));
    assert_eq!(bundled_report["model"], "models/nano (compiled into quadlink)");
    assert!(folder_report["model"].as_str().unwrap().ends_with("nano"), "{folder_report}");
    assert_eq!(bundled_report["fit_radius"], folder_report["fit_radius"], "the folder's decoding.json is compiled in too");
    assert!(bundled == from_folder, "the compiled-in model gave another mesh than models/nano");
}

#[test]
fn a_cloud_it_makes_no_face_of_is_an_error_unless_empty_output_is_allowed() {
    // 3,000 points on a line: the shipped model's anchors there make no face.
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("line.xyz");
    std::fs::write(&input, (0..3000).map(|i| format!("{:.6} 0 0\n", f64::from(i) / 3000.0)).collect::<String>()).unwrap();
    let (out, json) = (dir.path().join("line.obj"), dir.path().join("line.json"));
    let run = |extra: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_quadlink"));
        command.env_remove("QUADLINK_MODEL");
        command.args(["generate", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--candidates", "2", "--json", json.to_str().unwrap()]).args(extra);
        command.output().unwrap()
    };
    let refused = run(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{stderr}");
    assert!(stderr.contains("line.xyz") && stderr.contains("assembled no face") && stderr.contains("--allow-empty"), "{stderr}");
    assert!(!out.exists() && !json.exists(), "a refused run writes nothing");
    let allowed = run(&["--allow-empty"]);
    assert!(allowed.status.success(), "{}", String::from_utf8_lossy(&allowed.stderr));
    assert!(String::from_utf8_lossy(&allowed.stderr).contains("warning: stage III assembled no face"));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("# written by ql-mesh") && !text.lines().any(|l| l.starts_with("f ")), "{text}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["faces"].as_u64(), Some(0), "{report}");
}

#[test]
fn a_directory_or_manifest_is_generated_input_by_input_as_single_runs_are() {
    // A mesh, a point cloud, a broken cloud and a cloud the model makes no face of, in a tree.
    let dir = tempfile::tempdir().unwrap();
    let (inputs, outputs) = (dir.path().join("in"), dir.path().join("out"));
    std::fs::create_dir_all(inputs.join("sub")).unwrap();
    let cube = box_mesh(&BoxParams { size: [1.0, 0.6, 0.4], segments: [1, 1, 1] }).unwrap();
    ql_mesh::write_mesh(&inputs.join("sub/box.obj"), &cube).unwrap();
    std::fs::write(inputs.join("sub/broken.xyz"), "0 0 zero\n").unwrap();
    std::fs::write(inputs.join("line.xyz"), (0..3000).map(|i| format!("{:.6} 0 0\n", f64::from(i) / 3000.0)).collect::<String>()).unwrap();
    let quadlink = |args: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_quadlink"));
        command.env_remove("QUADLINK_MODEL").args(args);
        command.output().unwrap()
    };
    let path = |p: &Path| p.to_str().unwrap().to_owned();
    let sampled = quadlink(&["sample", &path(&inputs.join("sub/box.obj")), "-n", "3000", "--seed", "3", "-o", &path(&inputs.join("cloud.ply"))]);
    assert!(sampled.status.success(), "{}", String::from_utf8_lossy(&sampled.stderr));
    let report = dir.path().join("batch.json");
    let batch = quadlink(&["generate", &path(&inputs), "-o", &path(&outputs), "--candidates", "2", "--json", &path(&report)]);
    let stderr = String::from_utf8_lossy(&batch.stderr);
    // Two inputs fail, the others are written, and the run says so and fails.
    assert!(!batch.status.success(), "{stderr}");
    assert!(stderr.contains("generated 2 of 4 meshes") && stderr.contains("2 of 4 inputs failed"), "{stderr}");
    assert!(stderr.contains("sub/broken.xyz") && stderr.contains("line 1") && stderr.contains("assembled no face"), "{stderr}");
    assert!(!outputs.join("line.obj").exists() && !outputs.join("sub/broken.obj").exists());
    let entries: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let paths: Vec<&str> = entries.as_array().unwrap().iter().map(|e| e["path"].as_str().unwrap()).collect();
    assert_eq!(paths, ["cloud.ply", "line.xyz", "sub/box.obj", "sub/broken.xyz"], "in path order");
    assert!(entries[1]["error"].is_string() && entries[3]["error"].is_string() && entries[0]["faces"].as_u64().unwrap() > 0, "{entries}");
    // The model is loaded once, counted with the first input.
    assert!(entries[0]["seconds_load"].as_f64().unwrap() > 0.0 && entries[2]["seconds_load"].as_f64() == Some(0.0), "{entries}");
    // Each mesh is the one a run on that input alone writes.
    for (input, output) in [("cloud.ply", "cloud.obj"), ("sub/box.obj", "sub/box.obj")] {
        let single = dir.path().join("single.obj");
        let run = quadlink(&["generate", &path(&inputs.join(input)), "-o", &path(&single), "--candidates", "2"]);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        assert_eq!(std::fs::read(&single).unwrap(), std::fs::read(outputs.join(output)).unwrap(), "{input}");
    }
    // Again with --skip-existing: the two meshes that are there are left alone, the two
    // failures are tried again.
    let again = quadlink(&["generate", &path(&inputs), "-o", &path(&outputs), "--candidates", "2", "--skip-existing"]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(!again.status.success() && stderr.contains("generated 0 of 4 meshes") && stderr.contains("2 skipped"), "{stderr}");
    assert!(stderr.contains("sub/box.obj is there, skipped") && stderr.contains("assembled no face"), "{stderr}");
    // A manifest, with a shard of it: the second of every two listed paths.
    let manifest = inputs.join("list.txt");
    std::fs::write(&manifest, "# two inputs\ncloud.ply\nsub/box.obj\n").unwrap();
    let shard = dir.path().join("shard");
    let run = quadlink(&["generate", &path(&manifest), "-o", &path(&shard), "--candidates", "2", "--shard", "1/2"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(std::fs::read(shard.join("sub/box.obj")).unwrap(), std::fs::read(outputs.join("sub/box.obj")).unwrap());
    assert!(!shard.join("cloud.obj").exists());
    // Refused before anything runs: two inputs that would write one file, the input folder as
    // the output, and the options that need a single input.
    std::fs::write(inputs.join("cloud.xyz"), "").unwrap();
    let clash = quadlink(&["generate", &path(&inputs), "-o", &path(&dir.path().join("clash"))]);
    assert!(String::from_utf8_lossy(&clash.stderr).contains("would both be written to"), "{}", String::from_utf8_lossy(&clash.stderr));
    std::fs::remove_file(inputs.join("cloud.xyz")).unwrap();
    let (inputs, outputs, one) = (path(&inputs), path(&outputs), path(&inputs.join("cloud.ply")));
    let refusals: [(&[&str], &str); 4] = [
        (&["generate", &inputs, "-o", &inputs], "refusing to write into the input directory"),
        (&["generate", &inputs, "-o", &outputs, "--anchors", "a.ply"], "--anchors applies to a single input"),
        (&["generate", &one, "-o", "x.obj", "--shard", "0/2"], "apply to a directory or manifest"),
        (&["generate", &one, "-o", "x.obj", "--skip-existing"], "apply to a directory or manifest"),
    ];
    for (args, message) in refusals {
        let run = quadlink(args);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(message), "{args:?}: {stderr}");
    }
}

#[test]
fn reassemble_retrieves_in_the_shipped_models_link_embedding() {
    let dir = tempfile::tempdir().unwrap();
    // A shape the shipped model was trained on: its own anchors, retrieved in the learned space.
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/demo.obj");
    let (out, report) = (dir.path().join("out.obj"), dir.path().join("r.json"));
    let run = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["reassemble", input.to_str().unwrap(), "-o", out.to_str().unwrap(), "--retrieval", "model", "--json", report.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let r: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["face_accuracy"].as_f64(), Some(1.0), "{r}");
    let missing = Command::new(env!("CARGO_BIN_EXE_quadlink"))
        .args(["reassemble", input.to_str().unwrap(), "-o", dir.path().join("x.obj").to_str().unwrap(), "--retrieval", "model", "--model", dir.path().join("none").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("none"), "{}", String::from_utf8_lossy(&missing.stderr));
}
