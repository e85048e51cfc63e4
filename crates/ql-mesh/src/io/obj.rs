//! Wavefront OBJ: polygons kept as polygons.
//!
//! Read: `v x y z [w]` (w ignored), `vn`, `vt` (validated and counted, not kept: a
//! [`PolyMesh`] has no texture coordinates), `f` with `v`, `v/vt`, `v//vn` and `v/vt/vn`
//! corners, negative (relative) indices, `g`/`o` (recorded as [`ObjGroup`]s), comments, CRLF
//! line ends, and the other statements of the OBJ specification (skipped). An unknown
//! statement is an error: it is the first sign of a file that is not OBJ.
//!
//! Normals: when there is one `vn` per `v` and every corner names the `vn` of its own vertex
//! (or there are no faces), the `vn` list is taken as the per-vertex normals. Otherwise, when
//! every face corner names a `vn`, each vertex gets the normal of its corners;
//! where corners of one vertex name different normals (split normals at a hard edge), their
//! normalised sum, and the count is reported in [`ObjMesh::n_averaged_normals`]. When some
//! corners lack normals, the mesh has none.
//!
//! Write: `v` with the shortest decimal that reads back to the same `f64`, `vn` per vertex when
//! the mesh has normals, and `f` lines in the mesh's face order and winding.

use std::io::Write;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::{Location, MeshError, PolyMesh};

/// A `g` or `o` statement: a named range of faces.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObjGroup {
    /// `"g"` or `"o"`.
    pub kind: &'static str,
    /// The name as written (lossily decoded from UTF-8).
    pub name: String,
    /// Index of the first face after the statement.
    pub first_face: usize,
}

/// An OBJ file's mesh plus what the [`PolyMesh`] cannot hold.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjMesh {
    /// The mesh.
    pub mesh: PolyMesh,
    /// Groups and objects in file order.
    pub groups: Vec<ObjGroup>,
    /// Number of `vt` statements (read and checked, not kept).
    pub n_texcoords: usize,
    /// Number of vertices whose corners named different normals (their normals were averaged).
    pub n_averaged_normals: usize,
    /// Number of statements skipped because a polygon mesh does not hold them (`l`, `p`,
    /// free-form curves and surfaces).
    pub n_skipped: usize,
    /// Faces [`read_obj_lenient`] dropped (fewer than 3 corners, or a vertex named twice), with
    /// their line and the reason; always empty from [`read_obj`].
    pub dropped_faces: Vec<(usize, String)>,
}

/// Statements of the OBJ specification that do not describe polygon geometry.
const SKIPPED: &[&str] = &[
    "s", "usemtl", "mtllib", "l", "p", "vp", "cstype", "deg", "bmat", "step", "curv", "curv2", "surf", "parm", "trim",
    "hole", "scrv", "sp", "end", "con", "mg", "bevel", "c_interp", "d_interp", "lod", "maplib", "usemap", "shadow_obj",
    "trace_obj", "ctech", "stech", "call", "csh",
];

/// Parses an OBJ file's bytes; `path` names the file in errors.
///
/// # Errors
/// [`MeshError::Parse`] with the 1-based line: a malformed number, a coordinate that is not
/// finite, a face with fewer than 3 corners, a zero or out-of-range index, a vertex repeated in
/// a face, an unknown statement, or a file without vertices.
pub fn read_obj(bytes: &[u8], path: &Path) -> Result<ObjMesh, MeshError> {
    read_obj_with(bytes, path, false)
}

/// [`read_obj`], except that a face with fewer than 3 corners or a vertex named twice (which
/// artist files hold: 2-corner `f` lines for edges, pinched polygons) is dropped and listed in
/// [`ObjMesh::dropped_faces`] instead of failing the file. Everything else is as strict.
///
/// # Errors
/// As [`read_obj`], less those two.
pub fn read_obj_lenient(bytes: &[u8], path: &Path) -> Result<ObjMesh, MeshError> {
    read_obj_with(bytes, path, true)
}

