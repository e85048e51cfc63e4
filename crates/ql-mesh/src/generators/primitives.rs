//! Quad-dominant primitives.

use std::collections::HashMap;
use std::f64::consts::TAU;

use nalgebra::{Point2, Point3};

use crate::triangulate::triangulate_polygon;
use crate::{MeshError, PolyMesh};

/// An axis-aligned box centred at the origin, each side a grid of quads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxParams {
    /// Edge lengths along x, y, z (each > 0).
    pub size: [f64; 3],
    /// Quad counts along x, y, z (each ≥ 1), independent per axis.
    pub segments: [u32; 3],
}

/// A box of `2(nx·ny + ny·nz + nz·nx)` quads, watertight (shared vertices along its edges).
///
/// # Errors
/// A size that is not positive and finite, or a zero segment count.
pub fn box_mesh(p: &BoxParams) -> Result<PolyMesh, MeshError> {
    for (axis, &s) in p.size.iter().enumerate() {
        if !(s.is_finite() && s > 0.0) {
            return Err(MeshError::invalid("size", format!("axis {axis}: {s} is not a positive length")));
        }
    }
    if p.segments.contains(&0) {
        return Err(MeshError::invalid("segments", "every axis needs at least one segment"));
    }
    let n = p.segments;
    let mut index: HashMap<[u32; 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut vertex = |ijk: [u32; 3], positions: &mut Vec<Point3<f64>>| {
        *index.entry(ijk).or_insert_with(|| {
            let c = |a: usize| p.size[a] * (f64::from(ijk[a]) / f64::from(n[a]) - 0.5);
            positions.push(Point3::new(c(0), c(1), c(2)));
            (positions.len() - 1) as u32
        })
    };
    let mut faces = Vec::new();
    // Each side: the fixed axis c at level 0 or n[c], spanned by axes (a, b) with a × b = +c.
    for (c, a, b) in [(0, 1, 2), (1, 2, 0), (2, 0, 1)] {
        for level in [0, n[c]] {
            for i in 0..n[a] {
                for j in 0..n[b] {
                    let at = |di: u32, dj: u32| {
                        let mut ijk = [0; 3];
                        ijk[a] = i + di;
                        ijk[b] = j + dj;
                        ijk[c] = level;
                        ijk
                    };
                    let mut quad: Vec<u32> = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)]
                        .into_iter()
                        .map(|ijk| vertex(ijk, &mut positions))
                        .collect();
                    // Counter-clockwise about +c; the side at level 0 faces −c.
                    if level == 0 {
                        quad.reverse();
                    }
                    faces.push(quad);
                }
            }
        }
    }
    PolyMesh::new(positions, faces)
}

/// A cylinder along z, centred at the origin: quad side rings and triangle-fan caps around a
/// centre vertex (the layout artists use and the paper's data keeps as triangles).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CylinderParams {
    /// Radius (> 0).
    pub radius: f64,
    /// Height (> 0).
    pub height: f64,
    /// Vertices per ring (≥ 3).
    pub radial: u32,
    /// Quad rows along the height (≥ 1).
    pub rings: u32,
}

/// A cylinder of `radial · rings` quads and `2 · radial` cap triangles.
///
/// # Errors
/// Non-positive lengths or too few segments.
pub fn cylinder(p: &CylinderParams) -> Result<PolyMesh, MeshError> {
    check_length("radius", p.radius)?;
    check_length("height", p.height)?;
    check_count("radial", p.radial, 3)?;
    check_count("rings", p.rings, 1)?;
    let rings: Vec<(f64, f64)> =
        (0..=p.rings).map(|k| (p.radius, p.height * (f64::from(k) / f64::from(p.rings) - 0.5))).collect();
    let profile: Vec<_> = std::iter::once((0.0, -p.height / 2.0))
        .chain(rings)
        .chain(std::iter::once((0.0, p.height / 2.0)))
        .collect();
    revolve(&profile, p.radial)
}

