//! Mesh quality figures artists ask for: valences and singular vertices, angles, aspect
//! ratios, planarity, flipped faces, watertight and manifold flags.

use std::collections::VecDeque;

use ql_mesh::edges::{EdgeTable, corner_faces, same_direction, side_vertices};
use ql_mesh::{PolyMesh, interior_angles, planarity_deviation};

/// Order statistics of a per-face quantity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    /// Smallest value.
    pub min: f64,
    /// Mean.
    pub mean: f64,
    /// Median (the lower middle element).
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

impl Summary {
    /// `None` for an empty set. NaN values are ignored.
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Self {
            min: v[0],
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: v[(v.len() - 1) / 2],
            p95: rank(0.95),
            max: v[v.len() - 1],
        })
    }
}

/// Quality figures of one mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct Quality {
    /// Faces.
    pub n_faces: usize,
    /// Vertices used by a face.
    pub n_vertices: usize,
    /// Faces with 3, 4 and 5+ corners.
    pub triangles: usize,
    /// Faces with 4 corners.
    pub quads: usize,
    /// Faces with 5 or more corners.
    pub ngons: usize,
    /// `valence_histogram[k]` = used vertices with `k` distinct neighbours.
    pub valence_histogram: Vec<usize>,
    /// Interior vertices whose valence is not 4 (the quad-mesh singularities).
    pub singular_interior: usize,
    /// Boundary vertices whose valence is not 3 (a straight quad boundary has valence 3).
    pub singular_boundary: usize,
    /// Smallest interior angle of any face, degrees (`None` without faces).
    pub min_angle_deg: Option<f64>,
    /// Largest interior angle of any face, degrees.
    pub max_angle_deg: Option<f64>,
    /// Aspect ratio per face: longest edge / shortest edge (infinite for a zero-length edge).
    pub aspect_ratio: Option<Summary>,
    /// Planarity per non-triangle face: largest corner distance from the Newell plane, divided
    /// by the face's mean edge length (scale-free; 0 for planar faces).
    pub planarity: Option<Summary>,
    /// Faces whose orientation disagrees with the majority of their connected component
    /// (orientation is propagated across edges with exactly two faces; a non-orientable
    /// component counts its minority side).
    pub flipped_faces: usize,
    /// Edges with one face.
    pub boundary_edges: usize,
    /// Edges with three or more faces.
    pub nonmanifold_edges: usize,
    /// Vertices whose faces do not form one fan (connected across edges with exactly two
    /// faces, whatever their orientation: an orientation flip is counted in `flipped_faces`,
    /// not here).
    pub nonmanifold_vertices: usize,
    /// No boundary edge, no non-manifold edge, no orientation conflict.
    pub watertight: bool,
    /// No non-manifold edge and no non-manifold vertex.
    pub manifold: bool,
}

/// Computes [`Quality`].
///
/// ```
/// use ql_eval::quality;
/// use ql_mesh::generators::{box_mesh, BoxParams};
/// let q = quality(&box_mesh(&BoxParams { size: [1.0, 2.0, 3.0], segments: [2, 2, 2] })?);
/// assert!(q.watertight && q.manifold);
/// assert_eq!((q.singular_interior, q.flipped_faces), (8, 0)); // the 8 corners have valence 3
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn quality(mesh: &PolyMesh) -> Quality {
    let corners = corner_faces(mesh);
    let table = EdgeTable::build(mesh, &corners);

    // Valence (distinct neighbours), boundary flags and edge kinds from the one edge table
    // (the same classification `mesh_stats` makes).
    let mut valence = vec![0usize; mesh.n_vertices()];
    let mut on_boundary = vec![false; mesh.n_vertices()];
    let (mut boundary_edges, mut nonmanifold_edges, mut orientation_conflicts) = (0, 0, 0);
    for e in 0..table.n_edges() {
        let group = table.group(e);
        let (a, b) = side_vertices(mesh, &corners, group[0].corner_idx);
        valence[a as usize] += 1;
        valence[b as usize] += 1;
        if group.len() != 2 {
            on_boundary[a as usize] = true;
            on_boundary[b as usize] = true;
        }
        match group {
            [_] => boundary_edges += 1,
            [s, t] => {
                orientation_conflicts += usize::from(same_direction(mesh, &corners, s, t));
            }
            _ => nonmanifold_edges += 1,
        }
    }
    let arity = |k: usize| mesh.faces().filter(|f| f.len() == k).count();
    let mut histogram = Vec::new();
    let (mut singular_interior, mut singular_boundary, mut used) = (0, 0, 0);
    for (v, &k) in valence.iter().enumerate() {
        if k == 0 {
            continue;
        }
        used += 1;
        if histogram.len() <= k {
            histogram.resize(k + 1, 0);
        }
        histogram[k] += 1;
        if on_boundary[v] {
            singular_boundary += usize::from(k != 3);
        } else {
            singular_interior += usize::from(k != 4);
        }
    }

    let (mut amin, mut amax) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut aspect = Vec::with_capacity(mesh.n_faces());
    let mut planarity = Vec::new();
    for f in 0..mesh.n_faces() {
        let p = mesh.face_positions(f);
        for a in interior_angles(&p) {
            amin = amin.min(a);
            amax = amax.max(a);
        }
        let lens: Vec<f64> = (0..p.len())
            .map(|i| (p[(i + 1) % p.len()] - p[i]).norm())
            .collect();
        let (lo, hi) = lens.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &l| {
            (lo.min(l), hi.max(l))
        });
        aspect.push(if lo > 0.0 { hi / lo } else { f64::INFINITY });
        if p.len() > 3 {
            let mean = lens.iter().sum::<f64>() / lens.len() as f64;
            planarity.push(if mean > 0.0 {
                planarity_deviation(&p) / mean
            } else {
                0.0
            });
        }
    }
    let has_faces = mesh.n_faces() > 0;
    let nonmanifold_vertices = nonmanifold_vertices(mesh, &corners, &table);
    Quality {
        n_faces: mesh.n_faces(),
        n_vertices: used,
        triangles: arity(3),
        quads: arity(4),
        ngons: mesh.faces().filter(|f| f.len() > 4).count(),
        valence_histogram: histogram,
        singular_interior,
        singular_boundary,
        min_angle_deg: (has_faces && amin.is_finite()).then(|| amin.to_degrees()),
        max_angle_deg: (has_faces && amax.is_finite()).then(|| amax.to_degrees()),
        aspect_ratio: Summary::of(&aspect),
        planarity: Summary::of(&planarity),
        flipped_faces: flipped_faces(mesh, &corners, &table),
        boundary_edges,
        nonmanifold_edges,
        nonmanifold_vertices,
        watertight: boundary_edges == 0 && nonmanifold_edges == 0 && orientation_conflicts == 0,
        manifold: nonmanifold_edges == 0 && nonmanifold_vertices == 0,
    }
}

