//! [`SurfaceGuide`]: a mask beyond the grammar's that keeps sampled vertices near the input
//! point cloud.
//!
//! A vertex of a mesh lies on its surface, so every vertex of a mesh sampled as a point cloud
//! lies near some sample. The guide allows a vertex's next coordinate only where the point can
//! still end within `radius` quantisation levels, on every axis, of one of the cloud's points:
//! its z within `radius` of some point's z; its y within `radius` of the y of a point whose z
//! is within `radius` of the vertex's z; and so on. Centroids are left free (the centroid of a
//! curved face lies inside the surface, not on it). When the grammar allows no vertex
//! coordinate the guide would keep (the sorted order can demand a value no point is near), the
//! mask is left as the grammar gave it and the step counts as a fallback, so a guided sampler
//! still always produces a sequence that [`decode`](crate::decode) accepts.
//!
//! This is not in the paper: it is a decoding option for models whose vertices land several
//! levels off the surface.

use ql_mesh::quantize_point;
use ql_mesh::nalgebra::Point3;

use crate::{Grammar, LEVELS, PointKind, TokenClass};

/// What [`SurfaceGuide::restrict`] did to a mask.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Guided {
    /// The next token cannot be a vertex coordinate; the mask is unchanged.
    NotVertex,
    /// Vertex coordinates no cloud point is near were removed.
    Restricted,
    /// No allowed vertex coordinate is near a cloud point; the mask is unchanged.
    Fallback,
}

/// The input cloud, quantised, and the radius (in levels) a vertex may be from it; see the
/// module docs.
#[derive(Clone, Debug)]
pub struct SurfaceGuide {
    /// Quantised cloud points in sequence order (z, y, x).
    points: Vec<[u16; 3]>,
    radius: u16,
}

impl SurfaceGuide {
    /// A guide for `cloud` (positions in the model's `[-1, 1]^3` frame, quantised to
    /// [`LEVELS`] as the codec does) with `radius` levels per axis.
    pub fn new(cloud: &[Point3<f64>], radius: u16) -> Self {
        let points = cloud
            .iter()
            .map(|p| {
                let [x, y, z] = quantize_point(p, LEVELS).map(|q| q as u16);
                [z, y, x]
            })
            .collect();
        Self { points, radius }
    }

    /// The radius in levels.
    pub fn radius(&self) -> u16 {
        self.radius
    }

    /// Which values the next coordinate of a vertex whose earlier coordinates are `prefix`
    /// (sequence order) may take: `out[v]` for value `v`.
    ///
    /// # Panics
    /// If `prefix` holds three values or more (a point has three), or `out` is shorter than
    /// [`LEVELS`].
    pub fn near_values(&self, prefix: &[u16], out: &mut [bool]) {
        let pos = prefix.len();
        assert!(pos < 3, "a point has three coordinates");
        let out = &mut out[..LEVELS as usize];
        out.fill(false);
        let r = self.radius;
        for p in &self.points {
            if p[..pos].iter().zip(prefix).all(|(&a, &b)| a.abs_diff(b) <= r) {
                let lo = p[pos].saturating_sub(r) as usize;
                let hi = (u32::from(p[pos]) + u32::from(r)).min(LEVELS - 1) as usize;
                out[lo..=hi].fill(true);
            }
        }
    }

    /// Removes from `mask` (the grammar's, [`Grammar::mask`]) the vertex coordinates that
    /// cannot end near the cloud, unless that would remove every allowed vertex coordinate.
    ///
    /// # Panics
    /// If `mask` is shorter than the vocabulary.
    pub fn restrict(&self, grammar: &Grammar, mask: &mut [bool]) -> Guided {
        if !grammar.next_may_be_vertex() {
            return Guided::NotVertex;
        }
        let vocab = grammar.vocab();
        let n_coords = vocab.n_coords() as usize;
        // On the stack: this runs before every draw.
        let mut near = [false; LEVELS as usize];
        self.near_values(grammar.partial_point(), &mut near);
        // In a dual layout the id says the kind; otherwise the grammar does (a vertex here).
        let vertex_value = |t: usize| match vocab.classify(t as u32) {
            Some(TokenClass::Coord { value, kind, .. }) if kind.is_none_or(|k| k == PointKind::Vertex) => Some(usize::from(value)),
            _ => None,
        };
        let mut kept = 0usize;
        let mut removed = 0usize;
        for (t, &allowed) in mask[..n_coords].iter().enumerate() {
            if let (true, Some(v)) = (allowed, vertex_value(t)) {
                if near[v] {
                    kept += 1;
                } else {
                    removed += 1;
                }
            }
        }
        if kept == 0 {
            return if removed == 0 { Guided::NotVertex } else { Guided::Fallback };
        }
        for (t, allowed) in mask[..n_coords].iter_mut().enumerate() {
            if *allowed && vertex_value(t).is_some_and(|v| !near[v]) {
                *allowed = false;
            }
        }
        Guided::Restricted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Axis, Layout, Vocab, decode};
    use ql_mesh::{dequantize, quantize};

