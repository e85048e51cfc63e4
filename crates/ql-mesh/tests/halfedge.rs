//! Half-edge construction on pathological fixtures and on every generator.

use std::path::Path;

use ql_mesh::generators::{
    BoxParams, CapStyle, ConeParams, CylinderParams, ExtrudeParams, GoldbergParams, LatheParams, TorusParams, box_mesh,
    cone, cylinder, extrude, goldberg, lathe, torus,
};
use ql_mesh::edges::{EdgeTable, VertexFaces, corner_faces};
use ql_mesh::{FaceId, HalfEdgeId, HalfEdgeMesh, PolyMesh, VertexId, mesh_stats, read_mesh};
use proptest::prelude::*;

/// What a fixture must report.
#[derive(Debug, PartialEq, Eq)]
struct Expect {
    boundary_edges: usize,
    nonmanifold_edges: usize,
    orientation_conflicts: usize,
    nonmanifold_vertices: Vec<u32>,
    euler: i64,
    components: usize,
}

fn fixture(name: &str) -> PolyMesh {
    read_mesh(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)).unwrap()
}

/// Checks every structural invariant of a half-edge mesh against its source.
fn check_invariants(mesh: &PolyMesh, he: &HalfEdgeMesh) {
    he.validate().unwrap();
    assert_eq!(he.n_halfedges() % 2, 0);
    for h in (0..he.n_halfedges() as u32).map(HalfEdgeId) {
        assert_eq!(he.twin(he.twin(h)), h);
        assert_eq!(he.prev(he.next(h)), h);
        assert_eq!(he.destination(h), he.origin(he.twin(h)));
    }
    for f in 0..mesh.n_faces() {
        let loop_vertices: Vec<u32> = he.face_vertices(FaceId(f as u32)).map(|v| v.0).collect();
        assert_eq!(loop_vertices, mesh.face(f), "face loop {f} does not close in the face's order");
    }
    for v in (0..mesh.n_vertices() as u32).map(VertexId) {
        for h in he.outgoing(v) {
            assert_eq!(he.origin(h), v);
        }
    }
    let stats = mesh_stats(mesh);
    assert_eq!(stats.boundary_edges, he.n_boundary_edges());
    assert_eq!(stats.nonmanifold_edges, he.nonmanifold_edges().len());
    assert_eq!(stats.orientation_conflicts, he.orientation_conflicts().len());
    assert_eq!(stats.euler_characteristic, he.euler_characteristic());
}

fn check(name: &str, expect: Expect) {
    let mesh = fixture(name);
    let he = HalfEdgeMesh::build(&mesh);
    check_invariants(&mesh, &he);
    let got = Expect {
        boundary_edges: he.n_boundary_edges(),
        nonmanifold_edges: he.nonmanifold_edges().len(),
        orientation_conflicts: he.orientation_conflicts().len(),
        nonmanifold_vertices: he.nonmanifold_vertices().iter().map(|v| v.0).collect(),
        euler: he.euler_characteristic(),
        components: mesh_stats(&mesh).components,
    };
    assert_eq!(got, expect, "{name}");
}

fn expect(boundary: usize, nm_edges: usize, conflicts: usize, nm_vertices: &[u32], euler: i64, components: usize) -> Expect {
    Expect {
        boundary_edges: boundary,
        nonmanifold_edges: nm_edges,
        orientation_conflicts: conflicts,
        nonmanifold_vertices: nm_vertices.to_vec(),
        euler,
        components,
    }
}

#[test]
fn fixtures() {
    check("fan3.obj", expect(5, 0, 0, &[], 1, 1));
    check("hourglass_vertex.obj", expect(6, 0, 0, &[0], 1, 1));
    check("nonmanifold_edge.obj", expect(6, 1, 0, &[0, 1], 1, 1));
    check("flipped_face.obj", expect(4, 0, 1, &[0, 1], 1, 1));
    // Splitting the conflicting edge 1-2 leaves its endpoints with two fans each.
    check("moebius.obj", expect(10, 0, 1, &[0, 1], 0, 1));
    check("open_cone.obj", expect(6, 0, 0, &[], 1, 1));
    check("two_components.obj", expect(8, 0, 0, &[], 2, 2));
    check("sliver.obj", expect(4, 0, 0, &[], 1, 1));
}

#[test]
fn one_ring_of_open_fan_covers_the_fan() {
    let mesh = fixture("fan3.obj");
    let he = HalfEdgeMesh::build(&mesh);
    let mut ring: Vec<u32> = he.one_ring(VertexId(0)).map(|v| v.0).collect();
    ring.sort_unstable();
    assert_eq!(ring, vec![1, 2, 3, 4]);
    assert!(he.is_boundary_vertex(VertexId(0)));
    assert_eq!(he.vertex_faces(VertexId(0)).count(), 3);
}

#[test]
fn handles_print_short_names() {
    assert_eq!(format!("{:?} {:?} {:?}", VertexId(3), HalfEdgeId(7), FaceId(1)), "v3 h7 f1");
}

