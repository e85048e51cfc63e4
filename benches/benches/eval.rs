//! ql-eval benchmarks, the targets of the ql-eval issue: CD + HD with 100k samples per side,
//! IoU at 128³ on a 10k-face mesh, EFR on a 10k-face mesh.
//!
//! Run with `cargo bench -p ql-benches --bench eval`; `cargo xtask bench eval` runs it, adds
//! the trimesh + SciPy figures on the same sample sets and writes the table in
//! `docs/BENCHMARKS.md`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use ql_eval::{
    ChamferConfig, EfrConfig, Estimator, IouConfig, chamfer_hausdorff, edge_flow_ratio, point_cloud_distance,
    volume_iou,
};
use ql_mesh::generators::{BoxParams, TorusParams, box_mesh, split_quads, torus};
use ql_mesh::{SampleConfig, sample_surface};

/// The pair every figure uses: a 10,000-quad torus against a thinner 10,000-quad torus.
fn torus_pair() -> (ql_mesh::PolyMesh, ql_mesh::PolyMesh) {
    let t = |minor, maj, min| {
        torus(&TorusParams { major_radius: 0.7, minor_radius: minor, major_segments: maj, minor_segments: min }).unwrap()
    };
    (t(0.3, 100, 100), t(0.28, 125, 80))
}

/// The mesh without every 50th face: open, so the winding number is evaluated per voxel.
fn punch(mesh: &ql_mesh::PolyMesh) -> ql_mesh::PolyMesh {
    let faces = mesh.faces().enumerate().filter(|(i, _)| i % 50 != 0).map(|(_, f)| f.to_vec()).collect();
    ql_mesh::PolyMesh::new(mesh.positions().to_vec(), faces).unwrap()
}

fn chamfer(c: &mut Criterion) {
    let (pred, gt) = torus_pair();
    let mut g = c.benchmark_group("eval");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    let config = ChamferConfig::default();
    g.bench_function("cd_hd_100k_samples_per_side", |b| b.iter(|| chamfer_hausdorff(black_box(&pred), &gt, &config).unwrap()));
    let sa = sample_surface(&pred, &SampleConfig { n_points: 100_000, seed: 0 }).unwrap().points;
    let sb = sample_surface(&gt, &SampleConfig { n_points: 100_000, seed: 0 }).unwrap().points;
    g.bench_function("cd_hd_100k_points_kdtree_only", |b| b.iter(|| point_cloud_distance(black_box(&sa), &sb).unwrap()));
    let exact = ChamferConfig { estimator: Estimator::PointToSurface, ..config };
    g.bench_function("cd_hd_100k_samples_exact_point_to_surface", |b| {
        b.iter(|| chamfer_hausdorff(black_box(&pred), &gt, &exact).unwrap())
    });
    g.finish();
}

fn iou(c: &mut Criterion) {
    let (pred, gt) = torus_pair();
    let mut g = c.benchmark_group("eval");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("iou_128_cubed_10k_faces", |b| {
        b.iter(|| volume_iou(black_box(&pred), &gt, &IouConfig::default()).unwrap())
    });
    // Open meshes (every 50th face removed) take the per-voxel path.
    let (pred, gt) = (punch(&pred), punch(&gt));
    g.bench_function("iou_128_cubed_10k_faces_open", |b| {
        b.iter(|| volume_iou(black_box(&pred), &gt, &IouConfig::default()).unwrap())
    });
    g.finish();
}

fn efr(c: &mut Criterion) {
    // A 9,600-quad box against the same box with a random half of its quads split.
    let gt = box_mesh(&BoxParams { size: [2.0, 1.5, 1.0], segments: [40, 40, 40] }).unwrap();
    let pred = split_quads(&gt, 1).unwrap();
    let mut g = c.benchmark_group("eval");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("efr_10k_faces", |b| b.iter(|| edge_flow_ratio(black_box(&pred), &gt, &EfrConfig::default()).unwrap()));
    g.finish();
}

criterion_group!(benches, chamfer, iou, efr);
criterion_main!(benches);
