//! Geometric verification of candidate polygons, shared by the Tri-to-Quad prefilter and
//! Stage III face assembly (the QuadLink paper uses the same criteria for both).

use nalgebra::{Point3, Vector3};

use crate::geometry::{is_convex, is_convex_about, normal_angle, unit_normal, vertex_centroid};

/// Angles within this many degrees of a threshold count as on it: a corner that is exactly
/// 30° by construction (the fan of a 12-gon cap) comes out of floating point as 29.99999999999°
/// and must not be rejected for it.
pub const ANGLE_EPS_DEG: f64 = 1e-9;

/// Thresholds of [`check_polygon`]; the defaults are the paper's (appendix A.3 and B.4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolygonCheck {
    /// Smallest allowed corner angle, degrees. Paper: 30.
    pub angle_min_deg: f64,
    /// Largest allowed corner angle, degrees. Paper: 140.
    pub angle_max_deg: f64,
    /// Largest dihedral angle across either diagonal split of a quad, degrees. Paper: 45.
    pub dihedral_max_deg: f64,
    /// For polygons of 5 or more corners (beyond the paper, which checks quads): the largest
    /// distance of a corner from the polygon's Newell plane through its vertex centroid, as a
    /// fraction of its mean edge length. Default 0.2, about the deviation of a square folded by
    /// 45° along a diagonal (0.18).
    pub planarity_max: f64,
}

impl Default for PolygonCheck {
    fn default() -> Self {
        Self { angle_min_deg: 30.0, angle_max_deg: 140.0, dihedral_max_deg: 45.0, planarity_max: 0.2 }
    }
}

/// Why a candidate polygon failed [`check_polygon`]: the first rule it broke, in the order
/// the rules are checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rejection {
    /// Fewer than 3 corners, coincident corners, or zero area.
    Degenerate,
    /// A corner angle outside `[angle_min_deg, angle_max_deg]`.
    Angle {
        /// The corner.
        corner: usize,
        /// Its angle in degrees.
        degrees: f64,
    },
    /// Concave or self-intersecting (the corners do not turn consistently once around).
    NotConvex,
    /// A quad whose diagonal split folds by more than `dihedral_max_deg`.
    Dihedral {
        /// 0 for the split along corners 0–2, 1 for the split along corners 1–3.
        diagonal: usize,
        /// The fold in degrees.
        degrees: f64,
    },
    /// A polygon of 5 or more corners too far from planar.
    NonPlanar {
        /// The relative deviation (see [`PolygonCheck::planarity_max`]).
        deviation: f64,
    },
}

/// The unsigned 3-D angle at each corner, radians in `[0, π]`: the true angle between the two
/// edges, whether or not the polygon is planar.
pub fn corner_angles(points: &[Point3<f64>]) -> Vec<f64> {
    (0..points.len()).map(|i| corner_angle(points, i)).collect()
}

/// The unsigned 3-D angle at corner `i` (as [`corner_angles`], without allocating).
pub fn corner_angle(points: &[Point3<f64>], i: usize) -> f64 {
    let n = points.len();
    let to_prev = points[(i + n - 1) % n] - points[i];
    let to_next = points[(i + 1) % n] - points[i];
    to_next.cross(&to_prev).norm().atan2(to_next.dot(&to_prev))
}

/// The fold of a quad across each diagonal: the angle between the normals of the two triangles
/// of the split along corners 0–2, and of the split along 1–3 (radians, 0 when planar).
/// `None` if a split triangle is degenerate.
pub fn diagonal_dihedrals(quad: &[Point3<f64>; 4]) -> Option<[f64; 2]> {
    let [a, b, c, d] = *quad;
    let fold = |t0: [Point3<f64>; 3], t1: [Point3<f64>; 3]| Some(normal_angle(&unit_normal(&t0)?, &unit_normal(&t1)?));
    Some([fold([a, b, c], [a, c, d])?, fold([a, b, d], [b, c, d])?])
}

