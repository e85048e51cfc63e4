//! Goldberg polyhedra GP(m, n), built as in the QuadLink paper's appendix C.4.

use std::collections::HashMap;

use nalgebra::Point3;

use super::hull::convex_hull;
use crate::{HalfEdgeMesh, MeshError, PolyMesh, VertexId};

/// Parameters of the Goldberg polyhedron GP(m, n), with `m ≥ n ≥ 0` and `m ≥ 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GoldbergParams {
    /// First frequency.
    pub m: u32,
    /// Second frequency (`n ≤ m`).
    pub n: u32,
}

impl GoldbergParams {
    /// The triangulation number `T = m² + mn + n²`.
    pub fn t(&self) -> u64 {
        let (m, n) = (u64::from(self.m), u64::from(self.n));
        m * m + m * n + n * n
    }
}

/// The Goldberg polyhedron GP(m, n) on the unit sphere: `V = 20T`, `E = 30T`,
/// `F = 10T + 2` faces, exactly 12 pentagons and `10T − 10` hexagons.
///
/// The construction follows the paper: the lattice points `(a, b)` of the Goldberg triangle,
/// `(m+n)a + nb ≥ 0`, `mb − na ≥ 0`, `T − ma − (m+n)b ≥ 0`, are mapped by barycentric
/// interpolation onto each of the 20 faces of an icosahedron and projected radially onto the
/// unit sphere; points shared by neighbouring faces are merged; the convex hull of the result
/// is the geodesic triangulation (which resolves the class-III connectivity for `n ≠ 0`); its
/// topological dual is the Goldberg polyhedron, each dual vertex the radially projected centroid
/// of its hull triangle. Faces are wound counter-clockwise seen from outside.
///
/// # Errors
/// [`MeshError::InvalidParameter`] unless `m ≥ n` and `m ≥ 1`, or if `T > 100 000` (the hull is
/// O(T²)).
///
/// ```
/// use ql_mesh::generators::{goldberg, GoldbergParams};
///
/// let gp = goldberg(&GoldbergParams { m: 2, n: 1 })?; // T = 7
/// assert_eq!(gp.n_vertices(), 140);
/// assert_eq!(gp.n_faces(), 72);
/// assert_eq!(gp.faces().filter(|f| f.len() == 5).count(), 12);
/// assert_eq!(gp.faces().filter(|f| f.len() == 6).count(), 60);
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn goldberg(p: &GoldbergParams) -> Result<PolyMesh, MeshError> {
    if p.m < p.n {
        return Err(MeshError::invalid("n", format!("GP(m, n) needs m ≥ n, got m = {}, n = {}", p.m, p.n)));
    }
    if p.m == 0 {
        return Err(MeshError::invalid("m", "GP(0, 0) is not a polyhedron: m must be at least 1"));
    }
    let t = p.t();
    if t > 100_000 {
        return Err(MeshError::invalid("m", format!("T = {t} exceeds the supported 100000")));
    }
    let points = geodesic_points(p);
    let expected = 10 * t as usize + 2;
    if points.len() != expected {
        return Err(MeshError::Degenerate(format!(
            "GP({}, {}): {} distinct lattice points instead of 10T + 2 = {expected}",
            p.m,
            p.n,
            points.len()
        )));
    }
    let triangles = convex_hull(&points)?;
    let geodesic = PolyMesh::from_triangles(points, &triangles)?;
    dual(&geodesic)
}

/// The 12 vertices and 20 outward faces of the unit icosahedron.
fn icosahedron() -> ([Point3<f64>; 12], [[usize; 3]; 20]) {
    let phi = f64::midpoint(1.0, 5f64.sqrt());
    let raw = [
        (-1.0, phi, 0.0),
        (1.0, phi, 0.0),
        (-1.0, -phi, 0.0),
        (1.0, -phi, 0.0),
        (0.0, -1.0, phi),
        (0.0, 1.0, phi),
        (0.0, -1.0, -phi),
        (0.0, 1.0, -phi),
        (phi, 0.0, -1.0),
        (phi, 0.0, 1.0),
        (-phi, 0.0, -1.0),
        (-phi, 0.0, 1.0),
    ];
    let verts = raw.map(|(x, y, z)| Point3::from(nalgebra::Vector3::new(x, y, z).normalize()));
    let faces = [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ];
    (verts, faces)
}

