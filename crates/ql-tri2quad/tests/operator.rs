//! The operator on triangulated quad meshes with known answers.

use std::collections::BTreeSet;

use proptest::prelude::*;
use ql_mesh::generators::{
    BoxParams, CylinderParams, LatheParams, TorusParams, box_mesh, cylinder, lathe, torus,
};
use ql_mesh::{HalfEdgeMesh, PolyMesh, mesh_stats};
use ql_tri2quad::{Strategy, Tri2QuadConfig, tri_to_quad};

fn triangulate_randomly(mesh: &PolyMesh, seed: u64) -> PolyMesh {
    ql_mesh::generators::split_quads(mesh, seed).unwrap()
}

fn face_sets(mesh: &PolyMesh, arity: usize) -> BTreeSet<Vec<u32>> {
    mesh.faces()
        .filter(|f| f.len() == arity)
        .map(|f| {
            let mut s = f.to_vec();
            s.sort_unstable();
            s
        })
        .collect()
}

/// Runs the operator on a random triangulation of `quads` and checks everything it promises.
fn check_recovery(name: &str, quads: &PolyMesh, seed: u64) {
    let tris = triangulate_randomly(quads, seed);
    let out = tri_to_quad(&tris, &Tri2QuadConfig::default()).unwrap();
    let r = &out.report;
    assert_eq!(r.optimal, Some(true), "{name}");
    // Every original quad comes back (as a vertex set), and the triangles that were triangles.
    assert_eq!(face_sets(&out.mesh, 4), face_sets(quads, 4), "{name}: quads not recovered");
    assert_eq!(face_sets(&out.mesh, 3), face_sets(quads, 3), "{name}: triangles changed");
    // No vertex moves.
    assert_eq!(out.mesh.positions(), tris.positions(), "{name}");
    // Orientation stays consistent on the closed mesh.
    let s = mesh_stats(&out.mesh);
    assert_eq!((s.orientation_conflicts, s.boundary_edges, s.nonmanifold_edges), (0, 0, 0), "{name}");
    HalfEdgeMesh::build(&out.mesh).validate().unwrap();
    // Running again changes nothing.
    let again = tri_to_quad(&out.mesh, &Tri2QuadConfig::default()).unwrap();
    assert_eq!(again.mesh, out.mesh, "{name}: not idempotent");
    assert_eq!(again.report.merged, 0);
    // Greedy never beats the global optimum.
    let greedy = tri_to_quad(&tris, &Tri2QuadConfig { strategy: Strategy::Greedy, ..Tri2QuadConfig::default() }).unwrap();
    assert!(greedy.report.objective_int <= r.objective_int, "{name}");
}

#[test]
fn recovers_generator_quads() {
    for seed in 0..3 {
        check_recovery("anisotropic box", &box_mesh(&BoxParams { size: [4.0, 1.0, 2.0], segments: [12, 2, 5] }).unwrap(), seed);
        check_recovery(
            "torus",
            &torus(&TorusParams { major_radius: 2.0, minor_radius: 0.6, major_segments: 40, minor_segments: 12 }).unwrap(),
            seed,
        );
        check_recovery("cylinder with fan caps", &cylinder(&CylinderParams { radius: 1.0, height: 3.0, radial: 16, rings: 6 }).unwrap(), seed);
        check_recovery(
            "lathe",
            &lathe(&LatheParams { profile: vec![[0.0, 0.0], [1.0, 0.1], [1.3, 1.0], [0.7, 2.0], [0.9, 2.6], [0.0, 2.7]], segments: 20 }).unwrap(),
            seed,
        );
    }
}

#[test]
fn rejections_are_counted() {
    // A sharp fold: two triangles at 90° must not merge (dihedral), a flat pair must.
    use ql_mesh::nalgebra::Point3;
    let p = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0), Point3::new(0.0, 0.0, 1.0)];
    let folded = PolyMesh::from_triangles(p, &[[0, 1, 2], [1, 0, 3]]).unwrap();
    let out = tri_to_quad(&folded, &Tri2QuadConfig::default()).unwrap();
    assert_eq!((out.report.candidates, out.report.valid, out.report.merged), (1, 0, 0));
    assert_eq!(out.report.rejected.normals + out.report.rejected.angle + out.report.rejected.dihedral, 1);
    assert_eq!(out.mesh, folded);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Random anisotropic boxes and tori: recovery, idempotence and the certificate.
    #[test]
    fn recovery_on_random_layouts(nx in 1u32..7, ny in 1u32..7, nz in 1u32..7, sx in 0.5f64..4.0, seed in 0u64..1000) {
        let b = box_mesh(&BoxParams { size: [sx, 1.0, 4.0 / sx], segments: [nx, ny, nz] }).unwrap();
        check_recovery("random box", &b, seed);
    }
}
