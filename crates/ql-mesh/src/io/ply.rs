//! PLY, ASCII and binary (both byte orders), through `ply-rs-bw`.
//!
//! Read: element `vertex` with `x y z` (any numeric type) and optional `nx ny nz`; element
//! `face` with a list property `vertex_indices` (or `vertex_index`) of any integer type. Other
//! elements and properties are parsed and skipped. Before any payload is read, the header's
//! element counts are checked against the bytes the file holds, so a corrupt count (say, two
//! billion faces) is an error at once rather than a huge allocation.
//!
//! Write: [`PlyEncoding::BinaryLittleEndian`] or [`PlyEncoding::Ascii`], coordinates as
//! `double` so a round trip is exact, faces as `list uchar int` (arity up to 255) or
//! `list int int` beyond.

use std::io::{Cursor, Write};
use std::path::Path;

use nalgebra::{Point3, Vector3};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, Property, PropertyAccess, PropertyAccessResult, PropertyDef, PropertyType,
    ScalarType,
};
use ply_rs_bw::writer::Writer;

use crate::{Location, MeshError, PolyMesh};

/// The payload encoding of a written PLY file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Human-readable text.
    Ascii,
    /// Little-endian binary (compact and fast; the default).
    #[default]
    BinaryLittleEndian,
}

#[derive(Clone, Debug, Default)]
struct PlyVertex {
    p: [f64; 3],
    n: [f64; 3],
}

#[derive(Clone, Debug, Default)]
struct PlyFace {
    indices: Vec<i64>,
    /// A non-integer index type was found.
    bad_type: bool,
}

/// Any element we do not use: every property is accepted and dropped.
#[derive(Clone, Debug, Default)]
struct Skip;

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => f64::from(v),
        Property::UChar(v) => f64::from(v),
        Property::Short(v) => f64::from(v),
        Property::UShort(v) => f64::from(v),
        Property::Int(v) => f64::from(v),
        Property::UInt(v) => f64::from(v),
        Property::Float(v) => f64::from(v),
        Property::Double(v) => v,
        _ => return None,
    })
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let slot = match name {
            "x" => &mut self.p[0],
            "y" => &mut self.p[1],
            "z" => &mut self.p[2],
            "nx" => &mut self.n[0],
            "ny" => &mut self.n[1],
            "nz" => &mut self.n[2],
            _ => return PropertyAccessResult::Ignored,
        };
        match scalar(&property) {
            Some(v) => {
                *slot = v;
                PropertyAccessResult::Set
            }
            None => PropertyAccessResult::UnsupportedType,
        }
    }

    fn get_double(&self, name: &str) -> Option<f64> {
        match name {
            "x" => Some(self.p[0]),
            "y" => Some(self.p[1]),
            "z" => Some(self.p[2]),
            "nx" => Some(self.n[0]),
            "ny" => Some(self.n[1]),
            "nz" => Some(self.n[2]),
            _ => None,
        }
    }
}

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        self.indices = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => {
                self.bad_type = true;
                return PropertyAccessResult::Set;
            }
        };
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }

    fn set_property(&mut self, _name: &str, _property: Property) -> PropertyAccessResult {
        PropertyAccessResult::Ignored
    }
}

fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// The fewest bytes (binary) or lines (ASCII) one element can take.
fn min_element_size(def: &ElementDef) -> u64 {
    def.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => scalar_size(t),
            PropertyType::List(count, _) => scalar_size(count),
        })
        .sum()
}

/// The 1-based header line declaring `element NAME`.
fn element_line(bytes: &[u8], name: &str) -> usize {
    let wanted = format!("element {name} ");
    bytes
        .split(|&b| b == b'\n')
        .take_while(|l| !l.starts_with(b"end_header"))
        .position(|l| l.starts_with(wanted.as_bytes()))
        .map_or(1, |i| i + 1)
}