/// A cone along z with its base at `z = −height/2` and its tip at `z = +height/2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConeParams {
    /// Base radius (> 0).
    pub radius: f64,
    /// Height (> 0).
    pub height: f64,
    /// Vertices per ring (≥ 3).
    pub radial: u32,
    /// Rows along the height (≥ 1): the top row is a triangle fan to the tip, the others quads.
    pub rings: u32,
}

/// A cone: quad rows, a triangle fan at the tip and a triangle-fan base cap.
///
/// # Errors
/// Non-positive lengths or too few segments.
pub fn cone(p: &ConeParams) -> Result<PolyMesh, MeshError> {
    check_length("radius", p.radius)?;
    check_length("height", p.height)?;
    check_count("radial", p.radial, 3)?;
    check_count("rings", p.rings, 1)?;
    let mut profile = vec![(0.0, -p.height / 2.0)];
    for k in 0..p.rings {
        let t = f64::from(k) / f64::from(p.rings);
        profile.push((p.radius * (1.0 - t), p.height * (t - 0.5)));
    }
    profile.push((0.0, p.height / 2.0));
    revolve(&profile, p.radial)
}

/// A torus around the z axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorusParams {
    /// Distance from the centre to the tube's centre line (> `minor_radius`).
    pub major_radius: f64,
    /// Tube radius (> 0).
    pub minor_radius: f64,
    /// Quads around the z axis (≥ 3).
    pub major_segments: u32,
    /// Quads around the tube (≥ 3).
    pub minor_segments: u32,
}

