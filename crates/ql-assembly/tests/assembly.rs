//! Ground-truth anchors of generator meshes come back face for face with the oracle
//! embedding; Euclidean retrieval only ever produces verified faces; thread-count
//! independence; empty and degenerate inputs.

use std::collections::{HashMap, HashSet};

use proptest::prelude::*;
use ql_assembly::{
    Assembly, AssemblyConfig, AssemblyError, AssemblyInput, NoFace, Retrieval, assemble, oracle_embedding,
};
use ql_mesh::generators::{
    BoxParams, CylinderParams, GoldbergParams, LatheParams, TorusParams, box_mesh, cylinder, goldberg, lathe, torus,
};
use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::verify::check_polygon;
use ql_mesh::{PolyMesh, normalize, vertex_centroid};

fn centroids(m: &PolyMesh) -> Vec<Point3<f64>> {
    (0..m.n_faces()).map(|f| vertex_centroid(&m.face_positions(f))).collect()
}

fn face_sets(m: &PolyMesh) -> HashSet<Vec<u32>> {
    m.faces()
        .map(|f| {
            let mut s = f.to_vec();
            s.sort_unstable();
            s
        })
        .collect()
}

/// Reassembles a mesh's own anchors; `oracle` picks the membership embedding, else positions.
fn reassemble(mesh: &PolyMesh, oracle: bool, config: &AssemblyConfig) -> Assembly {
    let (m, _) = normalize(mesh).unwrap();
    let c = centroids(&m);
    let (ev, ec) = oracle_embedding(&m, 64, 7);
    let retrieval =
        if oracle { Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim: 64 } } else { Retrieval::Euclidean };
    assemble(&AssemblyInput { vertices: m.positions(), centroids: &c, retrieval }, config).unwrap()
}

/// Whether two faces overlap, pair by pair and written apart from the library's rule: more
/// than two shared vertices, or two that are not a side of both.
fn naive_overlap(f: &[u32], g: &[u32]) -> bool {
    let shared: Vec<u32> = f.iter().copied().filter(|v| g.contains(v)).collect();
    let side = |h: &[u32], a: u32, b: u32| {
        let i = h.iter().position(|&v| v == a).unwrap();
        h[(i + 1) % h.len()] == b || h[(i + h.len() - 1) % h.len()] == b
    };
    shared.len() > 2 || (shared.len() == 2 && !(side(f, shared[0], shared[1]) && side(g, shared[0], shared[1])))
}

