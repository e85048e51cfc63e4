//! AC3D (`.ac`, the format of FlightGear, CRRCsim and many game assets): polygons kept as
//! authored, the object hierarchy flattened into one mesh.
//!
//! Read: the `AC3Dx` header, `MATERIAL` lines (skipped), and `OBJECT` blocks with `name`,
//! `data` (its string, which may span lines, is skipped), `texture`, `texrep`, `texoff`, `rot`,
//! `loc`, `url`, `crease`, `subdiv`, `hidden`, `locked`, `folded`, `numvert`, `numsurf` and
//! `kids`. Any other token is an error naming its line.
//!
//! - **Transforms:** an object's vertices are in its parent's frame after `v ↦ R·v + t`, with
//!   `R` the `rot` matrix read row by row and `t` the `loc`, as OpenSceneGraph's AC3D reader
//!   (which FlightGear uses) applies them; nested objects compose down the hierarchy.
//! - **Surfaces:** `SURF` flags with type 0 are polygons and become faces, in their `refs`
//!   order. Types 1 and 2 (closed and open lines) are skipped and counted in
//!   [`Ac3dReport::line_surfaces`]. A polygon with fewer than 3 refs, or one that names a vertex
//!   twice, cannot be a face: [`read_ac3d`] drops it and lists it in [`Ac3dReport::dropped`]
//!   with its line; [`parse_mesh`](super::parse_mesh) refuses such a file instead (it has no
//!   report to put them in).
//! - Vertices of different objects stay distinct (welding is a cleaning step, not the
//!   reader's).

use std::path::Path;

use nalgebra::{Matrix3, Point3, Vector3};

use crate::{Location, MeshError, PolyMesh};

/// What [`read_ac3d`] read besides the mesh, and what it left out.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Ac3dReport {
    /// `OBJECT` blocks, the `world` included.
    pub objects: usize,
    /// Line surfaces (SURF types 1 and 2), which are not faces.
    pub line_surfaces: usize,
    /// Polygon surfaces that cannot be faces, with their `SURF` line and the reason.
    pub dropped: Vec<(usize, String)>,
    /// A hierarchy the file does not finish: the `kids` line of the innermost `OBJECT` whose
    /// kids the file ends before, and what is missing. Everything before is read.
    pub truncated: Option<(usize, String)>,
}

/// An AC3D file's mesh and its [`Ac3dReport`].
#[derive(Clone, Debug, PartialEq)]
pub struct Ac3dMesh {
    /// Every polygon surface of every object, in world coordinates.
    pub mesh: PolyMesh,
    /// What was skipped or dropped.
    pub report: Ac3dReport,
}

/// Parses an AC3D file's bytes; `path` names the file in errors.
///
/// # Errors
/// [`MeshError::Parse`] with the line: a missing header, an unknown token, a malformed or
/// non-finite number, a count the file cannot hold, a ref outside its object's vertices, an
/// unknown surface type, or a truncated file.
pub fn read_ac3d(bytes: &[u8], path: &Path) -> Result<Ac3dMesh, MeshError> {
    let mut reader = Reader { lines: Lines::new(bytes), path, positions: Vec::new(), faces: Vec::new(), report: Ac3dReport::default() };
    let (no, header) = reader.lines.next().ok_or_else(|| MeshError::parse(path, Location::File, "the file is empty"))?;
    if !header.starts_with(b"AC3D") {
        return Err(reader.err(no, "not an AC3D file: it must start with `AC3D`".into()));
    }
    let mut roots = 0usize;
    while let Some((no, line)) = reader.lines.next() {
        let tokens = tokenize(line).map_err(|m| reader.err(no, m))?;
        match tokens.first().map(String::as_str) {
            Some("MATERIAL") => {}
            Some("OBJECT") => {
                reader.object(no, &Transform::identity(), 0)?;
                roots += 1;
            }
            Some(other) => return Err(reader.err(no, format!("unexpected `{other}` outside an OBJECT"))),
            None => {}
        }
    }
    if roots == 0 {
        return Err(MeshError::parse(path, Location::File, "no OBJECT in the file"));
    }
    let Reader { positions, faces, report, .. } = reader;
    let mesh = PolyMesh::new(positions, faces).map_err(|e| MeshError::parse(path, Location::File, e.to_string()))?;
    Ok(Ac3dMesh { mesh, report })
}

/// Nesting deeper than this is treated as a malformed file (real hierarchies are a few levels).
const MAX_DEPTH: usize = 256;

