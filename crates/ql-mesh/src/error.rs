//! The crate's one error type.

use std::fmt;
use std::path::PathBuf;

/// Where in a file a problem was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// A 1-based line of a text file.
    Line(usize),
    /// A 0-based byte offset of a binary file.
    Byte(u64),
    /// The file as a whole (for example: it is empty).
    File,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(line) => write!(f, "line {line}"),
            Location::Byte(offset) => write!(f, "byte {offset}"),
            Location::File => f.write_str("file"),
        }
    }
}

/// Everything that can go wrong in `ql-mesh`: invalid meshes, unreadable files, bad generator
/// parameters and degenerate geometry. Each variant names the element, line or parameter.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// A face corner refers to a vertex that does not exist.
    #[error("face {face}, corner {corner}: vertex index {index} is out of range ({n_vertices} vertices)")]
    IndexOutOfRange {
        /// The face.
        face: usize,
        /// The corner within the face (0-based).
        corner: usize,
        /// The bad index.
        index: u32,
        /// How many vertices the mesh has.
        n_vertices: usize,
    },
    /// A face has fewer than three corners.
    #[error("face {face} has {n_corners} corners; a face needs at least 3")]
    TooFewCorners {
        /// The face.
        face: usize,
        /// Its number of corners.
        n_corners: usize,
    },
    /// A face uses one vertex twice.
    #[error("face {face}, corner {corner}: vertex {index} appears twice in the face")]
    RepeatedVertex {
        /// The face.
        face: usize,
        /// The corner holding the second occurrence.
        corner: usize,
        /// The repeated vertex.
        index: u32,
    },
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex}: coordinate {axis} is {value}, not a finite number")]
    NonFinite {
        /// The vertex.
        vertex: usize,
        /// 0 for x, 1 for y, 2 for z.
        axis: usize,
        /// The bad value.
        value: f64,
    },
    /// A normal component is NaN or infinite.
    #[error("vertex {vertex}: normal component {axis} is {value}, not a finite number")]
    NonFiniteNormal {
        /// The vertex.
        vertex: usize,
        /// 0 for x, 1 for y, 2 for z.
        axis: usize,
        /// The bad value.
        value: f64,
    },
    /// The number of normals differs from the number of vertices.
    #[error("expected one normal per vertex ({expected}), got {got}")]
    NormalCount {
        /// The number of vertices.
        expected: usize,
        /// The number of normals.
        got: usize,
    },
    /// The compact face layout is malformed.
    #[error("face offsets are malformed at face {face}: {reason}")]
    BadOffsets {
        /// The face where the offsets go wrong.
        face: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// More elements than 32-bit indices can address.
    #[error("too many {what} ({count}); at most {} are supported", u32::MAX - 1)]
    TooLarge {
        /// Which elements.
        what: &'static str,
        /// How many there are.
        count: usize,
    },
    /// A mesh file could not be parsed.
    #[error("{}: {location}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Where in it.
        location: Location,
        /// What is wrong.
        message: String,
    },
    /// The operating system failed to read or write a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file extension that no reader or writer handles.
    #[error("{}: unknown mesh format (expected .obj, .ply, .off or .ac)", path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// A generator or algorithm parameter is out of its domain.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// The geometry is too degenerate for the operation (zero area, zero extent, ...).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
}

impl MeshError {
    pub(crate) fn parse(path: &std::path::Path, location: Location, message: impl Into<String>) -> Self {
        MeshError::Parse { path: path.to_path_buf(), location, message: message.into() }
    }

    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        MeshError::Io { path: path.to_path_buf(), source }
    }

    pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> Self {
        MeshError::InvalidParameter { name, reason: reason.into() }
    }
}
