//! `cargo xtask bench assembly`: the paper's Table 2 layout for Stage III on ground-truth
//! anchors — Euclidean and oracle retrieval, on a generator set and a Goldberg set, for
//! w/o geometry, w/o centroid and both checks: recon_sec, recon_rate, CD, HD — plus the
//! criterion throughput figures.

use anyhow::Result;

use crate::bench::{build_quadlink, criterion_medians, json_number, machine, quadlink, target_dir, update_section};


/// The two sets: (name, arities, meshes as `quadlink` generator arguments).
fn sets() -> Vec<(&'static str, &'static str, Vec<Vec<String>>)> {
    let words = |s: &str| s.split(' ').map(String::from).collect::<Vec<_>>();
    vec![
        (
            "generators",
            "4,3",
            [
                "primitive box --size 4,1,0.5 --segments 16,4,2",
                "primitive box --size 1,1,1 --segments 6,6,6",
                "primitive torus --major-segments 32 --minor-segments 12",
                "primitive cylinder --radial 12 --rings 6",
                "primitive cone --radial 12 --rings 4",
                "primitive lathe --segments 12",
                "primitive extrude --caps triangulated",
                "primitive grid --segments 12,6",
            ]
            .into_iter()
            .map(words)
            .collect(),
        ),
        (
            "Goldberg",
            "6,5",
            [(1, 1), (2, 0), (2, 1), (3, 0), (3, 2), (4, 1), (5, 0), (6, 3)]
                .into_iter()
                .map(|(m, n): (u32, u32)| words(&format!("goldberg --m {m} --n {n}")))
                .collect(),
        ),
    ]
}


pub(crate) const USAGE: &str = "usage: cargo xtask bench assembly";

pub fn run(args: &[&str]) -> Result<()> {
    anyhow::ensure!(args.is_empty(), USAGE);
    let bin = build_quadlink()?;
    let dir = target_dir().join("xtask-bench/assembly");
    std::fs::create_dir_all(&dir)?;
    let path = |name: String| dir.join(name).to_str().unwrap().to_string();
    let ablations: [(&str, &[&str]); 3] =
        [("w/o geometry", &["--no-geometry"]), ("w/o centroid", &["--no-centroid"]), ("both checks", &[])];
    let mut table = String::from(
        "| set | retrieval | variant | recon_sec (mean) | recon_rate | face accuracy | CD | HD |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (set, arities, meshes) in sets() {
        let mut files = Vec::new();
        for (k, gen_args) in meshes.iter().enumerate() {
            let file = path(format!("{set}_{k}.obj"));
            let _ = std::fs::remove_file(&file);
            let mut a: Vec<&str> = gen_args.iter().map(String::as_str).collect();
            a.extend(["-o", file.as_str()]);
            quadlink(&bin, &a)?;
            files.push(file);
        }
        for retrieval in ["euclidean", "oracle"] {
            for (variant, flags) in ablations {
                let mut sums = [0.0f64; 5];
                for (k, file) in files.iter().enumerate() {
                    let (out, report, eval) =
                        (path(format!("{set}_{k}_{retrieval}_{}.obj", flags.len())), path(format!("{set}_{k}.json")), path(format!("{set}_{k}_eval.json")));
                    for f in [&out, &report, &eval] {
                        let _ = std::fs::remove_file(f);
                    }
                    let mut a = vec!["reassemble", file.as_str(), "-o", out.as_str(), "--retrieval", retrieval, "--arities", arities, "--json", report.as_str()];
                    a.extend_from_slice(flags);
                    quadlink(&bin, &a)?;
                    let r = std::fs::read_to_string(&report)?;
                    // CD / HD of the reassembled mesh against the original, in the original's
                    // [-1, 1]^3 frame (100k samples, the paper's protocol). Missing faces show.
                    quadlink(&bin, &["eval", out.as_str(), "--gt", file.as_str(), "--iou-res", "32", "--json", eval.as_str()])?;
                    let e = std::fs::read_to_string(&eval)?;
                    for (i, v) in [json_number(&r, "seconds"), json_number(&r, "recon_rate"), json_number(&r, "face_accuracy"), json_number(&e, "cd"), json_number(&e, "hd")].into_iter().enumerate() {
                        sums[i] += v.unwrap_or(f64::NAN);
                    }
                }
                let n = files.len() as f64;
                table += &format!(
                    "| {set} ({}) | {retrieval} | {variant} | {:.4} | {:.4} | {:.4} | {:.5} | {:.5} |\n",
                    files.len(),
                    sums[0] / n,
                    sums[1] / n,
                    sums[2] / n,
                    sums[3] / n,
                    sums[4] / n
                );
            }
        }
    }
    let times = criterion_medians("assembly")?;
    let time = |name: &str| times.iter().find(|(n, _)| n == name).map_or("–".to_string(), |(_, t)| format!("{:.1} ms", t * 1e3));
    table += &format!(
        "\nMeans over each set (generators: two boxes, torus, cylinder, cone, lathe, extrusion, grid; Goldberg: GP(1,1) … GP(6,3), hexagon-first). \
         Anchors are each mesh's own vertices and face centroids in its [-1, 1]^3 frame; the oracle is the 64-dimensional membership embedding of `ql_assembly::oracle_embedding`; \
         CD / HD against the original with 100k samples (ql-eval). \
         Throughput (criterion medians, 10,000-centroid torus): {} with 64-dimensional embeddings (target < 1 s), {} with Euclidean retrieval. \
         Machine: {}. Command: `cargo xtask bench assembly`.\n",
        time("10k_centroids_64d_embeddings"),
        time("10k_centroids_euclidean"),
        machine()
    );
    println!("{table}");
    update_section("assembly", &table)
}
