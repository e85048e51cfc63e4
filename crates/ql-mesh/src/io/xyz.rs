//! XYZ point clouds: one point per line, `x y z` or `x y z nx ny nz` (spaces, tabs or commas
//! between numbers). `#` starts a comment; blank lines are skipped. Every point line must have
//! the same number of values, so a cloud has normals for all of its points or for none.

use std::io::Write;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::{Location, MeshError, PolyMesh};

/// Parses an XYZ file's bytes into a face-less [`PolyMesh`] (with normals when every line has
/// six values); `path` names the file in errors.
///
/// # Errors
/// [`MeshError::Parse`] with the line: a value that is not a finite number, a line with other
/// than 3 or 6 values or with another count than the first point line, a zero normal, or a file
/// without points.
///
/// ```
/// let cloud = ql_mesh::io::read_xyz(b"# a cloud\n0 0 0 0 0 1\n1,0,0, 0,0,1\n", "c.xyz".as_ref())?;
/// assert_eq!((cloud.n_vertices(), cloud.n_faces()), (2, 0));
/// assert!(cloud.normals().is_some());
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn read_xyz(bytes: &[u8], path: &Path) -> Result<PolyMesh, MeshError> {
    let err = |line: usize, msg: String| MeshError::parse(path, Location::Line(line), msg);
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut width = None;
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let no = i + 1;
        let line = raw.iter().position(|&b| b == b'#').map_or(raw, |k| &raw[..k]);
        let text = std::str::from_utf8(line).map_err(|_| err(no, "not UTF-8 text".into()))?;
        let values: Vec<&str> = text.split(|c: char| c.is_whitespace() || c == ',').filter(|t| !t.is_empty()).collect();
        if values.is_empty() {
            continue;
        }
        if values.len() != 3 && values.len() != 6 {
            return Err(err(no, format!("{} values; a point is `x y z` or `x y z nx ny nz`", values.len())));
        }
        match width {
            None => width = Some(values.len()),
            Some(w) if w != values.len() => {
                return Err(err(no, format!("{} values where the first point had {w}: normals for all points or for none", values.len())));
            }
            Some(_) => {}
        }
        let mut v = [0.0f64; 6];
        for (slot, t) in v.iter_mut().zip(&values) {
            *slot = t.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| err(no, format!("`{t}` is not a finite number")))?;
        }
        positions.push(Point3::new(v[0], v[1], v[2]));
        if values.len() == 6 {
            let n = Vector3::new(v[3], v[4], v[5]);
            let len = n.norm();
            if len == 0.0 {
                return Err(err(no, "the normal is zero".into()));
            }
            normals.push(n / len);
        }
    }
    if positions.is_empty() {
        return Err(MeshError::parse(path, Location::File, "no points"));
    }
    let cloud = PolyMesh::new(positions, Vec::new())?;
    if normals.is_empty() { Ok(cloud) } else { cloud.with_normals(normals) }
}

/// Writes a point cloud's points (and normals, if it has them) as XYZ.
///
/// # Errors
/// The writer's I/O errors; [`std::io::ErrorKind::InvalidInput`] for a mesh with faces, which
/// XYZ cannot hold (write it as OBJ, PLY, OFF or AC3D).
pub fn write_xyz(out: &mut impl Write, mesh: &PolyMesh) -> std::io::Result<()> {
    if mesh.n_faces() > 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("XYZ holds points only and this mesh has {} faces; write it as .obj, .ply, .off or .ac", mesh.n_faces()),
        ));
    }
    match mesh.normals() {
        Some(normals) => {
            for (p, n) in mesh.positions().iter().zip(normals) {
                writeln!(out, "{} {} {} {} {} {}", p.x, p.y, p.z, n.x, n.y, n.z)?;
            }
        }
        None => {
            for p in mesh.positions() {
                writeln!(out, "{} {} {}", p.x, p.y, p.z)?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(s: &str) -> Result<PolyMesh, MeshError> {
        read_xyz(s.as_bytes(), Path::new("t.xyz"))
    }

    #[test]
    fn round_trip_with_and_without_normals() {
        let cloud = read("1 2 3 0 0 2\n-1.5\t0 1e-3 1 0 0\r\n").unwrap();
        assert_eq!(cloud.normals().unwrap()[0], Vector3::new(0.0, 0.0, 1.0), "normals are unit");
        let mut out = Vec::new();
        write_xyz(&mut out, &cloud).unwrap();
        assert_eq!(read_xyz(&out, Path::new("t.xyz")).unwrap(), cloud);
        let bare = read("0 0 0\n1 1 1\n").unwrap();
        assert!(bare.normals().is_none());
        assert_eq!(bare.n_vertices(), 2);
    }

    #[test]
    fn errors_name_the_line() {
        for (text, line, what) in [
            ("0 0 0\n1 1\n", 2, "2 values"),
            ("0 0 0\n0 0 0 0 0 1\n", 2, "normals for all points"),
            ("# c\n0 0 nan\n", 2, "finite"),
            ("0 0 0 0 0 0\n", 1, "zero"),
            ("0 0 x\n", 1, "`x`"),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains(&format!("line {line}")) && e.contains(what), "{text:?}: {e}");
        }
        assert!(read("# nothing\n\n").unwrap_err().to_string().contains("no points"));
        let tri = PolyMesh::from_triangles(vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)], &[[0, 1, 2]]).unwrap();
        assert_eq!(write_xyz(&mut Vec::new(), &tri).unwrap_err().kind(), std::io::ErrorKind::InvalidInput);
    }
}
