//! `ql_assembly::fit` benchmarks: fitting a mesh's vertices to a point cloud at the sizes
//! `quadlink generate` meets (a candidate of a few dozen faces against the encoder's 2,048
//! points, which it does for each of its sixty-four candidates) and `quadlink fit` meets (a
//! 1,152-quad torus against 20,000 points), and the closest-triangle search inside it, by the
//! tree and naive.
//!
//! Run with `cargo bench -p ql-assembly --bench fit`; the figures are in `docs/BENCHMARKS.md`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use ql_assembly::closest::{TriangleTree, closest_naive};
use ql_assembly::fit::{FitConfig, fit_to_cloud, triangles_of};
use ql_mesh::generators::{CylinderParams, TorusParams, cylinder, torus};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::{PolyMesh, Rng, SampleConfig, sample_surface};

/// `mesh` with every vertex moved up to `by` on each axis (seeded).
fn jittered(mesh: &PolyMesh, by: f64, seed: u64) -> PolyMesh {
    let mut rng = Rng::seed_from_u64(seed);
    let mut off = || by * (2.0 * rng.next_f64() - 1.0);
    let moved = mesh.positions().iter().map(|p| p + Vector3::new(off(), off(), off())).collect();
    PolyMesh::new(moved, mesh.faces().map(<[u32]>::to_vec).collect()).unwrap()
}

fn fit(c: &mut Criterion) {
    // 24 side quads and 16 cap triangles, about what a candidate of the shipped model has.
    let small = cylinder(&CylinderParams { radius: 0.8, height: 1.6, radial: 8, rings: 3 }).unwrap();
    let large = torus(&TorusParams { major_radius: 0.7, minor_radius: 0.3, major_segments: 48, minor_segments: 24 }).unwrap();
    let small_cloud = sample_surface(&small, &SampleConfig { n_points: 2048, seed: 1 }).unwrap();
    let large_cloud = sample_surface(&large, &SampleConfig { n_points: 20_000, seed: 1 }).unwrap();
    // 0.03 is about 15 of the 1,024 levels: how far the model's vertices sit off.
    let (small_off, large_off) = (jittered(&small, 0.03, 2), jittered(&large, 0.03, 2));
    let config = FitConfig::default();
    let mut g = c.benchmark_group("fit");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.bench_function("cylinder_40_faces_2048_points", |b| b.iter(|| fit_to_cloud(black_box(&small_off), &small_cloud.points, &small_cloud.normals, &config).unwrap()));
    g.bench_function("torus_1152_quads_20000_points", |b| b.iter(|| fit_to_cloud(black_box(&large_off), &large_cloud.points, &large_cloud.normals, &config).unwrap()));

    // One round's search alone: 2,048 points on the torus against its 2,304 triangles, by the
    // tree (built in the timed loop, as the fit builds one every round) and naive (the
    // reference the tests compare it with).
    let positions = large_off.positions();
    let triangles: Vec<[Point3<f64>; 3]> = triangles_of(&large_off).iter().map(|t| t.map(|v| positions[v as usize])).collect();
    let queries: Vec<Point3<f64>> = sample_surface(&large, &SampleConfig { n_points: 2048, seed: 3 }).unwrap().points;
    g.bench_function("closest_triangle_tree_2048_points_2304_triangles", |b| {
        b.iter(|| {
            let tree = TriangleTree::new(black_box(triangles.clone()));
            queries.iter().map(|p| tree.closest(black_box(p)).unwrap().distance2).sum::<f64>()
        })
    });
    g.bench_function("closest_triangle_naive_2048_points_2304_triangles", |b| {
        b.iter(|| queries.iter().map(|p| closest_naive(black_box(&triangles), black_box(p)).unwrap().distance2).sum::<f64>())
    });
    g.finish();
}

criterion_group!(benches, fit);
criterion_main!(benches);