    /// The position of level `q` (its bin's centre).
    fn at(q: u16) -> f64 {
        dequantize(u32::from(q), LEVELS)
    }

    #[test]
    fn quantises_like_the_codec_in_sequence_order() {
        let g = SurfaceGuide::new(&[Point3::new(-0.5, 0.0, 0.75)], 3);
        let q = |x: f64| quantize(x, LEVELS) as u16;
        assert_eq!(g.points, [[q(0.75), q(0.0), q(-0.5)]]);
    }

    #[test]
    fn near_values_are_boxes_about_the_points_that_match_the_prefix() {
        // (x, y, z) = (100, 200, 300) and (1020, 5, 310): (300, 200, 100) and (310, 5, 1020) in
        // sequence order.
        let g = SurfaceGuide::new(&[Point3::new(at(100), at(200), at(300)), Point3::new(at(1020), at(5), at(310))], 5);
        let mut out = vec![false; LEVELS as usize];
        let values = |out: &[bool]| out.iter().enumerate().filter(|&(_, &b)| b).map(|(i, _)| i).collect::<Vec<_>>();
        g.near_values(&[], &mut out);
        assert_eq!(values(&out), (295..=315).collect::<Vec<_>>());
        g.near_values(&[303], &mut out);
        assert_eq!(values(&out), (195..=205).collect::<Vec<_>>()); // only the first point's z is within 5
        g.near_values(&[305], &mut out);
        assert_eq!(values(&out), [(0..=10).collect::<Vec<_>>(), (195..=205).collect()].concat());
        g.near_values(&[305, 3], &mut out);
        assert_eq!(values(&out), (1015..=1023).collect::<Vec<_>>()); // clipped at the last level
        g.near_values(&[321], &mut out);
        assert!(values(&out).is_empty());
    }

