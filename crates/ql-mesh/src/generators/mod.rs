//! Generators of synthetic meshes with known polygon topology.
//!
//! Each generator takes a plain parameter struct (no seed: generators are deterministic) and
//! returns a consistently oriented [`PolyMesh`](crate::PolyMesh) (faces wound counter-clockwise
//! seen from outside), or [`MeshError::InvalidParameter`](crate::MeshError::InvalidParameter).
//!
//! - [`goldberg`]: Goldberg polyhedra GP(m, n), built as in the QuadLink paper's appendix.
//! - [`box_mesh`], [`cylinder`], [`cone`], [`torus`], [`lathe`], [`extrude`]: quad-dominant
//!   primitives with independent per-direction segment counts (anisotropic, artist-like
//!   layouts), triangle fans where artists put them (cylinder caps, cone tips, lathe poles).

mod goldberg;
mod hull;
mod primitives;

pub use goldberg::{GoldbergParams, goldberg};
pub use hull::convex_hull;
pub use primitives::{
    BoxParams, CapStyle, ConeParams, CylinderParams, ExtrudeParams, LatheParams, TorusParams, box_mesh, cone,
    cylinder, extrude, lathe, torus,
};
