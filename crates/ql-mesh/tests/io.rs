//! Readers and writers: round trips, every documented kind of bad input, and random bytes.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use proptest::prelude::*;
use ql_mesh::io::{MeshFormat, PlyEncoding, parse_mesh, read_obj, write_ac3d, write_mesh_to, write_obj, write_off, write_ply};
use ql_mesh::{Location, MeshError, PolyMesh, read_mesh, write_mesh};

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn written(mesh: &PolyMesh, format: MeshFormat, ply: PlyEncoding) -> Vec<u8> {
    let mut out = Vec::new();
    match format {
        MeshFormat::Obj => write_obj(&mut out, mesh).unwrap(),
        MeshFormat::Ply => write_ply(&mut out, mesh, ply).unwrap(),
        MeshFormat::Off => write_off(&mut out, mesh).unwrap(),
        MeshFormat::Ac3d => write_ac3d(&mut out, mesh).unwrap(),
        MeshFormat::Xyz => ql_mesh::io::write_xyz(&mut out, mesh).unwrap(),
    }
    out
}

/// A random valid polygon mesh: arbitrary finite coordinates, faces of arity 3 to 7.
fn random_mesh() -> impl Strategy<Value = PolyMesh> {
    (3usize..40, any::<bool>()).prop_flat_map(|(n, with_normals)| {
        let coords = proptest::collection::vec(
            prop_oneof![-1e6f64..1e6, Just(0.0), Just(-0.0), Just(1e-300), Just(f64::MAX), Just(f64::MIN_POSITIVE)],
            3 * n,
        );
        let faces = proptest::collection::vec(
            Just((0..n as u32).collect::<Vec<_>>()).prop_shuffle().prop_flat_map(|p| (3usize..8).prop_map(move |k| p[..k.min(p.len())].to_vec())),
            0..30,
        );
        let normals = proptest::collection::vec(-1.0f64..1.0, 3 * n);
        (coords, faces, normals).prop_map(move |(c, faces, nrm)| {
            let positions = c.chunks(3).map(|p| Point3::new(p[0], p[1], p[2])).collect();
            let mesh = PolyMesh::new(positions, faces).unwrap();
            if with_normals {
                mesh.with_normals(nrm.chunks(3).map(|v| Vector3::new(v[0], v[1], v[2])).collect()).unwrap()
            } else {
                mesh
            }
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn round_trips(mesh in random_mesh()) {
        let p = Path::new("mem");
        for (format, ply) in [
            (MeshFormat::Obj, PlyEncoding::Ascii),
            (MeshFormat::Ply, PlyEncoding::Ascii),
            (MeshFormat::Ply, PlyEncoding::BinaryLittleEndian),
            (MeshFormat::Off, PlyEncoding::Ascii),
            (MeshFormat::Ac3d, PlyEncoding::Ascii),
        ] {
            let bytes = written(&mesh, format, ply);
            let back = parse_mesh(&bytes, format, p).unwrap();
            // OFF and AC3D hold no normals; everything else comes back bit for bit.
            let expected = if matches!(format, MeshFormat::Off | MeshFormat::Ac3d) { mesh.clone().without_normals() } else { mesh.clone() };
            prop_assert_eq!(&back, &expected, "{:?} {:?}", format, ply);
            // Writing what was read gives the same bytes again.
            prop_assert_eq!(written(&back, format, ply), written(&expected, format, ply));
        }
    }

    /// Point clouds round-trip through XYZ bit for bit (normals are stored unit length).
    #[test]
    fn point_clouds_round_trip_through_xyz(mesh in random_mesh()) {
        let cloud = PolyMesh::new(mesh.positions().to_vec(), Vec::new()).unwrap();
        let cloud = match mesh.normals() {
            Some(n) if n.iter().all(|v| v.norm() > 1e-3) => cloud.with_normals(n.iter().map(|v| v.normalize()).collect()).unwrap(),
            _ => cloud,
        };
        let bytes = written(&cloud, MeshFormat::Xyz, PlyEncoding::Ascii);
        let back = parse_mesh(&bytes, MeshFormat::Xyz, Path::new("mem")).unwrap();
        prop_assert_eq!(back.positions(), cloud.positions());
        prop_assert_eq!(back.normals().is_some(), cloud.normals().is_some());
        if let (Some(a), Some(b)) = (back.normals(), cloud.normals()) {
            for (a, b) in a.iter().zip(b) {
                prop_assert!((a - b).norm() < 1e-12);
            }
        }
    }

    /// No byte string makes a reader panic: each either parses or returns a `Parse` error.
    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        for format in [MeshFormat::Obj, MeshFormat::Ply, MeshFormat::Off, MeshFormat::Ac3d, MeshFormat::Xyz] {
            if let Err(e) = parse_mesh(&bytes, format, Path::new("noise")) {
                prop_assert!(matches!(e, MeshError::Parse { .. }), "{e}");
            }
        }
    }

    /// Valid files with random damage (truncation, flipped bytes, inserted bytes) never panic.
    #[test]
    fn damaged_files_never_panic(
        mesh in random_mesh(),
        cut in any::<proptest::sample::Index>(),
        flips in proptest::collection::vec((any::<proptest::sample::Index>(), any::<u8>()), 0..6),
    ) {
        for (format, ply) in [(MeshFormat::Obj, PlyEncoding::Ascii), (MeshFormat::Ply, PlyEncoding::Ascii), (MeshFormat::Ply, PlyEncoding::BinaryLittleEndian), (MeshFormat::Off, PlyEncoding::Ascii), (MeshFormat::Ac3d, PlyEncoding::Ascii)] {
            let mut bytes = written(&mesh, format, ply);
            for (at, b) in &flips {
                let i = at.index(bytes.len());
                bytes[i] = *b;
            }
            bytes.truncate(cut.index(bytes.len() + 1));
            let _ = parse_mesh(&bytes, format, Path::new("damaged"));
        }
    }
}

/// Parses `text` as `format` and checks the error's location and message.
fn check_err(format: MeshFormat, text: &[u8], location: Location, message: &str) {
    let err = parse_mesh(text, format, Path::new("bad.file")).expect_err("input should be rejected");
    match &err {
        MeshError::Parse { path, location: got, message: m } => {
            assert_eq!(path, Path::new("bad.file"));
            assert_eq!(*got, location, "{err}");
            assert!(m.contains(message), "`{m}` does not mention `{message}`");
        }
        other => panic!("expected a parse error, got {other}"),
    }
}

#[test]
fn bad_obj() {
    use Location::{File, Line};
    let obj = MeshFormat::Obj;
    check_err(obj, b"", File, "empty");
    check_err(obj, b"# only a comment\n", File, "no vertices");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1\n", Line(3), "needs 3 coordinates");
    check_err(obj, b"v 0 0 0\nv nan 0 0\n", Line(2), "not a finite number");
    check_err(obj, b"v 0 0 0\nv inf 0 0\n", Line(2), "not a finite number");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", Line(4), "out of range");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", Line(4), "index 0 is invalid");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n", Line(4), "out of range");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", Line(4), "at least 3 corners");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2 3\n", Line(4), "appears twice");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2 3\n", Line(4), "vt index 1 is out of range");
    check_err(obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3x\n", Line(4), "not an index");
    check_err(obj, b"v 0 0 0\n\x7fELF\x02\x01\x01\n", Line(2), "unknown statement");
    check_err(obj, b"v 0 0 0\nbanana 1 2\n", Line(2), "unknown statement `banana`");
}

#[test]
fn bad_ply() {
    use Location::{Byte, File, Line};
    let ply = MeshFormat::Ply;
    check_err(ply, b"", File, "empty");
    check_err(ply, b"obj\n", Line(1), "not a PLY file");
    check_err(ply, b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", Line(5), "missing 'end_header'");
    // A two-billion face count: rejected from the header, without allocating or reading on.
    let huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2000000000\nproperty list uchar int vertex_indices\nend_header\n";
    let mut bytes = huge.to_vec();
    bytes.extend(std::iter::repeat_n(0u8, 36 + 13));
    check_err(ply, &bytes, Line(7), "declares 2000000000 `face` elements");
    let ascii = |body: &str| {
        format!("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n{body}").into_bytes()
    };
    check_err(ply, &ascii("0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n"), File, "face 0: corner 2: vertex index 5 is out of range");
    check_err(ply, &ascii("0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n"), File, "vertex index -1 is out of range");
    check_err(ply, &ascii("0 0 0\n1 0 0\n0 1 0\n2 0 1\n"), File, "at least 3 corners");
    check_err(ply, &ascii("0 0 0\n1 0 0\n0 1 0\n3 0 1 1\n"), File, "appears twice");
    check_err(ply, &ascii("0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n"), Line(11), "");
    // A NaN in a binary payload is caught after parsing and named by element.
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    for v in [0.0f32, 0.0, 0.0, 1.0, f32::NAN, 0.0, 0.0, 1.0, 0.0] {
        bin.extend(v.to_le_bytes());
    }
    bin.push(3);
    for i in [0i32, 1, 2] {
        bin.extend(i.to_le_bytes());
    }
    check_err(ply, &bin, File, "vertex 1: coordinate 1 is NaN");
    check_err(ply, &ascii("0 0 0\n1 0 0\n0 1 0\n3 0 1 x\n"), Line(13), "");
    // Truncated binary payload: the error names a byte offset.
    let mesh = PolyMesh::new(vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)], vec![vec![0, 1, 2]; 1])
        .unwrap();
    let full = written(&mesh, MeshFormat::Ply, PlyEncoding::BinaryLittleEndian);
    let cut = &full[..full.len() - 5];
    let err = parse_mesh(cut, ply, Path::new("cut.ply")).unwrap_err();
    assert!(matches!(err, MeshError::Parse { location: Byte(_) | Line(_), .. }), "{err}");
}

