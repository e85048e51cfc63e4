//! Codec round trips, the grammar against a naive reference, decode errors and golden files.

use proptest::prelude::*;
use ql_mesh::PolyMesh;
use ql_mesh::nalgebra::Point3;
use ql_token::{
    Anchors, Axis, Grammar, Layout, PointKind, QPoint, TokenClass, TokenError, Vocab, anchors_of, decode, encode,
    encode_anchors,
};

/// Random meshes in [-1, 1]^3. Coordinates come from a coarse grid half the time, so
/// quantisation collapses vertices and centroids.
fn random_mesh() -> impl Strategy<Value = PolyMesh> {
    (3usize..60, any::<bool>()).prop_flat_map(|(n, coarse)| {
        let coord = if coarse { (0u32..9).prop_map(|k| f64::from(k) / 4.0 - 1.0).boxed() } else { (-1.0f64..=1.0).boxed() };
        let faces = proptest::collection::vec(
            Just((0..n as u32).collect::<Vec<_>>()).prop_shuffle().prop_flat_map(|p| (3usize..7).prop_map(move |k| p[..k.min(p.len())].to_vec())),
            0..40,
        );
        (proptest::collection::vec(coord, 3 * n), faces).prop_map(|(c, faces)| {
            PolyMesh::new(c.chunks(3).map(|p| Point3::new(p[0], p[1], p[2])).collect(), faces).unwrap()
        })
    })
}

fn any_vocab() -> impl Strategy<Value = Vocab> {
    proptest::sample::select(Vocab::all().collect::<Vec<_>>())
}

/// The naive reference of the grammar's ordering rule: a coordinate is allowed iff the largest
/// completion of its point is strictly greater than the previous point of the block (in
/// (z, y, x) order, with the kind as a last key in `dual` mixed order). The grammar computes
/// contiguous id ranges instead; the two must agree on every token.
#[derive(Clone, Debug)]
struct Naive {
    vocab: Vocab,
    max_points: usize,
    points: Vec<([u16; 3], PointKind)>,
    block_start: usize,
    cur: Vec<u16>,
    kind: PointKind,
    seen_sep: bool,
    centroid_block: bool,
    finished: bool,
}

impl Naive {
    fn new(vocab: Vocab, max_points: usize) -> Self {
        Self {
            vocab,
            max_points,
            points: Vec::new(),
            block_start: 0,
            cur: Vec::new(),
            kind: PointKind::Vertex,
            seen_sep: false,
            centroid_block: false,
            finished: false,
        }
    }

    fn allowed(&self, token: u32) -> bool {
        if self.finished {
            return false;
        }
        let pos = self.cur.len();
        match self.vocab.classify(token) {
            None | Some(TokenClass::Bos | TokenClass::Pad) => false,
            Some(TokenClass::Sep) => pos == 0 && !self.seen_sep,
            Some(TokenClass::Eos) => pos == 0 && (self.vocab.layout != Layout::SingleSeparate || self.seen_sep),
            Some(TokenClass::Coord { value, axis, kind }) => {
                if axis.is_some_and(|a| a != Axis::ORDER[pos]) {
                    return false;
                }
                let kind = kind.unwrap_or(if self.seen_sep { PointKind::Centroid } else { PointKind::Vertex });
                let mut block_start = self.block_start;
                if pos == 0 {
                    if self.points.len() >= self.max_points {
                        return false;
                    }
                    if self.vocab.layout == Layout::DualSeparate && kind == PointKind::Vertex && self.centroid_block {
                        return false;
                    }
                    if self.vocab.layout == Layout::DualSeparate && kind == PointKind::Centroid && !self.centroid_block {
                        block_start = self.points.len();
                    }
                } else if kind != self.kind {
                    return false;
                }
                let Some(&(prev, prev_kind)) = self.points[block_start..].last() else { return true };
                let mut best = [1023u16; 3];
                best[..pos].copy_from_slice(&self.cur);
                best[pos] = value;
                if self.vocab.layout == Layout::DualMixed { (best, kind) > (prev, prev_kind) } else { best > prev }
            }
        }
    }