/// The output invariants: no duplicate face, no edge with more than two faces, no two faces
/// overlapping (when refused), and every face verified (when the checks are on).
fn check_invariants(out: &Assembly, vertices: &[Point3<f64>], centroid_points: &[Point3<f64>], config: &AssemblyConfig) {
    let sets = face_sets(&out.mesh);
    assert_eq!(sets.len(), out.mesh.n_faces(), "duplicate face");
    if config.refuse_overlaps {
        for i in 0..out.mesh.n_faces() {
            for j in 0..i {
                assert!(!naive_overlap(out.mesh.face(i), out.mesh.face(j)), "faces {j} and {i} overlap");
            }
        }
    }
    let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
    for f in out.mesh.faces() {
        for i in 0..f.len() {
            let (a, b) = (f[i], f[(i + 1) % f.len()]);
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    assert!(edges.values().all(|&n| n <= 2), "an edge with three faces");
    for (c, o) in out.outcomes.iter().enumerate() {
        let Ok(face) = o.face else { continue };
        let f = out.mesh.face(face as usize);
        assert_eq!(f.len(), o.arity);
        let pts: Vec<Point3<f64>> = f.iter().map(|&v| vertices[v as usize]).collect();
        if config.geometry {
            assert_eq!(check_polygon(&pts, &config.check), Ok(()), "face of centroid {c}");
        }
        if config.centroid {
            assert!((vertex_centroid(&pts) - centroid_points[c]).norm() <= config.tolerance.of(f.len()) + 1e-15);
        }
    }
}

#[test]
fn oracle_embedding_recovers_generator_meshes_face_for_face() {
    // An open vase (no pole: a 16-segment pole fan has 22.5° corners, which the paper's
    // 30° rule rejects by design) and a closed one with a 10-segment pole (36°).
    let vase = LatheParams { profile: vec![[0.4, 0.0], [0.6, 0.1], [0.8, 0.6], [0.5, 1.2], [0.6, 1.6]], segments: 16 };
    let closed = LatheParams { profile: vec![[0.0, 0.0], [0.6, 0.1], [0.8, 0.6], [0.5, 1.2], [0.0, 1.4]], segments: 10 };
    let cases: Vec<(&str, PolyMesh, AssemblyConfig)> = vec![
        ("box 4:1:0.5", box_mesh(&BoxParams { size: [4.0, 1.0, 0.5], segments: [16, 3, 2] }).unwrap(), AssemblyConfig::default()),
        ("torus", torus(&TorusParams { major_radius: 1.0, minor_radius: 0.35, major_segments: 32, minor_segments: 12 }).unwrap(), AssemblyConfig::default()),
        // Fan caps of a 12-gon: the centre corners are exactly 30°, on the paper's threshold.
        ("cylinder", cylinder(&CylinderParams { radius: 0.5, height: 2.0, radial: 12, rings: 6 }).unwrap(), AssemblyConfig::default()),
        ("lathe", lathe(&vase).unwrap(), AssemblyConfig::default()),
        ("lathe with poles", lathe(&closed).unwrap(), AssemblyConfig::default()),
        ("goldberg GP(3,1)", goldberg(&GoldbergParams { m: 3, n: 1 }).unwrap(), AssemblyConfig::goldberg()),
        ("goldberg GP(5,0)", goldberg(&GoldbergParams { m: 5, n: 0 }).unwrap(), AssemblyConfig::goldberg()),
    ];
    for (name, mesh, config) in cases {
        let out = reassemble(&mesh, true, &config);
        assert_eq!(out.recon_rate, Some(1.0), "{name}");
        assert_eq!(face_sets(&out.mesh), face_sets(&mesh), "{name}");
        assert_eq!(out.conflicts.total(), 0, "{name}");
        // True faces never overlap, so refusing overlaps changes nothing here.
        let refusing = reassemble(&mesh, true, &AssemblyConfig { refuse_overlaps: true, ..config.clone() });
        assert_eq!((refusing.mesh.faces().collect::<Vec<_>>(), refusing.conflicts), (out.mesh.faces().collect::<Vec<_>>(), out.conflicts), "{name}");
        // Faces come out in centroid order with the right arity.
        for (f, face) in mesh.faces().enumerate() {
            assert_eq!(out.outcomes[f].arity, face.len(), "{name} face {f}");
        }
        let (m, _) = normalize(&mesh).unwrap();
        check_invariants(&out, m.positions(), &centroids(&m), &config);
    }
}

#[test]
fn goldberg_faces_are_oriented_outward() {
    let gp = goldberg(&GoldbergParams { m: 2, n: 2 }).unwrap();
    let out = reassemble(&gp, true, &AssemblyConfig::goldberg());
    for f in 0..out.mesh.n_faces() {
        let p = out.mesh.face_positions(f);
        let n = ql_mesh::newell_normal(&p);
        assert!(n.dot(&vertex_centroid(&p).coords) > 0.0, "face {f} points inward");
    }
    let stats = ql_mesh::mesh_stats(&out.mesh);
    assert_eq!((stats.boundary_edges, stats.orientation_conflicts), (0, 0));
}

#[test]
fn ablations_change_what_passes() {
    let mesh = box_mesh(&BoxParams { size: [3.0, 1.0, 1.0], segments: [9, 3, 3] }).unwrap();
    let full = reassemble(&mesh, false, &AssemblyConfig::default());
    let no_centroid = reassemble(&mesh, false, &AssemblyConfig { centroid: false, ..Default::default() });
    let neither = reassemble(&mesh, false, &AssemblyConfig { centroid: false, geometry: false, ..Default::default() });
    // Without any check the nearest set is taken for every centroid: every centroid gets a
    // face unless the consistency pass refuses all its candidates.
    assert!(neither.outcomes.iter().all(|o| o.tested >= 1));
    assert!(neither.recon_rate.unwrap() >= no_centroid.recon_rate.unwrap() - 1e-12 || neither.conflicts.total() > 0);
    let (m, _) = normalize(&mesh).unwrap();
    check_invariants(&full, m.positions(), &centroids(&m), &AssemblyConfig::default());
    // With the full checks every face of an axis-aligned box comes back by Euclidean retrieval
    // too: its nearest four vertices are its corners.
    assert_eq!(face_sets(&full.mesh), face_sets(&mesh));
}

#[test]
fn scaled_tolerance_admits_anchors_a_few_levels_off() {
    // Every centroid predicted three quantisation levels off along each axis (a distance of
    // 3·√3·2/1024 ≈ 0.0101): the paper's 2e-3 refuses every face, six times it (0.012) none.
    let mesh = box_mesh(&BoxParams { size: [2.0, 1.5, 1.0], segments: [4, 3, 2] }).unwrap();
    let (m, _) = normalize(&mesh).unwrap();
    let d = 3.0 * 2.0 / 1024.0;
    let shifted: Vec<Point3<f64>> = centroids(&m).iter().map(|c| c + Vector3::new(d, d, d)).collect();
    let (ev, ec) = oracle_embedding(&m, 64, 7);
    let run = |factor: f64| {
        let config = AssemblyConfig { tolerance: ql_assembly::CentroidTolerance::default().scaled(factor), ..Default::default() };
        let out = assemble(
            &AssemblyInput { vertices: m.positions(), centroids: &shifted, retrieval: Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim: 64 } },
            &config,
        )
        .unwrap();
        check_invariants(&out, m.positions(), &shifted, &config);
        out
    };
    let paper = run(1.0);
    assert_eq!((paper.mesh.n_faces(), paper.recon_rate), (0, Some(0.0)));
    assert!(paper.outcomes.iter().all(|o| o.rejections.centroid > 0));
    let loose = run(6.0);
    assert_eq!(loose.recon_rate, Some(1.0));
    assert_eq!(face_sets(&loose.mesh), face_sets(&m));
    let t = ql_assembly::CentroidTolerance::default().scaled(6.0);
    assert!((t.triangle - 0.03).abs() < 1e-15 && (t.quad - 0.012).abs() < 1e-15 && (t.polygon - 0.012).abs() < 1e-15);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Euclidean retrieval on random generator meshes: whatever comes back is verified,
    /// duplicate-free and at most two faces per edge.
    #[test]
    fn euclidean_faces_always_pass_verification(
        sx in 0.3f64..4.0, sy in 0.3f64..4.0, sz in 0.3f64..4.0,
        nx in 1u32..8, ny in 1u32..8, nz in 1u32..8,
        minor in 0.1f64..0.6, maj in 6u32..30, min in 3u32..14,
        arity_first in prop::sample::select(vec![vec![4usize, 3], vec![3, 4], vec![4]]),
    ) {
        let config = AssemblyConfig { arities: arity_first, ..Default::default() };
        for mesh in [
            box_mesh(&BoxParams { size: [sx, sy, sz], segments: [nx, ny, nz] }).unwrap(),
            torus(&TorusParams { major_radius: 1.0, minor_radius: minor, major_segments: maj, minor_segments: min }).unwrap(),
        ] {
            let out = reassemble(&mesh, false, &config);
            let (m, _) = normalize(&mesh).unwrap();
            check_invariants(&out, m.positions(), &centroids(&m), &config);
            let rate = out.recon_rate.unwrap();
            prop_assert!((0.0..=1.0).contains(&rate));
            let made = out.outcomes.iter().filter(|o| o.face.is_ok()).count();
            prop_assert_eq!(made, out.mesh.n_faces());
        }
    }
}

#[test]
fn thread_count_does_not_change_the_result() {
    let mesh = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.3, major_segments: 40, minor_segments: 10 }).unwrap();
    let run = |threads: usize, oracle: bool| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let out = pool.install(|| reassemble(&mesh, oracle, &AssemblyConfig::default()));
        (out.mesh, out.outcomes, out.conflicts, out.recon_rate)
    };
    assert_eq!(run(1, false), run(3, false));
    assert_eq!(run(1, true), run(4, true));
}

