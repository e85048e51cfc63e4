//! The crate's one error type.

/// Everything that can go wrong in `ql-tri2quad`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Tri2QuadError {
    /// A malformed matching graph.
    #[error("invalid graph: {0}")]
    Graph(String),
    /// A matching failed its optimality certificate.
    #[error("the matching is not certified optimal: {0}")]
    NotOptimal(String),
    /// A configuration value out of its domain.
    #[error("invalid configuration `{name}`: {reason}")]
    Config {
        /// The field.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// An error from the mesh core (invalid output mesh).
    #[error(transparent)]
    Mesh(#[from] ql_mesh::MeshError),
}