#[derive(Clone, Debug)]
struct Transform {
    rot: Matrix3<f64>,
    loc: Vector3<f64>,
}

impl Transform {
    fn identity() -> Self {
        Self { rot: Matrix3::identity(), loc: Vector3::zeros() }
    }

    /// `self ∘ local`: first the child's own transform, then the parent's.
    fn then(&self, local: &Transform) -> Transform {
        Transform { rot: self.rot * local.rot, loc: self.rot * local.loc + self.loc }
    }

    fn is_identity(&self) -> bool {
        self.rot == Matrix3::identity() && self.loc == Vector3::zeros()
    }

    fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rot * p.coords + self.loc)
    }
}

struct Reader<'a> {
    lines: Lines<'a>,
    path: &'a Path,
    positions: Vec<Point3<f64>>,
    faces: Vec<Vec<u32>>,
    report: Ac3dReport,
}

impl Reader<'_> {
    fn err(&self, line: usize, message: String) -> MeshError {
        MeshError::parse(self.path, Location::Line(line), message)
    }

    fn next_line(&mut self, what: &str, after: usize) -> Result<(usize, Vec<String>), MeshError> {
        let (no, line) = self.lines.next().ok_or_else(|| MeshError::parse(self.path, Location::File, format!("truncated after line {after}: {what} is missing")))?;
        let tokens = tokenize(line).map_err(|m| self.err(no, m))?;
        Ok((no, tokens))
    }

    /// Reads one `OBJECT` block (its header line is `start`) and its kids.
    fn object(&mut self, start: usize, parent: &Transform, depth: usize) -> Result<(), MeshError> {
        if depth > MAX_DEPTH {
            return Err(self.err(start, format!("objects nested more than {MAX_DEPTH} deep")));
        }
        self.report.objects += 1;
        let mut local = Transform::identity();
        let mut vertices: Vec<Point3<f64>> = Vec::new();
        let mut surfaces: Vec<(usize, Vec<u32>)> = Vec::new();
        loop {
            let (no, tokens) = self.next_line("the `kids` line of the OBJECT", start)?;
            let Some(key) = tokens.first() else { continue };
            match key.as_str() {
                "name" | "texture" | "texrep" | "texoff" | "url" | "crease" | "subdiv" | "hidden" | "locked" | "folded" => {}
                "data" => {
                    let n = count(&tokens, 1).ok_or_else(|| self.err(no, "`data` needs a character count".into()))?;
                    self.lines.skip_chars(n).ok_or_else(|| self.err(no, format!("`data {n}`: the file ends inside the data")))?;
                }
                "rot" => {
                    let m = self.numbers::<9>(&tokens[1..], no)?;
                    local.rot = Matrix3::from_row_slice(&m);
                }
                "loc" => local.loc = Vector3::from(self.numbers::<3>(&tokens[1..], no)?),
                "numvert" => {
                    let n = count(&tokens, 1).ok_or_else(|| self.err(no, "`numvert` needs a count".into()))?;
                    self.check_fits(n, no, "vertices")?;
                    vertices = Vec::with_capacity(n);
                    for i in 0..n {
                        let (vno, v) = self.next_line(&format!("vertex {i} of {n}"), no)?;
                        let xyz = self.numbers::<3>(&v, vno)?;
                        vertices.push(Point3::from(xyz));
                    }
                }
                "numsurf" => {
                    let n = count(&tokens, 1).ok_or_else(|| self.err(no, "`numsurf` needs a count".into()))?;
                    self.check_fits(n, no, "surfaces")?;
                    for _ in 0..n {
                        if let Some(s) = self.surface(no, vertices.len())? {
                            surfaces.push(s);
                        }
                    }
                }
                "kids" => {
                    let n = count(&tokens, 1).ok_or_else(|| self.err(no, "`kids` needs a count".into()))?;
                    self.check_fits(n, no, "kids")?;
                    let transform = parent.then(&local);
                    let base = self.positions.len() as u32;
                    // The identity leaves coordinates as written (so `-0.0` stays `-0.0`).
                    if transform.is_identity() {
                        self.positions.extend_from_slice(&vertices);
                    } else {
                        self.positions.extend(vertices.iter().map(|p| transform.apply(p)));
                    }
                    for (line, face) in surfaces {
                        let distinct = face.iter().enumerate().all(|(i, v)| !face[..i].contains(v));
                        if face.len() < 3 {
                            self.report.dropped.push((line, format!("a polygon of {} refs", face.len())));
                        } else if !distinct {
                            self.report.dropped.push((line, "a polygon that names a vertex twice".into()));
                        } else {
                            self.faces.push(face.iter().map(|&v| base + v).collect());
                        }
                    }
                    for k in 0..n {
                        if self.lines.at_end() {
                            // Exporters (and hand edits) leave `kids` counts the file does not
                            // hold; the objects that are there are kept, and the report says so.
                            if self.report.truncated.is_none() {
                                self.report.truncated = Some((no, format!("this OBJECT declares {n} kids and the file ends after {k}")));
                            }
                            return Ok(());
                        }
                        let (kno, kid) = self.next_line("a kid OBJECT", no)?;
                        if kid.first().map(String::as_str) != Some("OBJECT") {
                            return Err(self.err(kno, format!("expected a kid `OBJECT`, found `{}`", kid.first().map_or("", String::as_str))));
                        }
                        self.object(kno, &transform, depth + 1)?;
                    }
                    return Ok(());
                }
                other => return Err(self.err(no, format!("unknown OBJECT token `{other}`"))),
            }
        }
    }

    /// Reads one `SURF` block; `None` for a line surface.
    fn surface(&mut self, numsurf_line: usize, n_vertices: usize) -> Result<Option<(usize, Vec<u32>)>, MeshError> {
        let (no, tokens) = self.next_line("a SURF", numsurf_line)?;
        if tokens.first().map(String::as_str) != Some("SURF") {
            return Err(self.err(no, format!("expected `SURF`, found `{}`", tokens.first().map_or("", String::as_str))));
        }
        let flags = tokens.get(1).and_then(|t| parse_flags(t)).ok_or_else(|| self.err(no, "`SURF` needs its flags (such as 0x10)".into()))?;
        let kind = flags & 0xF;
        if kind > 2 {
            return Err(self.err(no, format!("unknown surface type {kind} (flags {flags:#x})")));
        }
        let refs = loop {
            let (rno, t) = self.next_line("the `refs` of a SURF", no)?;
            match t.first().map(String::as_str) {
                Some("mat") => {}
                Some("refs") => break (rno, count(&t, 1).ok_or_else(|| self.err(rno, "`refs` needs a count".into()))?),
                Some(other) => return Err(self.err(rno, format!("unexpected `{other}` in a SURF"))),
                None => {}
            }
        };
        let (refs_line, n) = refs;
        self.check_fits(n, refs_line, "refs")?;
        let mut face = Vec::with_capacity(n);
        for k in 0..n {
            let (rno, t) = self.next_line(&format!("ref {k} of {n}"), refs_line)?;
            let i = t.first().and_then(|s| s.parse::<usize>().ok()).ok_or_else(|| self.err(rno, "a ref line must start with a vertex index".into()))?;
            if i >= n_vertices {
                return Err(self.err(rno, format!("ref {k}: vertex index {i} is out of range ({n_vertices} vertices in this OBJECT)")));
            }
            face.push(i as u32);
        }
        if kind != 0 {
            self.report.line_surfaces += 1;
            return Ok(None);
        }
        Ok(Some((no, face)))
    }

    /// The first `N` tokens as finite numbers.
    fn numbers<const N: usize>(&self, tokens: &[String], line: usize) -> Result<[f64; N], MeshError> {
        let mut out = [0.0; N];
        for (k, o) in out.iter_mut().enumerate() {
            let t = tokens.get(k).ok_or_else(|| self.err(line, format!("needs {N} numbers, found {k}")))?;
            *o = t.parse::<f64>().map_err(|_| self.err(line, format!("`{t}` is not a number")))?;
            if !o.is_finite() {
                return Err(self.err(line, format!("`{t}` is not a finite number")));
            }
        }
        Ok(out)
    }

    /// Rejects a count larger than the lines left (so a corrupt count cannot allocate).
    fn check_fits(&self, n: usize, line: usize, what: &str) -> Result<(), MeshError> {
        if n > self.lines.remaining() {
            return Err(self.err(line, format!("declares {n} {what}, but only {} lines follow", self.lines.remaining())));
        }
        Ok(())
    }
}