fn read_obj_with(bytes: &[u8], path: &Path, lenient: bool) -> Result<ObjMesh, MeshError> {
    let mut dropped_faces = Vec::new();
    let err = |line: usize, msg: String| MeshError::parse(path, Location::Line(line), msg);
    if bytes.is_empty() {
        return Err(MeshError::parse(path, Location::File, "the file is empty"));
    }
    let mut positions: Vec<Point3<f64>> = Vec::new();
    let mut file_normals: Vec<Vector3<f64>> = Vec::new();
    let mut n_texcoords = 0usize;
    let mut offsets: Vec<u32> = vec![0];
    let mut indices: Vec<u32> = Vec::new();
    // Per corner: the 0-based `vn` index, or u32::MAX when the corner names none.
    let mut corner_normals: Vec<u32> = Vec::new();
    let mut all_corners_have_normals = true;
    let mut groups = Vec::new();
    let mut n_skipped = 0usize;
    let mut face_vertices: Vec<u32> = Vec::with_capacity(8);

    for (line_idx, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = line_idx + 1;
        let line = raw.strip_suffix(b"\r").unwrap_or(raw);
        let line = match line.iter().position(|&b| b == b'#') {
            Some(i) => &line[..i],
            None => line,
        };
        let mut tokens = line.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty());
        let Some(keyword) = tokens.next() else { continue };
        match keyword {
            b"v" | b"vn" => {
                let mut xyz = [0.0; 3];
                for (axis, c) in xyz.iter_mut().enumerate() {
                    let t = tokens.next().ok_or_else(|| {
                        err(line_no, format!("`{}` needs 3 coordinates, found {axis}", ascii(keyword)))
                    })?;
                    *c = parse_f64(t).ok_or_else(|| err(line_no, format!("`{}` is not a number", ascii(t))))?;
                    if !c.is_finite() {
                        return Err(err(line_no, format!("coordinate {axis} is {c}, not a finite number")));
                    }
                }
                if keyword == b"v" {
                    positions.push(Point3::from(xyz));
                } else {
                    file_normals.push(Vector3::from(xyz));
                }
            }
            b"vt" => {
                let t = tokens.next().ok_or_else(|| err(line_no, "`vt` needs at least 1 coordinate".into()))?;
                for t in std::iter::once(t).chain(tokens) {
                    parse_f64(t).ok_or_else(|| err(line_no, format!("`{}` is not a number", ascii(t))))?;
                }
                n_texcoords += 1;
            }
            b"f" | b"fo" => {
                face_vertices.clear();
                let (corners_before, normals_flag_before) = (corner_normals.len(), all_corners_have_normals);
                let mut problem: Option<String> = None;
                for (corner, t) in tokens.enumerate() {
                    let mut parts = t.split(|&b| b == b'/');
                    let v = resolve_index(parts.next().unwrap_or_default(), positions.len(), "v")
                        .map_err(|m| err(line_no, format!("corner {corner}: {m}")))?;
                    let vt = parts.next().filter(|p| !p.is_empty());
                    if let Some(vt) = vt {
                        resolve_index(vt, n_texcoords, "vt").map_err(|m| err(line_no, format!("corner {corner}: {m}")))?;
                    }
                    match parts.next().filter(|p| !p.is_empty()) {
                        Some(vn) => {
                            let n = resolve_index(vn, file_normals.len(), "vn")
                                .map_err(|m| err(line_no, format!("corner {corner}: {m}")))?;
                            corner_normals.push(n);
                        }
                        None => {
                            all_corners_have_normals = false;
                            corner_normals.push(u32::MAX);
                        }
                    }
                    if parts.next().is_some() {
                        return Err(err(line_no, format!("corner {corner}: `{}` has more than 3 parts", ascii(t))));
                    }
                    if face_vertices.contains(&v) && problem.is_none() {
                        let m = format!("corner {corner}: vertex {} appears twice in the face", v + 1);
                        if !lenient {
                            return Err(err(line_no, m));
                        }
                        problem = Some(m);
                    }
                    face_vertices.push(v);
                }
                if face_vertices.len() < 3 && problem.is_none() {
                    let m = format!("a face needs at least 3 corners, found {}", face_vertices.len());
                    if !lenient {
                        return Err(err(line_no, m));
                    }
                    problem = Some(m);
                }
                if let Some(m) = problem {
                    corner_normals.truncate(corners_before);
                    all_corners_have_normals = normals_flag_before;
                    dropped_faces.push((line_no, m));
                    continue;
                }
                indices.extend_from_slice(&face_vertices);
                let end = u32::try_from(indices.len())
                    .map_err(|_| err(line_no, "too many face corners for 32-bit indices".into()))?;
                offsets.push(end);
            }
            b"g" | b"o" => {
                let name: Vec<&[u8]> = tokens.collect();
                groups.push(ObjGroup {
                    kind: if keyword == b"g" { "g" } else { "o" },
                    name: String::from_utf8_lossy(&name.join(&b' ')).into_owned(),
                    first_face: offsets.len() - 1,
                });
            }
            other if SKIPPED.iter().any(|s| s.as_bytes() == other) => n_skipped += 1,
            other => return Err(err(line_no, format!("unknown statement `{}`", ascii(other)))),
        }
    }
    if positions.is_empty() {
        return Err(MeshError::parse(path, Location::File, "no vertices (`v` statements) found"));
    }
    // Per-vertex normals laid out as `vn` i for `v` i (what this writer, MeshLab and point-cloud
    // files write) are taken verbatim, unused vertices included.
    let per_vertex_layout = file_normals.len() == positions.len()
        && corner_normals.iter().zip(&indices).all(|(&n, &v)| n == v);
    let (normals, n_averaged_normals) = if per_vertex_layout {
        (Some(file_normals), 0)
    } else if all_corners_have_normals && !indices.is_empty() {
        let (n, averaged) = vertex_normals(positions.len(), &indices, &corner_normals, &file_normals);
        (Some(n), averaged)
    } else {
        (None, 0)
    };
    let mesh = PolyMesh::from_flat(positions, offsets, indices, normals).map_err(|e| MeshError::Parse {
        path: path.to_path_buf(),
        location: Location::File,
        message: e.to_string(),
    })?;
    Ok(ObjMesh { mesh, groups, n_texcoords, n_averaged_normals, n_skipped, dropped_faces })
}

