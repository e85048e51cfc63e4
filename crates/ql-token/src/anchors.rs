//! Anchors: the quantised vertices and face centroids of a mesh.

use ql_mesh::{PolyMesh, quantize, vertex_centroid};

use crate::{LEVELS, TokenError};

/// A quantised point: one level in `[0, 1024)` per axis.
///
/// Ordered lexicographically by (z, y, x), the order anchors are written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct QPoint {
    /// Level along z.
    pub z: u16,
    /// Level along y.
    pub y: u16,
    /// Level along x.
    pub x: u16,
}

impl QPoint {
    /// The packed sort key `z·2^20 + y·2^10 + x`, which orders points by (z, y, x).
    pub fn key(self) -> u32 {
        (u32::from(self.z) << 20) | (u32::from(self.y) << 10) | u32::from(self.x)
    }

    /// The point with a packed key.
    pub fn from_key(key: u32) -> Self {
        Self { z: (key >> 20) as u16, y: ((key >> 10) & 0x3ff) as u16, x: (key & 0x3ff) as u16 }
    }

    /// The levels in sequence order `[z, y, x]`.
    pub fn zyx(self) -> [u16; 3] {
        [self.z, self.y, self.x]
    }

    /// The centre of this point's cell in `[-1, 1]^3`, as `[x, y, z]`.
    pub fn dequantize(self) -> [f64; 3] {
        [self.x, self.y, self.z].map(|q| ql_mesh::dequantize(u32::from(q), LEVELS))
    }
}

impl PartialOrd for QPoint {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for QPoint {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.key().cmp(&other.key())
    }
}

/// The anchors of a mesh (or decoded from tokens): each set sorted by (z, y, x) and free of
/// duplicates.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Anchors {
    /// Quantised vertices.
    pub vertices: Vec<QPoint>,
    /// Quantised face centroids.
    pub centroids: Vec<QPoint>,
}

/// How many anchors quantisation merged.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Collapsed {
    /// Vertices that fell into an already occupied cell.
    pub vertices: usize,
    /// Centroids that fell into an already occupied cell.
    pub centroids: usize,
}

impl Collapsed {
    /// Both counts together.
    pub fn total(self) -> usize {
        self.vertices + self.centroids
    }
}

/// The anchors of a mesh already normalised to `[-1, 1]^3`: every vertex and every face's
/// vertex-mean centroid, quantised with `ql_mesh::quantize` (1024 levels), sorted by (z, y, x)
/// and de-duplicated per set.
///
/// # Errors
/// [`TokenError::OutOfBox`] if a vertex lies outside `[-1, 1]^3` (by more than `1e-9`):
/// quantisation would clamp it silently, so the caller must normalise first.
pub fn anchors_of(mesh: &PolyMesh) -> Result<(Anchors, Collapsed), TokenError> {
    for (vertex, p) in mesh.positions().iter().enumerate() {
        if let Some(axis) = (0..3).find(|&a| p[a].abs() > 1.0 + 1e-9) {
            return Err(TokenError::OutOfBox { vertex, axis, value: p[axis].to_string() });
        }
    }
    let q = |p: ql_mesh::nalgebra::Point3<f64>| {
        let c = |v: f64| quantize(v, LEVELS) as u16;
        QPoint { x: c(p.x), y: c(p.y), z: c(p.z) }
    };
    let mut vertices: Vec<u32> = mesh.positions().iter().map(|&p| q(p).key()).collect();
    let mut scratch = Vec::with_capacity(mesh.n_corners().max(3));
    let mut centroids: Vec<u32> = mesh
        .faces()
        .map(|f| {
            scratch.clear();
            scratch.extend(f.iter().map(|&v| mesh.position(v)));
            q(vertex_centroid(&scratch)).key()
        })
        .collect();
    let n = (vertices.len(), centroids.len());
    sort_dedup(&mut vertices);
    sort_dedup(&mut centroids);
    let collapsed = Collapsed { vertices: n.0 - vertices.len(), centroids: n.1 - centroids.len() };
    let unpack = |keys: Vec<u32>| keys.into_iter().map(QPoint::from_key).collect();
    Ok((Anchors { vertices: unpack(vertices), centroids: unpack(centroids) }, collapsed))
}

/// Sorts packed keys and removes duplicates: an LSD radix sort (three passes of 10 bits) for
/// large inputs, the standard library's sort for small ones.
pub(crate) fn sort_dedup(keys: &mut Vec<u32>) {
    if keys.len() < 256 {
        keys.sort_unstable();
    } else {
        radix_sort_30(keys);
    }
    keys.dedup();
}

/// LSD radix sort of 30-bit keys.
fn radix_sort_30(keys: &mut Vec<u32>) {
    let mut buf = vec![0u32; keys.len()];
    for pass in 0..3 {
        let shift = 10 * pass;
        let mut counts = [0usize; 1025];
        for &k in keys.iter() {
            counts[((k >> shift) & 0x3ff) as usize + 1] += 1;
        }
        for i in 0..1024 {
            counts[i + 1] += counts[i];
        }
        for &k in keys.iter() {
            let slot = &mut counts[((k >> shift) & 0x3ff) as usize];
            buf[*slot] = k;
            *slot += 1;
        }
        std::mem::swap(keys, &mut buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The radix sort (the optimised path) agrees with the standard sort (the reference).
        #[test]
        fn radix_matches_std_sort(mut keys in proptest::collection::vec(0u32..(1 << 30), 0..3000)) {
            let mut reference = keys.clone();
            reference.sort_unstable();
            reference.dedup();
            sort_dedup(&mut keys);
            prop_assert_eq!(keys, reference);
        }
    }

    #[test]
    fn keys_order_by_z_then_y_then_x() {
        let a = QPoint { z: 1, y: 0, x: 0 };
        let b = QPoint { z: 0, y: 1023, x: 1023 };
        assert!(b < a);
        assert_eq!(QPoint::from_key(a.key()), a);
    }
}
