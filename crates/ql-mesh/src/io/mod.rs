//! Reading and writing OBJ, PLY (ASCII and binary), OFF, AC3D and XYZ point clouds, with atomic writes; reading
//! the OBJ models of Sweet Home 3D catalogs ([`Sh3fCatalog`]).
//!
//! Every reader takes the file's bytes and a path for its errors, and returns a
//! [`MeshError::Parse`] naming the file, the line or byte offset, and what is wrong; no input
//! makes a reader panic (a property test feeds them random bytes). Writers keep every face and
//! its vertex order, so reading, writing and reading again gives the same mesh (OFF drops
//! normals, which plain OFF cannot hold).

mod ac3d;
mod obj;
mod off;
mod ply;
mod png;
mod sh3f;
mod xyz;
mod zip;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub use ac3d::{Ac3dMesh, Ac3dReport, read_ac3d, write_ac3d};
pub use obj::{ObjGroup, ObjMesh, read_obj, read_obj_lenient, write_obj};
pub use off::{read_off, write_off};
pub use ply::{PlyEncoding, read_ply, write_ply, write_ply_labeled_points};
pub use png::write_png;
pub use sh3f::{Sh3fCatalog, Sh3fPiece};
pub use xyz::{read_xyz, write_xyz};

use crate::{Location, MeshError, PolyMesh};

/// A mesh file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ.
    Obj,
    /// Stanford PLY.
    Ply,
    /// Object File Format.
    Off,
    /// AC3D (`.ac`).
    Ac3d,
    /// XYZ point clouds (`.xyz`: points, optional normals, no faces).
    Xyz,
}

impl MeshFormat {
    /// The format named by a path's extension (case-insensitive).
    ///
    /// # Errors
    /// [`MeshError::UnknownFormat`] for any other extension.
    pub fn from_path(path: &Path) -> Result<Self, MeshError> {
        let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("obj") => Ok(Self::Obj),
            Some("ply") => Ok(Self::Ply),
            Some("off") => Ok(Self::Off),
            Some("ac") => Ok(Self::Ac3d),
            Some("xyz") => Ok(Self::Xyz),
            _ => Err(MeshError::UnknownFormat { path: path.to_path_buf() }),
        }
    }
}

/// Parses a mesh from bytes in the given format; `path` names the source in errors.
///
/// # Errors
/// [`MeshError::Parse`] (see each format's reader).
pub fn parse_mesh(bytes: &[u8], format: MeshFormat, path: &Path) -> Result<PolyMesh, MeshError> {
    match format {
        MeshFormat::Obj => read_obj(bytes, path).map(|o| o.mesh),
        MeshFormat::Ply => read_ply(bytes, path),
        MeshFormat::Off => read_off(bytes, path),
        MeshFormat::Xyz => read_xyz(bytes, path),
        MeshFormat::Ac3d => {
            let ac = read_ac3d(bytes, path)?;
            if let Some((line, what)) = &ac.report.truncated {
                return Err(MeshError::parse(path, Location::Line(*line), format!("{what}; `read_ac3d` (and `quadlink clean`) keep what is there, with a report")));
            }
            match ac.report.dropped.first() {
                None => Ok(ac.mesh),
                Some((line, why)) => Err(MeshError::parse(
                    path,
                    Location::Line(*line),
                    format!(
                        "{why} cannot be a face ({} such surfaces); `read_ac3d` drops them with a report",
                        ac.report.dropped.len()
                    ),
                )),
            }
        }
    }
}

/// Reads a mesh file, choosing the format by extension. A path of the form
/// `catalog.sh3f!inner/path.obj` reads that OBJ out of a Sweet Home 3D catalog.
///
/// # Errors
/// [`MeshError::UnknownFormat`], [`MeshError::Io`] or [`MeshError::Parse`].
///
/// ```
/// use ql_mesh::{read_mesh, write_mesh, generators::{torus, TorusParams}};
///
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("torus.obj");
/// let t = torus(&TorusParams { major_radius: 2.0, minor_radius: 0.5, major_segments: 12, minor_segments: 6 })?;
/// write_mesh(&path, &t)?;
/// assert_eq!(read_mesh(&path)?, t);
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn read_mesh(path: &Path) -> Result<PolyMesh, MeshError> {
    if let Some((archive, inner)) = sh3f::split_piece_path(path) {
        return Sh3fCatalog::open(&archive)?.read_obj_at(&inner).map(|o| o.mesh);
    }
    let format = MeshFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, e))?;
    parse_mesh(&bytes, format, path)
}