    fn push(&mut self, token: u32) {
        assert!(self.allowed(token));
        match self.vocab.classify(token).unwrap() {
            TokenClass::Eos => self.finished = true,
            TokenClass::Sep => {
                self.seen_sep = true;
                self.block_start = self.points.len();
            }
            TokenClass::Coord { value, kind, .. } => {
                if self.cur.is_empty() {
                    self.kind = kind.unwrap_or(if self.seen_sep { PointKind::Centroid } else { PointKind::Vertex });
                    if self.vocab.layout == Layout::DualSeparate && self.kind == PointKind::Centroid && !self.centroid_block {
                        self.centroid_block = true;
                        self.block_start = self.points.len();
                    }
                }
                self.cur.push(value);
                if self.cur.len() == 3 {
                    self.points.push(([self.cur[0], self.cur[1], self.cur[2]], self.kind));
                    self.cur.clear();
                }
            }
            _ => unreachable!(),
        }
    }
}

/// Asserts that the grammar's mask equals the naive reference on every id (and one beyond).
fn assert_same_mask(g: &Grammar, naive: &Naive) {
    let v = g.vocab();
    let mut mask = vec![false; v.size() as usize];
    g.mask(&mut mask);
    for t in 0..=v.size() {
        let fast = mask.get(t as usize).copied().unwrap_or(false);
        assert_eq!(fast, naive.allowed(t), "token {t} after {} tokens ({v:?})", g.n_tokens());
        assert_eq!(fast, g.is_allowed(t));
    }
    assert!(g.is_finished() || mask.iter().any(|&m| m), "empty mask before <eos>");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn decode_inverts_encode(mesh in random_mesh(), vocab in any_vocab()) {
        let (anchors, collapsed) = anchors_of(&mesh).unwrap();
        let tokens = encode(&mesh, vocab).unwrap();
        prop_assert_eq!(tokens.collapsed, collapsed);
        prop_assert_eq!(collapsed.vertices + anchors.vertices.len(), mesh.n_vertices());
        prop_assert_eq!(collapsed.centroids + anchors.centroids.len(), mesh.n_faces());
        let decoded = decode(&tokens.ids, vocab).unwrap();
        let expected = if vocab.layout == Layout::Single { Anchors { centroids: vec![], ..anchors.clone() } } else { anchors.clone() };
        prop_assert_eq!(&decoded, &expected);
        // The anchors are sorted and duplicate-free: the reference is an independent sort.
        let mut reference: Vec<QPoint> = mesh.positions().iter().map(|p| {
            let q = |x: f64| ql_mesh::quantize(x, 1024) as u16;
            QPoint { x: q(p.x), y: q(p.y), z: q(p.z) }
        }).collect();
        reference.sort_by_key(|p| (p.z, p.y, p.x));
        reference.dedup();
        prop_assert_eq!(&anchors.vertices, &reference);
        // Wrapped in <bos> ... <eos> <pad> it decodes the same.
        let mut wrapped = vec![vocab.bos()];
        wrapped.extend(&tokens.ids);
        wrapped.extend([vocab.eos(), vocab.pad(), vocab.pad()]);
        prop_assert_eq!(decode(&wrapped, vocab).unwrap(), expected);
    }

    #[test]
    fn grammar_accepts_every_encoded_prefix(mesh in random_mesh(), vocab in any_vocab()) {
        let tokens = encode(&mesh, vocab).unwrap();
        let n_points = tokens.n_vertices + tokens.n_centroids;
        let mut g = Grammar::new(vocab, n_points);
        let mut naive = Naive::new(vocab, n_points);
        for &t in &tokens.ids {
            assert_same_mask(&g, &naive);
            prop_assert!(g.is_allowed(t));
            g.push(t).unwrap();
            naive.push(t);
        }
        assert_same_mask(&g, &naive);
        g.push(vocab.eos()).unwrap();
        prop_assert!(g.is_finished());
        assert_same_mask(&g, &naive_after_eos(naive, vocab));
    }

    /// Random streams, mostly drawn from the mask (to get deep) and sometimes from the whole
    /// vocabulary: either every token is accepted and the stream decodes to anchors that encode
    /// back to the same ids, or the first illegal token is rejected with its index.
    #[test]
    fn random_streams_accept_or_reject_at_first_illegal_token(
        vocab in any_vocab(),
        max_points in 0usize..12,
        choices in proptest::collection::vec((any::<bool>(), any::<u32>(), 0u32..4), 0..60),
    ) {
        let mut g = Grammar::new(vocab, max_points);
        let mut naive = Naive::new(vocab, max_points);
        let mut stream = Vec::new();
        let mut mask = vec![false; vocab.size() as usize];
        for (free, pick, near) in choices {
            g.mask(&mut mask);
            let allowed: Vec<u32> = (0..vocab.size()).filter(|&t| mask[t as usize]).collect();
            let token = if free || allowed.is_empty() {
                pick % (vocab.size() + 2)
            } else {
                // One of the lowest few allowed ids (or, with `near == 3`, any allowed id), so
                // points stay close and the equality cases of the ordering rule are exercised.
                let span = if near == 3 { allowed.len() } else { allowed.len().min(near as usize + 1) };
                allowed[pick as usize % span]
            };
            match g.push(token) {
                Ok(()) => {
                    prop_assert!(naive.allowed(token), "accepted {} which the reference rejects", token);
                    naive.push(token);
                    stream.push(token);
                }
                Err(e) => {
                    prop_assert!(!naive.allowed(token), "rejected {} which the reference accepts: {}", token, e);
                    prop_assert_eq!(error_index(&e), stream.len());
                    break;
                }
            }
        }
        // Close the accepted prefix as a sampler would: finish the point, add <sep> if needed.
        let mut closed = stream.clone();
        while !g.is_finished() {
            g.mask(&mut mask);
            let eos = vocab.eos();
            let next = if mask[eos as usize] { eos } else { (0..vocab.size()).find(|&t| mask[t as usize]).unwrap() };
            g.push(next).unwrap();
            closed.push(next);
        }
        let anchors = decode(&closed, vocab).unwrap();
        let mut body: Vec<u32> = closed.clone();
        body.pop(); // <eos>
        prop_assert_eq!(encode_anchors(&anchors, vocab), body);
    }
}