#[test]
fn bad_off() {
    use Location::{File, Line};
    let off = MeshFormat::Off;
    check_err(off, b"", File, "empty");
    check_err(off, b"PLY\n3 1 0\n", Line(1), "not an OFF file");
    check_err(off, b"OFF\n3\n", Line(2), "count line");
    check_err(off, b"OFF\n3 2000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", Line(2), "declares 3 vertices and 2000000000 faces");
    check_err(off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", Line(6), "out of range");
    check_err(off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", Line(6), "at least 3 corners");
    check_err(off, b"OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", Line(4), "not a finite number");
    check_err(off, b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", File, "truncated: face 1 is missing");
    check_err(off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 1\n", Line(6), "appears twice");
}

#[test]
fn obj_features_are_read() {
    let bytes = std::fs::read(fixture("features.obj")).unwrap();
    let obj = read_obj(&bytes, Path::new("features.obj")).unwrap();
    assert_eq!(obj.mesh.n_vertices(), 4);
    assert_eq!(obj.mesh.face(0), &[0, 1, 2, 3]);
    // Negative indices count back from the last vertex read.
    assert_eq!(obj.mesh.face(1), &[3, 2, 0]);
    assert_eq!(obj.n_texcoords, 4);
    assert_eq!(obj.n_skipped, 4, "mtllib, usemtl, s and l");
    let names: Vec<_> = obj.groups.iter().map(|g| (g.kind, g.name.as_str(), g.first_face)).collect();
    assert_eq!(names, vec![("o", "thing", 0), ("g", "front", 0), ("g", "back", 1)]);
    let normals = obj.mesh.normals().expect("every corner names a normal");
    assert!(normals.iter().all(|n| *n == Vector3::z()));

    let crlf = read_mesh(&fixture("crlf.obj")).unwrap();
    assert_eq!((crlf.n_vertices(), crlf.n_faces()), (3, 1));
}

#[test]
fn split_normals_are_averaged_and_reported() {
    let text = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\nvn 1 0 0\nf 1//1 2//1 3//1\nf 1//2 4//2 2//2\n";
    let obj = read_obj(text, Path::new("split.obj")).unwrap();
    assert_eq!(obj.n_averaged_normals, 2, "vertices 1 and 2 have two normals each");
    let n = obj.mesh.normals().unwrap();
    let s = 0.5f64.sqrt();
    assert!((n[0] - Vector3::new(s, 0.0, s)).norm() < 1e-15);
    assert_eq!(n[2], Vector3::z());
}

#[test]
fn atomic_write_and_extension_dispatch() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = read_mesh(&fixture("two_components.obj")).unwrap();
    for ext in ["obj", "ply", "off", "PLY"] {
        let path = dir.path().join(format!("m.{ext}"));
        write_mesh(&path, &mesh).unwrap();
        assert_eq!(read_mesh(&path).unwrap(), mesh);
    }
    // Nothing but the outputs is left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 4);
    assert!(matches!(write_mesh(&dir.path().join("m.stl"), &mesh), Err(MeshError::UnknownFormat { .. })));
    // A write into a missing folder fails cleanly and names the file.
    let missing = dir.path().join("no/such/dir/m.obj");
    let err = write_mesh(&missing, &mesh).unwrap_err();
    assert!(err.to_string().contains("m.obj"), "{err}");
    let mut sink = Vec::new();
    write_mesh_to(&mut sink, MeshFormat::Obj, &mesh).unwrap();
    assert!(sink.starts_with(b"# written by ql-mesh"));
}

#[test]
fn read_errors_name_the_file() {
    let err = read_mesh(Path::new("/definitely/not/here.obj")).unwrap_err();
    assert!(err.to_string().starts_with("/definitely/not/here.obj: "), "{err}");
}

#[test]
fn labeled_points_read_back_as_vertices() {
    let pts = vec![Point3::new(0.5, -0.25, 1.0), Point3::new(-1.0, 0.0, 0.125)];
    let mut out = Vec::new();
    ql_mesh::io::write_ply_labeled_points(&mut out, &pts, "kind", &[0, 1], PlyEncoding::Ascii).unwrap();
    let text = String::from_utf8(out.clone()).unwrap();
    assert!(text.contains("property uchar kind\n"), "{text}");
    assert!(text.ends_with("0.5 -0.25 1 0\n-1 0 0.125 1\n"), "{text}");
    let back = parse_mesh(&out, MeshFormat::Ply, Path::new("points.ply")).unwrap();
    assert_eq!(back.positions(), &pts[..]);
    let mut sink = Vec::new();
    assert!(ql_mesh::io::write_ply_labeled_points(&mut sink, &pts, "x", &[0, 1], PlyEncoding::Ascii).is_err());
    assert!(ql_mesh::io::write_ply_labeled_points(&mut sink, &pts, "kind", &[0], PlyEncoding::Ascii).is_err());
}

/// `cube.sh3f` is a deflated zip written by Python's `zipfile` (made for these tests; public
/// domain): the catalog index and one OBJ cube.
#[test]
fn reads_a_deflated_sweet_home_3d_catalog() {
    let path = fixture("cube.sh3f");
    let catalog = ql_mesh::io::Sh3fCatalog::open(&path).expect("a valid catalog");
    assert_eq!(catalog.license.as_deref(), Some("Public domain"));
    assert_eq!(catalog.pieces.len(), 1);
    let piece = &catalog.pieces[0];
    assert_eq!((piece.name.as_str(), piece.model.as_str(), piece.creator.as_deref()), ("Cube", "cube/cube.obj", Some("QuadLink-rs")));
    let cube = catalog.read_model(piece).expect("the cube inflates and parses").mesh;
    assert_eq!((cube.n_vertices(), cube.n_faces()), (8, 6));
    // The same model through `read_mesh` with a `catalog!inner` path.
    let inner = std::path::PathBuf::from(format!("{}!cube/cube.obj", path.display()));
    assert_eq!(read_mesh(&inner).expect("read through the catalog"), cube);
    let missing = std::path::PathBuf::from(format!("{}!cube/none.obj", path.display()));
    assert!(read_mesh(&missing).unwrap_err().to_string().contains("cube.sh3f!cube/none.obj"));
}

#[test]
fn lenient_obj_reading_drops_and_reports_what_cannot_be_a_face() {
    let text = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2\nf 1 2 2 3\nf 1 2 3 4\n";
    let strict = read_obj(text, Path::new("edges.obj")).unwrap_err().to_string();
    assert!(strict.contains("line 5") && strict.contains("at least 3 corners"), "{strict}");
    let obj = ql_mesh::io::read_obj_lenient(text, Path::new("edges.obj")).expect("lenient");
    assert_eq!(obj.mesh.n_faces(), 1);
    let lines: Vec<usize> = obj.dropped_faces.iter().map(|d| d.0).collect();
    assert_eq!(lines, [5, 6]);
    assert!(obj.dropped_faces[1].1.contains("appears twice"));
    assert!(read_obj(b"v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n", Path::new("ok.obj")).unwrap().dropped_faces.is_empty());
}
