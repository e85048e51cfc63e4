//! The polygon mesh core of QuadLink: compact polygon meshes, a half-edge view that tolerates
//! production (non-manifold) meshes, OBJ/PLY/OFF I/O, surface sampling, the paper's
//! normalisation and 1024-level quantisation, and generators of synthetic meshes with known
//! polygon topology.
//!
//! # Overview
//!
//! - [`PolyMesh`] is the polygon soup every file, generator and model produces: positions,
//!   faces of any arity (offsets + indices), optional normals. Constructors validate.
//! - [`HalfEdgeMesh`] is the connected view built from it, with typed handles ([`VertexId`],
//!   [`HalfEdgeId`], [`FaceId`]) and circulators. Building never fails: non-manifold edges and
//!   vertices are reported and treated as boundary on their extra sheets.
//! - [`read_mesh`] / [`write_mesh`] (atomic) handle files; [`generators`] makes Goldberg polyhedra
//!   and quad-dominant primitives; [`sample_surface`], [`normalize`] and [`quantize`] prepare
//!   data for models and metrics.
//!
//! ```
//! use ql_mesh::{HalfEdgeMesh, mesh_stats, generators::{goldberg, GoldbergParams}};
//!
//! let gp = goldberg(&GoldbergParams { m: 3, n: 0 })?; // T = 9
//! let stats = mesh_stats(&gp);
//! assert_eq!((stats.vertices, stats.faces, stats.edges), (180, 92, 270));
//! let he = HalfEdgeMesh::build(&gp);
//! assert_eq!(he.euler_characteristic(), 2);
//! assert!(he.nonmanifold_edges().is_empty());
//! # Ok::<(), ql_mesh::MeshError>(())
//! ```
//!
//! # What this crate is not for
//!
//! It is not a mesh-editing library: the half-edge view is read-only (rebuild it after an
//! edit), there are no UVs, materials or attributes beyond normals, and no remeshing. The
//! coordinate scalar is always `f64`. Algorithms on meshes (tri-to-quad merging, metrics,
//! face assembly) live in the other `ql-*` crates; nothing here knows about models or tensors.

#![deny(missing_docs)]

pub mod clean;
pub mod edges;
mod error;
mod fingerprint;
pub mod generators;
mod geometry;
mod halfedge;
pub mod io;
pub mod kdtree;
mod normalize;
mod polymesh;
pub mod render;
mod rng;
mod sample;
mod stats;
mod triangulate;
pub mod verify;

pub use error::{Location, MeshError};
pub use geometry::{
    edge_dihedral, face_normal, interior_angles, is_convex, newell_normal, normal_angle, opposite_edge_parallelism,
    planarity_deviation,
    polygon_area, unit_normal, vertex_centroid,
};
pub use fingerprint::{fingerprint, random_rotation, rotate_randomly};
pub use halfedge::{FaceId, HalfEdgeId, HalfEdgeMesh, VertexId};
pub use io::{MeshFormat, read_mesh, write_mesh};
pub use nalgebra;
pub use normalize::{LEVELS, Normalization, dequantize, dequantize_point, normalize, quantize, quantize_point};
pub use polymesh::PolyMesh;
pub use render::{Image, RenderConfig, render};
pub use rng::Rng;
pub use sample::{SampleConfig, SurfaceSamples, estimate_normals, estimate_normals_at, farthest_point_sampling, farthest_point_sampling_naive, sample_surface};
pub use stats::{MeshStats, mesh_stats};
pub use triangulate::{plane_basis, triangulate_mesh, triangulate_polygon};
