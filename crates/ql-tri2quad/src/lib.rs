//! The Tri-to-Quad operator of QuadLink (Sec. 4 and appendix A.3 of the paper): it merges
//! pairs of adjacent triangles into quads by a global maximum-weight matching on the triangle
//! dual graph, after a geometric prefilter, so a triangulated artist mesh gets its quads back.
//!
//! # Overview
//!
//! - [`tri_to_quad`] with a [`Tri2QuadConfig`] returns a [`Tri2Quad`]: the quad-dominant mesh
//!   (same vertices, never moved) and a [`Report`] of candidates, rejections, merges, the
//!   objective, the optimality certificate and the time per phase.
//! - [`matching`] is the exact maximum-weight matching it runs on (general graphs, integer
//!   weights, duals and a certificate), usable on its own.
//! - [`weights`] documents and computes `Q_angle` and `Q_align`.
//!
//! ```
//! use ql_mesh::generators::{box_mesh, BoxParams};
//! use ql_mesh::triangulate_mesh;
//! use ql_tri2quad::{tri_to_quad, Tri2QuadConfig};
//!
//! let quads = box_mesh(&BoxParams { size: [3.0, 1.0, 2.0], segments: [6, 2, 4] })?;
//! let (tris, _) = triangulate_mesh(&quads)?;
//! let out = tri_to_quad(&tris, &Tri2QuadConfig::default())?;
//! // Every original quad comes back.
//! assert_eq!(out.report.merged, quads.n_faces());
//! assert_eq!(out.report.triangles_kept, 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # What this crate is not for
//!
//! It does not produce pure-quad meshes (Blossom-Quad's perfect matching does; here triangles
//! may stay), it never moves, adds or removes vertices (no smoothing, no subdivision), and it
//! does not repair meshes: non-manifold and inconsistently oriented edges are simply never
//! merged.

#![deny(missing_docs)]

mod error;
pub mod matching;
mod tri_to_quad;
pub mod weights;

pub use error::Tri2QuadError;
pub use tri_to_quad::{Rejections, Report, Strategy, Timings, Tri2Quad, Tri2QuadConfig, WEIGHT_SCALE, tri_to_quad};
