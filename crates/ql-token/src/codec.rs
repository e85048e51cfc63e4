//! Encoding anchors to token sequences and decoding them back.

use ql_mesh::PolyMesh;

use crate::anchors::{Anchors, Collapsed, QPoint, anchors_of};
use crate::{Axis, Layout, PointKind, TokenClass, TokenError, Vocab};

/// An encoded mesh: coordinate and separator ids (no `<bos>`, `<eos>` or `<pad>`), plus what
/// the encoding kept and merged.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tokens {
    /// The vocabulary the ids belong to.
    pub vocab: Vocab,
    /// The ids.
    pub ids: Vec<u32>,
    /// Vertices in the sequence.
    pub n_vertices: usize,
    /// Centroids in the sequence (0 for [`Layout::Single`]).
    pub n_centroids: usize,
    /// Anchors merged by quantisation (counted for centroids even when the layout omits them).
    pub collapsed: Collapsed,
}

/// Encodes a mesh normalised to `[-1, 1]^3`: its anchors ([`anchors_of`]) written in the
/// vocabulary's layout.
///
/// # Errors
/// [`TokenError::OutOfBox`] for a vertex outside `[-1, 1]^3`.
///
/// ```
/// use ql_mesh::{normalize, generators::{box_mesh, BoxParams}};
/// use ql_token::{decode, encode, Vocab};
///
/// let (cube, _) = normalize(&box_mesh(&BoxParams { size: [1.0; 3], segments: [1, 1, 1] })?)?;
/// let tokens = encode(&cube, Vocab::default())?;
/// // 8 corners and 6 face centres, 3 tokens each, plus <sep>.
/// assert_eq!((tokens.n_vertices, tokens.n_centroids, tokens.ids.len()), (8, 6, 43));
/// let anchors = decode(&tokens.ids, Vocab::default())?;
/// assert_eq!(anchors.vertices.len(), 8);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn encode(mesh: &PolyMesh, vocab: Vocab) -> Result<Tokens, TokenError> {
    let (anchors, collapsed) = anchors_of(mesh)?;
    let ids = encode_anchors(&anchors, vocab);
    let n_centroids = if vocab.layout == Layout::Single { 0 } else { anchors.centroids.len() };
    Ok(Tokens { vocab, ids, n_vertices: anchors.vertices.len(), n_centroids, collapsed })
}

/// Writes sorted, duplicate-free anchors in the vocabulary's layout (see the crate docs).
pub fn encode_anchors(anchors: &Anchors, vocab: Vocab) -> Vec<u32> {
    let (v, c) = (&anchors.vertices, &anchors.centroids);
    let mut ids = Vec::with_capacity(3 * (v.len() + c.len()) + 1);
    let put = |ids: &mut Vec<u32>, p: &QPoint, kind: PointKind| {
        let [z, y, x] = p.zyx();
        ids.extend([vocab.coord(kind, Axis::Z, z), vocab.coord(kind, Axis::Y, y), vocab.coord(kind, Axis::X, x)]);
    };
    match vocab.layout {
        Layout::Single => v.iter().for_each(|p| put(&mut ids, p, PointKind::Vertex)),
        Layout::DualSeparate => {
            v.iter().for_each(|p| put(&mut ids, p, PointKind::Vertex));
            c.iter().for_each(|p| put(&mut ids, p, PointKind::Centroid));
        }
        Layout::SingleSeparate => {
            v.iter().for_each(|p| put(&mut ids, p, PointKind::Vertex));
            ids.push(vocab.sep().expect("single_separate has <sep>"));
            c.iter().for_each(|p| put(&mut ids, p, PointKind::Centroid));
        }
        Layout::DualMixed => {
            // Merge by (z, y, x), a vertex before a centroid in the same cell.
            let (mut i, mut j) = (0, 0);
            while i < v.len() || j < c.len() {
                if j == c.len() || (i < v.len() && v[i] <= c[j]) {
                    put(&mut ids, &v[i], PointKind::Vertex);
                    i += 1;
                } else {
                    put(&mut ids, &c[j], PointKind::Centroid);
                    j += 1;
                }
            }
        }
    }
    ids
}