fn count(tokens: &[String], k: usize) -> Option<usize> {
    tokens.get(k)?.parse().ok()
}

/// `0x30`-style or decimal surface flags.
fn parse_flags(t: &str) -> Option<u32> {
    match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        Some(hex) => u32::from_str_radix(hex, 16).ok(),
        None => t.parse().ok(),
    }
}

/// Whitespace-separated tokens; a `"…"` string is one token (without its quotes).
fn tokenize(line: &[u8]) -> Result<Vec<String>, String> {
    let text = String::from_utf8_lossy(line);
    let mut tokens = Vec::new();
    let mut chars = text.trim().chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_whitespace() {
            chars.next();
        } else if c == '"' {
            chars.next();
            let mut s = String::new();
            loop {
                match chars.next() {
                    Some('"') => break,
                    Some(ch) => s.push(ch),
                    None => return Err("a string without its closing quote".into()),
                }
            }
            tokens.push(s);
        } else {
            let mut s = String::new();
            while let Some(&ch) = chars.peek() {
                if ch.is_whitespace() {
                    break;
                }
                s.push(ch);
                chars.next();
            }
            tokens.push(s);
        }
    }
    Ok(tokens)
}

/// The file's lines with their 1-based numbers (CR stripped), and a way to skip `data` bytes.
struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
    total: usize,
}