/// A torus of `major_segments · minor_segments` quads (genus 1: V − E + F = 0).
///
/// # Errors
/// Non-positive radii, a self-intersecting tube, or too few segments.
pub fn torus(p: &TorusParams) -> Result<PolyMesh, MeshError> {
    check_length("minor_radius", p.minor_radius)?;
    check_length("major_radius", p.major_radius)?;
    if p.major_radius <= p.minor_radius {
        return Err(MeshError::invalid("major_radius", "must exceed minor_radius (the tube would self-intersect)"));
    }
    check_count("major_segments", p.major_segments, 3)?;
    check_count("minor_segments", p.minor_segments, 3)?;
    let (n, m) = (p.major_segments, p.minor_segments);
    let mut positions = Vec::with_capacity((n * m) as usize);
    for i in 0..n {
        let theta = TAU * f64::from(i) / f64::from(n);
        for j in 0..m {
            let phi = TAU * f64::from(j) / f64::from(m);
            let r = p.major_radius + p.minor_radius * phi.cos();
            positions.push(Point3::new(r * theta.cos(), r * theta.sin(), p.minor_radius * phi.sin()));
        }
    }
    let id = |i: u32, j: u32| (i % n) * m + (j % m);
    let mut faces = Vec::with_capacity((n * m) as usize);
    for i in 0..n {
        for j in 0..m {
            // d/dθ × d/dφ points out of the tube.
            faces.push(vec![id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    PolyMesh::new(positions, faces)
}

/// A surface of revolution (lathe) of a profile around the z axis.
#[derive(Clone, Debug, PartialEq)]
pub struct LatheParams {
    /// Profile points `(r, z)`, r ≥ 0, in order from one end to the other. A point with
    /// `r = 0` is a pole (one vertex, a triangle fan around it); others become rings of
    /// `segments` vertices. Traversed with increasing z on a convex outline, the faces point
    /// outward (as for a vase profile drawn bottom to top).
    pub profile: Vec<[f64; 2]>,
    /// Vertices per ring (≥ 3).
    pub segments: u32,
}

/// Revolves a profile: quads between consecutive rings, triangles between a ring and a pole.
///
/// # Errors
/// Fewer than two profile points, negative or non-finite coordinates, two consecutive equal
/// points, two consecutive poles, or fewer than 3 segments.
pub fn lathe(p: &LatheParams) -> Result<PolyMesh, MeshError> {
    check_count("segments", p.segments, 3)?;
    let profile: Vec<(f64, f64)> = p.profile.iter().map(|&[r, z]| (r, z)).collect();
    revolve(&profile, p.segments)
}

fn revolve(profile: &[(f64, f64)], segments: u32) -> Result<PolyMesh, MeshError> {
    if profile.len() < 2 {
        return Err(MeshError::invalid("profile", "needs at least two points"));
    }
    for (k, &(r, z)) in profile.iter().enumerate() {
        if !(r.is_finite() && z.is_finite() && r >= 0.0) {
            return Err(MeshError::invalid("profile", format!("point {k} ({r}, {z}) needs finite r ≥ 0 and z")));
        }
    }
    for (k, w) in profile.windows(2).enumerate() {
        if w[0] == w[1] {
            return Err(MeshError::invalid("profile", format!("points {k} and {} coincide", k + 1)));
        }
        if w[0].0 == 0.0 && w[1].0 == 0.0 {
            return Err(MeshError::invalid("profile", format!("points {k} and {} are both on the axis", k + 1)));
        }
    }
    let mut positions = Vec::new();
    // First vertex of each profile point's ring (a pole has one vertex).
    let mut first = Vec::with_capacity(profile.len());
    for &(r, z) in profile {
        first.push(positions.len() as u32);
        if r == 0.0 {
            positions.push(Point3::new(0.0, 0.0, z));
        } else {
            for i in 0..segments {
                let t = TAU * f64::from(i) / f64::from(segments);
                positions.push(Point3::new(r * t.cos(), r * t.sin(), z));
            }
        }
    }
    let mut faces = Vec::new();
    let ring = |k: usize, i: u32| first[k] + i % segments;
    for k in 0..profile.len() - 1 {
        let (pole0, pole1) = (profile[k].0 == 0.0, profile[k + 1].0 == 0.0);
        for i in 0..segments {
            let face = match (pole0, pole1) {
                (false, false) => vec![ring(k, i), ring(k, i + 1), ring(k + 1, i + 1), ring(k + 1, i)],
                (true, false) => vec![first[k], ring(k + 1, i + 1), ring(k + 1, i)],
                (false, true) => vec![ring(k, i), ring(k, i + 1), first[k + 1]],
                (true, true) => unreachable!("rejected above"),
            };
            faces.push(face);
        }
    }
    PolyMesh::new(positions, faces)
}

/// How an extruded polygon is closed at its ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CapStyle {
    /// One n-gon face per end.
    Ngon,
    /// Each end ear-clipped into triangles (correct on concave outlines).
    Triangulated,
    /// No caps: an open tube with two boundary loops.
    Open,
}

/// A prism: a simple polygon in the xy plane extruded along z from `z = 0` to `z = height`.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtrudeParams {
    /// The outline `(x, y)`, counter-clockwise, simple (no self-intersection), ≥ 3 points.
    pub polygon: Vec<[f64; 2]>,
    /// Height (> 0).
    pub height: f64,
    /// Quad rows along the height (≥ 1).
    pub rings: u32,
    /// How the ends are closed.
    pub caps: CapStyle,
}

/// Extrudes a polygon: quad side walls plus the chosen caps.
///
/// # Errors
/// Fewer than 3 points, a clockwise or self-intersecting outline, repeated points, a
/// non-positive height or zero rings.
pub fn extrude(p: &ExtrudeParams) -> Result<PolyMesh, MeshError> {
    check_length("height", p.height)?;
    check_count("rings", p.rings, 1)?;
    let poly: Vec<Point2<f64>> = p.polygon.iter().map(|&[x, y]| Point2::new(x, y)).collect();
    let n = poly.len();
    if n < 3 {
        return Err(MeshError::invalid("polygon", "needs at least 3 points"));
    }
    if poly.iter().any(|q| !(q.x.is_finite() && q.y.is_finite())) {
        return Err(MeshError::invalid("polygon", "coordinates must be finite"));
    }
    let signed_area: f64 = (0..n).map(|i| poly[i].x * poly[(i + 1) % n].y - poly[(i + 1) % n].x * poly[i].y).sum();
    if signed_area <= 0.0 {
        return Err(MeshError::invalid("polygon", "must be counter-clockwise (positive signed area)"));
    }
    if let Some((i, j)) = first_self_intersection(&poly) {
        return Err(MeshError::invalid("polygon", format!("edges {i} and {j} intersect")));
    }
    let n32 = n as u32;
    let mut positions = Vec::with_capacity(n * (p.rings as usize + 1));
    for k in 0..=p.rings {
        let z = p.height * f64::from(k) / f64::from(p.rings);
        positions.extend(poly.iter().map(|q| Point3::new(q.x, q.y, z)));
    }
    let id = |k: u32, i: u32| k * n32 + i % n32;
    let mut faces = Vec::new();
    for k in 0..p.rings {
        for i in 0..n32 {
            faces.push(vec![id(k, i), id(k, i + 1), id(k + 1, i + 1), id(k + 1, i)]);
        }
    }
    let top: Vec<u32> = (0..n32).map(|i| id(p.rings, i)).collect();
    let bottom: Vec<u32> = (0..n32).rev().map(|i| id(0, i)).collect();
    match p.caps {
        CapStyle::Open => {}
        CapStyle::Ngon => {
            faces.push(top);
            faces.push(bottom);
        }
        CapStyle::Triangulated => {
            for cap in [top, bottom] {
                let pts: Vec<_> = cap.iter().map(|&v| positions[v as usize]).collect();
                faces.extend(triangulate_polygon(&pts).into_iter().map(|t| vec![cap[t[0]], cap[t[1]], cap[t[2]]]));
            }
        }
    }
    PolyMesh::new(positions, faces)
}

fn first_self_intersection(poly: &[Point2<f64>]) -> Option<(usize, usize)> {
    let n = poly.len();
    let orient = |a: Point2<f64>, b: Point2<f64>, c: Point2<f64>| (b - a).perp(&(c - a));
    let on_segment = |a: Point2<f64>, b: Point2<f64>, q: Point2<f64>| {
        orient(a, b, q) == 0.0 && q.x >= a.x.min(b.x) && q.x <= a.x.max(b.x) && q.y >= a.y.min(b.y) && q.y <= a.y.max(b.y)
    };
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let (c, d) = (poly[j], poly[(j + 1) % n]);
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                // Adjacent edges share one endpoint; they only fail by folding back on each other.
                let (shared, other_a, other_b) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                if orient(shared, other_a, other_b) == 0.0 && (other_a - shared).dot(&(other_b - shared)) > 0.0 {
                    return Some((i, j));
                }
                continue;
            }
            let (o1, o2, o3, o4) = (orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b));
            let proper = o1 * o2 < 0.0 && o3 * o4 < 0.0;
            if proper || on_segment(a, b, c) || on_segment(a, b, d) || on_segment(c, d, a) || on_segment(c, d, b) {
                return Some((i, j));
            }
        }
    }
    None
}

