//! The crate's one error type.

use ql_mesh::MeshError;

/// Which of the two meshes of a comparison an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    /// The predicted (evaluated) mesh.
    Pred,
    /// The ground-truth mesh.
    Gt,
}

impl std::fmt::Display for Which {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Which::Pred => "predicted mesh",
            Which::Gt => "ground-truth mesh",
        })
    }
}

/// Everything that can go wrong in `ql-eval`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// A mesh operation (triangulation, sampling) failed.
    #[error("{which}: {source}")]
    Mesh {
        /// The mesh concerned.
        which: Which,
        /// What went wrong.
        source: MeshError,
    },
    /// A mesh cannot be measured: no faces, zero area, non-finite coordinates.
    #[error("{which}: {message}")]
    Degenerate {
        /// The mesh concerned.
        which: Which,
        /// What is wrong with it.
        message: String,
    },
    /// A configuration value is out of its domain.
    #[error("invalid {field}: {message}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why it is rejected.
        message: String,
    },
}

impl EvalError {
    pub(crate) fn config(field: &'static str, message: impl Into<String>) -> Self {
        EvalError::InvalidConfig {
            field,
            message: message.into(),
        }
    }
}

/// The first point with a non-finite coordinate, as an error naming it `what` (vertex, sample).
pub(crate) fn check_finite_points(
    points: &[ql_mesh::nalgebra::Point3<f64>],
    which: Which,
    what: &str,
) -> Result<(), EvalError> {
    match points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        Some(i) => Err(EvalError::Degenerate { which, message: format!("{what} {i} has a non-finite coordinate") }),
        None => Ok(()),
    }
}

/// Checks that every coordinate of a mesh is finite.
pub(crate) fn check_finite(mesh: &ql_mesh::PolyMesh, which: Which) -> Result<(), EvalError> {
    check_finite_points(mesh.positions(), which, "vertex")
}