impl<'a> Lines<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0, line: 0, total: bytes.iter().filter(|&&b| b == b'\n').count() + 1 }
    }

    fn next(&mut self) -> Option<(usize, &'a [u8])> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        self.pos += (end + 1).min(rest.len());
        self.line += 1;
        let line = &rest[..end];
        Some((self.line, line.strip_suffix(b"\r").unwrap_or(line)))
    }

    /// Skips `n` bytes of `data` and the rest of the line they end on.
    fn skip_chars(&mut self, n: usize) -> Option<()> {
        let end = self.pos.checked_add(n)?;
        if end > self.bytes.len() {
            return None;
        }
        self.line += self.bytes[self.pos..end].iter().filter(|&&b| b == b'\n').count();
        self.pos = end;
        // The data ends its line; an empty remainder is that line's end.
        let _ = self.next();
        Some(())
    }

    /// Whether only blank lines are left.
    fn at_end(&self) -> bool {
        self.bytes[self.pos.min(self.bytes.len())..].iter().all(u8::is_ascii_whitespace)
    }

    /// An upper bound on the lines left.
    fn remaining(&self) -> usize {
        self.total.saturating_sub(self.line)
    }
}

/// Writes `mesh` as AC3D: one material, a `world` holding one `poly` object with every vertex
/// and one polygon surface per face, in order and winding.
///
/// # Errors
/// The writer's I/O errors.
pub fn write_ac3d(out: &mut impl std::io::Write, mesh: &PolyMesh) -> std::io::Result<()> {
    writeln!(out, "AC3Db")?;
    writeln!(out, "MATERIAL \"default\" rgb 0.8 0.8 0.8  amb 0.2 0.2 0.2  emis 0 0 0  spec 0.2 0.2 0.2  shi 10  trans 0")?;
    writeln!(out, "OBJECT world\nkids 1\nOBJECT poly\nname \"mesh\"")?;
    writeln!(out, "numvert {}", mesh.n_vertices())?;
    for p in mesh.positions() {
        writeln!(out, "{:?} {:?} {:?}", p.x, p.y, p.z)?;
    }
    writeln!(out, "numsurf {}", mesh.n_faces())?;
    for face in mesh.faces() {
        writeln!(out, "SURF 0x10\nmat 0\nrefs {}", face.len())?;
        for v in face {
            writeln!(out, "{v} 0 0")?;
        }
    }
    writeln!(out, "kids 0")
}

#[cfg(test)]
mod tests {
    use super::*;

    const QUAD: &str = "AC3Db
MATERIAL \"m\" rgb 1 1 1  amb 0.2 0.2 0.2  emis 0 0 0  spec 0.5 0.5 0.5  shi 10  trans 0
OBJECT world
kids 1
OBJECT poly
name \"a quad\"
data 8
Mesh
.01
loc 10 0 0
numvert 5
0 0 0
1 0 0
1 1 0
0 1 0
0 0 1
numsurf 3
SURF 0x30
mat 0
refs 4
0 0 0
1 1 0
2 1 1
3 0 1
SURF 0x2
mat 0
refs 2
0 0 0
4 0 0
SURF 0x10
mat 0
refs 3
0 0 0
1 0 0
1 0 0
kids 0
";

