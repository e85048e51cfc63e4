//! The evaluation suite of QuadLink: every metric of the paper's experiments, exact where it
//! can be and fast on meshes of millions of faces.
//!
//! # Overview
//!
//! - Geometric fidelity: [`chamfer_hausdorff`] (CD and HD from area-weighted samples, matched
//!   to the other side's samples through a k-d tree or exactly to its triangles through a
//!   BVH) and [`volume_iou`] (voxel IoU with inside/outside from the hierarchical generalised
//!   winding number, so open and non-manifold meshes get a meaningful answer).
//! - Topology: [`quad_ratio`] (QR), [`opposite_edge_parallelism`] (OEP),
//!   [`edge_flow_continuity`] (EFC) and [`edge_flow_ratio`] (EFR, appendix B.7), plus the
//!   [`quality`] figures artists ask for (valences, angles, aspect, planarity, flips).
//! - [`evaluate`] runs them all on a pair in the paper's frame (both meshes normalised by the
//!   ground truth's box) and returns an [`Evaluation`].
//!
//! Every fast path has its naive reference beside it, used by the tests:
//! [`point_cloud_distance_naive`], [`winding_number_naive`], [`volume_iou_naive`],
//! [`Bvh::distance_naive`].
//!
//! ```
//! use ql_eval::{evaluate, EvalConfig};
//! use ql_mesh::generators::{torus, TorusParams};
//!
//! let gt = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.4, major_segments: 24, minor_segments: 12 })?;
//! let e = evaluate(&gt, Some(&gt), &EvalConfig::default())?;
//! assert_eq!((e.cd, e.hd, e.iou, e.qr), (Some(0.0), Some(0.0), Some(1.0), Some(1.0)));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # What this crate is not for
//!
//! It measures; it does not repair, remesh or align. There is no ICP or rotation search: the
//! meshes are compared in the frame [`Normalize`] chooses. It knows nothing of models.

#![deny(missing_docs)]

pub mod bvh;
mod chamfer;
mod efr;
mod error;
mod evaluate;
mod iou;
mod quality;
mod topology;
pub mod winding;

pub use bvh::Bvh;
pub use chamfer::{
    ChamferConfig, Directional, Estimator, SurfaceDistance, chamfer_hausdorff,
    point_cloud_distance, point_cloud_distance_naive, point_surface_distance,
};
pub use efr::{
    Efr, EfrConfig, FeatureKind, FeatureLine, FeatureScore, edge_flow_ratio, feature_lines,
    hard_edges,
};
pub use error::{EvalError, Which};
pub use evaluate::{EvalConfig, Evaluation, Normalize, Timings, evaluate, normalize_pair};
pub use iou::{IouConfig, VolumeIou, volume_iou, volume_iou_naive};
pub use quality::{Quality, Summary, quality};
pub use topology::{EdgeFlow, GoldbergCheck, edge_flow_continuity, goldberg_check, opposite_edge_parallelism, quad_ratio};
pub use winding::{WindingNumber, winding_number_naive};

use ql_mesh::nalgebra::Point3;
use ql_mesh::{PolyMesh, triangulate_mesh};

/// The triangles of a mesh (polygons ear-clipped), as corner positions.
pub(crate) fn triangles(mesh: &PolyMesh, which: Which) -> Result<Vec<[Point3<f64>; 3]>, EvalError> {
    let (tri, _) = triangulate_mesh(mesh).map_err(|source| EvalError::Mesh { which, source })?;
    Ok(tri
        .faces()
        .map(|f| [tri.position(f[0]), tri.position(f[1]), tri.position(f[2])])
        .collect())
}