/// Decodes a token sequence into anchors, in sequence order (sorted and duplicate-free for any
/// sequence that [`encode`] made or the [`Grammar`](crate::Grammar) accepts).
///
/// A leading `<bos>` is skipped, decoding stops at `<eos>`, and only `<pad>` may follow it.
///
/// # Errors
/// A [`TokenError`] naming the first bad token's index: an id outside the vocabulary, a
/// coordinate of the wrong axis, a point mixing vertex and centroid tokens, a vertex after the
/// centroid block, a misplaced or missing `<sep>`, a misplaced special token, or a sequence
/// ending inside a point.
pub fn decode(tokens: &[u32], vocab: Vocab) -> Result<Anchors, TokenError> {
    let mut out = Anchors::default();
    let mut pos = 0;
    let mut cur = [0u16; 3];
    let mut kind = PointKind::Vertex;
    let mut point_start = 0;
    let mut seen_sep = false;
    let mut centroid_block = false;
    let mut ended = false;
    for (index, &token) in tokens.iter().enumerate() {
        let class = vocab.classify(token).ok_or(TokenError::UnknownToken { index, token, vocab_size: vocab.size() })?;
        if ended {
            if class == TokenClass::Pad {
                continue;
            }
            return Err(TokenError::MisplacedSpecial { index, what: "a token other than <pad> after <eos>" });
        }
        match class {
            TokenClass::Bos if index == 0 => {}
            TokenClass::Bos => return Err(TokenError::MisplacedSpecial { index, what: "<bos> after the start" }),
            TokenClass::Pad => return Err(TokenError::MisplacedSpecial { index, what: "<pad> before <eos>" }),
            TokenClass::Eos => {
                if pos != 0 {
                    return Err(TokenError::TrailingPartialPoint { index: point_start });
                }
                ended = true;
            }
            TokenClass::Sep => {
                if pos != 0 {
                    return Err(TokenError::MisplacedSeparator { index, reason: "inside a point" });
                }
                if seen_sep {
                    return Err(TokenError::MisplacedSeparator { index, reason: "a second separator" });
                }
                seen_sep = true;
            }
            TokenClass::Coord { value, axis, kind: token_kind } => {
                let expected = Axis::ORDER[pos];
                if let Some(got) = axis.filter(|&a| a != expected) {
                    return Err(TokenError::WrongAxis { index, expected, got });
                }
                if pos == 0 {
                    point_start = index;
                    kind = match (vocab.layout, token_kind) {
                        (_, Some(k)) => k,
                        (Layout::SingleSeparate, None) if seen_sep => PointKind::Centroid,
                        _ => PointKind::Vertex,
                    };
                    if vocab.layout == Layout::DualSeparate {
                        if kind == PointKind::Vertex && centroid_block {
                            return Err(TokenError::VertexAfterCentroids { index });
                        }
                        centroid_block |= kind == PointKind::Centroid;
                    }
                } else if let Some(got) = token_kind.filter(|&k| k != kind) {
                    return Err(TokenError::MixedKinds { index, expected: kind, got });
                }
                cur[pos] = value;
                pos += 1;
                if pos == 3 {
                    let p = QPoint { z: cur[0], y: cur[1], x: cur[2] };
                    match kind {
                        PointKind::Vertex => out.vertices.push(p),
                        PointKind::Centroid => out.centroids.push(p),
                    }
                    pos = 0;
                }
            }
        }
    }
    if pos != 0 {
        return Err(TokenError::TrailingPartialPoint { index: point_start });
    }
    if vocab.has_sep() && !seen_sep {
        return Err(TokenError::MissingSeparator { index: tokens.len() });
    }
    Ok(out)
}