    #[test]
    fn restrict_keeps_vertices_near_the_cloud_and_leaves_centroids_free() {
        let v = Vocab::default();
        let g = SurfaceGuide::new(&[Point3::new(at(10), at(20), at(30))], 2);
        let mut grammar = Grammar::new(v, 100);
        let mut mask = vec![false; v.size() as usize];
        let allowed = |mask: &[bool]| mask.iter().filter(|&&b| b).count();

        grammar.mask(&mut mask);
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::Restricted);
        // z of 28..=32 and <sep>.
        assert_eq!(allowed(&mask), 6);
        assert!(mask[v.coord(PointKind::Vertex, Axis::Z, 30) as usize] && !mask[v.coord(PointKind::Vertex, Axis::Z, 33) as usize]);
        assert!(mask[v.sep().unwrap() as usize]);
        for t in [v.coord(PointKind::Vertex, Axis::Z, 31), v.coord(PointKind::Vertex, Axis::Y, 21), v.coord(PointKind::Vertex, Axis::X, 12)] {
            grammar.push(t).unwrap();
        }
        // The next vertex must come after (31, 21, 12) and stay within 2 of (30, 20, 10): z of
        // 31 and 32.
        grammar.mask(&mut mask);
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::Restricted);
        assert_eq!(allowed(&mask), 3);
        for t in [v.coord(PointKind::Vertex, Axis::Z, 32), v.coord(PointKind::Vertex, Axis::Y, 22), v.coord(PointKind::Vertex, Axis::X, 12)] {
            grammar.push(t).unwrap();
        }
        // After (32, 22, 12) a vertex at z = 32 would need y = 22, x > 12 or y > 22: the first
        // is near, so not a fallback yet.
        grammar.mask(&mut mask);
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::Restricted);
        grammar.push(v.coord(PointKind::Vertex, Axis::Z, 32)).unwrap();
        grammar.push(v.coord(PointKind::Vertex, Axis::Y, 22)).unwrap();
        grammar.mask(&mut mask);
        // x must exceed 12 and stay within 2 of 10: nothing is left, so the grammar's mask stays.
        let before = mask.clone();
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::Fallback);
        assert_eq!(mask, before);
        grammar.push(v.coord(PointKind::Vertex, Axis::X, 500)).unwrap();
        // Centroids are free.
        grammar.push(v.sep().unwrap()).unwrap();
        grammar.mask(&mut mask);
        let before = mask.clone();
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::NotVertex);
        assert_eq!(mask, before);
    }

    #[test]
    fn in_a_dual_layout_only_vertex_ids_are_restricted() {
        let v = Vocab { layout: Layout::DualMixed, axis_aware: true };
        let g = SurfaceGuide::new(&[Point3::new(at(10), at(20), at(30))], 1);
        let grammar = Grammar::new(v, 100);
        let mut mask = vec![false; v.size() as usize];
        grammar.mask(&mut mask);
        assert_eq!(g.restrict(&grammar, &mut mask), Guided::Restricted);
        let vertex_z = (0..LEVELS as u16).filter(|&q| mask[v.coord(PointKind::Vertex, Axis::Z, q) as usize]).collect::<Vec<_>>();
        let centroid_z = (0..LEVELS as u16).filter(|&q| mask[v.coord(PointKind::Centroid, Axis::Z, q) as usize]).count();
        assert_eq!(vertex_z, [29, 30, 31]);
        assert_eq!(centroid_z, LEVELS as usize);
    }

    /// The reference: a vertex is kept when some cloud point is within `radius` on every axis,
    /// checked on whole points rather than coordinate by coordinate.
    fn near_cloud(g: &SurfaceGuide, p: [u16; 3]) -> bool {
        g.points.iter().any(|q| (0..3).all(|i| q[i].abs_diff(p[i]) <= g.radius))
    }

    proptest::proptest! {
        /// Sampling under grammar and guide from arbitrary draws always gives a sequence that
        /// decodes, and every vertex not written during a fallback is near the cloud.
        #[test]
        fn guided_sequences_decode_and_keep_vertices_near_the_cloud(
            cloud in proptest::collection::vec((0u16..1024, 0u16..1024, 0u16..1024), 1..6),
            radius in 0u16..40,
            draws in proptest::collection::vec(0u32..u32::MAX, 1..200),
        ) {
            let v = Vocab::default();
            let pts: Vec<Point3<f64>> = cloud.iter().map(|&(x, y, z)| Point3::new(at(x), at(y), at(z))).collect();
            let g = SurfaceGuide::new(&pts, radius);
            let mut grammar = Grammar::new(v, 30);
            let mut mask = vec![false; v.size() as usize];
            let mut ids = Vec::new();
            let mut fell_back = false;
            let mut clean_vertices = Vec::new();
            let mut cur = Vec::new();
            for step in 0..400 {
                if grammar.is_finished() {
                    break;
                }
                grammar.mask(&mut mask);
                if g.restrict(&grammar, &mut mask) == Guided::Fallback {
                    fell_back = true;
                }
                let allowed: Vec<u32> = (0..v.size()).filter(|&t| mask[t as usize]).collect();
                // Arbitrary allowed tokens while the draws last, then close the sequence: the
                // point under way, <sep>, <eos>.
                let t = match draws.get(step) {
                    Some(&d) => allowed[d as usize % allowed.len()],
                    None if allowed.contains(&v.eos()) => v.eos(),
                    None if allowed.contains(&v.sep().unwrap()) => v.sep().unwrap(),
                    None => allowed[0],
                };
                let vertex = grammar.next_may_be_vertex();
                grammar.push(t).unwrap();
                if t != v.eos() {
                    ids.push(t);
                }
                if let (true, Some(TokenClass::Coord { value, .. })) = (vertex, v.classify(t)) {
                    cur.push(value);
                    if cur.len() == 3 {
                        if !fell_back {
                            clean_vertices.push([cur[0], cur[1], cur[2]]);
                        }
                        cur.clear();
                        fell_back = false;
                    }
                }
            }
            proptest::prop_assert!(grammar.is_finished());
            proptest::prop_assert!(decode(&ids, v).is_ok());
            for p in clean_vertices {
                proptest::prop_assert!(near_cloud(&g, p), "{p:?} is not within {radius} of the cloud");
            }
        }
    }
}