fn naive_after_eos(mut naive: Naive, vocab: Vocab) -> Naive {
    naive.push(vocab.eos());
    naive
}

fn error_index(e: &TokenError) -> usize {
    match *e {
        TokenError::UnknownToken { index, .. }
        | TokenError::WrongAxis { index, .. }
        | TokenError::MixedKinds { index, .. }
        | TokenError::VertexAfterCentroids { index }
        | TokenError::MisplacedSeparator { index, .. }
        | TokenError::MissingSeparator { index }
        | TokenError::MisplacedSpecial { index, .. }
        | TokenError::TrailingPartialPoint { index }
        | TokenError::OutOfOrder { index }
        | TokenError::TooManyPoints { index, .. }
        | TokenError::AfterEnd { index } => index,
        ref other => panic!("no index in {other}"),
    }
}

/// Decodes `tokens` and checks the error.
fn check_decode_err(vocab: Vocab, tokens: &[u32], expect: TokenError) {
    assert_eq!(decode(tokens, vocab).unwrap_err(), expect, "{tokens:?}");
}

#[test]
fn malformed_sequences_name_the_token() {
    let v = Vocab::default();
    let (z, y, x) = (|q| v.coord(PointKind::Vertex, Axis::Z, q), |q| v.coord(PointKind::Vertex, Axis::Y, q), |q| v.coord(PointKind::Vertex, Axis::X, q));
    let sep = v.sep().unwrap();
    check_decode_err(v, &[z(1), x(2), y(3), sep], TokenError::WrongAxis { index: 1, expected: Axis::Y, got: Axis::X });
    check_decode_err(v, &[z(1), y(2), x(3), z(4), sep], TokenError::MisplacedSeparator { index: 4, reason: "inside a point" });
    check_decode_err(v, &[sep, z(1), y(2), x(3), sep], TokenError::MisplacedSeparator { index: 4, reason: "a second separator" });
    check_decode_err(v, &[z(1), y(2), x(3), sep, z(1), y(2)], TokenError::TrailingPartialPoint { index: 4 });
    check_decode_err(v, &[z(1), y(2), x(3)], TokenError::MissingSeparator { index: 3 });
    check_decode_err(v, &[z(1), y(2), x(3), sep, 9999], TokenError::UnknownToken { index: 4, token: 9999, vocab_size: 3076 });
    check_decode_err(v, &[sep, v.pad()], TokenError::MisplacedSpecial { index: 1, what: "<pad> before <eos>" });
    check_decode_err(v, &[sep, v.eos(), z(0)], TokenError::MisplacedSpecial { index: 2, what: "a token other than <pad> after <eos>" });
    check_decode_err(v, &[sep, v.bos()], TokenError::MisplacedSpecial { index: 1, what: "<bos> after the start" });

    // Shared vocabulary: a coordinate id outside [0, 1024) that is not <sep> or special.
    let shared = Vocab { layout: Layout::SingleSeparate, axis_aware: false };
    check_decode_err(shared, &[1, 2, 3, 1024, 2000], TokenError::UnknownToken { index: 4, token: 2000, vocab_size: 1028 });

    let dual = Vocab { layout: Layout::DualSeparate, axis_aware: true };
    let (vz, cz, cy) = (dual.coord(PointKind::Vertex, Axis::Z, 0), dual.coord(PointKind::Centroid, Axis::Z, 0), dual.coord(PointKind::Centroid, Axis::Y, 0));
    let (vy, vx) = (dual.coord(PointKind::Vertex, Axis::Y, 0), dual.coord(PointKind::Vertex, Axis::X, 0));
    check_decode_err(dual, &[vz, cy], TokenError::MixedKinds { index: 1, expected: PointKind::Vertex, got: PointKind::Centroid });
    check_decode_err(dual, &[cz, cy, dual.coord(PointKind::Centroid, Axis::X, 0), vz, vy, vx], TokenError::VertexAfterCentroids { index: 3 });
}

