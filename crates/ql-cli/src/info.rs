//! `quadlink info`.

use std::path::Path;

use anyhow::Result;
use ql_mesh::{MeshStats, mesh_stats, read_mesh};
use serde_json::json;

pub fn run(path: &Path, as_json: bool) -> Result<()> {
    // A spinner while a large file loads.
    let spinner = crate::output::spinner(&format!("reading {}", path.display()))?;
    let mesh = read_mesh(path);
    spinner.finish_and_clear();
    let stats = mesh_stats(&mesh?);
    if as_json {
        println!("{}", serde_json::to_string_pretty(&to_json(&stats))?);
    } else {
        print_table(path, &stats);
    }
    Ok(())
}

/// The JSON report: exactly the keys documented for `quadlink info --json`.
fn to_json(s: &MeshStats) -> serde_json::Value {
    json!({
        "vertices": s.vertices,
        "faces": s.faces,
        "triangles": s.triangles,
        "quads": s.quads,
        "ngons": s.ngons,
        "quad_ratio": s.quad_ratio,
        "boundary_edges": s.boundary_edges,
        "nonmanifold_edges": s.nonmanifold_edges,
        "components": s.components,
        "bbox_min": s.bbox_min,
        "bbox_max": s.bbox_max,
    })
}

fn print_table(path: &Path, s: &MeshStats) {
    let bbox = |b: Option<[f64; 3]>| b.map_or("-".to_string(), |b| format!("({:.6}, {:.6}, {:.6})", b[0], b[1], b[2]));
    println!("{}", path.display());
    println!("  vertices           {:>12}", s.vertices);
    println!("  faces              {:>12}", s.faces);
    println!("    triangles        {:>12}", s.triangles);
    println!("    quads            {:>12}", s.quads);
    println!("    n-gons (5+)      {:>12}", s.ngons);
    println!("  quad ratio         {:>12.4}", s.quad_ratio);
    println!("  edges              {:>12}", s.edges);
    println!("    boundary         {:>12}", s.boundary_edges);
    println!("    non-manifold     {:>12}", s.nonmanifold_edges);
    println!("    orientation flips{:>12}", s.orientation_conflicts);
    println!("  components         {:>12}", s.components);
    println!("  isolated vertices  {:>12}", s.isolated_vertices);
    println!("  euler (V-E+F)      {:>12}", s.euler_characteristic);
    println!("  bbox min           {}", bbox(s.bbox_min));
    println!("  bbox max           {}", bbox(s.bbox_max));
}
