//! The oracle embedding: a retrieval space that encodes face membership exactly, for testing
//! assembly without a model (the upper bound of what a perfect link encoder could give).
//!
//! Each face `f` gets a random unit vector `r_f` in `dim − 3` dimensions (seeded): the
//! membership code. A centroid's code is its face's `r_f`; a vertex's is the normalised sum of
//! `r_f` over the faces that use it. A member vertex of valence `d` is at squared code distance
//! `≈ 2 − 2/√d` from its centroid, a non-member at `≈ 2`, with fluctuations of order
//! `1/√dim`. Random codes in a few dozen dimensions are not orthogonal, so over thousands of
//! faces some far-away non-member would eventually outrank a member; the last three dimensions
//! therefore carry the position scaled by `1 / mean edge length`, which pushes every vertex more
//! than a couple of edges away out of reach. Within the neighbourhood, membership decides — as
//! a well-trained link encoder would.

use ql_mesh::{PolyMesh, Rng};

/// Vertex and centroid embeddings (row-major, `dim` per row) of a mesh's faces; `dim ≥ 4`
/// (smaller values are raised to 4).
pub fn oracle_embedding(mesh: &PolyMesh, dim: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let dim = dim.max(4);
    let code = dim - 3;
    let (mut total, mut count) = (0.0, 0usize);
    for f in 0..mesh.n_faces() {
        let p = mesh.face_positions(f);
        for i in 0..p.len() {
            total += (p[(i + 1) % p.len()] - p[i]).norm();
            count += 1;
        }
    }
    let scale = if total > 0.0 { count as f64 / total } else { 1.0 };
    let mut rng = Rng::seed_from_u64(seed);
    let mut gaussian = move || {
        // Box–Muller on two uniform draws in (0, 1].
        let (u, v) = (1.0 - rng.next_f64(), rng.next_f64());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let mut centroids = vec![0f64; mesh.n_faces() * dim];
    for (f, row) in centroids.chunks_exact_mut(dim).enumerate() {
        for x in row[..code].iter_mut() {
            *x = gaussian();
        }
        let norm = row[..code].iter().map(|x| x * x).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
        row[..code].iter_mut().for_each(|x| *x /= norm);
        let c = ql_mesh::vertex_centroid(&mesh.face_positions(f));
        row[code..].copy_from_slice(&[c.x * scale, c.y * scale, c.z * scale]);
    }
    let mut vertices = vec![0f64; mesh.n_vertices() * dim];
    for (f, face) in mesh.faces().enumerate() {
        for &v in face {
            let (dst, src) = (v as usize * dim, f * dim);
            for i in 0..code {
                vertices[dst + i] += centroids[src + i];
            }
        }
    }
    for (v, row) in vertices.chunks_exact_mut(dim).enumerate() {
        let norm = row[..code].iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 0.0 {
            row[..code].iter_mut().for_each(|x| *x /= norm);
        }
        let p = mesh.position(v as u32);
        row[code..].copy_from_slice(&[p.x * scale, p.y * scale, p.z * scale]);
    }
    let to_f32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
    (to_f32(vertices), to_f32(centroids))
}
