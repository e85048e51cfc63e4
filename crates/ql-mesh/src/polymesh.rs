//! [`PolyMesh`]: a polygon soup with faces of any arity, stored compactly.

use nalgebra::{Point3, Vector3};

use crate::MeshError;

/// A polygon mesh: vertex positions, faces of any arity and optional per-vertex normals.
///
/// Faces are stored compactly as one index array plus offsets (`face_offsets[f]..face_offsets[f + 1]`
/// are the corners of face `f`), the layout OBJ, PLY and OFF files and the QuadLink model produce.
/// A `PolyMesh` holds no connectivity beyond the face lists: build a
/// [`HalfEdgeMesh`](crate::HalfEdgeMesh) for adjacency queries.
///
/// # Invariants
///
/// Every constructor checks, and returns a [`MeshError`] naming the element otherwise:
/// - every coordinate (and normal component) is finite;
/// - every face has at least 3 corners, every corner indexes an existing vertex, and no vertex
///   appears twice in one face (so a face has at least 3 distinct vertices and no zero-length edge);
/// - there are fewer than `u32::MAX` vertices and corners;
/// - normals, when present, are one per vertex.
///
/// Vertices referenced by no face are allowed (a point cloud is a `PolyMesh` without faces).
///
/// # Example
///
/// ```
/// use ql_mesh::PolyMesh;
/// use nalgebra::Point3;
///
/// let positions = vec![
///     Point3::new(0.0, 0.0, 0.0),
///     Point3::new(1.0, 0.0, 0.0),
///     Point3::new(1.0, 1.0, 0.0),
///     Point3::new(0.0, 1.0, 0.0),
///     Point3::new(2.0, 0.5, 0.0),
/// ];
/// let mesh = PolyMesh::new(positions, vec![vec![0, 1, 2, 3], vec![1, 4, 2]])?;
/// assert_eq!(mesh.n_faces(), 2);
/// assert_eq!(mesh.face(0), &[0, 1, 2, 3]);
/// assert_eq!(mesh.face_arity(1), 3);
///
/// // Bad input is an error naming the face, never a panic.
/// let err = PolyMesh::new(vec![Point3::origin(); 3], vec![vec![0, 1, 7]]).unwrap_err();
/// assert_eq!(err.to_string(), "face 0, corner 2: vertex index 7 is out of range (3 vertices)");
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PolyMesh {
    positions: Vec<Point3<f64>>,
    face_offsets: Vec<u32>,
    face_indices: Vec<u32>,
    normals: Option<Vec<Vector3<f64>>>,
}

impl PolyMesh {
    /// Builds a mesh from positions and one index list per face.
    ///
    /// # Errors
    /// Any violated invariant (see the type's docs).
    pub fn new(positions: Vec<Point3<f64>>, faces: Vec<Vec<u32>>) -> Result<Self, MeshError> {
        let n_corners: usize = faces.iter().map(Vec::len).sum();
        let mut face_offsets = Vec::with_capacity(faces.len() + 1);
        let mut face_indices = Vec::with_capacity(n_corners);
        face_offsets.push(0);
        for face in &faces {
            face_indices.extend_from_slice(face);
            let end = u32::try_from(face_indices.len()).map_err(|_| MeshError::TooLarge {
                what: "corners",
                count: n_corners,
            })?;
            face_offsets.push(end);
        }
        Self::from_flat(positions, face_offsets, face_indices, None)
    }

    /// Builds a mesh from the compact layout: `face_offsets` has one entry per face plus a
    /// final one, starts at 0 and never decreases; face `f` is
    /// `face_indices[face_offsets[f]..face_offsets[f + 1]]`.
    ///
    /// # Errors
    /// Any violated invariant (see the type's docs), or malformed offsets.
    pub fn from_flat(
        positions: Vec<Point3<f64>>,
        face_offsets: Vec<u32>,
        face_indices: Vec<u32>,
        normals: Option<Vec<Vector3<f64>>>,
    ) -> Result<Self, MeshError> {
        let mesh = Self { positions, face_offsets, face_indices, normals };
        mesh.validate()?;
        Ok(mesh)
    }

    /// A mesh of triangles from index triples.
    ///
    /// # Errors
    /// Any violated invariant (see the type's docs).
    pub fn from_triangles(positions: Vec<Point3<f64>>, triangles: &[[u32; 3]]) -> Result<Self, MeshError> {
        let face_offsets = (0..=triangles.len()).map(|i| 3 * i as u32).collect();
        let face_indices = triangles.iter().flatten().copied().collect();
        Self::from_flat(positions, face_offsets, face_indices, None)
    }

    /// Returns this mesh with per-vertex normals attached.
    ///
    /// # Errors
    /// [`MeshError::NormalCount`] unless there is one normal per vertex;
    /// [`MeshError::NonFiniteNormal`] for a NaN or infinite component.
    pub fn with_normals(mut self, normals: Vec<Vector3<f64>>) -> Result<Self, MeshError> {
        self.normals = Some(normals);
        self.validate()?;
        Ok(self)
    }

    /// Returns this mesh without normals.
    #[must_use]
    pub fn without_normals(mut self) -> Self {
        self.normals = None;
        self
    }