#[test]
fn duplicate_centroids_are_settled_by_the_consistency_pass() {
    let mesh = box_mesh(&BoxParams { size: [2.0, 2.0, 2.0], segments: [2, 2, 2] }).unwrap();
    let mut c = centroids(&mesh);
    c.push(c[0]);
    c.push(c[5]);
    let out = assemble(
        &AssemblyInput { vertices: mesh.positions(), centroids: &c, retrieval: Retrieval::Euclidean },
        &AssemblyConfig::default(),
    )
    .unwrap();
    assert_eq!(out.conflicts.duplicate_faces, 2);
    assert_eq!(out.conflicts.dropped, 2);
    assert_eq!(out.mesh.n_faces(), mesh.n_faces());
    assert_eq!(out.outcomes[c.len() - 1].face, Err(NoFace::Conflict));
    check_invariants(&out, mesh.positions(), &c, &AssemblyConfig::default());
}

#[test]
fn a_face_overlapping_an_admitted_one_is_refused() {
    // Two unit squares side by side, their two quad centroids, and the centroid of the
    // triangle (0, 1, 3) that covers half of the first square.
    let v = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0]].map(|[x, y]| Point3::new(x, y, 0.0));
    let mut c = vec![Point3::new(0.5, 0.5, 0.0), Point3::new(1.5, 0.5, 0.0)];
    c.push(vertex_centroid(&[v[0], v[1], v[3]]));
    let input = AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Euclidean };
    // Admitted by default, as the paper's Algorithm 1 does: the triangle lies inside the
    // first quad.
    let both = assemble(&input, &AssemblyConfig::default()).unwrap();
    assert_eq!((both.mesh.n_faces(), both.conflicts.total()), (3, 0));
    assert!(naive_overlap(both.mesh.face(0), both.mesh.face(2)));
    // Refused: the later of the two overlapping faces is left out, and its centroid makes none.
    let refuse = AssemblyConfig { refuse_overlaps: true, ..Default::default() };
    let out = assemble(&input, &refuse).unwrap();
    assert_eq!((out.mesh.n_faces(), out.conflicts.overlapping_faces, out.conflicts.dropped), (2, 1, 1));
    assert_eq!(out.outcomes.iter().filter(|o| o.face == Err(NoFace::Conflict)).count(), 1);
    check_invariants(&out, &v, &c, &refuse);
    // Sharing an edge is not overlapping; sharing it as one face's diagonal is.
    assert!(!naive_overlap(&[0, 1, 4, 3], &[1, 2, 5, 4]) && naive_overlap(&[0, 1, 4, 3], &[0, 4, 5]));
}

