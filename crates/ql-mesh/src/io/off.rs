//! OFF (Object File Format): `OFF`, then `V F E`, then V lines `x y z`, then F lines
//! `n i0 … i(n-1)` (trailing per-face colour values are allowed and ignored, as the format
//! permits). `#` starts a comment. Indices are 0-based.

use std::io::Write;
use std::path::Path;

use nalgebra::Point3;

use crate::{Location, MeshError, PolyMesh};

/// Parses an OFF file's bytes; `path` names the file in errors.
///
/// # Errors
/// [`MeshError::Parse`] with the line: a missing `OFF` keyword or count line, counts the file
/// cannot hold, a malformed or non-finite number, a short face, an out-of-range or repeated
/// index, or a truncated file.
pub fn read_off(bytes: &[u8], path: &Path) -> Result<PolyMesh, MeshError> {
    let err = |line: usize, msg: String| MeshError::parse(path, Location::Line(line), msg);
    if bytes.is_empty() {
        return Err(MeshError::parse(path, Location::File, "the file is empty"));
    }
    // Non-empty, comment-stripped lines with their 1-based numbers.
    let mut lines = bytes.split(|&b| b == b'\n').enumerate().filter_map(|(i, raw)| {
        let line = raw.strip_suffix(b"\r").unwrap_or(raw);
        let line = line.iter().position(|&b| b == b'#').map_or(line, |k| &line[..k]);
        let trimmed = line.trim_ascii();
        (!trimmed.is_empty()).then_some((i + 1, trimmed))
    });
    let n_lines_total = bytes.split(|&b| b == b'\n').count();
    let (first_no, first) = lines.next().ok_or_else(|| MeshError::parse(path, Location::File, "no content"))?;
    let mut tokens = split(first);
    let keyword = tokens.next().unwrap_or_default();
    if keyword != b"OFF" {
        return Err(err(first_no, "not an OFF file: it must start with `OFF`".into()));
    }
    // The counts may follow the keyword on the same line.
    let mut rest: Vec<&[u8]> = tokens.collect();
    let mut counts_line = first_no;
    if rest.is_empty() {
        let (no, line) = lines.next().ok_or_else(|| err(first_no, "missing the `V F E` count line".into()))?;
        counts_line = no;
        rest = split(line).collect();
    }
    if rest.len() < 2 {
        return Err(err(counts_line, "the count line needs `V F [E]`".into()));
    }
    let n_vertices = parse_count(rest[0]).ok_or_else(|| err(counts_line, "bad vertex count".into()))?;
    let n_faces = parse_count(rest[1]).ok_or_else(|| err(counts_line, "bad face count".into()))?;
    if n_vertices.saturating_add(n_faces) > n_lines_total {
        return Err(err(
            counts_line,
            format!("declares {n_vertices} vertices and {n_faces} faces, but the file has only {n_lines_total} lines"),
        ));
    }
    let truncated = |what: &str, i: usize| MeshError::parse(path, Location::File, format!("truncated: {what} {i} is missing"));
    let mut positions = Vec::with_capacity(n_vertices);
    for i in 0..n_vertices {
        let (no, line) = lines.next().ok_or_else(|| truncated("vertex", i))?;
        let mut xyz = [0.0f64; 3];
        let mut t = split(line);
        for (axis, c) in xyz.iter_mut().enumerate() {
            let tok = t.next().ok_or_else(|| err(no, format!("vertex {i} needs 3 coordinates, found {axis}")))?;
            *c = std::str::from_utf8(tok)
                .ok()
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| err(no, format!("vertex {i}: `{}` is not a number", String::from_utf8_lossy(tok))))?;
            if !c.is_finite() {
                return Err(err(no, format!("vertex {i}: coordinate {axis} is {c}, not a finite number")));
            }
        }
        positions.push(Point3::from(xyz));
    }
    let mut faces = Vec::with_capacity(n_faces);
    for f in 0..n_faces {
        let (no, line) = lines.next().ok_or_else(|| truncated("face", f))?;
        let mut t = split(line);
        let n = t.next().and_then(parse_count).ok_or_else(|| err(no, format!("face {f}: bad corner count")))?;
        if n < 3 {
            return Err(err(no, format!("face {f}: a face needs at least 3 corners, found {n}")));
        }
        let mut face = Vec::with_capacity(n);
        for corner in 0..n {
            let tok = t.next().ok_or_else(|| err(no, format!("face {f}: declares {n} corners, found {corner}")))?;
            let i = parse_count(tok).ok_or_else(|| err(no, format!("face {f}, corner {corner}: `{}` is not an index", String::from_utf8_lossy(tok))))?;
            if i >= n_vertices {
                return Err(err(no, format!("face {f}, corner {corner}: vertex index {i} is out of range ({n_vertices} vertices)")));
            }
            if face.contains(&(i as u32)) {
                return Err(err(no, format!("face {f}, corner {corner}: vertex {i} appears twice in the face")));
            }
            face.push(i as u32);
        }
        faces.push(face);
    }
    PolyMesh::new(positions, faces).map_err(|e| MeshError::parse(path, Location::File, e.to_string()))
}

fn split(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty())
}

fn parse_count(tok: &[u8]) -> Option<usize> {
    std::str::from_utf8(tok).ok()?.parse().ok()
}

/// Writes a mesh as OFF (normals are not part of plain OFF and are not written).
///
/// # Errors
/// The writer's I/O errors.
pub fn write_off(out: &mut impl Write, mesh: &PolyMesh) -> std::io::Result<()> {
    writeln!(out, "OFF")?;
    writeln!(out, "{} {} 0", mesh.n_vertices(), mesh.n_faces())?;
    for p in mesh.positions() {
        writeln!(out, "{} {} {}", p.x, p.y, p.z)?;
    }
    for face in mesh.faces() {
        write!(out, "{}", face.len())?;
        for v in face {
            write!(out, " {v}")?;
        }
        writeln!(out)?;
    }
    Ok(())
}