/// Parses a PLY file's bytes; `path` names the file in errors.
///
/// # Errors
/// [`MeshError::Parse`] naming the line (header and ASCII payload) or the byte offset (binary
/// payload): a malformed header, element counts the file cannot hold, a truncated payload,
/// missing `x y z` or face indices, a negative, out-of-range or repeated index, a face of fewer
/// than 3 corners, a coordinate that is not finite.
pub fn read_ply(bytes: &[u8], path: &Path) -> Result<PolyMesh, MeshError> {
    if bytes.is_empty() {
        return Err(MeshError::parse(path, Location::File, "the file is empty"));
    }
    if !bytes.starts_with(b"ply") {
        return Err(MeshError::parse(path, Location::Line(1), "not a PLY file: it must start with `ply`"));
    }
    let mut reader = Reader::new(Cursor::new(bytes));
    let header = Parser::<Skip>::new().read_header(&mut reader).map_err(|e| {
        MeshError::parse(path, e.line().map_or(Location::File, Location::Line), format!("bad header: {e}"))
    })?;
    let header_end = reader.get_ref().position();
    let binary = header.encoding != Encoding::Ascii;
    let remaining = bytes.len() as u64 - header_end;
    let remaining_lines = if binary { 0 } else { bytes[header_end as usize..].split(|&b| b == b'\n').count() as u64 };
    let mut needed: u64 = 0;
    for def in header.elements.values() {
        let (unit, available) = if binary { (min_element_size(def), remaining) } else { (1, remaining_lines) };
        needed = needed.saturating_add((def.count as u64).saturating_mul(unit));
        if needed > available {
            return Err(MeshError::parse(
                path,
                Location::Line(element_line(bytes, &def.name)),
                format!(
                    "the header declares {} `{}` elements, more than the {} {} after the header can hold",
                    def.count,
                    def.name,
                    available,
                    if binary { "bytes" } else { "lines" }
                ),
            ));
        }
    }
    let Some(vertex_def) = header.elements.get("vertex") else {
        return Err(MeshError::parse(path, Location::File, "no `vertex` element in the header"));
    };
    for axis in ["x", "y", "z"] {
        if !vertex_def.properties.contains_key(axis) {
            return Err(MeshError::parse(
                path,
                Location::Line(element_line(bytes, "vertex")),
                format!("the `vertex` element has no `{axis}` property"),
            ));
        }
    }
    let has_normals = ["nx", "ny", "nz"].iter().all(|n| vertex_def.properties.contains_key(*n));
    if let Some(face_def) = header.elements.get("face") {
        let list = face_def.properties.get("vertex_indices").or_else(|| face_def.properties.get("vertex_index"));
        match list.map(|p| &p.data_type) {
            Some(PropertyType::List(_, ScalarType::Float | ScalarType::Double)) | Some(PropertyType::Scalar(_)) => {
                return Err(MeshError::parse(
                    path,
                    Location::Line(element_line(bytes, "face")),
                    "face indices must be a list of integers",
                ));
            }
            Some(PropertyType::List(..)) => {}
            None => {
                return Err(MeshError::parse(
                    path,
                    Location::Line(element_line(bytes, "face")),
                    "the `face` element has no `vertex_indices` list",
                ));
            }
        }
    }

    let payload_err = |reader: &Reader<Cursor<&[u8]>>, name: &str, e: ply_rs_bw::parser::ParseError| {
        let location = match (binary, e.line()) {
            (false, Some(line)) => Location::Line(line),
            _ => Location::Byte(reader.get_ref().position()),
        };
        MeshError::parse(path, location, format!("in the `{name}` elements: {e}"))
    };
    let mut vertices: Vec<PlyVertex> = Vec::new();
    let mut faces: Vec<PlyFace> = Vec::new();
    for def in header.elements.values() {
        match def.name.as_str() {
            "vertex" => {
                vertices = Parser::<PlyVertex>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| payload_err(&reader, "vertex", e))?;
            }
            "face" => {
                faces = Parser::<PlyFace>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| payload_err(&reader, "face", e))?;
            }
            other => {
                Parser::<Skip>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| payload_err(&reader, other, e))?;
            }
        }
    }
    build_mesh(path, vertices, faces, has_normals)
}

