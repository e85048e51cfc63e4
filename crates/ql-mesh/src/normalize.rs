//! Normalisation to the `[-1, 1]^3` box and the paper's 1024-level quantisation.
//!
//! # Rounding rule
//!
//! The box `[-1, 1]` is cut into `levels` equal bins; a coordinate maps to the bin it falls in,
//! `q = floor((x + 1) / 2 · levels)`, clamped to `[0, levels − 1]` (so `x = 1` lands in the last
//! bin and values slightly outside the box are clamped). A level maps back to its bin's centre,
//! `x = (q + 0.5) · 2 / levels − 1`. The round trip error is at most half a bin, `1 / levels`.

use nalgebra::{Point3, Vector3};

use crate::{MeshError, PolyMesh};

/// Quantisation levels per axis used by the QuadLink paper.
pub const LEVELS: u32 = 1024;

/// The similarity transform `x' = (x − center) · scale` that maps a mesh's bounding box into
/// `[-1, 1]^3`: centred on the box centre, the largest extent scaled to exactly 2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    /// The bounding-box centre of the source.
    pub center: Point3<f64>,
    /// The uniform scale, `2 / largest extent`.
    pub scale: f64,
}

impl Normalization {
    /// The normalisation of a set of points.
    ///
    /// # Errors
    /// [`MeshError::Degenerate`] for no points or zero extent.
    pub fn of_points(points: &[Point3<f64>]) -> Result<Self, MeshError> {
        let Some(&first) = points.first() else {
            return Err(MeshError::Degenerate("cannot normalise an empty point set".into()));
        };
        let (lo, hi) = points.iter().fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
        let extent = (hi - lo).max();
        if extent <= 0.0 {
            return Err(MeshError::Degenerate("all points coincide: zero extent".into()));
        }
        Ok(Self { center: nalgebra::center(&lo, &hi), scale: 2.0 / extent })
    }

    /// The normalisation of a mesh's vertices.
    ///
    /// # Errors
    /// [`MeshError::Degenerate`] for no vertices or zero extent.
    pub fn of_mesh(mesh: &PolyMesh) -> Result<Self, MeshError> {
        Self::of_points(mesh.positions())
    }

    /// Maps a point into the normalised box.
    pub fn apply(&self, p: Point3<f64>) -> Point3<f64> {
        Point3::from((p - self.center) * self.scale)
    }

    /// Maps a normalised point back to the source frame.
    pub fn invert(&self, p: Point3<f64>) -> Point3<f64> {
        self.center + p.coords / self.scale
    }

    /// Maps a vector (a displacement, not a point) into the normalised frame.
    pub fn apply_vector(&self, v: Vector3<f64>) -> Vector3<f64> {
        v * self.scale
    }

    /// Returns the mesh mapped into the normalised box (normals unchanged: the map is a
    /// uniform scale and translation).
    ///
    /// # Errors
    /// Never for a valid mesh; kept fallible for overflowing coordinates.
    pub fn apply_mesh(&self, mesh: &PolyMesh) -> Result<PolyMesh, MeshError> {
        mesh.map_positions(|p| self.apply(p))
    }

    /// Returns the mesh mapped back to the source frame.
    ///
    /// # Errors
    /// Never for a valid mesh; kept fallible for overflowing coordinates.
    pub fn invert_mesh(&self, mesh: &PolyMesh) -> Result<PolyMesh, MeshError> {
        mesh.map_positions(|p| self.invert(p))
    }
}

/// Normalises a mesh into `[-1, 1]^3` and returns it with the transform (whose
/// [`Normalization::invert`] undoes it).
///
/// # Errors
/// [`MeshError::Degenerate`] for a mesh without vertices or with zero extent.
///
/// ```
/// use ql_mesh::{normalize, generators::{box_mesh, BoxParams}};
///
/// let b = box_mesh(&BoxParams { size: [4.0, 2.0, 1.0], segments: [1, 1, 1] })?;
/// let (unit, t) = normalize(&b)?;
/// let (lo, hi) = unit.bounding_box().unwrap();
/// assert_eq!((lo.x, hi.x), (-1.0, 1.0));
/// assert_eq!((lo.y, hi.y), (-0.5, 0.5));
/// assert_eq!(t.invert(unit.position(0)), b.position(0));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn normalize(mesh: &PolyMesh) -> Result<(PolyMesh, Normalization), MeshError> {
    let t = Normalization::of_mesh(mesh)?;
    Ok((t.apply_mesh(mesh)?, t))
}

/// Quantises one normalised coordinate to a level in `[0, levels)` (see the module docs for the
/// rounding rule). NaN maps to level 0.
///
/// ```
/// use ql_mesh::{quantize, dequantize, LEVELS};
/// assert_eq!(quantize(-1.0, LEVELS), 0);
/// assert_eq!(quantize(1.0, LEVELS), 1023);
/// assert_eq!(quantize(0.0, LEVELS), 512);
/// assert_eq!(dequantize(512, LEVELS), 1.0 / 1024.0);
/// ```
pub fn quantize(x: f64, levels: u32) -> u32 {
    let q = ((x + 1.0) * 0.5 * f64::from(levels)).floor();
    // `as` saturates (and maps NaN to 0), then the clamp keeps x = 1 in the last bin.
    (q as i64).clamp(0, i64::from(levels) - 1) as u32
}

/// The centre of level `q`'s bin in `[-1, 1]`.
pub fn dequantize(q: u32, levels: u32) -> f64 {
    (f64::from(q) + 0.5) * 2.0 / f64::from(levels) - 1.0
}

/// Quantises a normalised point per axis.
pub fn quantize_point(p: &Point3<f64>, levels: u32) -> [u32; 3] {
    [quantize(p.x, levels), quantize(p.y, levels), quantize(p.z, levels)]
}

/// The centre of a quantised point's cell.
pub fn dequantize_point(q: [u32; 3], levels: u32) -> Point3<f64> {
    Point3::new(dequantize(q[0], levels), dequantize(q[1], levels), dequantize(q[2], levels))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn round_trip_error_is_at_most_half_a_bin(x in -1.0f64..=1.0) {
            let q = quantize(x, LEVELS);
            prop_assert!(q < LEVELS);
            prop_assert!((dequantize(q, LEVELS) - x).abs() <= 1.0 / f64::from(LEVELS) + 1e-15);
        }

        #[test]
        fn quantize_is_monotone(a in -1.5f64..1.5, b in -1.5f64..1.5) {
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            prop_assert!(quantize(lo, LEVELS) <= quantize(hi, LEVELS));
        }

        #[test]
        fn levels_are_fixed_points(q in 0u32..LEVELS) {
            prop_assert_eq!(quantize(dequantize(q, LEVELS), LEVELS), q);
        }
    }

    #[test]
    fn out_of_box_values_clamp() {
        assert_eq!(quantize(-3.0, LEVELS), 0);
        assert_eq!(quantize(7.0, LEVELS), LEVELS - 1);
        assert_eq!(quantize(f64::NAN, LEVELS), 0);
    }
}
