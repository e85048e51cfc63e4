//! `quadlink clean`: weld, drop degenerate and duplicate faces and unused vertices, and say
//! what changed; `quadlink catalog`: what a Sweet Home 3D catalog holds.

use std::path::Path;

use anyhow::Result;
use ql_mesh::clean::{CleanConfig, clean};
use ql_mesh::io::read_mesh_lenient;
use ql_mesh::io::Sh3fCatalog;
use serde_json::json;

use crate::output;

pub fn run(input: &Path, out: &Path, weld_tolerance: f64, normalize: bool, as_json: bool) -> Result<()> {
    anyhow::ensure!(weld_tolerance >= 0.0, "--weld-tolerance must be ≥ 0, not {weld_tolerance}");
    output::refuse_overwrite(out, &[input])?;
    // OBJ faces and AC3D polygons that cannot be faces are dropped here (and counted), not
    // refused.
    let read = read_mesh_lenient(input)?;
    let (mesh, dropped) = (read.mesh, read.dropped_faces);
    let dropped_surfaces = dropped.len();
    if let Some((line, why)) = dropped.first() {
        eprintln!("{}: dropped {dropped_surfaces} faces that cannot be faces; the first, line {line}: {why}", input.display());
    }
    if let Some((line, what)) = &read.truncated {
        eprintln!("{}: line {line}: {what}; kept the objects before the end", input.display());
    }
    let (cleaned, r) = clean(&mesh, &CleanConfig { weld_tolerance });
    let bbox_diagonal = mesh.bounding_box().map_or(0.0, |(lo, hi)| (hi - lo).norm());
    let cleaned = if normalize {
        ql_mesh::normalize(&cleaned).map_err(|e| anyhow::anyhow!("{}: cannot normalise the cleaned mesh: {e}", input.display()))?.0
    } else {
        cleaned
    };
    if as_json {
        let value = json!({
            "input_vertices": mesh.n_vertices(),
            "input_faces": mesh.n_faces(),
            "vertices": cleaned.n_vertices(),
            "faces": cleaned.n_faces(),
            "dropped_faces": dropped_surfaces,
            "truncated": read.truncated.as_ref().map(|(line, what)| format!("line {line}: {what}")),
            "welded_vertices": r.welded_vertices,
            "collapsed_corners": r.collapsed_corners,
            "degenerate_faces": r.degenerate_faces,
            "duplicate_faces": r.duplicate_faces,
            "unused_vertices": r.unused_vertices,
            "bbox_diagonal": bbox_diagonal,
            "fingerprint": ql_mesh::fingerprint(&cleaned).map(|h| format!("{h:016x}")),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!("{}", input.display());
        for (name, n) in [
            ("unreadable faces", dropped_surfaces),
            ("welded vertices", r.welded_vertices),
            ("collapsed corners", r.collapsed_corners),
            ("degenerate faces", r.degenerate_faces),
            ("duplicate faces", r.duplicate_faces),
            ("unused vertices", r.unused_vertices),
        ] {
            println!("  {name:<26}{n:>10}");
        }
    }
    output::write_mesh(out, &cleaned)
}

pub fn catalog(path: &Path, as_json: bool) -> Result<()> {
    let catalog = Sh3fCatalog::open(path)?;
    if as_json {
        let pieces: Vec<_> = catalog
            .pieces
            .iter()
            .map(|p| json!({ "number": p.number, "name": p.name, "model": p.model, "creator": p.creator, "license": p.license }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&json!({ "license": catalog.license, "pieces": pieces }))?);
    } else {
        println!("{}: {} models", path.display(), catalog.pieces.len());
        for p in &catalog.pieces {
            println!("  {:>4}  {:<32}  {}  ({})", p.number, p.name, p.model, p.creator.as_deref().unwrap_or("unknown creator"));
        }
    }
    Ok(())
}