fn build_mesh(path: &Path, vertices: Vec<PlyVertex>, faces: Vec<PlyFace>, has_normals: bool) -> Result<PolyMesh, MeshError> {
    // Errors name the element: PLY payload lines are not kept, but element indices are exact.
    let elem = |what: &str, i: usize, msg: String| MeshError::parse(path, Location::File, format!("{what} {i}: {msg}"));
    let n_vertices = vertices.len();
    let mut positions = Vec::with_capacity(n_vertices);
    let mut normals = Vec::with_capacity(if has_normals { n_vertices } else { 0 });
    for (i, v) in vertices.iter().enumerate() {
        if let Some(axis) = (0..3).find(|&a| !v.p[a].is_finite()) {
            return Err(elem("vertex", i, format!("coordinate {axis} is {}, not a finite number", v.p[axis])));
        }
        positions.push(Point3::from(v.p));
        if has_normals {
            if let Some(axis) = (0..3).find(|&a| !v.n[a].is_finite()) {
                return Err(elem("vertex", i, format!("normal component {axis} is {}, not a finite number", v.n[axis])));
            }
            normals.push(Vector3::from(v.n));
        }
    }
    let mut offsets = Vec::with_capacity(faces.len() + 1);
    offsets.push(0u32);
    let mut indices = Vec::new();
    for (f, face) in faces.iter().enumerate() {
        if face.bad_type {
            return Err(elem("face", f, "vertex indices are not integers".into()));
        }
        if face.indices.len() < 3 {
            return Err(elem("face", f, format!("a face needs at least 3 corners, found {}", face.indices.len())));
        }
        let start = indices.len();
        for (corner, &i) in face.indices.iter().enumerate() {
            if i < 0 || i >= n_vertices as i64 {
                return Err(elem("face", f, format!("corner {corner}: vertex index {i} is out of range ({n_vertices} vertices)")));
            }
            if indices[start..].contains(&(i as u32)) {
                return Err(elem("face", f, format!("corner {corner}: vertex {i} appears twice in the face")));
            }
            indices.push(i as u32);
        }
        offsets.push(u32::try_from(indices.len()).map_err(|_| elem("face", f, "too many corners".into()))?);
    }
    PolyMesh::from_flat(positions, offsets, indices, has_normals.then_some(normals))
        .map_err(|e| MeshError::parse(path, Location::File, e.to_string()))
}

/// Writes a mesh as PLY.
///
/// # Errors
/// The writer's I/O errors.
pub fn write_ply(out: &mut impl Write, mesh: &PolyMesh, encoding: PlyEncoding) -> std::io::Result<()> {
    let mut header = Header::new();
    header.encoding = match encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
    };
    let mut vertex_def = ElementDef::new("vertex".to_string());
    let mut props = vec!["x", "y", "z"];
    if mesh.normals().is_some() {
        props.extend(["nx", "ny", "nz"]);
    }
    for name in &props {
        vertex_def.properties.add(PropertyDef::new((*name).to_string(), PropertyType::Scalar(ScalarType::Double)));
    }
    vertex_def.count = mesh.n_vertices();
    let max_arity = mesh.faces().map(<[u32]>::len).max().unwrap_or(3);
    let count_type = if max_arity <= 255 { ScalarType::UChar } else { ScalarType::Int };
    let mut face_def = ElementDef::new("face".to_string());
    face_def.properties.add(PropertyDef::new("vertex_indices".to_string(), PropertyType::List(count_type, ScalarType::Int)));
    face_def.count = mesh.n_faces();
    header.elements.add(vertex_def.clone());
    header.elements.add(face_def.clone());

    let vertex_writer = Writer::<PlyVertex>::new();
    vertex_writer.write_header(out, &header)?;
    let normals = mesh.normals();
    let vertices: Vec<PlyVertex> = mesh
        .positions()
        .iter()
        .enumerate()
        .map(|(i, p)| PlyVertex { p: [p.x, p.y, p.z], n: normals.map_or([0.0; 3], |n| [n[i].x, n[i].y, n[i].z]) })
        .collect();
    vertex_writer.write_payload_of_element(out, &vertices, &vertex_def, &header)?;
    let faces: Vec<PlyFaceOut> =
        mesh.faces().map(|f| PlyFaceOut(f.iter().map(|&v| v as i32).collect())).collect();
    Writer::<PlyFaceOut>::new().write_payload_of_element(out, &faces, &face_def, &header)?;
    Ok(())
}

