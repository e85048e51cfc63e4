//! The Tri-to-Quad operator (work in progress: the matching layer).

#![deny(missing_docs)]

mod error;
pub mod matching;

pub use error::Tri2QuadError;