#[test]
fn empty_and_degenerate_inputs() {
    let config = AssemblyConfig::default();
    let v = vec![Point3::new(0.1, 0.2, 0.3); 30];
    // No centroids: an empty mesh and no rate.
    let out = assemble(&AssemblyInput { vertices: &v, centroids: &[], retrieval: Retrieval::Euclidean }, &config).unwrap();
    assert_eq!((out.mesh.n_faces(), out.recon_rate), (0, None));
    // All points equal: every candidate is degenerate; no face, a rate of 0, reasons given.
    let c = vec![Point3::new(0.1, 0.2, 0.3); 5];
    let out = assemble(&AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Euclidean }, &config).unwrap();
    assert_eq!((out.mesh.n_faces(), out.recon_rate), (0, Some(0.0)));
    assert!(out.outcomes.iter().all(|o| o.face == Err(NoFace::Exhausted) && o.rejections.degenerate > 0));
    // No vertices, or fewer than any arity.
    let out = assemble(&AssemblyInput { vertices: &v[..2], centroids: &c, retrieval: Retrieval::Euclidean }, &config).unwrap();
    assert!(out.outcomes.iter().all(|o| o.face == Err(NoFace::TooFewVertices)));
    // NaN and shape errors name the row.
    let mut bad = v.clone();
    bad[7].x = f64::NAN;
    let err = assemble(&AssemblyInput { vertices: &bad, centroids: &c, retrieval: Retrieval::Euclidean }, &config).unwrap_err();
    assert_eq!(err.to_string(), "vertex 7 has a non-finite value");
    let ev = vec![0.0f32; 30 * 4];
    let mut ec = vec![0.0f32; 5 * 4];
    let err = assemble(
        &AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Embeddings { vertices: &ev[..100], centroids: &ec, dim: 4 } },
        &config,
    )
    .unwrap_err();
    assert!(matches!(err, AssemblyError::EmbeddingShape { what: "vertex embeddings", rows: 30, .. }), "{err}");
    ec[9] = f32::INFINITY;
    let err = assemble(
        &AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim: 4 } },
        &config,
    )
    .unwrap_err();
    assert_eq!(err.to_string(), "centroid embedding 2 has a non-finite value");
    let err = assemble(&AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Euclidean }, &AssemblyConfig { pool_max: 30, ..Default::default() }).unwrap_err();
    assert!(matches!(err, AssemblyError::InvalidConfig { field: "pool_max", .. }));
    let err = assemble(&AssemblyInput { vertices: &v, centroids: &c, retrieval: Retrieval::Euclidean }, &AssemblyConfig { arities: vec![2], ..Default::default() }).unwrap_err();
    assert!(matches!(err, AssemblyError::InvalidConfig { field: "arities", .. }));
}

