//! Stage III of QuadLink (Sec. 3.3 and appendix B.4 of the paper): polygon faces from
//! predicted vertices, predicted face centroids and a retrieval space.
//!
//! # Overview
//!
//! - [`assemble`] takes an [`AssemblyInput`] (vertices, centroids, and either learned
//!   embeddings or the positions themselves as [`Retrieval`]) and an [`AssemblyConfig`] (the
//!   paper's K = 20, m_max = 20, quad-then-triangle, angle / convexity / fold checks, centroid
//!   tolerances 2e-3 and 5e-3) and returns an [`Assembly`]: the mesh, one [`Outcome`] per
//!   centroid, the reconstruction rate and what the consistency pass settled.
//! - [`pcfs`] is the Progressive Candidate Face Selection order, with its cached reference;
//!   [`retrieval`] the exact top-K search (k-d tree in 3-D, blocked brute force for
//!   embeddings), with its sorted reference.
//! - [`fit`] moves an assembled mesh's vertices, faces kept, closer to the point cloud it was
//!   made from (not in the paper; `quadlink generate --fit-radius`); [`closest`] is its
//!   exact closest-point search over triangles (a bounding-volume hierarchy), with its naive
//!   reference.
//! - [`oracle_embedding`] builds an embedding that encodes face membership, to test assembly
//!   without a model.
//!
//! ```
//! use ql_assembly::{assemble, oracle_embedding, AssemblyConfig, AssemblyInput, Retrieval};
//! use ql_mesh::generators::{box_mesh, BoxParams};
//! use ql_mesh::vertex_centroid;
//!
//! let mesh = box_mesh(&BoxParams { size: [2.0, 1.0, 0.5], segments: [8, 4, 2] })?;
//! let centroids: Vec<_> = (0..mesh.n_faces()).map(|f| vertex_centroid(&mesh.face_positions(f))).collect();
//! let (ev, ec) = oracle_embedding(&mesh, 64, 0);
//! let input = AssemblyInput {
//!     vertices: mesh.positions(),
//!     centroids: &centroids,
//!     retrieval: Retrieval::Embeddings { vertices: &ev, centroids: &ec, dim: 64 },
//! };
//! let out = assemble(&input, &AssemblyConfig::default())?;
//! assert_eq!(out.recon_rate, Some(1.0));
//! assert_eq!(out.conflicts.total(), 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # What this crate is not for
//!
//! [`assemble`] never moves, merges or invents vertices (only the separate [`fit`] moves them,
//! and only when asked): every face is made of given vertices, and a
//! centroid that yields no valid face is reported, not patched. It does not fill holes, weld
//! or orient components beyond the rule in [`assemble`]'s documentation, and it knows nothing
//! of models: embeddings are plain `f32` rows.

#![deny(missing_docs)]

mod assemble;
pub mod closest;
mod error;
pub mod fit;
mod oracle;
pub mod pcfs;
pub mod retrieval;

pub use assemble::{
    Assembly, AssemblyConfig, AssemblyInput, CentroidTolerance, Conflicts, NoFace, Outcome, Rejections, Retrieval,
    assemble,
};
pub use error::AssemblyError;
pub use oracle::oracle_embedding;