/// One normal per vertex from the corners' normals (see the module docs).
fn vertex_normals(n_vertices: usize, indices: &[u32], corner_normals: &[u32], file: &[Vector3<f64>]) -> (Vec<Vector3<f64>>, usize) {
    let mut first = vec![u32::MAX; n_vertices];
    let mut conflict = vec![false; n_vertices];
    for (&v, &n) in indices.iter().zip(corner_normals) {
        let slot = &mut first[v as usize];
        if *slot == u32::MAX {
            *slot = n;
        } else if *slot != n && file[*slot as usize] != file[n as usize] {
            conflict[v as usize] = true;
        }
    }
    let mut out: Vec<Vector3<f64>> =
        first.iter().map(|&n| if n == u32::MAX { Vector3::zeros() } else { file[n as usize] }).collect();
    let n_conflicts = conflict.iter().filter(|&&c| c).count();
    if n_conflicts > 0 {
        let mut sums = vec![Vector3::zeros(); n_vertices];
        for (&v, &n) in indices.iter().zip(corner_normals) {
            if conflict[v as usize] {
                let nn = file[n as usize];
                sums[v as usize] += nn.try_normalize(0.0).unwrap_or(nn);
            }
        }
        for v in (0..n_vertices).filter(|&v| conflict[v]) {
            out[v] = sums[v].try_normalize(0.0).unwrap_or_else(Vector3::zeros);
        }
    }
    (out, n_conflicts)
}

/// Resolves a 1-based or negative (relative) OBJ index against `count` elements read so far.
fn resolve_index(token: &[u8], count: usize, what: &str) -> Result<u32, String> {
    let s = std::str::from_utf8(token).map_err(|_| format!("`{}` is not an index", ascii(token)))?;
    let i: i64 = s.parse().map_err(|_| format!("`{s}` is not an index"))?;
    let resolved = match i {
        0 => return Err(format!("{what} index 0 is invalid (OBJ indices start at 1)")),
        i if i > 0 => i - 1,
        i => count as i64 + i,
    };
    if resolved < 0 || resolved >= count as i64 {
        return Err(format!("{what} index {i} is out of range ({count} {what} so far)"));
    }
    Ok(resolved as u32)
}

fn parse_f64(token: &[u8]) -> Option<f64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

fn ascii(bytes: &[u8]) -> String {
    let shown: String = String::from_utf8_lossy(&bytes[..bytes.len().min(40)]).escape_debug().collect();
    if bytes.len() > 40 { format!("{shown}…") } else { shown }
}

/// Writes a mesh as OBJ.
///
/// # Errors
/// Only the writer's I/O errors.
pub fn write_obj(out: &mut impl Write, mesh: &PolyMesh) -> std::io::Result<()> {
    writeln!(out, "# written by ql-mesh {}: {} vertices, {} faces", env!("CARGO_PKG_VERSION"), mesh.n_vertices(), mesh.n_faces())?;
    for p in mesh.positions() {
        writeln!(out, "v {} {} {}", p.x, p.y, p.z)?;
    }
    let normals = mesh.normals();
    if let Some(normals) = normals {
        for n in normals {
            writeln!(out, "vn {} {} {}", n.x, n.y, n.z)?;
        }
    }
    let mut line = String::new();
    for face in mesh.faces() {
        use std::fmt::Write as _;
        line.clear();
        line.push('f');
        for &v in face {
            if normals.is_some() {
                let _ = write!(line, " {0}//{0}", v + 1);
            } else {
                let _ = write!(line, " {}", v + 1);
            }
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
    }
    Ok(())
}