    #[test]
    fn reads_polygons_applies_loc_skips_lines_and_reports_drops() {
        let m = read_ac3d(QUAD.as_bytes(), Path::new("q.ac")).expect("valid");
        assert_eq!(m.mesh.n_faces(), 1);
        assert_eq!(m.mesh.face(0), &[0, 1, 2, 3]);
        assert_eq!(m.mesh.position(1), Point3::new(11.0, 0.0, 0.0));
        assert_eq!(m.report.objects, 2);
        assert_eq!(m.report.line_surfaces, 1);
        assert_eq!(m.report.dropped.len(), 1);
        assert_eq!(m.report.dropped[0].0, 30, "the SURF line of the degenerate triangle");
    }

    #[test]
    fn nested_objects_compose_rotation_and_translation() {
        // Parent rotates 90° about z (x → y) and moves by (0, 0, 5); the child moves by (1, 0, 0).
        let text = "AC3Db\nOBJECT world\nkids 1\nOBJECT group\nrot 0 -1 0 1 0 0 0 0 1\nloc 0 0 5\nkids 1\nOBJECT poly\nloc 1 0 0\nnumvert 3\n0 0 0\n1 0 0\n0 1 0\nnumsurf 1\nSURF 0x0\nrefs 3\n0 0 0\n1 0 0\n2 0 0\nkids 0\n";
        let m = read_ac3d(text.as_bytes(), Path::new("n.ac")).expect("valid");
        let p: Vec<[f64; 3]> = m.mesh.positions().iter().map(|p| [p.x, p.y, p.z]).collect();
        let expect = [[0.0, 1.0, 5.0], [0.0, 2.0, 5.0], [-1.0, 1.0, 5.0]];
        for (a, b) in p.iter().zip(&expect) {
            assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12), "{p:?}");
        }
    }

    #[test]
    fn writing_and_reading_back_gives_the_same_mesh() {
        let m = read_ac3d(QUAD.as_bytes(), Path::new("q.ac")).expect("valid").mesh;
        let mut buf = Vec::new();
        write_ac3d(&mut buf, &m).expect("in memory");
        let back = read_ac3d(&buf, Path::new("back.ac")).expect("our own output");
        assert_eq!(back.mesh, m);
        assert_eq!(back.report, Ac3dReport { objects: 2, ..Default::default() });
    }

    #[test]
    fn a_hierarchy_the_file_does_not_finish_keeps_its_objects_and_says_so() {
        // `world` declares 3 kids; the file holds one, which is read.
        let text = "AC3Db\nOBJECT world\nkids 3\nOBJECT poly\nnumvert 3\n0 0 0\n1 0 0\n0 1 0\nnumsurf 1\nSURF 0x0\nrefs 3\n0 0 0\n1 0 0\n2 0 0\nkids 0\n\n";
        let m = read_ac3d(text.as_bytes(), Path::new("t.ac")).expect("read up to the end");
        assert_eq!(m.mesh.n_faces(), 1);
        let (line, what) = m.report.truncated.clone().expect("reported");
        assert_eq!(line, 3);
        assert!(what.contains("3 kids") && what.contains("after 1"), "{what}");
        // The strict path refuses it, naming the line.
        let e = crate::io::parse_mesh(text.as_bytes(), crate::io::MeshFormat::Ac3d, Path::new("t.ac")).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("3 kids"), "{e}");
        // A kid that is there but is not an OBJECT is still an error.
        let bad = "AC3Db\nOBJECT world\nkids 2\nnumvert 3\n";
        assert!(read_ac3d(bad.as_bytes(), Path::new("t.ac")).is_err());
    }

    #[test]
    fn errors_name_the_line() {
        let cases: [(&str, &str); 6] = [
            ("OBJ\n", "line 1"),
            ("AC3Db\nOBJECT world\nnumvert 2\n0 0 0\n", "truncated"),
            ("AC3Db\nOBJECT poly\nnumvert 1\n0 0 x\nkids 0\n", "line 4"),
            ("AC3Db\nOBJECT poly\nnumvert 1\n0 0 0\nnumsurf 1\nSURF 0x0\nrefs 3\n0 0 0\n7 0 0\n0 0 0\nkids 0\n", "line 9"),
            ("AC3Db\nOBJECT poly\nwobble 3\nkids 0\n", "line 3"),
            ("AC3Db\nOBJECT poly\nnumvert 999999999\nkids 0\n", "line 3"),
        ];
        for (text, want) in cases {
            let e = read_ac3d(text.as_bytes(), Path::new("bad.ac")).expect_err(text).to_string();
            assert!(e.contains("bad.ac") && e.contains(want), "{text:?}: {e}");
        }
    }
}
