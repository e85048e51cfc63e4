//! `cargo xtask bench eval`: the ql-eval criterion figures (CD + HD with 100k samples per
//! side, IoU at 128³ on 10k-face meshes, EFR on a 10k-face mesh) and, where Python is
//! available, trimesh + SciPy on the same sample sets and grid.

use anyhow::Result;

use crate::bench::{build_quadlink, criterion_medians, json_number, machine, python_env, quadlink, root, target_dir, update_section};


/// trimesh's `contains` (ray parity through an R-tree) needs about 20 minutes per million
/// voxels here (139 s at 48³ for the two tori), so its IoU runs on a 32³ grid and is compared
/// with ql-eval on the same grid.
const PY_IOU_RES: usize = 32;



pub(crate) const USAGE: &str = "usage: cargo xtask bench eval [--no-python]";

pub fn run(args: &[&str]) -> Result<()> {
    let with_python = match args {
        [] => true,
        ["--no-python"] => false,
        _ => anyhow::bail!(USAGE),
    };
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench/eval");
    std::fs::create_dir_all(&dir)?;
    let path = |name: &str| dir.join(name).to_str().unwrap().to_string();
    // The pair of the criterion bench: two 10,000-quad tori.
    for (name, minor, maj, min) in [("pred.obj", "0.3", "100", "100"), ("gt.obj", "0.28", "125", "80")] {
        quadlink(&bin, &["primitive", "torus", "--major-radius", "0.7", "--minor-radius", minor, "--major-segments", maj, "--minor-segments", min, "-o", &path(name)])?;
    }
    quadlink(&bin, &["sample", &path("pred.obj"), "-n", "100000", "--seed", "0", "-o", &path("a.ply")])?;
    quadlink(&bin, &["sample", &path("gt.obj"), "-n", "100000", "--seed", "0", "-o", &path("b.ply")])?;
    quadlink(&bin, &["eval", &path("pred.obj"), "--gt", &path("gt.obj"), "--normalize", "none", "--json", &path("ours.json")])?;
    let ours = std::fs::read_to_string(path("ours.json"))?;
    let (cd, hd, iou) = (json_number(&ours, "cd"), json_number(&ours, "hd"), json_number(&ours, "iou"));
    let res = PY_IOU_RES.to_string();
    quadlink(&bin, &["eval", &path("pred.obj"), "--gt", &path("gt.obj"), "--normalize", "none", "--iou-res", &res, "--samples", "1000", "--json", &path("ours32.json")])?;
    let ours32 = std::fs::read_to_string(path("ours32.json"))?;
    // The time per metric is under "seconds" (the first "iou" key after it).
    let iou32_seconds = ours32.split("\"seconds\"").nth(1).and_then(|s| json_number(s, "iou"));
    let iou32 = json_number(&ours32, "iou");

    let times = criterion_medians("eval")?;
    let time = |name: &str| times.iter().find(|(n, _)| n == name).map(|(_, t)| *t);
    let py = if with_python {
        let python = python_env("xtask-venv-eval", &["numpy", "scipy", "trimesh", "rtree"])?;
        let script = root().join("benches/python/trimesh_eval.py");
        let out = std::process::Command::new(python)
            .arg(script)
            .args([path("a.ply"), path("b.ply"), path("pred.obj"), path("gt.obj"), PY_IOU_RES.to_string()])
            .output()?;
        anyhow::ensure!(out.status.success(), "trimesh_eval.py failed: {}", String::from_utf8_lossy(&out.stderr));
        Some(String::from_utf8(out.stdout)?)
    } else {
        None
    };
    let pyf = |k: &str| py.as_deref().and_then(|j| json_number(j, k));
    let fmt_s = |t: Option<f64>| t.map_or("–".to_string(), |t| if t < 1.0 { format!("{:.1} ms", t * 1e3) } else { format!("{t:.2} s") });
    let ratio = |ours: Option<f64>, theirs: Option<f64>| match (ours, theirs) {
        (Some(a), Some(b)) => format!("{:.1}×", b / a),
        _ => "–".into(),
    };
    let num = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.6}"));
    let mut table = String::from("| figure | ql-eval (median) | target | trimesh + SciPy | their time / ours |\n|---|---|---|---|---|\n");
    let cd_total = time("cd_hd_100k_samples_per_side");
    let cd_tree = time("cd_hd_100k_points_kdtree_only");
    table += &format!("| CD + HD, 100k samples per side, sampling included | {} | < 0.5 s | – | – |\n", fmt_s(cd_total));
    table += &format!("| CD + HD on the same two 100k sample sets (trees + queries) | {} | – | {} (cKDTree, all cores) | {} |\n", fmt_s(cd_tree), fmt_s(pyf("cd_seconds")), ratio(cd_tree, pyf("cd_seconds")));
    table += &format!("| CD + HD, 100k samples, exact point-to-surface (BVH) | {} | – | – | – |\n", fmt_s(time("cd_hd_100k_samples_exact_point_to_surface")));
    let iou_closed = time("iou_128_cubed_10k_faces");
    table += &format!("| IoU 128³, two closed 10k-quad tori | {} | < 2 s | – | – |\n", fmt_s(iou_closed));
    table += &format!(
        "| IoU {PY_IOU_RES}³, the same tori (one `quadlink eval` run) | {} | – | {} (`contains`, ray parity) | {} |\n",
        fmt_s(iou32_seconds),
        fmt_s(pyf("iou_seconds")),
        ratio(iou32_seconds, pyf("iou_seconds"))
    );
    table += &format!("| IoU 128³, the same tori with every 50th face removed (open: per-voxel winding numbers) | {} | < 2 s | – | – |\n", fmt_s(time("iou_128_cubed_10k_faces_open")));
    table += &format!("| EFR, 9,600-quad box (12 feature lines) against its random half-split | {} | < 1 s | – | – |\n", fmt_s(time("efr_10k_faces")));
    table += &format!(
        "\nValues on the torus pair: ql-eval CD {} / HD {} / IoU {} (128³) / IoU {} ({PY_IOU_RES}³); SciPy CD {} / HD {} on the same sample sets (written by `quadlink sample`), trimesh IoU {} on the same {PY_IOU_RES}³ grid. \
         Machine: {}. Command: `cargo xtask bench eval` (criterion medians of `cargo bench -p ql-benches --bench eval`; Python timings exclude loading).\n",
        num(cd), num(hd), num(iou), num(iou32), num(pyf("cd")), num(pyf("hd")), num(pyf("iou")), machine()
    );
    println!("{table}");
    update_section("eval", &table)
}
