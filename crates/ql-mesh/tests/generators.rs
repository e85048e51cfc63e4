//! Counts, orientation and determinism of the generators.

use nalgebra::Point3;
use ql_mesh::generators::{
    BoxParams, CapStyle, ConeParams, CylinderParams, ExtrudeParams, GoldbergParams, LatheParams, TorusParams, box_mesh,
    cone, cylinder, extrude, goldberg, lathe, torus,
};
use ql_mesh::{HalfEdgeMesh, MeshError, PolyMesh, VertexId, mesh_stats, newell_normal, vertex_centroid};

/// Every face of a star-shaped closed mesh around `centre` faces away from it.
fn assert_outward(mesh: &PolyMesh, centre: Point3<f64>) {
    for f in 0..mesh.n_faces() {
        let pts = mesh.face_positions(f);
        let n = newell_normal(&pts);
        assert!(n.dot(&(vertex_centroid(&pts) - centre)) > 0.0, "face {f} points inward");
    }
}

#[test]
fn goldberg_counts_for_all_m_plus_n_up_to_12() {
    for m in 1..=12u32 {
        for n in 0..=m.min(12 - m) {
            let p = GoldbergParams { m, n };
            let t = p.t() as usize;
            let gp = goldberg(&p).unwrap_or_else(|e| panic!("GP({m},{n}): {e}"));
            let s = mesh_stats(&gp);
            assert_eq!((s.vertices, s.edges, s.faces), (20 * t, 30 * t, 10 * t + 2), "GP({m},{n})");
            let pentagons = gp.faces().filter(|f| f.len() == 5).count();
            let hexagons = gp.faces().filter(|f| f.len() == 6).count();
            assert_eq!((pentagons, hexagons), (12, 10 * t - 10), "GP({m},{n})");
            assert_eq!((s.boundary_edges, s.nonmanifold_edges, s.orientation_conflicts), (0, 0, 0));
            let he = HalfEdgeMesh::build(&gp);
            // Every vertex of a Goldberg polyhedron has valence 3.
            for v in 0..gp.n_vertices() as u32 {
                assert_eq!(he.one_ring(VertexId(v)).count(), 3, "GP({m},{n}) vertex {v}");
            }
            assert_outward(&gp, Point3::origin());
            assert!(gp.positions().iter().all(|p| (p.coords.norm() - 1.0).abs() < 1e-12));
        }
    }
}

#[test]
fn goldberg_rejects_bad_parameters() {
    assert!(matches!(goldberg(&GoldbergParams { m: 1, n: 2 }), Err(MeshError::InvalidParameter { name: "n", .. })));
    assert!(matches!(goldberg(&GoldbergParams { m: 0, n: 0 }), Err(MeshError::InvalidParameter { name: "m", .. })));
}

#[test]
fn primitive_counts_and_orientation() {
    let b = box_mesh(&BoxParams { size: [2.0, 1.0, 3.0], segments: [2, 7, 3] }).unwrap();
    let s = mesh_stats(&b);
    assert_eq!(s.quads, 2 * (2 * 7 + 7 * 3 + 3 * 2));
    // The surface lattice points: all 3·8·4 lattice points less the 1·6·2 interior ones.
    assert_eq!(s.vertices, 3 * 8 * 4 - 6 * 2);
    assert_eq!(s.triangles, 0);
    assert_outward(&b, Point3::origin());

    let c = cylinder(&CylinderParams { radius: 1.0, height: 2.0, radial: 12, rings: 5 }).unwrap();
    let s = mesh_stats(&c);
    assert_eq!((s.quads, s.triangles, s.vertices), (60, 24, 6 * 12 + 2));
    assert_outward(&c, Point3::origin());

    let k = cone(&ConeParams { radius: 1.0, height: 2.0, radial: 10, rings: 4 }).unwrap();
    let s = mesh_stats(&k);
    assert_eq!((s.quads, s.triangles), (30, 20));
    assert_outward(&k, Point3::new(0.0, 0.0, -0.5));

    let t = torus(&TorusParams { major_radius: 3.0, minor_radius: 1.0, major_segments: 16, minor_segments: 8 }).unwrap();
    let s = mesh_stats(&t);
    assert_eq!((s.quads, s.vertices, s.euler_characteristic), (128, 128, 0));
    // Outward from the tube's centre line.
    for f in 0..t.n_faces() {
        let pts = t.face_positions(f);
        let c = vertex_centroid(&pts);
        let axis = Point3::from(nalgebra::Vector3::new(c.x, c.y, 0.0).normalize() * 3.0);
        assert!(newell_normal(&pts).dot(&(c - axis)) > 0.0);
    }

    let vase = lathe(&LatheParams { profile: vec![[0.0, 0.0], [1.0, 0.0], [1.5, 1.0], [0.8, 2.0], [0.0, 2.0]], segments: 9 })
        .unwrap();
    let s = mesh_stats(&vase);
    assert_eq!((s.quads, s.triangles, s.boundary_edges), (18, 18, 0));
    assert_outward(&vase, Point3::new(0.0, 0.0, 1.0));

    let l_shape = vec![[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]];
    for (caps, ngons, triangles, boundary) in [(CapStyle::Ngon, 2, 0, 0), (CapStyle::Triangulated, 0, 8, 0), (CapStyle::Open, 0, 0, 12)] {
        let e = extrude(&ExtrudeParams { polygon: l_shape.clone(), height: 1.0, rings: 3, caps }).unwrap();
        let s = mesh_stats(&e);
        assert_eq!((s.quads, s.ngons, s.triangles, s.boundary_edges), (18, ngons, triangles, boundary), "{caps:?}");
        assert!(s.orientation_conflicts == 0);
    }
}