/// The distinct lattice points of all 20 Goldberg triangles on the unit sphere.
fn geodesic_points(p: &GoldbergParams) -> Vec<Point3<f64>> {
    let (m, n) = (i64::from(p.m), i64::from(p.n));
    let t = m * m + m * n + n * n;
    let (verts, faces) = icosahedron();
    // Merge points that several faces share (edges and corners) on a fine grid; neighbours are
    // at least ~1/√T apart, far above the grid.
    const CELL: f64 = 1e-7;
    let mut index: HashMap<[i64; 3], u32> = HashMap::new();
    let mut points = Vec::with_capacity(10 * t as usize + 2);
    let key = |q: &Point3<f64>| [q.x, q.y, q.z].map(|c| (c / CELL).round() as i64);
    for face in faces {
        let [v0, v1, v2] = face.map(|i| verts[i].coords);
        for a in -n..=m {
            for b in 0..=m + n {
                let (s_num, t_num) = ((m + n) * a + n * b, m * b - n * a);
                if s_num < 0 || t_num < 0 || t - m * a - (m + n) * b < 0 {
                    continue;
                }
                let (s, u) = (s_num as f64 / t as f64, t_num as f64 / t as f64);
                let q = Point3::from((v0 * (1.0 - s - u) + v1 * s + v2 * u).normalize());
                let k = key(&q);
                let known = (-1..=1).flat_map(|dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| [dx, dy, dz])))
                    .find_map(|d| index.get(&[k[0] + d[0], k[1] + d[1], k[2] + d[2]]));
                if known.is_none() {
                    index.insert(k, points.len() as u32);
                    points.push(q);
                }
            }
        }
    }
    points
}

/// The topological dual of a closed, manifold, outward-wound triangle mesh on the unit sphere.
fn dual(tri: &PolyMesh) -> Result<PolyMesh, MeshError> {
    let he = HalfEdgeMesh::build(tri);
    if he.n_boundary_edges() > 0 || !he.nonmanifold_edges().is_empty() || !he.orientation_conflicts().is_empty() {
        return Err(MeshError::Degenerate("the geodesic hull is not a closed manifold".into()));
    }
    let positions: Vec<Point3<f64>> = tri
        .faces()
        .map(|f| {
            let c = (tri.position(f[0]).coords + tri.position(f[1]).coords + tri.position(f[2]).coords) / 3.0;
            Point3::from(c.normalize())
        })
        .collect();
    // Rotating h -> twin(prev(h)) visits the faces around a vertex counter-clockwise seen from
    // outside, which is the dual face's outward winding.
    let faces = (0..tri.n_vertices() as u32)
        .map(|v| he.vertex_faces(VertexId(v)).map(|f| f.0).collect::<Vec<_>>())
        .collect();
    PolyMesh::new(positions, faces)
}

/// A class-I geodesic sphere: each icosahedron face cut into `frequency²` triangles, the
/// points projected radially onto the unit sphere. `20·f²` nearly equilateral triangles,
/// `10·f² + 2` vertices, wound outward; built directly in O(f²) (no hull), so it scales to
/// millions of triangles.
///
/// # Errors
/// [`MeshError::InvalidParameter`] for `frequency` 0 or above 2000.
///
/// ```
/// use ql_mesh::generators::geodesic_sphere;
/// let s = geodesic_sphere(4)?;
/// assert_eq!((s.n_vertices(), s.n_faces()), (162, 320));
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn geodesic_sphere(frequency: u32) -> Result<PolyMesh, MeshError> {
    if frequency == 0 || frequency > 2000 {
        return Err(MeshError::invalid("frequency", format!("{frequency} is outside 1..=2000")));
    }
    let f = frequency as usize;
    let (verts, faces) = icosahedron();
    // Lattice points shared by faces are identified by exact integer keys: a point on the
    // icosahedron edge (a, b) at step k is keyed by the sorted pair of corner indices and k.
    let mut index: HashMap<(usize, usize, usize, usize, usize), u32> = HashMap::new();
    let mut positions = Vec::with_capacity(10 * f * f + 2);
    let mut tris = Vec::with_capacity(20 * f * f);
    for face in faces {
        let [c0, c1, c2] = face;
        let [v0, v1, v2] = face.map(|i| verts[i].coords);
        let mut local = vec![u32::MAX; (f + 1) * (f + 2) / 2];
        let slot = |i: usize, j: usize| i * (2 * f + 3 - i) / 2 + j;
        for i in 0..=f {
            for j in 0..=f - i {
                // Barycentric (f − i − j, i, j) / f over (c0, c1, c2).
                let k = f - i - j;
                let mut bary = vec![(c0, k), (c1, i), (c2, j)];
                bary.retain(|&(_, w)| w > 0);
                bary.sort_unstable();
                let key = match bary.as_slice() {
                    [(a, _)] => (*a, *a, *a, 0, 0),
                    [(a, wa), (b, _)] => (*a, *b, usize::MAX, *wa, 0),
                    _ => (c0, c1, c2, i, j),
                };
                let id = *index.entry(key).or_insert_with(|| {
                    let p = (v0 * k as f64 + v1 * i as f64 + v2 * j as f64) / f as f64;
                    positions.push(Point3::from(p.normalize()));
                    (positions.len() - 1) as u32
                });
                local[slot(i, j)] = id;
            }
        }
        for i in 0..f {
            for j in 0..f - i {
                tris.push([local[slot(i, j)], local[slot(i + 1, j)], local[slot(i, j + 1)]]);
                if i + j + 1 < f {
                    tris.push([local[slot(i + 1, j)], local[slot(i + 1, j + 1)], local[slot(i, j + 1)]]);
                }
            }
        }
    }
    PolyMesh::from_triangles(positions, &tris)
}