/// Every generator, with small random parameters, and the Euler characteristic its topology has.
fn generator_meshes() -> impl Strategy<Value = (PolyMesh, i64, &'static str)> {
    prop_oneof![
        ([1u32..5, 1..5, 1..5], [0.1f64..3.0, 0.1..3.0, 0.1..3.0])
            .prop_map(|(segments, size)| (box_mesh(&BoxParams { size, segments }).unwrap(), 2, "box")),
        (3u32..12, 1u32..5).prop_map(|(radial, rings)| (
            cylinder(&CylinderParams { radius: 0.7, height: 1.3, radial, rings }).unwrap(),
            2,
            "cylinder"
        )),
        (3u32..12, 1u32..5)
            .prop_map(|(radial, rings)| (cone(&ConeParams { radius: 1.0, height: 2.0, radial, rings }).unwrap(), 2, "cone")),
        (3u32..12, 3u32..9).prop_map(|(major_segments, minor_segments)| (
            torus(&TorusParams { major_radius: 2.0, minor_radius: 0.5, major_segments, minor_segments }).unwrap(),
            0,
            "torus"
        )),
        (3u32..10, proptest::collection::vec(0.1f64..2.0, 1..5)).prop_map(|(segments, radii)| {
            let mut profile = vec![[0.0, 0.0]];
            profile.extend(radii.iter().enumerate().map(|(k, &r)| [r, 1.0 + k as f64]));
            profile.push([0.0, radii.len() as f64 + 1.0]);
            (lathe(&LatheParams { profile, segments }).unwrap(), 2, "lathe")
        }),
        (3usize..9, 1u32..4, prop_oneof![Just(CapStyle::Ngon), Just(CapStyle::Triangulated)]).prop_map(|(n, rings, caps)| {
            let polygon = (0..n)
                .map(|k| {
                    let t = std::f64::consts::TAU * k as f64 / n as f64;
                    let r = if k % 2 == 0 { 1.0 } else { 0.6 };
                    [r * t.cos(), r * t.sin()]
                })
                .collect();
            (extrude(&ExtrudeParams { polygon, height: 0.5, rings, caps }).unwrap(), 2, "extrude")
        }),
        (1u32..4, 0u32..3).prop_filter("m >= n", |(m, n)| m >= n).prop_map(|(m, n)| (
            goldberg(&GoldbergParams { m, n }).unwrap(),
            2,
            "goldberg"
        )),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn generators_are_closed_oriented_manifolds((mesh, euler, name) in generator_meshes()) {
        let he = HalfEdgeMesh::build(&mesh);
        check_invariants(&mesh, &he);
        prop_assert_eq!(he.n_boundary_edges(), 0, "{} has boundary", name);
        prop_assert!(he.nonmanifold_edges().is_empty());
        prop_assert!(he.orientation_conflicts().is_empty(), "{} is inconsistently oriented", name);
        prop_assert!(he.nonmanifold_vertices().is_empty());
        prop_assert_eq!(he.euler_characteristic(), euler, "{}", name);
        prop_assert_eq!(mesh_stats(&mesh).components, 1);
        // A closed surface has every vertex interior, and each one-ring closes.
        for v in (0..mesh.n_vertices() as u32).map(VertexId) {
            prop_assert!(!he.is_boundary_vertex(v));
        }
    }

    /// Random triangle and polygon soups (non-manifold, inconsistent, anything): building never
    /// fails and every invariant holds.
    #[test]
    fn random_soups_build(
        n_vertices in 4usize..12,
        faces in proptest::collection::vec(proptest::collection::vec(0u32..12, 3..6), 0..24),
    ) {
        let positions = (0..n_vertices).map(|i| nalgebra::Point3::new(i as f64, (i * i) as f64, 0.5 * i as f64)).collect();
        let faces: Vec<Vec<u32>> = faces
            .into_iter()
            .map(|f| {
                let mut seen = Vec::new();
                for v in f {
                    let v = v % n_vertices as u32;
                    if !seen.contains(&v) {
                        seen.push(v);
                    }
                }
                seen
            })
            .filter(|f| f.len() >= 3)
            .collect();
        let mesh = PolyMesh::new(positions, faces).unwrap();
        let he = HalfEdgeMesh::build(&mesh);
        check_invariants(&mesh, &he);
        // The bucketed edge table is exactly the comparison-sorted reference.
        let corners = corner_faces(&mesh);
        let (fast, reference) = (EdgeTable::build(&mesh, &corners), EdgeTable::build_reference(&mesh, &corners));
        prop_assert_eq!(fast.sides, reference.sides);
        prop_assert_eq!(fast.groups, reference.groups);
        // The vertex-face table lists exactly the faces with a corner at each vertex, ascending.
        let vf = VertexFaces::build(&mesh);
        for v in 0..mesh.n_vertices() as u32 {
            let expected: Vec<u32> = (0..mesh.n_faces() as u32).filter(|&f| mesh.face(f as usize).contains(&v)).collect();
            prop_assert_eq!(vf.faces(v), &expected[..]);
        }
        for u in 0..mesh.n_vertices() as u32 {
            for v in 0..mesh.n_vertices() as u32 {
                let expected: Vec<u32> = (0..mesh.n_faces() as u32).filter(|&f| mesh.face(f as usize).iter().any(|&c| c == u || c == v)).collect();
                prop_assert_eq!(vf.faces_of_either(u, v).collect::<Vec<_>>(), expected);
            }
        }
    }
}
