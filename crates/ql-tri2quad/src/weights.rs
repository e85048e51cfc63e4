//! The merge weights of the paper: `w = α₁·Q_angle + α₂·Q_align`.
//!
//! # Q_align and the one-ring PCA
//!
//! `f_e`, the principal curvature direction at an edge's midpoint, is estimated from how the
//! surface normal turns around the edge: take every face in the one-rings of the edge's two
//! endpoints (each face with a corner at either endpoint, once, in face order; every fan of a
//! non-manifold vertex counts), project each unit face normal `n_f` onto the tangent plane at the edge (normal
//! `n_e`, the normalised sum of the two triangles' normals), and form the area-weighted 2 × 2
//! covariance `C = Σ a_f p_f p_fᵀ / Σ a_f` of the projections `p_f = n_f − (n_f·n_e) n_e`. Normals
//! turn fastest along the direction of maximum curvature, so the dominant eigenvector of `C` is
//! that direction; it is `f_e`.
//!
//! Where the estimate is undefined there is no principal direction, and any `f_e` would be
//! noise: on flat regions (the larger eigenvalue `λ₁ ≤ 10⁻⁸`, normals spread by less than about
//! 10⁻⁴ rad) and at umbilic-like regions (`(λ₁ − λ₂) / (λ₁ + λ₂) < 0.1`, such as a sphere).
//! There `Q_align` is the constant `2/π ≈ 0.6366`, the mean of `|sin θ|` over uniformly random
//! directions: the value expected when nothing is known about the direction, so an edge with
//! no directional information is neither favoured nor penalised against one with it, and on a
//! flat or isotropic region the matching is decided by `Q_angle` alone.

use ql_mesh::nalgebra::{Point3, Vector3};
use ql_mesh::verify::corner_angle;

/// The `Q_align` of an edge without a principal direction: `2/π`.
pub const UNDEFINED_ALIGN: f64 = std::f64::consts::FRAC_2_PI;

/// `Q_angle = Σ max(0, 90° − |θᵢ − 90°|) / 360°` over the quad's four corner angles: 1 for a
/// rectangle, smaller for skewed quads.
pub fn q_angle(quad: &[Point3<f64>; 4]) -> f64 {
    q_angle_of(&[0, 1, 2, 3].map(|i| corner_angle(quad, i)))
}

/// [`q_angle`] from the four corner angles (radians), as [`QuadCheck::check`](ql_mesh::verify::QuadCheck::check)
/// returns them.
pub fn q_angle_of(angles: &[f64; 4]) -> f64 {
    angles.iter().map(|a| (90.0 - (a.to_degrees() - 90.0).abs()).max(0.0)).sum::<f64>() / 360.0
}

/// The principal (maximum curvature) direction from the normals of the faces around an edge,
/// or `None` where it is undefined (see the module docs). `normals` and `areas` are per face.
pub fn principal_direction(edge_normal: &Vector3<f64>, normals: &[Vector3<f64>], areas: &[f64]) -> Option<Vector3<f64>> {
    let (u, v) = ql_mesh::plane_basis(edge_normal);
    let (mut cxx, mut cxy, mut cyy, mut total) = (0.0, 0.0, 0.0, 0.0);
    for (n, &a) in normals.iter().zip(areas) {
        let (x, y) = (n.dot(&u), n.dot(&v));
        cxx += a * x * x;
        cxy += a * x * y;
        cyy += a * y * y;
        total += a;
    }
    if total <= 0.0 {
        return None;
    }
    let (cxx, cxy, cyy) = (cxx / total, cxy / total, cyy / total);
    // Eigen-decomposition of the symmetric 2 × 2 matrix [[cxx, cxy], [cxy, cyy]].
    let mean = 0.5 * (cxx + cyy);
    let radius = (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
    let (l1, l2) = (mean + radius, mean - radius);
    if l1 <= 1e-8 || (l1 - l2) < 0.1 * (l1 + l2) {
        return None;
    }
    let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    Some(u * angle.cos() + v * angle.sin())
}

/// `Q_align = √(1 − (d_e · f_e)²)` for unit edge direction `d_e`; [`UNDEFINED_ALIGN`] without
/// a principal direction.
pub fn q_align(edge_dir: &Vector3<f64>, principal: Option<Vector3<f64>>) -> f64 {
    principal.map_or(UNDEFINED_ALIGN, |f| (1.0 - edge_dir.dot(&f).powi(2)).max(0.0).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangle_scores_one_and_skew_less() {
        let rect = [(0., 0.), (3., 0.), (3., 1.), (0., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
        assert!((q_angle(&rect) - 1.0).abs() < 1e-12);
        let skew = [(0., 0.), (3., 0.), (4., 1.), (1., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
        // Angles 45, 135, 45, 135: each term is 45.
        assert!((q_angle(&skew) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn principal_direction_of_a_cylinder_is_around_it() {
        // Face normals around a cylinder's x axis at one spot: they turn in the yz plane, so
        // the direction of maximum curvature is perpendicular to the axis.
        let normals: Vec<_> = [-0.2f64, -0.1, 0.0, 0.1, 0.2].iter().map(|&t| Vector3::new(0.0, t.sin(), t.cos())).collect();
        let f = principal_direction(&Vector3::z(), &normals, &[1.0; 5]).unwrap();
        assert!(f.y.abs() > 0.999, "{f:?}");
        assert!((q_align(&Vector3::x(), Some(f)) - 1.0).abs() < 1e-6);
        assert!(q_align(&Vector3::y(), Some(f)) < 1e-3);
        // Flat: no direction, the constant.
        assert_eq!(principal_direction(&Vector3::z(), &[Vector3::z(); 4], &[1.0; 4]), None);
        assert_eq!(q_align(&Vector3::x(), None), UNDEFINED_ALIGN);
        // Isotropic (a sphere cap): no direction either.
        let iso: Vec<_> = (0..8).map(|k| {
            let t = f64::from(k) * std::f64::consts::TAU / 8.0;
            Vector3::new(0.1 * t.cos(), 0.1 * t.sin(), 1.0).normalize()
        }).collect();
        assert_eq!(principal_direction(&Vector3::z(), &iso, &[1.0; 8]), None);
    }
}