fn check_length(name: &'static str, x: f64) -> Result<(), MeshError> {
    if x.is_finite() && x > 0.0 { Ok(()) } else { Err(MeshError::invalid(name, format!("{x} is not a positive length"))) }
}

fn check_count(name: &'static str, n: u32, min: u32) -> Result<(), MeshError> {
    if n >= min { Ok(()) } else { Err(MeshError::invalid(name, format!("{n} is below the minimum {min}"))) }
}

/// A flat rectangular grid of quads in the xy plane, centred at the origin (an open surface).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridParams {
    /// Extent along x and y (each > 0).
    pub size: [f64; 2],
    /// Quads along x and y (each ≥ 1).
    pub segments: [u32; 2],
}

/// A grid of `nx · ny` quads facing +z.
///
/// # Errors
/// Non-positive sizes or zero segments.
pub fn grid(p: &GridParams) -> Result<PolyMesh, MeshError> {
    check_length("size", p.size[0])?;
    check_length("size", p.size[1])?;
    check_count("segments", p.segments[0], 1)?;
    check_count("segments", p.segments[1], 1)?;
    let [nx, ny] = p.segments;
    let mut positions = Vec::with_capacity(((nx + 1) * (ny + 1)) as usize);
    for j in 0..=ny {
        for i in 0..=nx {
            let x = p.size[0] * (f64::from(i) / f64::from(nx) - 0.5);
            let y = p.size[1] * (f64::from(j) / f64::from(ny) - 0.5);
            positions.push(Point3::new(x, y, 0.0));
        }
    }
    let id = |i: u32, j: u32| j * (nx + 1) + i;
    let mut faces = Vec::with_capacity((nx * ny) as usize);
    for j in 0..ny {
        for i in 0..nx {
            faces.push(vec![id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    PolyMesh::new(positions, faces)
}

/// Moves every vertex by a seeded random offset along the surface: uniform in the cube
/// `[−r, r]³` with `r = amount × the mean edge length`, less its component along the vertex
/// normal (the sum of its faces' Newell normals), so a flat grid stays flat. Faces and their
/// order are kept; vertex normals, which would no longer fit, are dropped. Irregular inputs
/// with known connectivity, for testing and benchmarking `tri2quad` beyond perfect grids.
///
/// # Errors
/// [`MeshError::InvalidParameter`] for an `amount` that is negative or not finite.
pub fn jitter(mesh: &PolyMesh, amount: f64, seed: u64) -> Result<PolyMesh, MeshError> {
    if !(amount.is_finite() && amount >= 0.0) {
        return Err(MeshError::invalid("jitter", "must be a finite, non-negative fraction of the mean edge length"));
    }
    let (mut total, mut count) = (0.0, 0usize);
    let mut normals = vec![nalgebra::Vector3::zeros(); mesh.n_vertices()];
    for (f, face) in mesh.faces().enumerate() {
        let n = crate::newell_normal(&mesh.face_positions(f));
        for (i, &a) in face.iter().enumerate() {
            total += (mesh.position(face[(i + 1) % face.len()]) - mesh.position(a)).norm();
            count += 1;
            normals[a as usize] += n;
        }
    }
    let r = amount * total / count.max(1) as f64;
    let mut rng = crate::Rng::seed_from_u64(seed);
    let positions = mesh
        .positions()
        .iter()
        .zip(&normals)
        .map(|(p, n)| {
            let offset = nalgebra::Vector3::from_fn(|_, _| (2.0 * rng.next_f64() - 1.0) * r);
            let len = n.norm();
            if len > f64::MIN_POSITIVE {
                let n = n / len;
                p + offset - n * offset.dot(&n)
            } else {
                p + offset
            }
        })
        .collect();
    let faces = mesh.faces().map(<[u32]>::to_vec).collect();
    PolyMesh::new(positions, faces)
}

/// Splits every quad along one of its two diagonals, chosen by a seeded [`Rng`](crate::Rng);
/// other faces are kept. This makes triangulated quad meshes with known ground truth, the
/// input the Tri-to-Quad operator must invert.
///
/// # Errors
/// Only if the result exceeds 32-bit indexing.
pub fn split_quads(mesh: &PolyMesh, seed: u64) -> Result<PolyMesh, MeshError> {
    let mut rng = crate::Rng::seed_from_u64(seed);
    let mut faces = Vec::with_capacity(mesh.n_faces() * 2);
    for f in mesh.faces() {
        if let [a, b, c, d] = *f {
            if rng.below(2) == 0 {
                faces.extend([vec![a, b, c], vec![a, c, d]]);
            } else {
                faces.extend([vec![a, b, d], vec![b, c, d]]);
            }
        } else {
            faces.push(f.to_vec());
        }
    }
    let out = PolyMesh::new(mesh.positions().to_vec(), faces)?;
    match mesh.normals() {
        Some(n) => out.with_normals(n.to_vec()),
        None => Ok(out),
    }
}
