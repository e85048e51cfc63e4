//! A content fingerprint of a mesh for de-duplicating datasets, and seeded random rotations.
//!
//! [`fingerprint`] hashes what a model would see of a mesh: its faces as cycles of quantised
//! corner positions in the mesh's own `[-1, 1]^3` frame ([`Normalization`], [`LEVELS`]
//! levels). It does not depend on the order of vertices or faces, on which corner a face starts
//! at, on its orientation, on unused or duplicated vertices, or on the mesh's position and scale.
//! Two meshes with equal fingerprints are the same shape at the codec's resolution (up to a
//! 64-bit hash collision); a rotated copy is a different shape.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion};

use crate::{LEVELS, MeshError, Normalization, PolyMesh, Rng, quantize_point};

/// The fingerprint of `mesh` (see the module docs); `None` for a mesh without faces or of zero
/// extent, which has no frame to quantise in.
///
/// ```
/// use ql_mesh::{fingerprint, generators::{box_mesh, BoxParams}};
///
/// let a = box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [2, 1, 1] })?;
/// // Moved, scaled and with its faces listed backwards: the same shape.
/// let moved = a.map_positions(|p| (p * 3.0) + ql_mesh::nalgebra::Vector3::new(5.0, 0.0, 0.0))?;
/// let mut faces: Vec<Vec<u32>> = moved.faces().map(<[u32]>::to_vec).collect();
/// faces.reverse();
/// let backwards = ql_mesh::PolyMesh::new(moved.positions().to_vec(), faces)?;
/// assert_eq!(fingerprint(&a), fingerprint(&backwards));
/// let b = box_mesh(&BoxParams { size: [2.0, 1.0, 1.0], segments: [1, 2, 1] })?;
/// assert_ne!(fingerprint(&a), fingerprint(&b));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn fingerprint(mesh: &PolyMesh) -> Option<u64> {
    if mesh.n_faces() == 0 {
        return None;
    }
    let frame = Normalization::of_mesh(mesh).ok()?;
    let cells: Vec<[u32; 3]> = mesh.positions().iter().map(|&p| quantize_point(&frame.apply(p), LEVELS)).collect();
    let mut faces: Vec<Vec<[u32; 3]>> = mesh.faces().map(|f| canonical_cycle(f.iter().map(|&v| cells[v as usize]).collect())).collect();
    faces.sort_unstable();
    let mut h = Fnv::default();
    h.word(faces.len() as u64);
    for face in &faces {
        h.word(face.len() as u64);
        for c in face {
            h.word(u64::from(c[0]) | (u64::from(c[1]) << 21) | (u64::from(c[2]) << 42));
        }
    }
    Some(h.0)
}

/// The smallest of a cycle's rotations, read either way round. Candidates are compared in
/// place; only the winner is built.
fn canonical_cycle(cycle: Vec<[u32; 3]>) -> Vec<[u32; 3]> {
    let n = cycle.len();
    let at = |start: usize, backwards: bool, i: usize| if backwards { cycle[(start + n - i) % n] } else { cycle[(start + i) % n] };
    let mut best = (0, false);
    for backwards in [false, true] {
        for start in 0..n {
            let candidate = (0..n).map(|i| at(start, backwards, i));
            if candidate.lt((0..n).map(|i| at(best.0, best.1, i))) {
                best = (start, backwards);
            }
        }
    }
    (0..n).map(|i| at(best.0, best.1, i)).collect()
}

/// 64-bit FNV-1a over little-endian words: fixed by its definition, unlike `std`'s hashers,
/// so fingerprints stay comparable across releases and platforms.
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// A rotation drawn uniformly from SO(3) with the seeded [`Rng`] (Shoemake's method: a unit
/// quaternion from three uniform numbers).
///
/// ```
/// let r = ql_mesh::random_rotation(3);
/// assert!((r.determinant() - 1.0).abs() < 1e-12);
/// assert!((r * r.transpose() - ql_mesh::nalgebra::Matrix3::identity()).norm() < 1e-12);
/// assert_eq!(r, ql_mesh::random_rotation(3));
/// ```
pub fn random_rotation(seed: u64) -> Matrix3<f64> {
    let mut rng = Rng::seed_from_u64(seed);
    let (u1, u2, u3) = (rng.next_f64(), rng.next_f64(), rng.next_f64());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = Quaternion::new(b * (tau * u3).cos(), a * (tau * u2).sin(), a * (tau * u2).cos(), b * (tau * u3).sin());
    UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner()
}

/// `mesh` rotated by [`random_rotation`]`(seed)` about the origin.
///
/// # Errors
/// Only if the rotated positions are not finite (they are whenever the input's are).
pub fn rotate_randomly(mesh: &PolyMesh, seed: u64) -> Result<PolyMesh, MeshError> {
    let r = random_rotation(seed);
    let rotated = mesh.map_positions(|p| r * p)?;
    match mesh.normals() {
        Some(normals) => rotated.with_normals(normals.iter().map(|n| r * n).collect()),
        None => Ok(rotated),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generators::{GoldbergParams, TorusParams, goldberg, torus};

    #[test]
    fn fingerprint_ignores_order_start_orientation_and_unused_vertices() {
        let m = torus(&TorusParams { major_radius: 1.0, minor_radius: 0.3, major_segments: 8, minor_segments: 5 }).unwrap();
        let fp = fingerprint(&m);
        assert!(fp.is_some());
        // Vertices listed in reverse, an unused vertex appended, each face started one corner
        // later and every other face reversed.
        let n = m.n_vertices() as u32;
        let mut positions: Vec<_> = m.positions().iter().rev().copied().collect();
        positions.push(nalgebra::Point3::new(0.1, 0.2, 0.0));
        let faces: Vec<Vec<u32>> = m
            .faces()
            .enumerate()
            .map(|(i, f)| {
                let mut g: Vec<u32> = f.iter().map(|&v| n - 1 - v).collect();
                g.rotate_left(1);
                if i % 2 == 0 {
                    g.reverse();
                }
                g
            })
            .collect();
        assert_eq!(fingerprint(&PolyMesh::new(positions, faces).unwrap()), fp);
    }

    #[test]
    fn fingerprint_tells_shapes_apart() {
        let a = goldberg(&GoldbergParams { m: 2, n: 0 }).unwrap();
        let b = goldberg(&GoldbergParams { m: 1, n: 1 }).unwrap();
        assert_ne!(fingerprint(&a), fingerprint(&b));
        // A rotated copy is another shape; the same rotation is the same shape.
        assert_ne!(fingerprint(&rotate_randomly(&a, 1).unwrap()), fingerprint(&a));
        assert_eq!(fingerprint(&rotate_randomly(&a, 1).unwrap()), fingerprint(&rotate_randomly(&a, 1).unwrap()));
        // One face dropped.
        let faces: Vec<Vec<u32>> = a.faces().skip(1).map(<[u32]>::to_vec).collect();
        assert_ne!(fingerprint(&PolyMesh::new(a.positions().to_vec(), faces).unwrap()), fingerprint(&a));
        assert_eq!(fingerprint(&PolyMesh::new(a.positions().to_vec(), Vec::new()).unwrap()), None);
    }

    #[test]
    fn random_rotations_are_rotations_and_spread_out() {
        let mut mean = nalgebra::Vector3::zeros();
        for seed in 0..2000 {
            let r = random_rotation(seed);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            mean += r * nalgebra::Vector3::z();
        }
        // Uniform rotations send z to a uniform direction: the mean of 2,000 is near 0
        // (standard error about 0.013 per axis).
        assert!((mean / 2000.0).norm() < 0.08, "{mean:?}");
    }
}
