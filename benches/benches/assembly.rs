//! ql-assembly benchmarks: the throughput target, a 10,000-centroid mesh assembled with
//! 64-dimensional embeddings (the oracle embedding), and the same with Euclidean retrieval.
//!
//! Run with `cargo bench -p ql-benches --bench assembly`; `cargo xtask bench assembly` adds the
//! Table 2 layout (recon_sec, recon_rate, CD, HD) to `docs/BENCHMARKS.md`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use ql_assembly::{AssemblyConfig, AssemblyInput, Retrieval, assemble, oracle_embedding};
use ql_mesh::generators::{TorusParams, torus};
use ql_mesh::{normalize, vertex_centroid};

fn assembly(c: &mut Criterion) {
    // 100 × 100 quads: 10,000 centroids, 10,000 vertices.
    let mesh = torus(&TorusParams { major_radius: 0.7, minor_radius: 0.3, major_segments: 100, minor_segments: 100 }).unwrap();
    let (mesh, _) = normalize(&mesh).unwrap();
    let centroids: Vec<_> = (0..mesh.n_faces()).map(|f| vertex_centroid(&mesh.face_positions(f))).collect();
    let (ev, ec) = oracle_embedding(&mesh, 64, 0);
    let config = AssemblyConfig::default();
    let mut g = c.benchmark_group("assembly");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function("10k_centroids_64d_embeddings", |b| {
        let input = AssemblyInput {
            vertices: mesh.positions(),
            centroids: &centroids,
            retrieval: Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim: 64 },
        };
        b.iter(|| assemble(black_box(&input), &config).unwrap())
    });
    g.bench_function("10k_centroids_euclidean", |b| {
        let input = AssemblyInput { vertices: mesh.positions(), centroids: &centroids, retrieval: Retrieval::Euclidean };
        b.iter(|| assemble(black_box(&input), &config).unwrap())
    });
    g.finish();
}

criterion_group!(benches, assembly);
criterion_main!(benches);
