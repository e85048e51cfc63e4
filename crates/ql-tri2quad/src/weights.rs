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
//! that direction; it is `f_e`. The operator forms these sums from per-vertex moments
//! ([`NormalMoments`]: each vertex's faces summed once, an edge's ring being its two endpoints'
//! rings less the two triangles they share); [`principal_direction`] sums face by face, as the
//! definition reads, and the tests compare the two.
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
/// This is the definition, face by face; [`principal_direction_of_moments`] computes the same
/// from [`NormalMoments`] (the operator's fast path; the tests compare the two).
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
    dominant_direction(&u, &v, [cxx, cxy, cyy], total)
}

/// The area-weighted second moment `Σ a_f n_f n_fᵀ` of a set of unit face normals (its six
/// entries `xx, xy, xz, yy, yz, zz`) and the total area `Σ a_f`. Moments add, so the one-ring
/// of an edge is the sum of its two endpoints' moments less the faces both endpoints share.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NormalMoments {
    /// `xx, xy, xz, yy, yz, zz` of `Σ a n nᵀ`.
    pub m: [f64; 6],
    /// `Σ a`.
    pub area: f64,
}

impl NormalMoments {
    /// The moment of one face with unit normal `n` and area `a`.
    pub fn of_face(n: &Vector3<f64>, a: f64) -> Self {
        Self { m: [a * n.x * n.x, a * n.x * n.y, a * n.x * n.z, a * n.y * n.y, a * n.y * n.z, a * n.z * n.z], area: a }
    }

    /// `self + sign · other`.
    pub fn add_scaled(&mut self, other: &Self, sign: f64) {
        for (x, y) in self.m.iter_mut().zip(&other.m) {
            *x += sign * y;
        }
        self.area += sign * other.area;
    }

    /// `Σ a (n·p)(n·q)`: the moment as a bilinear form.
    fn form(&self, p: &Vector3<f64>, q: &Vector3<f64>) -> f64 {
        let [xx, xy, xz, yy, yz, zz] = self.m;
        xx * p.x * q.x + yy * p.y * q.y + zz * p.z * q.z + xy * (p.x * q.y + p.y * q.x) + xz * (p.x * q.z + p.z * q.x) + yz * (p.y * q.z + p.z * q.y)
    }
}

/// [`principal_direction`] from the faces' [`NormalMoments`]: the tangent-plane covariance is
/// the moment's restriction to the plane, `cxx = uᵀMu`, `cxy = uᵀMv`, `cyy = vᵀMv`, the same
/// quantity up to rounding.
pub fn principal_direction_of_moments(edge_normal: &Vector3<f64>, moments: &NormalMoments) -> Option<Vector3<f64>> {
    let (u, v) = ql_mesh::plane_basis(edge_normal);
    dominant_direction(&u, &v, [moments.form(&u, &u), moments.form(&u, &v), moments.form(&v, &v)], moments.area)
}

/// The dominant eigenvector of the 2 × 2 covariance `[[cxx, cxy], [cxy, cyy]] / total` in the
/// plane spanned by `u`, `v`, or `None` where it is undefined (flat or umbilic-like).
fn dominant_direction(u: &Vector3<f64>, v: &Vector3<f64>, [cxx, cxy, cyy]: [f64; 3], total: f64) -> Option<Vector3<f64>> {
    if total <= 0.0 {
        return None;
    }
    let (cxx, cxy, cyy) = (cxx / total, cxy / total, cyy / total);
    let mean = 0.5 * (cxx + cyy);
    let half_gap = 0.5 * (cxx - cyy);
    let radius = (half_gap * half_gap + cxy * cxy).sqrt();
    let (l1, l2) = (mean + radius, mean - radius);
    if l1 <= 1e-8 || (l1 - l2) < 0.1 * (l1 + l2) {
        return None;
    }
    // The eigenvector of l1, from whichever row has no cancellation: (l1 − cyy, cxy) when
    // cxx ≥ cyy, else (cxy, l1 − cxx). No trigonometry; the sign is irrelevant to Q_align.
    let (x, y) = if half_gap >= 0.0 { (half_gap + radius, cxy) } else { (cxy, radius - half_gap) };
    Some((u * x + v * y).normalize())
}

/// `Q_align = √(1 − (d_e · f_e)²)` for unit edge direction `d_e`; [`UNDEFINED_ALIGN`] without
/// a principal direction. Computed as `|d_e × f_e|`, the same value for unit vectors but well
/// conditioned where the edge runs along `f_e`: there `1 − (d·f)²` cancels to a few ulps, and
/// its square root turns a 10⁻¹⁵ change of `f_e` into a 10⁻⁸ change of the weight.
pub fn q_align(edge_dir: &Vector3<f64>, principal: Option<Vector3<f64>>) -> f64 {
    principal.map_or(UNDEFINED_ALIGN, |f| edge_dir.cross(&f).norm().min(1.0))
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
