//! Generators of synthetic meshes with known polygon topology.
//!
//! Each generator takes a plain parameter struct (no seed: generators are deterministic) and
//! returns a consistently oriented [`PolyMesh`](crate::PolyMesh) (faces wound counter-clockwise
//! seen from outside), or [`MeshError::InvalidParameter`](crate::MeshError::InvalidParameter).
//!
//! - [`goldberg`]: Goldberg polyhedra GP(m, n), built as in the QuadLink paper's appendix;
//!   [`geodesic_sphere`]: the class-I geodesic triangulation, built directly for large sizes.
//! - [`box_mesh`], [`cylinder`], [`cone`], [`torus`], [`lathe`], [`extrude`]: quad-dominant
//!   primitives with independent per-direction segment counts (anisotropic, artist-like
//!   layouts), triangle fans where artists put them (cylinder caps, cone tips, lathe poles);
//!   [`grid`], a flat open quad grid; [`split_quads`], a seeded random diagonal per quad.

mod goldberg;
mod hull;
mod primitives;

pub use goldberg::{GoldbergParams, geodesic_sphere, goldberg};
pub use hull::convex_hull;
pub use primitives::{
    BoxParams, CapStyle, ConeParams, CylinderParams, ExtrudeParams, GridParams, LatheParams, TorusParams, box_mesh,
    cone, cylinder, extrude, grid, jitter, lathe, split_quads, torus,
};