/// What [`read_mesh_lenient`] read, and what it had to leave out.
#[derive(Clone, Debug, PartialEq)]
pub struct LenientMesh {
    /// The mesh.
    pub mesh: PolyMesh,
    /// Faces that could not be faces (fewer than 3 corners, a vertex named twice), with their
    /// line and the reason.
    pub dropped_faces: Vec<(usize, String)>,
    /// An AC3D hierarchy the file does not finish (see [`Ac3dReport::truncated`]).
    pub truncated: Option<(usize, String)>,
}

/// [`read_mesh`] for cleaning: OBJ faces and AC3D polygons that cannot be faces (fewer than 3
/// corners, a vertex named twice) are dropped and returned with their line and reason instead
/// of failing the file (OBJ also inside a Sweet Home 3D catalog), and an AC3D file that ends
/// before the kids its objects declare is read up to its end, with a note. PLY and OFF are read
/// as strictly as by [`read_mesh`].
///
/// # Errors
/// As [`read_mesh`], less those.
pub fn read_mesh_lenient(path: &Path) -> Result<LenientMesh, MeshError> {
    if let Some((archive, inner)) = sh3f::split_piece_path(path) {
        let obj = Sh3fCatalog::open(&archive)?.read_obj_at_with(&inner, true)?;
        return Ok(LenientMesh { mesh: obj.mesh, dropped_faces: obj.dropped_faces, truncated: None });
    }
    let format = MeshFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, e))?;
    match format {
        MeshFormat::Obj => read_obj_lenient(&bytes, path).map(|o| LenientMesh { mesh: o.mesh, dropped_faces: o.dropped_faces, truncated: None }),
        MeshFormat::Ac3d => read_ac3d(&bytes, path).map(|a| LenientMesh { mesh: a.mesh, dropped_faces: a.report.dropped, truncated: a.report.truncated }),
        _ => parse_mesh(&bytes, format, path).map(|mesh| LenientMesh { mesh, dropped_faces: Vec::new(), truncated: None }),
    }
}

/// Writes a mesh in the given format to any writer (PLY as little-endian binary).
///
/// # Errors
/// The writer's I/O errors.
pub fn write_mesh_to(out: &mut impl Write, format: MeshFormat, mesh: &PolyMesh) -> std::io::Result<()> {
    match format {
        MeshFormat::Obj => write_obj(out, mesh),
        MeshFormat::Ply => write_ply(out, mesh, PlyEncoding::BinaryLittleEndian),
        MeshFormat::Off => write_off(out, mesh),
        MeshFormat::Ac3d => write_ac3d(out, mesh),
        MeshFormat::Xyz => write_xyz(out, mesh),
    }
}

/// Writes a mesh file atomically, choosing the format by extension: the data goes to a
/// temporary file in the same folder, which is flushed, synced and renamed over `path` only
/// when complete, so a failure halfway never leaves a partial file or destroys an old one.
///
/// # Errors
/// [`MeshError::UnknownFormat`] or [`MeshError::Io`].
pub fn write_mesh(path: &Path, mesh: &PolyMesh) -> Result<(), MeshError> {
    let format = MeshFormat::from_path(path)?;
    write_atomic(path, |out| write_mesh_to(out, format, mesh))
}

/// Runs `write` against a temporary file beside `path`, then renames it to `path`.
///
/// # Errors
/// [`MeshError::Io`] naming `path` if creating, writing, syncing or renaming fails; the
/// temporary file is removed then.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>) -> Result<(), MeshError> {
    let tmp = temp_path(path);
    let result = (|| {
        let file = File::create(&tmp)?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        write(&mut out)?;
        let file = out.into_inner().map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        MeshError::io(path, e)
    })
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}
