//! ql-token throughput: encode (mesh → ids) and decode (ids → anchors), in tokens per second on
//! one core. Run with `cargo bench -p ql-benches --bench token`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ql_mesh::generators::{GoldbergParams, TorusParams, goldberg, torus};
use ql_mesh::{PolyMesh, normalize};
use ql_token::{Grammar, Vocab, decode, encode};

fn meshes() -> Vec<(&'static str, PolyMesh)> {
    let t = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.3, major_segments: 200, minor_segments: 50 }).unwrap();
    let g = goldberg(&GoldbergParams { m: 10, n: 0 }).unwrap();
    vec![("torus_10k_quads", normalize(&t).unwrap().0), ("goldberg_t100", normalize(&g).unwrap().0)]
}

fn codec(c: &mut Criterion) {
    let vocab = Vocab::default();
    for (name, mesh) in meshes() {
        let ids = encode(&mesh, vocab).unwrap().ids;
        let mut g = c.benchmark_group(format!("token/{name}"));
        g.throughput(Throughput::Elements(ids.len() as u64));
        g.bench_function("encode", |b| b.iter(|| encode(black_box(&mesh), vocab).unwrap()));
        g.bench_function("decode", |b| b.iter(|| decode(black_box(&ids), vocab).unwrap()));
        g.bench_function("encode_decode", |b| b.iter(|| decode(&encode(black_box(&mesh), vocab).unwrap().ids, vocab).unwrap()));
        g.bench_function("grammar_mask_per_token", |b| {
            let mut mask = vec![false; vocab.size() as usize];
            b.iter(|| {
                let mut gr = Grammar::new(vocab, ids.len());
                for &t in &ids {
                    gr.mask(&mut mask);
                    gr.push(t).unwrap();
                }
            });
        });
        g.finish();
    }
}

criterion_group!(benches, codec);
criterion_main!(benches);