#[test]
fn grammar_rejects_with_reasons() {
    let v = Vocab::default();
    let (z, y, x) = (|q| v.coord(PointKind::Vertex, Axis::Z, q), |q| v.coord(PointKind::Vertex, Axis::Y, q), |q| v.coord(PointKind::Vertex, Axis::X, q));
    let mut g = Grammar::new(v, 2);
    for t in [z(5), y(5), x(5)] {
        g.push(t).unwrap();
    }
    // A point equal to, or below, the previous one breaks the order.
    let mut h = g.clone();
    h.push(z(5)).unwrap();
    h.push(y(5)).unwrap();
    assert_eq!(h.push(x(5)), Err(TokenError::OutOfOrder { index: 5 }));
    assert_eq!(g.push(z(4)), Err(TokenError::OutOfOrder { index: 3 }));
    assert_eq!(g.push(v.eos()), Err(TokenError::MissingSeparator { index: 3 }));
    assert_eq!(g.push(y(1)), Err(TokenError::WrongAxis { index: 3, expected: Axis::Z, got: Axis::Y }));
    // The mask never offers a value that cannot be completed: after (5, 1023, 1023), z = 5 is out.
    let mut k = Grammar::new(v, 10);
    for t in [z(5), y(1023), x(1023)] {
        k.push(t).unwrap();
    }
    assert!(!k.is_allowed(z(5)) && k.is_allowed(z(6)));
    g.push(z(6)).unwrap();
    g.push(y(0)).unwrap();
    g.push(x(0)).unwrap();
    assert_eq!(g.push(z(7)), Err(TokenError::TooManyPoints { index: 6, max_points: 2 }));
    g.push(v.sep().unwrap()).unwrap();
    g.push(v.eos()).unwrap();
    assert_eq!(g.push(v.pad()), Err(TokenError::AfterEnd { index: 8 }));
}

#[test]
fn out_of_box_meshes_are_refused() {
    let m = PolyMesh::new(vec![Point3::new(0.0, 2.0, 0.0)], vec![]).unwrap();
    assert!(matches!(encode(&m, Vocab::default()), Err(TokenError::OutOfBox { vertex: 0, axis: 1, .. })));
}

/// The exact sequence of a small fixed mesh in every vocabulary, checked in under
/// `tests/golden/` (regenerate with `UPDATE_EXPECT=1 cargo test -p ql-token`).
#[test]
fn golden_sequences() {
    // A 2 × 1.5 × 1 box with 2 × 1 × 1 quads, centred: 12 vertices, 10 faces.
    let b = ql_mesh::generators::box_mesh(&ql_mesh::generators::BoxParams { size: [2.0, 1.5, 1.0], segments: [2, 1, 1] }).unwrap();
    for vocab in Vocab::all() {
        let tokens = encode(&b, vocab).unwrap();
        let mut text = format!(
            "# {} axis_aware={} vocab_size={} n_vertices={} n_centroids={} collapsed={}\n",
            vocab.layout,
            vocab.axis_aware,
            vocab.n_coords_and_sep(),
            tokens.n_vertices,
            tokens.n_centroids,
            tokens.collapsed.total()
        );
        let mut line = Vec::new();
        for &t in &tokens.ids {
            line.push(t.to_string());
            if line.len() == 3 || Some(t) == vocab.sep() {
                text.push_str(&line.join(" "));
                text.push('\n');
                line.clear();
            }
        }
        let name = format!("golden/{}{}.txt", vocab.layout, if vocab.axis_aware { "-axis" } else { "-shared" });
        expect_test::expect_file![name].assert_eq(&text);
    }
}
