//! A picture of a mesh to look at: an orthographic, flat-shaded render with a depth buffer,
//! faces coloured by arity (quads blue, triangles orange, larger polygons green) and every edge
//! drawn, written as PNG ([`io::write_png`](crate::io::write_png)).
//!
//! It is a check for people, not a renderer: one light at the camera, no anti-aliasing. Faces
//! seen from behind are drawn darker, which shows flipped or open parts.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::{MeshError, PolyMesh, triangulate_polygon, unit_normal};

/// How to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Direction the camera looks from (towards the mesh's centre).
    pub view_from: Vector3<f64>,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self { width: 800, height: 600, view_from: Vector3::new(1.2, -1.6, 1.0) }
    }
}

/// An RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// The pixel at `(x, y)` (`y` down).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Writes the image as a PNG file, atomically.
    ///
    /// # Errors
    /// [`MeshError::Io`] naming the file.
    pub fn write_png(&self, path: &Path) -> Result<(), MeshError> {
        crate::io::write_atomic(path, |w| crate::io::write_png(w, self.width, self.height, &self.rgb))
    }
}

/// The fill colour of a face of `arity` corners.
pub fn arity_color(arity: usize) -> [u8; 3] {
    match arity {
        4 => [70, 130, 220],
        3 => [240, 150, 50],
        _ => [90, 180, 90],
    }
}

const BACKGROUND: [u8; 3] = [255, 255, 255];
const EDGE: [u8; 3] = [25, 25, 35];

/// Renders `mesh` (faces and edges; a mesh without faces renders its points).
///
/// ```
/// use ql_mesh::{render, RenderConfig, generators::{box_mesh, BoxParams}};
///
/// let b = box_mesh(&BoxParams { size: [1.0, 1.0, 1.0], segments: [2, 2, 2] })?;
/// let img = render(&b, &RenderConfig { width: 120, height: 90, ..RenderConfig::default() });
/// assert_eq!(img.pixel(0, 0), [255, 255, 255]); // background
/// assert_ne!(img.pixel(60, 45), [255, 255, 255]); // the box is in the middle
/// # Ok::<(), ql_mesh::MeshError>(())
/// ```
pub fn render(mesh: &PolyMesh, config: &RenderConfig) -> Image {
    let (w, h) = (config.width.max(1), config.height.max(1));
    let mut img = Image { width: w, height: h, rgb: BACKGROUND.repeat(w * h) };
    let Some((lo, hi)) = mesh.bounding_box() else { return img };
    // Camera basis: `forward` points from the camera into the scene, z up where possible.
    let forward = -config.view_from.try_normalize(1e-12).unwrap_or(Vector3::new(0.0, 0.0, 1.0));
    let up_hint = if forward.cross(&Vector3::z()).norm() < 1e-6 { Vector3::y() } else { Vector3::z() };
    let right = forward.cross(&up_hint).normalize();
    let up = right.cross(&forward);
    let centre = nalgebra::center(&lo, &hi);
    let project = |p: &Point3<f64>| {
        let d = p - centre;
        (d.dot(&right), d.dot(&up), d.dot(&forward))
    };
    let (mut min_u, mut max_u, mut min_v, mut max_v) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for p in mesh.positions() {
        let (u, v, _) = project(p);
        (min_u, max_u, min_v, max_v) = (min_u.min(u), max_u.max(u), min_v.min(v), max_v.max(v));
    }
    let margin = 0.06;
    let scale = ((w as f64) * (1.0 - 2.0 * margin) / (max_u - min_u).max(1e-12)).min((h as f64) * (1.0 - 2.0 * margin) / (max_v - min_v).max(1e-12));
    let (cu, cv) = ((min_u + max_u) / 2.0, (min_v + max_v) / 2.0);
    let screen: Vec<(f64, f64, f64)> = mesh
        .positions()
        .iter()
        .map(|p| {
            let (u, v, z) = project(p);
            (w as f64 / 2.0 + (u - cu) * scale, h as f64 / 2.0 - (v - cv) * scale, z)
        })
        .collect();
    let mut depth = vec![f64::INFINITY; w * h];
    let put = |img: &mut Image, depth: &mut [f64], x: i64, y: i64, z: f64, color: [u8; 3]| {
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            return;
        }
        let i = y as usize * w + x as usize;
        if z <= depth[i] {
            depth[i] = z;
            img.rgb[3 * i..3 * i + 3].copy_from_slice(&color);
        }
    };
    if mesh.n_faces() == 0 {
        for &(x, y, z) in &screen {
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                put(&mut img, &mut depth, x as i64 + dx, y as i64 + dy, z, EDGE);
            }
        }
        return img;
    }
    // depth bias that lets edges win over the faces they bound
    let bias = 1e-2 * (hi - lo).norm();
    for face in mesh.faces() {
        let pts: Vec<Point3<f64>> = face.iter().map(|&v| mesh.position(v)).collect();
        let n = unit_normal(&pts).unwrap_or(Vector3::z());
        let facing = -n.dot(&forward);
        let light = 0.35 + 0.65 * facing.abs();
        let base = arity_color(face.len());
        let shade = if facing >= 0.0 { light } else { 0.45 * light };
        let color = base.map(|c| (f64::from(c) * shade).round().clamp(0.0, 255.0) as u8);
        for t in triangulate_polygon(&pts) {
            let tri = t.map(|k| screen[face[k] as usize]);
            fill_triangle(&tri, |x, y, z| put(&mut img, &mut depth, x, y, z, color));
        }
    }
    for face in mesh.faces() {
        for k in 0..face.len() {
            let (a, b) = (screen[face[k] as usize], screen[face[(k + 1) % face.len()] as usize]);
            let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let t = s as f64 / steps as f64;
                let (x, y, z) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, a.2 + (b.2 - a.2) * t);
                put(&mut img, &mut depth, x.round() as i64, y.round() as i64, z - bias, EDGE);
            }
        }
    }
    img
}

