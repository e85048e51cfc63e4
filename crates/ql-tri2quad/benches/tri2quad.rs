//! ql-tri2quad benchmarks: the operator on the 200k-triangle inputs of `cargo xtask bench
//! tri2quad` (an isotropic geodesic sphere and a 4:1 quad grid split along random diagonals),
//! global and greedy, the exact matching and its certificate alone on the sphere's graph, and
//! the operator on the 20k sphere (the size where fixed costs would show).
//!
//! Run with `cargo bench -p ql-tri2quad --bench tri2quad`; `cargo xtask bench tri2quad` prints
//! the per-phase table (with PyMeshLab and networkx beside it) into `docs/BENCHMARKS.md`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use ql_mesh::generators::{GridParams, geodesic_sphere, grid, split_quads};
use ql_tri2quad::matching::{max_weight_matching, verify_optimal};
use ql_tri2quad::{Strategy, Tri2QuadConfig, tri_to_quad};

fn tri2quad(c: &mut Criterion) {
    let sphere = geodesic_sphere(100).unwrap(); // 200,000 triangles
    let quads = grid(&GridParams { size: [4.0, 1.0], segments: [316, 316] }).unwrap(); // 4:1 cells
    let grid_tris = split_quads(&quads, 1).unwrap(); // 199,712 triangles
    let small = geodesic_sphere(32).unwrap(); // 20,480 triangles
    let global = Tri2QuadConfig::default();
    let greedy = Tri2QuadConfig { strategy: Strategy::Greedy, ..global };
    let mut g = c.benchmark_group("tri2quad");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("sphere_20k_global", |b| b.iter(|| tri_to_quad(black_box(&small), &global).unwrap()));
    g.bench_function("sphere_200k_global", |b| b.iter(|| tri_to_quad(black_box(&sphere), &global).unwrap()));
    g.bench_function("sphere_200k_greedy", |b| b.iter(|| tri_to_quad(black_box(&sphere), &greedy).unwrap()));
    g.bench_function("grid_200k_global", |b| b.iter(|| tri_to_quad(black_box(&grid_tris), &global).unwrap()));
    let graph = tri_to_quad(&sphere, &global).unwrap().graph;
    g.bench_function("sphere_200k_matching", |b| b.iter(|| max_weight_matching(black_box(&graph))));
    let (matching, duals) = max_weight_matching(&graph);
    g.bench_function("sphere_200k_certificate", |b| b.iter(|| verify_optimal(black_box(&graph), &matching, &duals).unwrap()));
    g.finish();
}

criterion_group!(benches, tri2quad);
criterion_main!(benches);