/// Checks a candidate polygon (corners in order): corner angles, convexity, and the diagonal
/// folds of a quad or the planarity of a larger polygon. Triangles get the angle rule only
/// (the paper's "streamlined verification").
///
/// # Errors
/// The first [`Rejection`], in the order listed on its variants. Angle thresholds are
/// inclusive, up to [`ANGLE_EPS_DEG`].
///
/// ```
/// use nalgebra::Point3;
/// use ql_mesh::verify::{check_polygon, PolygonCheck, Rejection};
///
/// let square = [(0., 0.), (1., 0.), (1., 1.), (0., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
/// assert_eq!(check_polygon(&square, &PolygonCheck::default()), Ok(()));
/// let kite = [(0., 0.), (1., 0.), (0.2, 0.2), (0., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
/// assert!(matches!(check_polygon(&kite, &PolygonCheck::default()), Err(Rejection::Angle { .. })));
/// ```
pub fn check_polygon(points: &[Point3<f64>], check: &PolygonCheck) -> Result<(), Rejection> {
    let n = points.len();
    if n < 3 || unit_normal(points).is_none() || (0..n).any(|i| points[i] == points[(i + 1) % n]) {
        return Err(Rejection::Degenerate);
    }
    for corner in 0..n {
        let degrees = corner_angle(points, corner).to_degrees();
        if !(check.angle_min_deg - ANGLE_EPS_DEG..=check.angle_max_deg + ANGLE_EPS_DEG).contains(&degrees) {
            return Err(Rejection::Angle { corner, degrees });
        }
    }
    if n == 3 {
        return Ok(());
    }
    if !is_convex(points) {
        return Err(Rejection::NotConvex);
    }
    if n == 4 {
        let quad = [points[0], points[1], points[2], points[3]];
        let folds = diagonal_dihedrals(&quad).ok_or(Rejection::Degenerate)?;
        for (diagonal, f) in folds.into_iter().enumerate() {
            let degrees = f.to_degrees();
            if degrees > check.dihedral_max_deg + ANGLE_EPS_DEG {
                return Err(Rejection::Dihedral { diagonal, degrees });
            }
        }
        return Ok(());
    }
    let normal = unit_normal(points).ok_or(Rejection::Degenerate)?;
    let c = vertex_centroid(points);
    let mean_edge = (0..n).map(|i| (points[(i + 1) % n] - points[i]).norm()).sum::<f64>() / n as f64;
    let deviation = points.iter().map(|p| (p - c).dot(&normal).abs()).fold(0.0, f64::max) / mean_edge;
    if deviation > check.planarity_max {
        return Err(Rejection::NonPlanar { deviation });
    }
    Ok(())
}

/// [`check_polygon`] for quads, prepared once for many: each quantity is computed once per
/// quad and the passing quad's four corner angles (radians, as [`corner_angle`]) are returned,
/// so the Tri-to-Quad prefilter reuses them for its weights. Same verdict and the same
/// rejection as [`check_polygon`] (the tests compare the two); the folds are compared without
/// an arc tangent (see [`QuadCheck::check`]).
///
/// ```
/// use nalgebra::Point3;
/// use ql_mesh::verify::{PolygonCheck, QuadCheck};
///
/// let check = QuadCheck::new(&PolygonCheck::default());
/// let square = [(0., 0.), (1., 0.), (1., 1.), (0., 1.)].map(|(x, y)| Point3::new(x, y, 0.0));
/// let angles = check.check(&square).unwrap();
/// assert!(angles.iter().all(|a| (a - std::f64::consts::FRAC_PI_2).abs() < 1e-12));
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuadCheck {
    check: PolygonCheck,
    /// The fold limit (with [`ANGLE_EPS_DEG`]) as a unit vector `(cos, sin)`; `None` when it is
    /// π or more (no fold is rejected).
    fold_limit: Option<(f64, f64)>,
}

impl QuadCheck {
    /// Prepares `check` for quads.
    pub fn new(check: &PolygonCheck) -> Self {
        let limit = (check.dihedral_max_deg + ANGLE_EPS_DEG).to_radians();
        let fold_limit = (limit < std::f64::consts::PI).then(|| (limit.cos(), limit.sin()));
        Self { check: *check, fold_limit }
    }

