//! `quadlink fit`: a mesh's vertices moved, faces kept, closer to a point cloud or to another
//! mesh's surface (`ql_assembly::fit`), the step `generate --fit-radius` runs on its
//! candidates.

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use ql_assembly::fit::{FitConfig, FitReport, fit_to_cloud};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::{LEVELS, Normalization, SampleConfig, estimate_normals, read_mesh, sample_surface};
use serde_json::json;

use crate::output::{refuse_overwrite, write_mesh};

/// Arguments of `quadlink fit`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The mesh to fit (.obj, .ply, .off, .ac).
    mesh: PathBuf,
    /// What to fit it to: a point cloud (.ply or .xyz, normals optional: estimated from 16
    /// neighbours without them) or a mesh, sampled.
    #[arg(long)]
    to: PathBuf,
    /// Output mesh (.obj, .ply, .off or .ac), the faces of MESH in the same order.
    #[arg(short, long)]
    output: PathBuf,
    /// The farthest a vertex may move, on each axis, in quantisation levels of the target's
    /// bounding box scaled into [-1, 1]^3 (1024 levels across), as `generate --fit-radius`
    /// (the shipped model's 32).
    #[arg(long, default_value_t = 32)]
    radius: u16,
    /// Iterations of match-and-move.
    #[arg(long, default_value_t = 10)]
    iterations: usize,
    /// Points sampled when the target is a mesh.
    #[arg(long, default_value_t = 20_000)]
    points: usize,
    /// Seed of that sample.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// What a fit did, as `fit` and `generate --json` report it.
pub fn report_json(r: &FitReport) -> serde_json::Value {
    json!({
        "mean_distance_before": r.mean_distance_before,
        "mean_distance_after": r.mean_distance_after,
        "mean_move": r.mean_move,
        "largest_move": r.largest_move,
        "moves_undone": r.moves_undone,
    })
}

pub fn run(a: &Args) -> Result<()> {
    refuse_overwrite(&a.output, &[&a.mesh, &a.to])?;
    ensure!(a.radius > 0 && u32::from(a.radius) < LEVELS, "--radius must be between 1 and {} levels, not {}", LEVELS - 1, a.radius);
    let mesh = read_mesh(&a.mesh)?;
    ensure!(mesh.n_faces() > 0, "{}: no faces to fit", a.mesh.display());
    let target = read_mesh(&a.to)?;
    let (points, normals): (Vec<Point3<f64>>, Vec<Vector3<f64>>) = if target.n_faces() > 0 {
        let s = sample_surface(&target, &SampleConfig { n_points: a.points, seed: a.seed }).with_context(|| format!("sampling {}", a.to.display()))?;
        (s.points, s.normals)
    } else {
        let points = target.positions().to_vec();
        let normals = match target.normals() {
            Some(n) => n.to_vec(),
            None => estimate_normals(&points, 16),
        };
        (points, normals)
    };
    let frame = Normalization::of_points(&points).with_context(|| format!("{}: no extent to fit to", a.to.display()))?;
    // Levels of the target's frame in the mesh's own units.
    let max_move = f64::from(a.radius) * 2.0 / f64::from(LEVELS) / frame.scale;
    let config = FitConfig { iterations: a.iterations, ..FitConfig::within(max_move) };
    let (fitted, report) = fit_to_cloud(&mesh, &points, &normals, &config).with_context(|| format!("fitting {} to {}", a.mesh.display(), a.to.display()))?;
    write_mesh(&a.output, &fitted)?;
    let mut r = json!({
        "mesh": a.mesh.display().to_string(),
        "to": a.to.display().to_string(),
        "points": points.len(),
        "radius": a.radius,
        "max_move": max_move,
        "iterations": a.iterations,
    });
    if let (Some(all), serde_json::Value::Object(fit)) = (r.as_object_mut(), report_json(&report)) {
        all.extend(fit);
    }
    if a.json {
        println!("{r}");
    } else {
        println!(
            "fitted {} vertices to {} points: mean distance {:.6} → {:.6}; vertices moved {:.6} on average, {:.6} at most (limit {:.6} per axis); {} moves taken back so that no face folded over or collapsed",
            fitted.n_vertices(),
            points.len(),
            report.mean_distance_before,
            report.mean_distance_after,
            report.mean_move,
            report.largest_move,
            max_move,
            report.moves_undone
        );
    }
    Ok(())
}
