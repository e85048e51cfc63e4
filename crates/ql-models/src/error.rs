//! [`ModelError`]: what can go wrong in ql-models, with the file or element it concerns.

use std::path::PathBuf;

/// An error of ql-models.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A checkpoint written by another version of the checkpoint format.
    #[error(
        "{path}: checkpoint format version {found}, this build reads version {expected}; \
         regenerate it by training again (`cargo xtask train anchors|links --preset nano|tiny ...`) \
         with this version of ql-models"
    )]
    FormatVersion { path: PathBuf, found: u32, expected: u32 },
    /// A checkpoint whose metadata does not parse or does not fit the model it is loaded into.
    #[error("{path}: {message}")]
    Checkpoint { path: PathBuf, message: String },
    /// An I/O failure on a file. (The error is part of the message rather than a `source`,
    /// so chains printed with `{:#}` do not repeat it.)
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    /// A training example that cannot be built from a mesh.
    #[error("{name}: {message}")]
    Example { name: String, message: String },
    /// A token sequence longer than the model's maximum length.
    #[error("{name}: {tokens} tokens, more than the model's maximum of {max}")]
    TooLong { name: String, tokens: usize, max: usize },
    /// A backend that this build does not include or cannot start.
    #[error("backend `{name}`: {message}")]
    Backend { name: String, message: String },
    /// A sampled sequence that the grammar rejects (a bug: the grammar mask should prevent it).
    #[error("sampling: {0}")]
    Token(#[from] ql_token::TokenError),
    /// A thread of the host decoder that cannot be started or that stopped.
    #[error("host decoder: {0}")]
    Thread(String),
    /// An invalid configuration value.
    #[error("config: {0}")]
    Config(String),
}

impl ModelError {
    pub(crate) fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        Self::Io { path: path.into(), error }
    }
}
