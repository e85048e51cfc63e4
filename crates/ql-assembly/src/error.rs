//! The crate's one error type.

/// Everything `assemble` rejects before it starts. Model output that merely makes no face is
/// not an error: it is reported per centroid.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AssemblyError {
    /// A coordinate or embedding value is NaN or infinite.
    #[error("{what} {index} has a non-finite value")]
    NonFinite {
        /// "vertex", "centroid", "vertex embedding" or "centroid embedding".
        what: &'static str,
        /// The row.
        index: usize,
    },
    /// An embedding matrix does not have one row of `dim` values per point.
    #[error("{what}: expected {expected} values ({rows} rows of {dim}), got {got}")]
    EmbeddingShape {
        /// "vertex embeddings" or "centroid embeddings".
        what: &'static str,
        /// Rows expected (points).
        rows: usize,
        /// The embedding dimension.
        dim: usize,
        /// `rows * dim`.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A configuration value is out of its domain.
    #[error("invalid {field}: {message}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why.
        message: String,
    },
    /// Building the output mesh failed (a bug: every face is checked before).
    #[error(transparent)]
    Mesh(#[from] ql_mesh::MeshError),
}