    /// Checks one quad.
    ///
    /// A fold is the angle between the normals `n0`, `n1` of a diagonal split's two triangles:
    /// the polar angle of `(n0·n1, |n0 × n1|)`, in `[0, π]` and independent of the normals'
    /// lengths. It exceeds a limit `t < π` exactly when `(cos t, sin t) × (n0·n1, |n0 × n1|)` is
    /// positive, so the triangle normals are neither normalised nor turned into angles unless
    /// the quad is rejected (to report its fold in degrees).
    ///
    /// # Errors
    /// The first [`Rejection`], as [`check_polygon`].
    pub fn check(&self, quad: &[Point3<f64>; 4]) -> Result<[f64; 4], Rejection> {
        let check = &self.check;
        let Some(normal) = unit_normal(quad) else { return Err(Rejection::Degenerate) };
        if (0..4).any(|i| quad[i] == quad[(i + 1) % 4]) {
            return Err(Rejection::Degenerate);
        }
        // The cross product at each corner, `(p₊ − p) × (p₋ − p)` exactly as [`corner_angle`]
        // forms it, gives the corner angle and, as the normal of the triangle that corner cuts
        // off, the diagonal splits: corners 1 and 3 cut the split along 0–2 (triangles 0,1,2 and
        // 2,3,0), corners 0 and 2 the split along 1–3. In exact arithmetic these equal the
        // triangles' Newell normals; they are computed once instead of six times.
        let mut angles = [0.0; 4];
        let mut crosses = [Vector3::zeros(); 4];
        for (corner, angle) in angles.iter_mut().enumerate() {
            let to_prev = quad[(corner + 3) % 4] - quad[corner];
            let to_next = quad[(corner + 1) % 4] - quad[corner];
            crosses[corner] = to_next.cross(&to_prev);
            *angle = crosses[corner].norm().atan2(to_next.dot(&to_prev));
            let degrees = angle.to_degrees();
            if !(check.angle_min_deg - ANGLE_EPS_DEG..=check.angle_max_deg + ANGLE_EPS_DEG).contains(&degrees) {
                return Err(Rejection::Angle { corner, degrees });
            }
        }
        if !is_convex_about(quad, &normal) {
            return Err(Rejection::NotConvex);
        }
        // Any degenerate split triangle rejects the quad before a fold is compared.
        if !crosses.iter().all(|c| c.norm() > f64::MIN_POSITIVE) {
            return Err(Rejection::Degenerate);
        }
        let splits = [(crosses[1], crosses[3]), (crosses[0], crosses[2])];
        if let Some((cos_t, sin_t)) = self.fold_limit {
            for (diagonal, (n0, n1)) in splits.iter().enumerate() {
                let (cos, sin) = (n0.dot(n1), n0.cross(n1).norm());
                if cos_t * sin - sin_t * cos > 0.0 {
                    let degrees = normal_angle(&(n0 / n0.norm()), &(n1 / n1.norm())).to_degrees();
                    return Err(Rejection::Dihedral { diagonal, degrees });
                }
            }
        }
        Ok(angles)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(pts: [(f64, f64, f64); 4]) -> [Point3<f64>; 4] {
        pts.map(|(x, y, z)| Point3::new(x, y, z))
    }

    #[test]
    fn folded_square() {
        // A unit square folded by 60° along its 0–2 diagonal: corner 1 rises out of the plane.
        let fold = 60f64.to_radians();
        let h = (0.5f64).sqrt();
        // Corner 1 rotated about the diagonal (0,0)-(1,1) by `fold`.
        let mid = Point3::new(0.5, 0.5, 0.0);
        let away = Vector3::new(0.5, -0.5, 0.0).normalize();
        let up = Vector3::z();
        let p1 = mid + (away * fold.cos() + up * fold.sin()) * h;
        let q = [Point3::new(0.0, 0.0, 0.0), p1, Point3::new(1.0, 1.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        let folds = diagonal_dihedrals(&q).unwrap();
        assert!((folds[0].to_degrees() - 60.0).abs() < 1e-9, "{folds:?}");
        let got = check_polygon(&q, &PolygonCheck::default());
        assert!(matches!(got, Err(Rejection::Dihedral { diagonal: 0, .. })), "{got:?}");
        let loose = PolygonCheck { dihedral_max_deg: 90.0, ..PolygonCheck::default() };
        assert_eq!(check_polygon(&q, &loose), Ok(()));
    }

    #[test]
    fn rules_in_order() {
        let c = PolygonCheck::default();
        let flat = quad([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0, 1.0, 0.0)]);
        assert!(matches!(check_polygon(&flat, &c), Err(Rejection::Angle { corner: 1, .. })));
        let dup = quad([(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 0.0)]);
        assert_eq!(check_polygon(&dup, &c), Err(Rejection::Degenerate));
        // A bow-tie with in-range 3-D corner angles is caught by the convexity rule.
        let bow = quad([(0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0, 0.0)]);
        assert_eq!(check_polygon(&bow, &PolygonCheck { angle_min_deg: 0.0, angle_max_deg: 180.0, ..c }), Err(Rejection::NotConvex));
        let hex: Vec<_> = (0..6).map(|k| {
            let t = f64::from(k) * std::f64::consts::TAU / 6.0;
            Point3::new(t.cos(), t.sin(), if k % 2 == 0 { 0.3 } else { -0.3 })
        }).collect();
        let got = check_polygon(&hex, &c);
        assert!(matches!(got, Err(Rejection::NonPlanar { .. })), "{got:?}");
        let tri = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.5, 0.8, 0.0)];
        assert_eq!(check_polygon(&tri, &c), Ok(()));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(4096))]

        /// The quad fast path and the general check agree on every quad: random corners on a
        /// small grid (coincident, collinear, folded, bow-tie and concave quads all occur) and
        /// random thresholds.
        #[test]
        fn quad_check_is_check_polygon(
            corners in proptest::array::uniform4(proptest::array::uniform3(-2i8..=2)),
            lo in 0.0f64..60.0, hi in 100.0f64..180.0, fold in 0.0f64..90.0,
        ) {
            let q = corners.map(|[x, y, z]| Point3::new(f64::from(x), f64::from(y), 0.5 * f64::from(z)));
            let c = PolygonCheck { angle_min_deg: lo, angle_max_deg: hi, dihedral_max_deg: fold, ..PolygonCheck::default() };
            let fast = QuadCheck::new(&c).check(&q);
            proptest::prop_assert_eq!(fast.map(|_| ()), check_polygon(&q, &c));
            if let Ok(angles) = fast {
                proptest::prop_assert_eq!(angles.to_vec(), corner_angles(&q));
            }
        }
    }
}
