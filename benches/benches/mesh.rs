//! ql-mesh benchmarks: the `quadlink info` path on a 1M-face OBJ, and its parts.
//!
//! Run with `cargo bench -p ql-benches --bench mesh`. `cargo xtask bench info` times the real
//! binary end to end and writes the table in `docs/BENCHMARKS.md`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use ql_mesh::generators::{GoldbergParams, TorusParams, goldberg, torus};
use ql_mesh::io::{MeshFormat, parse_mesh};
use ql_mesh::{HalfEdgeMesh, SampleConfig, mesh_stats, read_mesh, sample_surface, write_mesh};

fn info_1m(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("torus_1m.obj");
    // 1000 × 1000 quads: 1,000,000 faces, 1,000,000 vertices, 4,000,000 corners.
    let mesh = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.3, major_segments: 1000, minor_segments: 1000 })
        .unwrap();
    write_mesh(&path, &mesh).unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let mut g = c.benchmark_group("info_1m_faces");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("read_obj_and_stats", |b| b.iter(|| mesh_stats(&read_mesh(black_box(&path)).unwrap())));
    g.bench_function("parse_obj", |b| b.iter(|| parse_mesh(black_box(&bytes), MeshFormat::Obj, &path).unwrap()));
    g.bench_function("stats", |b| b.iter(|| mesh_stats(black_box(&mesh))));
    g.bench_function("halfedge_build", |b| b.iter(|| HalfEdgeMesh::build(black_box(&mesh))));
    g.finish();
}

fn sampling_and_generators(c: &mut Criterion) {
    let mesh = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.3, major_segments: 200, minor_segments: 50 }).unwrap();
    let mut g = c.benchmark_group("mesh");
    g.sample_size(10);
    g.bench_function("sample_surface_100k_on_10k_quads", |b| {
        b.iter(|| sample_surface(black_box(&mesh), &SampleConfig { n_points: 100_000, seed: 0 }).unwrap())
    });
    g.bench_function("goldberg_t100", |b| b.iter(|| goldberg(black_box(&GoldbergParams { m: 10, n: 0 })).unwrap()));
    g.finish();
}

criterion_group!(benches, info_1m, sampling_and_generators);
criterion_main!(benches);