#[test]
fn generators_reject_bad_parameters() {
    let bad = [
        box_mesh(&BoxParams { size: [1.0, 0.0, 1.0], segments: [1, 1, 1] }).err(),
        box_mesh(&BoxParams { size: [1.0, 1.0, 1.0], segments: [1, 0, 1] }).err(),
        cylinder(&CylinderParams { radius: 1.0, height: 1.0, radial: 2, rings: 1 }).err(),
        torus(&TorusParams { major_radius: 1.0, minor_radius: 1.0, major_segments: 8, minor_segments: 8 }).err(),
        lathe(&LatheParams { profile: vec![[0.0, 0.0], [0.0, 1.0]], segments: 8 }).err(),
        lathe(&LatheParams { profile: vec![[1.0, 0.0], [1.0, 0.0]], segments: 8 }).err(),
        extrude(&ExtrudeParams { polygon: vec![[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]], height: 1.0, rings: 1, caps: CapStyle::Ngon }).err(),
        extrude(&ExtrudeParams {
            polygon: vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]],
            height: 1.0,
            rings: 1,
            caps: CapStyle::Ngon,
        })
        .err(),
    ];
    for (i, e) in bad.iter().enumerate() {
        assert!(matches!(e, Some(MeshError::InvalidParameter { .. })), "case {i}: {e:?}");
    }
}

#[test]
fn generators_are_deterministic() {
    let p = GoldbergParams { m: 4, n: 2 };
    assert_eq!(goldberg(&p).unwrap(), goldberg(&p).unwrap());
}

#[test]
fn geodesic_spheres_grids_and_splits() {
    use ql_mesh::generators::{GridParams, geodesic_sphere, grid, split_quads};
    for f in [1, 2, 3, 7, 16] {
        let s = geodesic_sphere(f).unwrap();
        let st = mesh_stats(&s);
        let t = (f * f) as usize;
        assert_eq!((st.vertices, st.faces, st.edges), (10 * t + 2, 20 * t, 30 * t), "frequency {f}");
        assert_eq!((st.boundary_edges, st.orientation_conflicts), (0, 0));
        assert_outward(&s, Point3::origin());
    }
    let g = grid(&GridParams { size: [4.0, 1.0], segments: [16, 2] }).unwrap();
    let st = mesh_stats(&g);
    assert_eq!((st.quads, st.boundary_edges, st.euler_characteristic), (32, 36, 1));
    let split = split_quads(&g, 7).unwrap();
    assert_eq!(split.n_faces(), 64);
    assert_eq!(split, split_quads(&g, 7).unwrap());
    assert_ne!(split, split_quads(&g, 8).unwrap());
    assert_eq!(mesh_stats(&split).orientation_conflicts, 0);
}

#[test]
fn jitter_moves_vertices_within_its_radius_and_keeps_faces() {
    let g = ql_mesh::generators::grid(&ql_mesh::generators::GridParams { size: [4.0, 2.0], segments: [8, 4] }).unwrap();
    // Every edge of this grid is 0.5 long, so the radius is 0.1.
    let moved = ql_mesh::generators::jitter(&g, 0.2, 7).unwrap();
    assert_eq!(moved.faces().collect::<Vec<_>>(), g.faces().collect::<Vec<_>>());
    let offsets: Vec<f64> = moved.positions().iter().zip(g.positions()).map(|(a, b)| (a - b).amax()).collect();
    assert!(offsets.iter().all(|&d| d <= 0.1 + 1e-12), "{offsets:?}");
    // Along the surface: the flat grid stays in its plane.
    assert!(moved.positions().iter().all(|p| p.z == 0.0));
    assert!(offsets.iter().any(|&d| d > 0.05), "nothing moved far");
    // Seeded: the same seed gives the same mesh, another seed another one; amount 0 moves nothing.
    assert_eq!(ql_mesh::generators::jitter(&g, 0.2, 7).unwrap(), moved);
    assert_ne!(ql_mesh::generators::jitter(&g, 0.2, 8).unwrap(), moved);
    assert_eq!(ql_mesh::generators::jitter(&g, 0.0, 7).unwrap().positions(), g.positions());
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        assert!(matches!(ql_mesh::generators::jitter(&g, bad, 7), Err(MeshError::InvalidParameter { .. })), "{bad}");
    }
}