#[derive(Debug)]
struct PlyFaceOut(Vec<i32>);

impl PropertyAccess for PlyFaceOut {
    fn new() -> Self {
        Self(Vec::new())
    }

    fn get_list_int(&self, name: &str) -> Option<&[i32]> {
        (name == "vertex_indices").then_some(self.0.as_slice())
    }
}

#[derive(Debug)]
struct LabeledPoint<'a> {
    p: [f64; 3],
    label: u8,
    label_name: &'a str,
}

impl PropertyAccess for LabeledPoint<'_> {
    fn new() -> Self {
        Self { p: [0.0; 3], label: 0, label_name: "" }
    }

    fn get_double(&self, name: &str) -> Option<f64> {
        match name {
            "x" => Some(self.p[0]),
            "y" => Some(self.p[1]),
            "z" => Some(self.p[2]),
            _ => None,
        }
    }

    fn get_uchar(&self, name: &str) -> Option<u8> {
        (name == self.label_name).then_some(self.label)
    }
}

/// Writes a point set as PLY vertices `x y z` (double) plus one `uchar` property per point
/// named `label_name` (for example `kind`: 0 for a vertex, 1 for a face centroid).
///
/// # Errors
/// [`std::io::ErrorKind::InvalidInput`] if `labels` and `points` differ in length, or
/// `label_name` is one of `x`, `y`, `z` or not a single word; the writer's I/O errors.
pub fn write_ply_labeled_points(
    out: &mut impl Write,
    points: &[Point3<f64>],
    label_name: &str,
    labels: &[u8],
    encoding: PlyEncoding,
) -> std::io::Result<()> {
    let invalid = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, m);
    if points.len() != labels.len() {
        return Err(invalid(format!("{} points but {} labels", points.len(), labels.len())));
    }
    if ["x", "y", "z"].contains(&label_name) || label_name.is_empty() || label_name.contains(char::is_whitespace) {
        return Err(invalid(format!("`{label_name}` cannot name a PLY label property")));
    }
    let mut header = Header::new();
    header.encoding = match encoding {
        PlyEncoding::Ascii => Encoding::Ascii,
        PlyEncoding::BinaryLittleEndian => Encoding::BinaryLittleEndian,
    };
    let mut def = ElementDef::new("vertex".to_string());
    for name in ["x", "y", "z"] {
        def.properties.add(PropertyDef::new(name.to_string(), PropertyType::Scalar(ScalarType::Double)));
    }
    def.properties.add(PropertyDef::new(label_name.to_string(), PropertyType::Scalar(ScalarType::UChar)));
    def.count = points.len();
    header.elements.add(def.clone());
    let writer = Writer::<LabeledPoint<'_>>::new();
    writer.write_header(out, &header)?;
    let elements: Vec<LabeledPoint<'_>> =
        points.iter().zip(labels).map(|(p, &label)| LabeledPoint { p: [p.x, p.y, p.z], label, label_name }).collect();
    writer.write_payload_of_element(out, &elements, &def, &header)?;
    Ok(())
}