    /// Checks every invariant in O(V + corners). Constructors call it; tests that edit call it
    /// after every edit.
    ///
    /// # Errors
    /// The first violated invariant, naming the element.
    pub fn validate(&self) -> Result<(), MeshError> {
        let n_vertices = self.positions.len();
        if n_vertices >= u32::MAX as usize {
            return Err(MeshError::TooLarge { what: "vertices", count: n_vertices });
        }
        if self.face_indices.len() >= u32::MAX as usize {
            return Err(MeshError::TooLarge { what: "corners", count: self.face_indices.len() });
        }
        for (vertex, p) in self.positions.iter().enumerate() {
            if let Some(axis) = (0..3).find(|&a| !p[a].is_finite()) {
                return Err(MeshError::NonFinite { vertex, axis, value: p[axis] });
            }
        }
        if let Some(normals) = &self.normals {
            if normals.len() != n_vertices {
                return Err(MeshError::NormalCount { expected: n_vertices, got: normals.len() });
            }
            for (vertex, n) in normals.iter().enumerate() {
                if let Some(axis) = (0..3).find(|&a| !n[a].is_finite()) {
                    return Err(MeshError::NonFiniteNormal { vertex, axis, value: n[axis] });
                }
            }
        }
        let offsets = &self.face_offsets;
        if offsets.first() != Some(&0) {
            return Err(MeshError::BadOffsets { face: 0, reason: "the first offset must be 0" });
        }
        if *offsets.last().unwrap_or(&0) as usize != self.face_indices.len() {
            return Err(MeshError::BadOffsets {
                face: offsets.len().saturating_sub(1),
                reason: "the last offset must equal the number of corners",
            });
        }
        // A small scratch map from vertex to the last face that used it finds repeats in O(1).
        let mut last_seen = vec![u32::MAX; n_vertices];
        for face in 0..offsets.len() - 1 {
            let (start, end) = (offsets[face], offsets[face + 1]);
            if end < start {
                return Err(MeshError::BadOffsets { face, reason: "offsets must not decrease" });
            }
            let corners = &self.face_indices[start as usize..end as usize];
            if corners.len() < 3 {
                return Err(MeshError::TooFewCorners { face, n_corners: corners.len() });
            }
            for (corner, &index) in corners.iter().enumerate() {
                let Some(seen) = last_seen.get_mut(index as usize) else {
                    return Err(MeshError::IndexOutOfRange { face, corner, index, n_vertices });
                };
                if *seen == face as u32 {
                    return Err(MeshError::RepeatedVertex { face, corner, index });
                }
                *seen = face as u32;
            }
        }
        Ok(())
    }

    /// Number of vertices (referenced by a face or not).
    pub fn n_vertices(&self) -> usize {
        self.positions.len()
    }

    /// Number of faces.
    pub fn n_faces(&self) -> usize {
        self.face_offsets.len() - 1
    }

    /// Total number of face corners (the sum of all face arities).
    pub fn n_corners(&self) -> usize {
        self.face_indices.len()
    }

    /// All vertex positions.
    pub fn positions(&self) -> &[Point3<f64>] {
        &self.positions
    }

    /// The position of vertex `v`.
    ///
    /// # Panics
    /// If `v` is out of range (a programmer error: indices from this mesh are always in range).
    pub fn position(&self, v: u32) -> Point3<f64> {
        self.positions[v as usize]
    }

    /// Per-vertex normals, if the mesh has them.
    pub fn normals(&self) -> Option<&[Vector3<f64>]> {
        self.normals.as_deref()
    }

    /// The vertex indices of face `f`, in order.
    ///
    /// # Panics
    /// If `f >= n_faces()`.
    pub fn face(&self, f: usize) -> &[u32] {
        let (start, end) = (self.face_offsets[f] as usize, self.face_offsets[f + 1] as usize);
        &self.face_indices[start..end]
    }

    /// The number of corners of face `f`.
    ///
    /// # Panics
    /// If `f >= n_faces()`.
    pub fn face_arity(&self, f: usize) -> usize {
        (self.face_offsets[f + 1] - self.face_offsets[f]) as usize
    }

    /// Iterates over all faces as index slices.
    pub fn faces(&self) -> impl ExactSizeIterator<Item = &[u32]> + '_ {
        self.face_offsets.windows(2).map(|w| &self.face_indices[w[0] as usize..w[1] as usize])
    }

    /// The compact face layout: offsets (one per face plus one) and the concatenated indices.
    pub fn face_layout(&self) -> (&[u32], &[u32]) {
        (&self.face_offsets, &self.face_indices)
    }

    /// The positions of face `f`'s corners, in order.
    pub fn face_positions(&self, f: usize) -> Vec<Point3<f64>> {
        self.face(f).iter().map(|&v| self.positions[v as usize]).collect()
    }

    /// Returns a copy with every position mapped by `map` (faces and normals unchanged).
    ///
    /// # Errors
    /// [`MeshError::NonFinite`] if `map` produces a non-finite coordinate.
    pub fn map_positions(&self, map: impl Fn(Point3<f64>) -> Point3<f64>) -> Result<Self, MeshError> {
        let mut out = self.clone();
        for p in &mut out.positions {
            *p = map(*p);
        }
        out.validate()?;
        Ok(out)
    }

    /// Axis-aligned bounding box `(min, max)` of all vertices, or `None` without vertices.
    pub fn bounding_box(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))))
    }
}