/// Calls `plot(x, y, z)` for every pixel centre inside the screen-space triangle.
fn fill_triangle(t: &[(f64, f64, f64); 3], mut plot: impl FnMut(i64, i64, f64)) {
    let area = (t[1].0 - t[0].0) * (t[2].1 - t[0].1) - (t[2].0 - t[0].0) * (t[1].1 - t[0].1);
    if area.abs() < 1e-12 {
        return;
    }
    let x0 = t.iter().map(|p| p.0).fold(f64::INFINITY, f64::min).floor() as i64;
    let x1 = t.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max).ceil() as i64;
    let y0 = t.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor() as i64;
    let y1 = t.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil() as i64;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            let w0 = ((t[1].0 - px) * (t[2].1 - py) - (t[2].0 - px) * (t[1].1 - py)) / area;
            let w1 = ((t[2].0 - px) * (t[0].1 - py) - (t[0].0 - px) * (t[2].1 - py)) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                plot(x, y, w0 * t[0].2 + w1 * t[1].2 + w2 * t[2].2);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generators::{CylinderParams, cylinder};

    fn count(img: &Image, pred: impl Fn([u8; 3]) -> bool) -> usize {
        (0..img.height).flat_map(|y| (0..img.width).map(move |x| (x, y))).filter(|&(x, y)| pred(img.pixel(x, y))).count()
    }

    #[test]
    fn quads_and_triangles_get_their_colours_and_edges_are_drawn() {
        // A cylinder: quad sides, triangle-fan caps; seen from above the top cap shows.
        let c = cylinder(&CylinderParams { radius: 1.0, height: 1.0, radial: 12, rings: 2 }).unwrap();
        let img = render(&c, &RenderConfig { width: 200, height: 160, ..RenderConfig::default() });
        let hue = |rgb: [u8; 3]| (rgb[2] > rgb[0], rgb[0] > rgb[2] + 40);
        let blue = count(&img, |p| p != BACKGROUND && p != EDGE && hue(p).0);
        let orange = count(&img, |p| p != BACKGROUND && hue(p).1);
        let edges = count(&img, |p| p == EDGE);
        assert!(blue > 1000 && orange > 500 && edges > 300, "blue {blue}, orange {orange}, edges {edges}");
        assert_eq!(img.pixel(0, 0), BACKGROUND);
        // Deterministic.
        assert_eq!(render(&c, &RenderConfig { width: 200, height: 160, ..RenderConfig::default() }), img);
    }

    #[test]
    fn empty_and_point_meshes_render() {
        let empty = PolyMesh::new(Vec::new(), Vec::new()).unwrap();
        assert!(render(&empty, &RenderConfig::default()).rgb.iter().all(|&b| b == 255));
        let points = PolyMesh::new(vec![Point3::origin(), Point3::new(1.0, 1.0, 1.0)], Vec::new()).unwrap();
        assert!(count(&render(&points, &RenderConfig::default()), |p| p == EDGE) >= 2);
    }
}