/// Breadth-first orientation propagation: across a two-sided edge, a neighbour keeps the
/// parity of its parent if the two sides run opposite ways, else flips it. Per component the
/// minority parity is counted as flipped (ties count the side without the seed face).
fn flipped_faces(mesh: &PolyMesh, corners: &[u32], table: &EdgeTable) -> usize {
    let n = mesh.n_faces();
    // Adjacency: for each face, (neighbour, same_direction) over two-sided edges.
    let mut adjacency: Vec<Vec<(u32, bool)>> = vec![Vec::new(); n];
    for e in 0..table.n_edges() {
        let [s, t] = table.group(e) else { continue };
        let (fs, ft) = (
            corners[s.corner_idx as usize],
            corners[t.corner_idx as usize],
        );
        if fs == ft {
            continue;
        }
        let same = same_direction(mesh, corners, s, t);
        adjacency[fs as usize].push((ft, same));
        adjacency[ft as usize].push((fs, same));
    }
    let mut parity: Vec<Option<bool>> = vec![None; n];
    let mut flipped = 0;
    let mut queue = VecDeque::new();
    for seed in 0..n {
        if parity[seed].is_some() {
            continue;
        }
        parity[seed] = Some(false);
        queue.push_back(seed);
        let (mut count, mut odd) = (0usize, 0usize);
        while let Some(f) = queue.pop_front() {
            let p = parity[f].unwrap_or(false);
            count += 1;
            odd += usize::from(p);
            for &(g, same) in &adjacency[f] {
                if parity[g as usize].is_none() {
                    parity[g as usize] = Some(p ^ same);
                    queue.push_back(g as usize);
                }
            }
        }
        flipped += odd.min(count - odd);
    }
    flipped
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

/// Vertices whose corners fall into more than one fan: corners of the same vertex are joined
/// across every edge with exactly two faces (union-find over corners).
fn nonmanifold_vertices(mesh: &PolyMesh, corners: &[u32], table: &EdgeTable) -> usize {
    let (offsets, indices) = mesh.face_layout();
    let next = |c: u32| {
        let f = corners[c as usize] as usize;
        if c + 1 == offsets[f + 1] {
            offsets[f]
        } else {
            c + 1
        }
    };
    let mut parent: Vec<u32> = (0..indices.len() as u32).collect();
    for e in 0..table.n_edges() {
        let [s, t] = table.group(e) else { continue };
        // The corners of each endpoint on both sides.
        let (cs, ct) = (s.corner_idx, t.corner_idx);
        let (s_from, s_to) = (cs, next(cs));
        let (t_from, t_to) = (ct, next(ct));
        let pairs = if indices[s_from as usize] == indices[t_from as usize] {
            [(s_from, t_from), (s_to, t_to)]
        } else {
            [(s_from, t_to), (s_to, t_from)]
        };
        for (a, b) in pairs {
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent[ra as usize] = rb;
            }
        }
    }
    // One root per vertex is a single fan.
    let mut root_of: Vec<u32> = vec![u32::MAX; mesh.n_vertices()];
    let mut bad = vec![false; mesh.n_vertices()];
    for c in 0..indices.len() as u32 {
        let v = indices[c as usize] as usize;
        let r = find(&mut parent, c);
        if root_of[v] == u32::MAX {
            root_of[v] = r;
        } else if root_of[v] != r {
            bad[v] = true;
        }
    }
    bad.iter().filter(|&&b| b).count()
}
